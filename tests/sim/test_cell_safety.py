"""The force cap: the protective stop on the raw F/T force, the reduced-speed zone over the
pack, and the guarded-move envelope of ``BackendLimits``. Forces on the tool are read from
MuJoCo's contact solution at every physics step (``tests.reliability.sim_faults``)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from nesytamp.execution.backend import MotionStatus, TcpPose
from nesytamp.sim.backend import BackendLimits
from nesytamp.sim.control_config import ControllerConfig, Stop
from nesytamp.sim.dropouts import DroppingForceTorque
from nesytamp.sim.tool import SpindleSpec
from nesytamp.sim.twin import Twin, TwinConfig
from tests.reliability.sim_faults import _Injector


@pytest.fixture(scope="module")
def twin() -> Twin:
    t = Twin.create(seed=5)
    yield t
    t.close()


def _peak(twin: Twin, call):
    """(result of ``call()``, peak contact force on the tool during it, N)."""
    probe = _Injector("none", -1, DroppingForceTorque(twin.backend.controller.ft), 0)
    twin.scene.add_observer(1, probe)
    try:
        res = call()
    finally:
        twin.scene.clear_observers()
    return res, probe.peak


def _between_screws(twin: Twin) -> tuple[float, float]:
    lay = twin.layout
    return lay.centre_x + 0.04, lay.centre_y


def test_free_move_into_the_pack_is_slowed_and_stopped_below_the_cap(twin):
    twin.reset()
    b = twin.backend
    x, y = _between_screws(twin)
    top = twin.layout.cover_top_z
    assert b.move_tcp(TcpPose(x, y, top + 0.01, 0.0), 0.2).ok
    target = TcpPose(x, y, top - 0.009, 0.0)
    assert b.in_reduced_zone(target)
    t0 = b.time_s()
    res, peak = _peak(twin, lambda: b.move_tcp(target, 0.4))  # unguarded, into the cover
    assert res.status is MotionStatus.COLLISION
    assert "protective stop" in res.message and "reduced-speed zone" in res.message
    # 10 mm at the zone's 10 mm/s (not 0.4 m/s) before the socket touched the cover.
    assert res.duration_s > 0.9 * 0.010 / b.limits.zone_speed_m_s
    assert b.time_s() - t0 == pytest.approx(res.duration_s)
    cap = b.controller.config.force_cap_n
    assert peak < b.limits.zone_contact_n + 15.0 < cap
    assert res.max_force_n < cap
    # Stopped on the spring: the references were dropped to where the arm was.
    b.controller.hold(0.3)
    assert np.linalg.norm(b.read_wrench()[:3]) < b.limits.zone_contact_n + 2.0
    assert b.faulted is None  # a touch in the zone is no overload: nothing latched
    # The way out, straight up, is not slowed.
    up = b.move_tcp(TcpPose(x, y, top + 0.03, 0.0), 0.1)
    assert up.status is MotionStatus.REACHED and "zone" not in up.message


def test_moves_above_the_zone_and_lifts_out_of_it_keep_their_speed(twin):
    twin.reset()
    b = twin.backend
    x, y, z, _ = twin.layout.nominal_pose("s2")
    # 3 mm over a head top (the force probe's travel height): outside the zone.
    high = TcpPose(x + 0.02, y, z + 0.003, 0.0)
    assert not b.in_reduced_zone(high)
    res = b.move_tcp(high, 0.25)
    assert res.status is MotionStatus.REACHED and res.message == ""
    assert b.move_tcp(TcpPose(x, y, z + 0.004, 0.0), 0.2).ok
    press = b.guarded_move(TcpPose(x, y, z - 0.004, 0.0), 15.0, 0.005)
    assert press.status is MotionStatus.CONTACT
    here = b.tcp_pose()
    lift = TcpPose(here.x, here.y, z + 0.03, here.yaw)
    assert not b.in_reduced_zone(lift)  # a rise straight up, pressing on the head
    res = b.move_tcp(lift, 0.05)
    assert res.status is MotionStatus.REACHED and res.duration_s < 1.5


def test_protective_stop_trips_on_the_raw_force_below_the_cap(twin):
    """A press the backend would refuse (threshold above the protective stop), commanded on
    the controller itself: the protective stop ends it before the cap, and cuts the
    spindle's torque until the next motion."""
    twin.reset()
    b, ctl = twin.backend, twin.backend.controller
    cfg = ctl.config
    x, y = _between_screws(twin)
    top = twin.layout.cover_top_z
    assert b.move_tcp(TcpPose(x, y, top + 0.004, 0.0), 0.2).ok
    act = twin.scene.index.spindle_act
    (stop, log), peak = _peak(
        twin, lambda: ctl.move_linear((x, y, top - 0.008, 0.0), 0.004, force_threshold=59.0)
    )
    assert stop is Stop.FORCE_LIMIT
    assert log.message.startswith("protective stop") and f"{cfg.protective_stop_n:.1f}" in (
        log.message
    )
    assert cfg.protective_stop_n < peak < cfg.force_cap_n
    assert np.array_equal(twin.scene.model.actuator_forcerange[act], (0.0, 0.0))
    res = b.move_tcp(TcpPose(x, y, top + 0.03, 0.0), 0.1)  # the next motion restores it
    assert res.ok
    assert twin.scene.model.actuator_forcerange[act][1] > 0.0


@pytest.mark.parametrize(
    ("threshold", "speed", "lateral", "match"),
    [
        (45.0, 0.005, False, "guarded-move limit"),
        (30.0, 0.01, False, "press speed"),
        (10.0, 0.02, True, "across the tool axis"),
        (10.0, 0.06, False, "guarded speed"),
    ],
)
def test_guarded_moves_outside_the_envelope_are_refused_before_anything_moves(
    twin, threshold, speed, lateral, match
):
    twin.reset()
    b = twin.backend
    x, y = _between_screws(twin)
    top = twin.layout.cover_top_z
    assert b.move_tcp(TcpPose(x, y, top + 0.004, 0.0), 0.2).ok
    d = twin.scene.data
    ctrl, qpos, t = d.ctrl.copy(), d.qpos.copy(), b.time_s()
    target = TcpPose(x + 0.02, y, top + 0.004, 0.0) if lateral else TcpPose(x, y, top - 0.008)
    with pytest.raises(ValueError, match=match):
        b.guarded_move(target, threshold, speed)
    assert np.array_equal(d.ctrl, ctrl) and np.array_equal(d.qpos, qpos)
    assert b.time_s() == t


def test_a_press_above_the_spring_range_is_accepted_at_press_speed(twin):
    twin.reset()
    b = twin.backend
    x, y = _between_screws(twin)
    top = twin.layout.cover_top_z
    assert b.move_tcp(TcpPose(x, y, top + 0.004, 0.0), 0.2).ok
    lim = b.limits
    threshold = 0.5 * (lim.compliant_threshold_n + lim.max_guarded_threshold_n)
    res, peak = _peak(
        twin, lambda: b.guarded_move(TcpPose(x, y, top - 0.008), threshold, lim.press_speed_m_s)
    )
    assert res.status is MotionStatus.CONTACT, res.message
    # The spring's end stop met at 5 mm/s (~35 N), then the press to its threshold: both
    # below the protective stop, so the threshold ends it.
    assert threshold < peak < b.controller.config.protective_stop_n


def test_limits_must_fit_the_controller_and_the_spindle():
    ok = BackendLimits()
    ok.check_against(ControllerConfig(), SpindleSpec())
    with pytest.raises(ValueError, match="protective stop"):
        ok.check_against(ControllerConfig(force_cap_n=45.0), SpindleSpec())
    with pytest.raises(ValueError, match="end-of-travel"):
        ok.check_against(ControllerConfig(), SpindleSpec(float_travel_m=0.004))
    with pytest.raises(ValueError, match="zone_speed_m_s"):
        BackendLimits(zone_speed_m_s=float("nan"))
    with pytest.raises(ValueError, match="press"):
        BackendLimits(press_speed_m_s=0.1)
    with pytest.raises(ValueError, match="protective_stop_margin_n"):
        ControllerConfig(protective_stop_margin_n=60.0)
    with pytest.raises(ValueError, match="protective_stop_steps"):
        ControllerConfig(protective_stop_steps=0)
    limits = dataclasses.replace(ok, max_guarded_threshold_n=56.0)
    with pytest.raises(ValueError, match="protective stop"):
        Twin.create(seed=0, config=TwinConfig(limits=limits))
