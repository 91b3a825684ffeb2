"""Cartesian motion, guarded moves, workspace limits and argument checks (the force cap and
its envelope: ``test_cell_safety``)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nesytamp.execution.backend import MotionStatus, RobotBackend, TcpPose
from nesytamp.sim.twin import Twin


@pytest.fixture(scope="module")
def twin() -> Twin:
    t = Twin.create(seed=5)
    yield t
    t.close()


def test_backend_implements_the_protocol(twin):
    assert isinstance(twin.backend, RobotBackend)
    assert not hasattr(twin.backend, "oracle")


def test_moves_reach_every_approach_pose_within_0_2_mm(twin):
    twin.reset()
    b = twin.backend
    for sid in twin.layout.screw_ids:
        x, y, z, _ = twin.layout.nominal_pose(sid)
        target = TcpPose(x, y, z + 0.03, 0.4 if sid == "s3" else 0.0)
        res = b.move_tcp(target, 0.25)
        assert res.status is MotionStatus.REACHED, res.message
        assert math.dist(b.tcp_pose().xyz, target.xyz) < 2e-4
        assert abs(b.tcp_pose().yaw - target.yaw) < 2e-3
        # The tool stays vertical and the true socket tip agrees with the nominal TCP.
        assert b.controller.kin.tilt(b.joint_positions()) < 1e-3
        tip = twin.scene.data.site_xpos[twin.scene.index.socket_tip_site]
        assert math.dist(tip, target.xyz) < 3e-4
        assert res.wrench_log.shape[1] == 6 and len(res.wrench_log) == len(res.tcp_log) > 10
        assert res.max_force_n < 10.0  # inertial only: nothing was touched
    assert twin.scene.warnings() == {}


def test_guarded_descent_stops_on_the_cover_with_the_threshold_force(twin):
    twin.reset()
    b = twin.backend
    lay = twin.layout
    x, y = lay.centre_x + 0.04, lay.centre_y  # between two screw rows
    assert b.move_tcp(TcpPose(x, y, lay.cover_top_z + 0.02, 0.0), 0.2).ok
    res = b.guarded_move(TcpPose(x, y, lay.cover_top_z - 0.008, 0.0), 12.0, speed_m_s=0.01)
    assert res.status is MotionStatus.CONTACT, res.message
    assert 12.0 < res.max_force_n < 16.0
    # The force comes from the contact: the socket tip sits on the cover, the spring-loaded
    # spindle compressed by (12 N − 4 N preload) / 3 kN/m ≈ 2.7 mm.
    tip = twin.scene.data.site_xpos[twin.scene.index.socket_tip_site]
    assert tip[2] == pytest.approx(lay.cover_top_z, abs=3e-4)
    assert b.tcp_pose().z == pytest.approx(lay.cover_top_z - 0.0027, abs=6e-4)
    fz = b.read_wrench()[2]
    assert 10.0 < fz < 16.0  # pushed up by the cover
    up = b.move_tcp(TcpPose(x, y, lay.cover_top_z + 0.02, 0.0), 0.1)
    assert up.ok and abs(b.read_wrench()[2]) < 1.5


def test_workspace_violation_is_refused_before_anything_moves(twin):
    twin.reset()
    b = twin.backend
    d = twin.scene.data
    ctrl, qpos, t = d.ctrl.copy(), d.qpos.copy(), b.time_s()
    lay = twin.layout
    for target in (
        TcpPose(lay.centre_x + 0.5, lay.centre_y, lay.cover_top_z + 0.05),
        TcpPose(lay.centre_x, lay.centre_y, lay.cover_top_z - 0.05),
        TcpPose(lay.centre_x, lay.centre_y - 0.4, lay.cover_top_z + 0.05),
    ):
        for res in (b.move_tcp(target), b.guarded_move(target, 10.0)):
            assert res.status is MotionStatus.WORKSPACE
            assert "workspace" in res.message
    assert np.array_equal(d.ctrl, ctrl) and np.array_equal(d.qpos, qpos)
    assert b.time_s() == t


@pytest.mark.parametrize(
    ("call", "match"),
    [
        (lambda b, p: b.move_tcp(p, float("nan")), "finite"),
        (lambda b, p: b.move_tcp((0.5, 0.0, 0.2, 0.0)), "TcpPose"),
        (lambda b, p: b.move_tcp(TcpPose(float("nan"), 0.0, 0.2)), "target.x"),
        (lambda b, p: b.move_tcp(p, -0.1), "> 0"),
        (lambda b, p: b.move_tcp(p, 2.0), "above the limit"),
        (lambda b, p: b.guarded_move(p, 80.0), "force cap"),
        (lambda b, p: b.guarded_move(p, "10"), "number"),
        (lambda b, p: b.guarded_move(p, 10.0, spin_rad_s=float("inf")), "finite"),
        (lambda b, p: b.rotate_spindle(float("nan")), "finite"),
        (lambda b, p: b.rotate_spindle(1.0, torque_limit_nm=50.0), "spindle"),
        (lambda b, p: b.rotate_spindle(1.0, speed_rad_s=0.0), "> 0"),
    ],
)
def test_malformed_arguments_raise_before_any_command(twin, call, match):
    twin.reset()
    d = twin.scene.data
    ctrl, t = d.ctrl.copy(), twin.backend.time_s()
    target = TcpPose(*twin.home_pose)
    with pytest.raises(ValueError, match=match):
        call(twin.backend, target)
    assert np.array_equal(d.ctrl, ctrl) and twin.backend.time_s() == t


def test_lateral_misalignment_does_not_engage_and_shows_contact(twin):
    twin.reset()
    b, o = twin.backend, twin.oracle
    sid = "s4"
    x, y, z, th = o.screw_pose(sid)
    off = 0.0025  # 2.5 mm along a flat normal: outside the 1 mm capture tolerance
    xs, ys = x + off * math.cos(th), y + off * math.sin(th)
    assert b.move_tcp(TcpPose(xs, ys, z + 0.003, th), 0.1).ok
    res = b.guarded_move(TcpPose(xs, ys, z - 0.0045, th), 15.0, 0.002, 0.5)
    assert res.status is MotionStatus.CONTACT, res.message
    assert not o.is_engaged(sid)
    assert o.insertion(sid) < 0.5e-3  # it sits on the head
    assert o.unscrew_travel(sid) == pytest.approx(0.0, abs=1e-5)
    assert res.max_force_n > 15.0
    w = b.read_wrench()  # still pressing on the head: the F/T shows it
    assert np.linalg.norm(w[:3]) > 12.0 and w[2] > 8.0
    # The wrench log shows the force rising from free space to contact.
    fz = res.wrench_log[:, 2]
    assert fz[:5].max() < 1.5 and fz.max() > 8.0


def test_engaged_socket_resists_a_lateral_probe_both_ways(twin):
    """The paper's socketed check: push ±1 mm in x and y; an engaged socket meets > 10 N
    within a fraction of that travel in every direction (guarded probes stay stiff along
    their own direction)."""
    twin.new_task(0, "s1")
    b, o = twin.backend, twin.oracle
    x, y, z, th = o.screw_pose("s1")
    yaw = th - 0.26
    assert b.move_tcp(TcpPose(x, y, z + 0.002, yaw), 0.2).ok
    assert b.guarded_move(TcpPose(x, y, z - 0.0045, yaw), 10.0, 0.005).status is (
        MotionStatus.CONTACT
    )
    search = b.rotate_spindle(math.radians(75.0), 0.5, 0.5)
    assert search.status is MotionStatus.TORQUE_LIMIT  # the hex caught the seated head
    assert b.guarded_move(TcpPose(x, y, z - 0.0045, yaw), 20.0, 0.005).ok
    here = b.tcp_pose()
    # Relieve the axial press first: the guard acts on the force magnitude.
    assert b.move_tcp(here.offset(dz=0.0008), 0.01).ok
    assert o.is_engaged("s1")
    here = b.tcp_pose()
    for dx, dy in ((1e-3, 0.0), (-1e-3, 0.0), (0.0, 1e-3), (0.0, -1e-3)):
        probe = b.guarded_move(here.offset(dx=dx, dy=dy), 10.0, 0.005)
        assert probe.status is MotionStatus.CONTACT, (dx, dy)
        assert math.dist(b.tcp_pose().xyz, here.xyz) < 6e-4
        assert b.move_tcp(here, 0.01).status in (MotionStatus.REACHED, MotionStatus.TIMEOUT)
    assert o.is_engaged("s1") and o.unscrew_travel("s1") < 1e-4


def test_home_returns_to_the_home_configuration(twin):
    twin.reset()
    b = twin.backend
    x, y, z, _ = twin.layout.nominal_pose("s7")
    assert b.move_tcp(TcpPose(x, y, z + 0.01, 0.5), 0.2).ok
    assert twin.home() is MotionStatus.REACHED
    assert np.abs(b.joint_positions() - twin.home_q).max() < 1e-3


def test_task_backend_offers_the_protocol_and_nothing_else(twin):
    view = twin.task_backend
    assert isinstance(view, RobotBackend)
    for name in ("scene", "controller", "oracle", "ft", "camera", "__dict__"):
        assert not hasattr(view, name), name
    with pytest.raises(AttributeError):
        view.move_tcp = None
    twin.reset()
    assert view.tcp_pose() == twin.backend.tcp_pose()
    assert not hasattr(view.move_tcp, "__self__")
