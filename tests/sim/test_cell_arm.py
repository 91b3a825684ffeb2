"""The UR10e model against its published kinematics and dynamics, and the tool's frames."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from nesytamp.sim.kinematics import ArmKinematics, tool_down_rotation
from nesytamp.sim.scene import Scene
from nesytamp.sim.ur10e import (
    JOINT_NAMES,
    LINK_MASS,
    LINK_NAMES,
    MAX_JOINT_TORQUE,
    TOOL_DOWN_SEED,
    add_ur10e,
    dh_forward,
)


@pytest.fixture(scope="module")
def scene() -> Scene:
    return Scene()


def test_flange_pose_matches_the_dh_parameters():
    spec = mujoco.MjSpec()
    spec.compiler.degree = False
    add_ur10e(spec, (0.0, 0.0, 0.0))
    model = spec.compile()
    data = mujoco.MjData(model)
    site = model.site("flange").id
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = rng.uniform(-math.pi, math.pi, 6)
        data.qpos[:6] = q
        mujoco.mj_kinematics(model, data)
        t = dh_forward(q)
        np.testing.assert_allclose(data.site_xpos[site], t[:3, 3], atol=1e-12)
        np.testing.assert_allclose(data.site_xmat[site].reshape(3, 3), t[:3, :3], atol=1e-12)
    # Zero pose: the arm stretched along the base's -x, the reach UR publishes.
    t0 = dh_forward(np.zeros(6))
    assert t0[0, 3] == pytest.approx(-(0.6127 + 0.57155), abs=1e-9)
    assert t0[1, 3] == pytest.approx(-(0.17415 + 0.11655), abs=1e-9)


def test_published_masses_limits_and_torques(scene):
    m = scene.model
    for name, mass in zip(LINK_NAMES, LINK_MASS, strict=True):
        assert m.body(name).mass[0] == pytest.approx(mass)
    for i, name in enumerate(JOINT_NAMES):
        lo, hi = m.joint(name).range
        limit = math.pi if name == "elbow" else 2 * math.pi
        assert (lo, hi) == pytest.approx((-limit, limit))
        assert m.actuator(f"{name}_servo").forcerange[1] == pytest.approx(MAX_JOINT_TORQUE[i])


def test_add_ur10e_refuses_a_degree_spec():
    spec = mujoco.MjSpec()
    with pytest.raises(ValueError, match="radians"):
        add_ur10e(spec, (0.0, 0.0, 0.0))


def test_collision_geometry_is_primitives_only(scene):
    m = scene.model
    assert m.nmesh == 0
    allowed = {
        int(mujoco.mjtGeom.mjGEOM_CAPSULE),
        int(mujoco.mjtGeom.mjGEOM_CYLINDER),
        int(mujoco.mjtGeom.mjGEOM_BOX),
        int(mujoco.mjtGeom.mjGEOM_PLANE),
    }
    assert {int(t) for t in m.geom_type} <= allowed


def test_nominal_tcp_is_flange_plus_tool_offset(scene):
    """With no tool wear the controller's nominal TCP is the live socket tip, and the F/T site
    axes are the world's when the tool points down at yaw 0."""
    kin = ArmKinematics(scene.config.base_pos, scene.config.base_yaw, scene.nominal_tcp_offset)
    q = kin.solve(np.array([0.55, 0.0, 0.2]), 0.0, np.array(TOOL_DOWN_SEED))
    assert q is not None
    scene.reset(q)
    p, r = kin.fk(q)
    np.testing.assert_allclose(p, scene.data.site_xpos[scene.index.socket_tip_site], atol=1e-9)
    np.testing.assert_allclose(r, tool_down_rotation(0.0), atol=1e-9)
    ft = scene.data.site("ft_site").xmat.reshape(3, 3)
    np.testing.assert_allclose(ft, np.eye(3), atol=1e-9)
