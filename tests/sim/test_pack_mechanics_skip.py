"""The pack hook's skip (``PackMechanics._unchanged``) is exact: on any sequence of screw states
(values at and around every classification boundary, NaN, infinities, thread switches flipped
behind its back) the hook leaves exactly what the per-screw update alone leaves."""

from __future__ import annotations

import math

import mujoco
import numpy as np
from hypothesis import example, given, settings
from hypothesis import strategies as st

from nesytamp.sim.mechanics import BREAKAWAY_ANGLE, RELEASE_TOLERANCE, PackMechanics
from nesytamp.sim.pack import PackLayout, build_pack

LAYOUT = PackLayout()
THREAD = LAYOUT.screw.thread_length


class _NoSkip(PackMechanics):
    """The reference: the per-screw update at every call."""

    def _unchanged(self, data: mujoco.MjData) -> bool:
        return False


def _pack_model() -> mujoco.MjModel:
    spec = mujoco.MjSpec()
    spec.compiler.degree = False
    build_pack(spec, LAYOUT)
    return spec.compile()


_MODEL = _pack_model()

_edges = [0.0, BREAKAWAY_ANGLE, 0.5 * THREAD, THREAD - RELEASE_TOLERANCE, THREAD]
_near = [v for e in _edges for v in (e, math.nextafter(e, -1.0), math.nextafter(e, 2.0))]
_value = st.one_of(
    st.sampled_from([*_near, math.nan, math.inf, -math.inf, -1e-3, 0.03, 1.0]),
    st.floats(-0.01, 0.05, allow_nan=False),
)
_event = st.tuples(
    st.integers(0, len(LAYOUT.screw_ids) - 1),  # which screw
    st.sampled_from(["rot", "lift", "eq", "none"]),
    _value,
)


def _state(model: mujoco.MjModel, data: mujoco.MjData, mech: PackMechanics) -> tuple:
    return (
        [mech.phase(s) for s in LAYOUT.screw_ids],
        data.eq_active.tobytes(),
        model.dof_frictionloss.tobytes(),
        model.jnt_range.tobytes(),
    )


_HALF = 0.5 * THREAD


@settings(max_examples=150, deadline=None)
@given(st.lists(st.lists(_event, max_size=4), min_size=1, max_size=25))
# Released, then sagging to just above / onto half the thread (stays released / seats again).
@example([[(0, "lift", THREAD)], [(0, "lift", math.nextafter(_HALF, 1.0))], [(0, "lift", _HALF)]])
# Breakaway exactly at the angle, then back just below it (running stays running).
@example([[(2, "rot", BREAKAWAY_ANGLE)], [(2, "rot", math.nextafter(BREAKAWAY_ANGLE, 0.0))]])
def test_skip_leaves_what_the_per_screw_update_leaves(steps):
    pairs = []
    for cls in (PackMechanics, _NoSkip):
        model = _pack_model()
        data = mujoco.MjData(model)
        pairs.append((model, data, cls(model, data, LAYOUT)))
    for events in steps:
        for model, data, _ in pairs:
            for k, what, value in events:
                sid = LAYOUT.screw_ids[k]
                if what == "eq":
                    data.eq_active[model.equality(f"screw_{sid}_thread").id] ^= 1
                elif what != "none":
                    data.qpos[model.joint(f"screw_{sid}_{what}").qposadr[0]] = value
        states = []
        for model, data, mech in pairs:
            mech.after_step(model, data)
            states.append(_state(model, data, mech))
        assert states[0] == states[1]


def test_skip_follows_a_second_data_of_the_same_model():
    model = _MODEL
    data, other = mujoco.MjData(model), mujoco.MjData(model)
    mech = PackMechanics(model, data, LAYOUT)
    lift = model.joint("screw_s3_lift").qposadr[0]
    other.qpos[lift] = THREAD
    mech.after_step(model, other)  # the other data's screw s3 is out of its thread
    assert mech.phase("s3").value == "released"
    assert not other.eq_active[model.equality("screw_s3_thread").id]
    assert np.all(data.eq_active)  # the hook's own data untouched


def test_skip_is_taken_in_every_steady_phase():
    """The boxes are not merely safe but tight: no per-screw update while nothing changes."""
    model = _pack_model()
    data = mujoco.MjData(model)
    mech = PackMechanics(model, data, LAYOUT)
    assert mech._unchanged(data)  # all seated
    rot = model.joint("screw_s1_rot").qposadr[0]
    lift = model.joint("screw_s2_lift").qposadr[0]
    data.qpos[rot] = BREAKAWAY_ANGLE
    mech.after_step(model, data)
    assert mech.phase("s1").value == "running" and mech._unchanged(data)
    data.qpos[lift] = THREAD
    mech.after_step(model, data)
    assert mech.phase("s2").value == "released" and mech._unchanged(data)
    data.qpos[lift] = math.nextafter(_HALF, 1.0)  # sagging on its limit: still released
    assert mech._unchanged(data)
    data.qpos[lift] = _HALF
    assert not mech._unchanged(data)
