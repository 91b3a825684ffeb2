"""Screw mechanics on the floating-socket rig: engagement from geometry, thread travel,
breakaway, release. Forces are the engine's contact and constraint forces."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from nesytamp.cad import M8
from nesytamp.sim.mechanics import BREAKAWAY_ANGLE, ScrewPhase
from nesytamp.sim.pack import PackLayout
from nesytamp.sim.testing import RigConfig, SocketRig, spindle_angle_for

SID = "s1"
PRESS_DEPTH = 0.006  # servo target below the head top: ~4 N on the cover, 12 N on the head


def _lower(rig: SocketRig, sid: str, offset=(0.0, 0.0), dangle=0.0, spin=0.0, seconds=1.5):
    """Place the socket 2 mm above the head with the given lateral offset (m, world) and hex
    angle error (rad), then press it down lightly, optionally spinning (rad/s); stop spinning
    once engaged. Returns the peak socket contact force seen (N)."""
    x, y, z, th = rig.oracle.screw_pose(sid)
    target = (x + offset[0], y + offset[1], z - PRESS_DEPTH)
    rig.place((target[0], target[1], z + 0.002), spindle_angle_for(th) + dangle)
    rig.command(target, spin)
    peak = 0.0
    for _ in range(int(seconds * 100)):
        rig.step(10)
        peak = max(peak, rig.socket_contact_force())
        if spin and rig.oracle.is_engaged(sid):
            rig.command(target, 0.0)
    return peak


def _flat_normal(rig: SocketRig, sid: str, extra: float = 0.0) -> np.ndarray:
    th = rig.oracle.screw_pose(sid)[3] + extra
    return np.array([math.cos(th), math.sin(th)])


@pytest.fixture
def rig() -> SocketRig:
    return SocketRig(PackLayout(), RigConfig(spindle_torque_limit=12.0))


def test_aligned_socket_drops_over_the_head(rig):
    _lower(rig, SID)
    assert rig.oracle.is_engaged(SID)
    assert rig.oracle.insertion(SID) == pytest.approx(rig.layout.screw.head_height, abs=2e-4)
    assert rig.warnings() == {}


@pytest.mark.parametrize("offset_mm", [0.5, 0.9])
def test_offset_within_capture_tolerance_is_guided_in(rig, offset_mm):
    assert offset_mm * 1e-3 < rig.socket.capture_tolerance
    _lower(rig, SID, offset=offset_mm * 1e-3 * _flat_normal(rig, SID))
    assert rig.oracle.is_engaged(SID)
    dx, dy, _ = rig.oracle.socket_offset(SID)
    assert math.hypot(dx, dy) < 0.25e-3  # the chamfer pushed the compliant socket onto the axis
    # The rig's lateral servo resists that push: the socket feels the lateral contact force.
    assert np.linalg.norm(rig.force()[:2]) > 0.5


@pytest.mark.parametrize(("offset_mm", "direction"), [(1.3, 0.0), (2.0, 0.0), (2.5, math.pi / 6)])
def test_misaligned_socket_lands_on_the_head_with_a_contact_force(rig, offset_mm, direction):
    _lower(rig, SID, offset=offset_mm * 1e-3 * _flat_normal(rig, SID, direction))
    assert not rig.oracle.is_engaged(SID)
    assert rig.oracle.insertion(SID) < 0.3e-3  # sits on the head's top face
    # Pressing 6 mm into a 2 kN/m servo: ~12 N, all through the socket-head contact.
    assert rig.socket_contact_force() > 8.0
    assert abs(rig.force()[2]) > 8.0
    assert rig.oracle.unscrew_travel(SID) == pytest.approx(0.0, abs=1e-5)


def test_far_off_socket_lands_on_the_cover(rig):
    _lower(rig, SID, offset=(0.02, 0.0))
    tip_z = rig.tip()[2]
    assert tip_z == pytest.approx(rig.layout.cover_top_z, abs=2e-4)
    assert rig.socket_contact_force() > 2.0
    assert not rig.oracle.is_engaged(SID)


@pytest.mark.parametrize("dangle_deg", [10.0, -20.0])
def test_angular_mismatch_needs_rotation(rig, dangle_deg):
    window = math.degrees(rig.socket.angular_window)
    assert abs(dangle_deg) > window
    peak = _lower(rig, SID, dangle=math.radians(dangle_deg))
    assert not rig.oracle.is_engaged(SID)
    # It entered the lead-in (the mouth clears the corners) and stopped on the chamfer.
    ins = rig.oracle.insertion(SID)
    assert 0.0 < ins < rig.socket.chamfer_height + 1e-4
    assert peak > 5.0
    # Turning slowly while pressing lightly finds the angle, and it drops in.
    x, y, z, _ = rig.oracle.screw_pose(SID)
    rig.command((x, y, z - PRESS_DEPTH), 1.0)
    for _ in range(200):
        rig.step(10)
        if rig.oracle.is_engaged(SID):
            break
    assert rig.oracle.is_engaged(SID)
    _, _, dth = rig.oracle.socket_offset(SID)
    assert abs(dth) <= rig.socket.angular_window + math.radians(1.0)


def test_counter_clockwise_unscrews_with_pitch_coupled_travel_until_released(rig):
    _lower(rig, SID, dangle=0.3, spin=1.0)
    assert rig.oracle.is_engaged(SID)
    screw = rig.layout.screw
    x, y, z, _ = rig.oracle.screw_pose(SID)
    rig.command((x, y, z - PRESS_DEPTH), 15.0)
    rot = rig.data.joint(f"screw_{SID}_rot")
    samples = []
    while not rig.oracle.is_removed(SID) and rig.data.time < 20.0:
        rig.step(5)
        samples.append((rot.qpos[0], rig.oracle.unscrew_travel(SID)))
    assert rig.oracle.is_removed(SID)
    a = np.array(samples[:-1])  # while the thread still held
    expected = a[:, 0] / (2 * math.pi) * screw.pitch
    assert np.max(np.abs(a[:, 1] - expected)) < 2e-5  # travel = pitch x turns
    # Released after the thread's length in turns (to within the last 5 ms at 15 rad/s).
    turns = rot.qpos[0] / (2 * math.pi)
    assert turns == pytest.approx(screw.turns_to_release, abs=0.02)
    assert rig.mechanics.phase(SID) is ScrewPhase.RELEASED
    eq = rig.model.equality(f"screw_{SID}_thread").id
    assert rig.data.eq_active[eq] == 0
    # The loose screw spins with the socket without travelling further ...
    rig.step(1000)
    assert rig.oracle.unscrew_travel(SID) == pytest.approx(screw.thread_length, abs=5e-5)
    # ... and rests on the end of its thread when the socket lifts away.
    rig.command((x, y, z + 0.03), 0.0)
    rig.step(1500)
    assert rig.oracle.is_removed(SID)
    assert rig.oracle.unscrew_travel(SID) == pytest.approx(screw.thread_length, abs=5e-5)
    assert not rig.oracle.is_engaged(SID)
    assert rig.warnings() == {}
    # Other screws never moved.
    for sid in rig.layout.screw_ids:
        if sid != SID:
            assert rig.oracle.unscrew_travel(sid) == pytest.approx(0.0, abs=1e-6)


@pytest.mark.slow
def test_m8_unscrews_too():
    rig = SocketRig(PackLayout(screw=M8), RigConfig(spindle_torque_limit=12.0))
    _lower(rig, SID, dangle=-0.2, spin=1.0)
    assert rig.oracle.is_engaged(SID)
    x, y, z, _ = rig.oracle.screw_pose(SID)
    rig.command((x, y, z - PRESS_DEPTH), 15.0)
    while not rig.oracle.is_removed(SID) and rig.data.time < 20.0:
        rig.step(5)
    assert rig.oracle.is_removed(SID)
    turns = rig.data.joint(f"screw_{SID}_rot").qpos[0] / (2 * math.pi)
    assert turns == pytest.approx(M8.turns_to_release, abs=0.02)


@pytest.mark.parametrize(("fraction", "breaks"), [(0.9, False), (1.2, True)])
def test_breakaway_torque(fraction, breaks):
    layout = PackLayout()
    limit = fraction * layout.screw.breakaway_torque_nm
    rig = SocketRig(layout, RigConfig(spindle_torque_limit=limit))
    _lower(rig, SID)
    assert rig.oracle.is_engaged(SID)
    x, y, z, _ = rig.oracle.screw_pose(SID)
    rig.command((x, y, z - PRESS_DEPTH), 6.0)  # the servo saturates at its torque limit
    torques = []
    for _ in range(150):
        rig.step(10)
        torques.append(rig.data.actuator("spindle").force[0])
    rot = rig.data.joint(f"screw_{SID}_rot").qpos[0]
    if breaks:
        assert rot > 1.0
        assert rig.mechanics.phase(SID) is ScrewPhase.RUNNING
    else:
        # The full torque was applied through the socket and the screw held.
        assert np.mean(np.abs(torques[-50:])) == pytest.approx(limit, rel=0.02)
        assert abs(rig.torque()[2]) == pytest.approx(limit, rel=0.05)
        assert rot < BREAKAWAY_ANGLE
        assert rig.mechanics.phase(SID) is ScrewPhase.SEATED
        assert rig.oracle.is_engaged(SID)


def test_clockwise_torque_cannot_drive_a_screw_deeper(rig):
    _lower(rig, SID)
    x, y, z, _ = rig.oracle.screw_pose(SID)
    rig.command((x, y, z - 0.03), -6.0)  # tighten with up to 12 N·m and press with ~50 N
    rig.step(1500)
    assert rig.data.joint(f"screw_{SID}_rot").qpos[0] > -1e-3
    assert rig.oracle.unscrew_travel(SID) > -2e-5
    assert rig.warnings() == {}


def test_pressing_a_released_screw_keeps_it_on_its_thread_end(rig):
    _lower(rig, SID, dangle=0.3, spin=1.0)
    x, y, z, _ = rig.oracle.screw_pose(SID)
    rig.command((x, y, z - PRESS_DEPTH), 15.0)
    while not rig.oracle.is_removed(SID) and rig.data.time < 20.0:
        rig.step(100)
    rig.command((x, y, z - 0.03), 0.0)  # press down hard on the loose screw
    rig.step(1000)
    assert rig.oracle.unscrew_travel(SID) > rig.layout.screw.thread_length - 5e-5
    assert rig.oracle.is_removed(SID)


def test_reset_reseats_every_screw(rig):
    _lower(rig, SID, dangle=0.3, spin=1.0)
    x, y, z, _ = rig.oracle.screw_pose(SID)
    rig.command((x, y, z - PRESS_DEPTH), 15.0)
    while not rig.oracle.is_removed(SID) and rig.data.time < 20.0:
        rig.step(100)
    assert rig.oracle.is_removed(SID)
    mujoco.mj_resetData(rig.model, rig.data)
    rig.mechanics.reset(rig.model, rig.data)
    rig.step(2000)
    assert not rig.oracle.is_removed(SID)
    assert rig.oracle.unscrew_travel(SID) == pytest.approx(0.0, abs=1e-6)
    assert rig.mechanics.phase(SID) is ScrewPhase.SEATED
    dof = rig.model.joint(f"screw_{SID}_rot").dofadr[0]
    assert rig.model.dof_frictionloss[dof] == rig.layout.screw.breakaway_torque_nm
    assert rig.warnings() == {}


def test_same_commands_same_trajectory():
    def run() -> np.ndarray:
        rig = SocketRig(PackLayout())
        _lower(rig, SID, offset=(0.0004, -0.0003), dangle=0.4, spin=1.0, seconds=0.8)
        x, y, z, _ = rig.oracle.screw_pose(SID)
        rig.command((x, y, z - PRESS_DEPTH), 10.0)
        rig.step(800)
        return np.concatenate([rig.data.qpos, rig.data.qvel, rig.force()])

    assert np.array_equal(run(), run())


def test_every_screw_of_the_pack_comes_out_from_its_oracle_pose():
    rig = SocketRig(PackLayout(pack_seed=3), RigConfig(spindle_torque_limit=12.0))
    for sid in rig.layout.screw_ids:
        _lower(rig, sid, spin=1.0, seconds=1.0)
        assert rig.oracle.is_engaged(sid), sid
        x, y, z, _ = rig.oracle.screw_pose(sid)
        rig.command((x, y, z - PRESS_DEPTH), 15.0)
        t_end = rig.data.time + 5.0
        while not rig.oracle.is_removed(sid) and rig.data.time < t_end:
            rig.step(20)
        assert rig.oracle.is_removed(sid), sid
        rig.command((x, y, z + 0.03), 0.0)
        rig.step(300)
    assert all(rig.oracle.is_removed(s) for s in rig.layout.screw_ids)
    assert rig.warnings() == {}
