"""Scripted removals from the oracle's screw pose: the physics must take every screw out."""

from __future__ import annotations

import dataclasses
import math

import mujoco
import numpy as np
import pytest

from nesytamp.cad import M8
from nesytamp.execution.backend import MotionStatus
from nesytamp.execution.primitives import PrimitiveConfig
from nesytamp.execution.probes import run_insert
from nesytamp.sim.control_config import ControllerConfig
from nesytamp.sim.disturbances import apply_disturbance, preset
from nesytamp.sim.pack import PackLayout
from nesytamp.sim.scripted import RemovalPlan, scripted_removal
from nesytamp.sim.twin import Twin


@pytest.fixture(scope="module")
def twin() -> Twin:
    t = Twin.create(seed=2)
    yield t
    t.close()


def _remove(twin: Twin, index: int, sid: str):
    task = twin.new_task(index, sid)
    assert task.screw_id == sid
    assert not twin.oracle.is_removed(sid)
    report = scripted_removal(twin.backend, twin.oracle.screw_pose(sid))
    return report


def _check(twin: Twin, sid: str, report) -> None:
    o = twin.oracle
    assert report.ok, f"{sid}: {report.failed_step}: {report.steps[-1][1].message}"
    assert o.is_removed(sid)
    assert o.unscrew_travel(sid) >= twin.layout.screw.thread_length - 1e-4
    # The others stayed put.
    for other in twin.layout.screw_ids:
        if other != sid:
            assert o.unscrew_travel(other) == pytest.approx(0.0, abs=1e-5)
    # The socket landed on the head's corners (contact), the search turn stalled on the seated
    # screw once the hex snapped in: the force-side evidence of "socketed".
    assert report.result("touch").status is MotionStatus.CONTACT
    assert report.result("find_angle").status is MotionStatus.TORQUE_LIMIT
    unscrew = report.result("unscrew")
    # Breakaway then running torque came through the socket (the engine's contact forces).
    assert report.result("breakaway").max_torque_nm > 0.8 * twin.layout.screw.breakaway_torque_nm
    assert unscrew.max_torque_nm < twin.layout.screw.breakaway_torque_nm
    # The arm followed the screw up: by its thread length less the ~2 mm the head rises
    # freely inside the bore before it meets the socket's top plate (and the spring's give).
    travel = report.result("breakaway").axial_travel_m + unscrew.axial_travel_m
    thread = twin.layout.screw.thread_length
    assert 0.4 * thread < travel < thread + 5e-4
    turned = report.result("breakaway").angle_rad + unscrew.angle_rad
    assert turned / (2 * math.pi) == pytest.approx(7.0 - 0.5 + 30.0 / 360.0, abs=0.02)
    assert twin.scene.warnings() == {}


def test_scripted_removal_of_one_screw_takes_a_realistic_robot_time(twin):
    report = _remove(twin, 0, "s1")
    _check(twin, "s1", report)
    # Approach, insert and angle search, ~6.6 turns at 2 turns/s and a lift: several seconds.
    assert 5.0 < report.sim_seconds < 15.0


@pytest.mark.slow
@pytest.mark.parametrize("sid", ["s0", "s2", "s3", "s4", "s5", "s6", "s7"])
def test_scripted_removal_of_every_screw(twin, sid):
    index = int(sid[1:])
    report = _remove(twin, index, sid)
    _check(twin, sid, report)


@pytest.mark.parametrize(
    ("offset_mm", "direction", "angle_deg"), [(0.8, 0.3, 20.0), (1.0, 2.5, -25.0)]
)
def test_removal_tolerates_pose_errors_within_the_capture_tolerance(
    twin, offset_mm, direction, angle_deg
):
    """A pose estimate off by up to ~1 mm and any hex angle still ends in removal: the arm
    yields laterally on the chamfer while the search turn finds the angle."""
    sid = "s6"
    twin.new_task(6, sid)
    x, y, z, th = twin.oracle.screw_pose(sid)
    d = offset_mm * 1e-3
    estimate = (
        x + d * math.cos(direction),
        y + d * math.sin(direction),
        z,
        th + math.radians(angle_deg),
    )
    report = scripted_removal(twin.backend, estimate)
    _check(twin, sid, report)


@pytest.mark.parametrize(("sid", "axis"), [("s3", (1.0, 0.0)), ("s4", (0.0, -1.0))])
def test_removal_on_a_pack_at_three_sigma_of_tilt_and_height(twin, sid, axis):
    """The coarse pose errs by up to 3σ in tilt (1.5°) and height (3 mm): the outer heads then
    sit up to 6 mm off the drawing's height, and a removal from the true pose still succeeds."""
    index = int(sid[1:])
    twin.new_task(index, sid)
    tilt = math.radians(3 * preset("coarse").coarse_sigma_tilt_deg)
    lift = 3 * preset("coarse").coarse_sigma_z_mm * 1e-3
    state = dataclasses.replace(
        twin.disturbance, pack_tilt=(tilt * axis[0], tilt * axis[1]), pack_lift=lift
    )
    twin.disturbance = state
    apply_disturbance(twin.scene.model, state)
    mujoco.mj_forward(twin.scene.model, twin.scene.data)
    twin.scene.mechanics.after_step(twin.scene.model, twin.scene.data)
    twin.backend.controller.sync()
    assert abs(twin.oracle.screw_pose(sid)[2] - twin.layout.nominal_pose(sid)[2]) > 0.004
    report = scripted_removal(twin.backend, twin.oracle.screw_pose(sid))
    _check(twin, sid, report)


def test_two_millimetres_off_the_socket_never_catches(twin):
    sid = "s6"
    twin.new_task(6, sid)
    x, y, z, th = twin.oracle.screw_pose(sid)
    report = scripted_removal(
        twin.backend, (x + 0.0025 * math.cos(th), y + 0.0025 * math.sin(th), z, th)
    )
    assert not report.ok and report.failed_step == "find_angle"
    # The search turned its whole angle without the spindle ever stalling on the head ...
    search = report.result("find_angle")
    assert search.status is MotionStatus.REACHED
    assert search.angle_rad == pytest.approx(RemovalPlan().search_angle_rad, abs=0.02)
    # ... while the F/T felt the socket sitting on the head.
    assert report.result("touch").status is MotionStatus.CONTACT
    assert not twin.oracle.is_engaged(sid) and not twin.oracle.is_removed(sid)


def test_new_task_refastens_the_pack_and_gives_the_drawing_pose(twin):
    _check(twin, "s1", _remove(twin, 0, "s1"))
    task = twin.new_task(1, "s1")
    assert not twin.oracle.is_removed("s1")
    assert twin.oracle.unscrew_travel("s1") == pytest.approx(0.0, abs=1e-9)
    assert task.coarse_pose == twin.layout.nominal_pose("s1")
    assert np.allclose(twin.backend.joint_positions(), twin.home_q, atol=1e-9)
    assert twin.backend.time_s() > 5.0  # the clock ran on


def test_m8_pack_removal_with_its_plan():
    twin = Twin.create(seed=3, layout=PackLayout(screw=M8))
    try:
        sid = "s4"
        twin.new_task(4, sid)
        report = scripted_removal(
            twin.backend, twin.oracle.screw_pose(sid), RemovalPlan.for_screw(M8)
        )
        assert report.ok, report.failed_step
        assert twin.oracle.is_removed(sid)
        # M8: 9 N·m breakaway came through the socket; 8 mm of thread at 1.25 mm per turn.
        assert report.result("breakaway").max_torque_nm > 0.8 * M8.breakaway_torque_nm
        assert twin.scene.warnings() == {}
    finally:
        twin.close()


def test_a_loose_screw_rides_in_the_socket_without_slamming_into_its_flats(twin):
    """Disassemble's program (an Insert at the true pose, then 7 turns in quarter-turn steps at
    its speed): after the thread lets go, the force on the tool stays at the spindle's press
    force. With the threaded screw's armature kept on the loose screw, every stop of the
    spindle slammed the screw's corners into the flats (15-22 N, once a ~7 kN impulse)."""
    sid = "s5"
    twin.new_task(5, sid)
    cfg, ctl = PrimitiveConfig(), ControllerConfig()
    run_insert(twin.backend, twin.oracle.screw_pose(sid))
    assert twin.oracle.is_engaged(sid)
    after_release: list[float] = []
    for _ in range(round(4 * cfg.unscrew_turns)):
        res = twin.backend.rotate_spindle(
            math.pi / 2, cfg.unscrew_speed_rad_s, cfg.unscrew_torque_limit_nm
        )
        assert res.status is MotionStatus.REACHED, res.message
        if twin.oracle.is_removed(sid):
            after_release.append(float(np.linalg.norm(res.wrench_log[:, :3], axis=1).max()))
    assert len(after_release) >= 2  # the last quarter turns spin the loose screw
    assert max(after_release) < ctl.spindle_press_n + 3.0
    assert twin.scene.warnings() == {}
