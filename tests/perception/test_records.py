"""Sensor records: validation names the field; to_arrays/from_arrays round trips."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nesytamp.execution.records import ForceProbe, UnscrewRecord, sensor_to_world
from tests.perception import synth


@pytest.mark.parametrize("kind", sorted(synth.RECORDS))
def test_round_trip_through_arrays(kind):
    rec = synth.RECORDS[kind](np.random.default_rng(1))
    arrays, meta = rec.to_arrays()
    back = type(rec).from_arrays(arrays, meta)
    a2, m2 = back.to_arrays()
    assert m2 == meta
    assert sorted(a2) == sorted(arrays)
    for name in arrays:
        np.testing.assert_array_equal(a2[name], arrays[name])


def test_force_probe_validation_names_the_field():
    p = synth.force_probe(np.random.default_rng(0), passes=2)
    k = p.n_touches
    assert k == 5

    def probe(**change):
        fields = dict(
            center=p.center, touch_kind=p.touch_kind, start=p.start, direction=p.direction,
            contact_tcp=p.contact_tcp, contact_wrench=p.contact_wrench, contacted=p.contacted,
        )  # fmt: skip
        return ForceProbe(**(fields | change))

    bad_wrench = np.array(p.contact_wrench)
    bad_wrench[2, 3] = np.nan
    with pytest.raises(ValueError, match=r"ForceProbe\.contact_wrench: contains NaN"):
        probe(contact_wrench=bad_wrench)
    with pytest.raises(ValueError, match=r"ForceProbe\.contact_tcp: shape must be \(5, 4\)"):
        probe(contact_tcp=p.contact_tcp[:3])
    with pytest.raises(ValueError, match=r"ForceProbe\.center"):
        probe(center=(0, 0, 0))
    with pytest.raises(ValueError, match=r"ForceProbe\.direction: rows must be unit"):
        probe(direction=np.array(p.direction) * 2)
    with pytest.raises(ValueError, match=r"ForceProbe\.touch_kind: codes"):
        probe(touch_kind=np.full(k, 3))


def test_records_are_read_only():
    p = synth.force_probe(np.random.default_rng(0))
    with pytest.raises(ValueError):
        p.start[0, 0] = 1.0


def test_unscrew_validation():
    with pytest.raises(ValueError, match=r"UnscrewRecord\.statuses"):
        UnscrewRecord(np.ones(3), np.ones(3), np.zeros(3), ("reached", "bogus", "reached"))
    with pytest.raises(ValueError, match=r"UnscrewRecord\.torque: shape"):
        UnscrewRecord(np.ones(3), np.ones(2), np.zeros(3), ("reached",) * 3)


def test_sensor_to_world_rotates_lateral_components_only():
    w = np.array([1.0, 0.0, 5.0, 0.0, 2.0, 0.3])
    out = sensor_to_world(w, math.pi / 2)
    np.testing.assert_allclose(out, [0.0, 1.0, 5.0, -2.0, 0.0, 0.3], atol=1e-12)


def test_push_test_rule_follows_resistance():
    rng = np.random.default_rng(3)
    engaged = synth.insert_record(rng, engaged=True).push
    loose = synth.insert_record(rng, engaged=False).push
    assert (engaged.resistance_n() > 10).all() and engaged.paper_rule_engaged()
    assert not loose.paper_rule_engaged()


def test_force_probe_reference_is_the_top_touch_stop():
    from dataclasses import replace

    from nesytamp.perception.features import force_pose_target, probe_features

    p = synth.force_probe(np.random.default_rng(3))
    top = int(np.flatnonzero(p.touch_kind == 0)[0])
    assert p.reference == (p.center[0], p.center[1], float(p.contact_tcp[top, 2]), p.center[3])
    # The same touches around a centre 10 mm too high (vision's height off under camera
    # displacement): features and target do not change, so the model does not extrapolate.
    high = replace(p, center=(p.center[0], p.center[1], p.center[2] + 0.010, p.center[3]))
    (a1, m1), (a2, m2) = p.to_arrays(), high.to_arrays()
    np.testing.assert_array_equal(probe_features(a1, m1), probe_features(a2, m2))
    screw = (0.5, 0.1, 0.08, 0.0)
    np.testing.assert_array_equal(force_pose_target(screw, m1), force_pose_target(screw, m2))
    # No top touch in contact: the centre's height is all there is.
    missed = replace(p, contacted=np.where(p.touch_kind == 0, False, p.contacted))
    assert missed.reference[2] == p.center[2]
