"""The assembled cell: stable idle, F/T sensing from the engine, wrist RGB-D camera."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nesytamp.execution.backend import RGBDFrame, TcpPose
from nesytamp.sim.tool import CameraSpec
from nesytamp.sim.twin import Twin


@pytest.fixture(scope="module")
def twin() -> Twin:
    t = Twin.create(seed=11)
    yield t
    t.close()


def test_idles_ten_seconds_without_warnings_or_drift(twin):
    twin.reset()
    ctl = twin.backend.controller
    q0 = twin.backend.joint_positions()
    tcp0 = twin.backend.tcp_pose()
    assert ctl.hold(10.0) is None
    assert twin.scene.warnings() == {}
    assert twin.backend.time_s() == pytest.approx(10.0, abs=2e-3)
    assert np.abs(twin.backend.joint_positions() - q0).max() < 1e-6
    assert math.dist(twin.backend.tcp_pose().xyz, tcp0.xyz) < 1e-6
    for sid in twin.layout.screw_ids:
        assert twin.oracle.unscrew_travel(sid) == pytest.approx(0.0, abs=1e-6)
    # Free space, at rest: the payload-compensated F/T reads zero but for its noise.
    w = np.array([twin.backend.read_wrench() for _ in range(200)])
    assert np.abs(w.mean(axis=0)[:3]).max() < 0.05
    assert 0.1 < w[:, 0].std() < 0.3  # the configured σ = 0.2 N
    assert np.abs(twin.backend.ft.exact()).max() < 1e-3


def test_force_torque_sees_a_known_load(twin):
    """A 20 N downward push applied to the socket (as a contact would) reads as Fz = -20 N."""
    twin.reset()
    d = twin.scene.data
    sock = twin.scene.index.socket_body
    d.xfrc_applied[sock, 2] = -20.0
    try:
        twin.backend.controller.hold(0.5)
        w = twin.backend.ft.exact()
    finally:
        d.xfrc_applied[sock, :] = 0.0
    assert w[2] == pytest.approx(-20.0, abs=0.3)
    assert np.abs(w[:2]).max() < 0.3


def test_camera_intrinsics_follow_from_the_field_of_view():
    cam = CameraSpec(width=96, height=96, fovy_deg=58.0)
    assert cam.fy == pytest.approx(48.0 / math.tan(math.radians(29.0)))
    assert cam.fx == cam.fy
    assert (cam.cx, cam.cy) == (47.5, 47.5)
    with pytest.raises(ValueError, match="fovy"):
        CameraSpec(fovy_deg=170.0)


def _project(frame: RGBDFrame, cam_pos, cam_mat, point) -> tuple[float, float, float]:
    """World point → (u, v, z-depth) with the frame's intrinsics (OpenCV camera axes)."""
    rel = cam_mat.T @ (np.asarray(point) - cam_pos)  # MuJoCo camera frame: x right, y up, -z
    x, y, z = rel[0], -rel[1], -rel[2]
    return frame.fx * x / z + frame.cx, frame.fy * y / z + frame.cy, z


def test_wrist_frame_sees_the_head_with_metric_depth(twin):
    twin.reset()
    x, y, z, _ = twin.oracle.screw_pose("s2")
    res = twin.backend.move_tcp(TcpPose(x, y, z + 0.03, 0.0), 0.2)
    assert res.ok
    frame = twin.backend.capture_rgbd()
    cfg = twin.config.scene.camera
    assert frame.rgb.shape == (cfg.height, cfg.width, 3) and frame.rgb.dtype == np.uint8
    assert frame.depth.shape == (cfg.height, cfg.width) and frame.depth.dtype == np.float32
    assert np.isfinite(frame.depth).all()
    d = twin.scene.data
    cid = twin.scene.index.wrist_cam
    cam_pos, cam_mat = d.cam_xpos[cid], d.cam_xmat[cid].reshape(3, 3)
    u, v, zc = _project(frame, cam_pos, cam_mat, (x, y, z))
    # The head is well inside the image at the approach height ...
    margin = 0.2 * cfg.width
    assert margin < u < cfg.width - margin and margin < v < cfg.height - margin
    # ... and the rendered depth there is the head top's z-depth (depth noise ~0.1 mm).
    assert frame.depth[round(v), round(u)] == pytest.approx(zc, abs=1e-3)
    # A cover point beside the head lies deeper by the head height (along the ray).
    u2, v2, zc2 = _project(frame, cam_pos, cam_mat, (x + 0.012, y, twin.layout.cover_top_z))
    assert frame.depth[round(v2), round(u2)] == pytest.approx(zc2, abs=1.5e-3)
    # The bright head stands out against the dark cover.
    head = frame.rgb[round(v), round(u)].astype(float).mean()
    cover = frame.rgb[round(v2), round(u2)].astype(float).mean()
    assert head > cover + 40
