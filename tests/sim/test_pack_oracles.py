"""PackOracle: the truth it reports follows the live simulation state."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from nesytamp.sim.pack import PackLayout, screw_placement
from nesytamp.sim.testing import SocketRig, spindle_angle_for


@pytest.fixture
def rig() -> SocketRig:
    return SocketRig(PackLayout(pack_seed=7))


def test_socket_offset_is_the_live_tip_relative_to_the_axis(rig):
    x, y, z, th = rig.oracle.screw_pose("s3")
    rig.place((x + 0.002, y - 0.001, z + 0.01), spindle_angle_for(th) + math.radians(70.0))
    dx, dy, dth = rig.oracle.socket_offset("s3")
    assert (dx, dy) == pytest.approx((0.002, -0.001), abs=1e-9)
    assert dth == pytest.approx(math.radians(10.0), abs=1e-9)  # 70° ≡ 10° (mod 60°)
    assert rig.oracle.insertion("s3") == pytest.approx(-0.01, abs=1e-9)
    assert not rig.oracle.is_engaged("s3")
    # Moving the spindle and socket off the carriage (as tool wear does) moves the offset the
    # oracle reports: it reads the live site, not the commanded pose.
    rig.model.body("spindle_body").pos[:2] += [0.0005, 0.0]
    mujoco.mj_forward(rig.model, rig.data)
    assert rig.oracle.socket_offset("s3")[0] == pytest.approx(0.0025, abs=1e-9)


def test_engaged_requires_depth_alignment_and_angle(rig):
    x, y, z, th = rig.oracle.screw_pose("s0")
    yaw = spindle_angle_for(th)
    depth = rig.socket.engage_depth
    cases = [
        ((x, y, z - depth - 1e-4), yaw, True),
        ((x, y, z - depth + 3e-4), yaw, False),  # not deep enough
        ((x + 0.0004, y, z - depth - 1e-4), yaw, False),  # would be inside the wall
        ((x, y, z - depth - 1e-4), yaw + math.radians(6.0), False),  # corners in the flats
        ((x, y, z - depth - 1e-4), yaw + math.radians(60.0), True),  # hex symmetry
    ]
    for tip, angle, expected in cases:
        rig.place(tip, angle)
        assert rig.oracle.is_engaged("s0") is expected, (tip, angle)


def test_pose_follows_the_screw_and_the_theta_convention(rig):
    placement = screw_placement(rig.layout)
    for sid in rig.layout.screw_ids:
        th = rig.oracle.screw_pose(sid)[3]
        assert -math.pi / 6 <= th < math.pi / 6
        assert th == pytest.approx(placement[sid].hex_angle, abs=1e-9)
    q = rig.model.joint("screw_s2_rot").qposadr[0]
    ql = rig.model.joint("screw_s2_lift").qposadr[0]
    rig.data.qpos[q] = math.radians(50.0)
    rig.data.qpos[ql] = 0.002
    mujoco.mj_forward(rig.model, rig.data)
    _, _, z, th = rig.oracle.screw_pose("s2")
    expected = math.remainder(placement["s2"].hex_angle + math.radians(50.0), math.pi / 3)
    assert math.isclose(math.remainder(th - expected, math.pi / 3), 0.0, abs_tol=1e-9)
    assert z == pytest.approx(rig.layout.nominal_pose("s2")[2] + 0.002, abs=1e-9)
    assert rig.oracle.unscrew_travel("s2") == pytest.approx(0.002)
    assert not rig.oracle.is_removed("s2")
    rig.data.qpos[ql] = rig.layout.screw.thread_length
    mujoco.mj_forward(rig.model, rig.data)
    assert rig.oracle.is_removed("s2")


def test_unknown_screw_is_a_key_error_naming_the_valid_ids(rig):
    for query in (rig.oracle.screw_pose, rig.oracle.is_engaged, rig.oracle.is_removed):
        with pytest.raises(KeyError, match="s0"):
            query("s99")


def test_oracle_needs_a_socket_tip():
    spec = mujoco.MjSpec()
    from nesytamp.sim.oracles import PackOracle
    from nesytamp.sim.pack import build_pack

    layout = PackLayout()
    build_pack(spec, layout)
    model = spec.compile()
    with pytest.raises(KeyError, match="socket"):
        PackOracle(model, mujoco.MjData(model), layout)
    assert np.isfinite(model.body("pack").pos).all()
