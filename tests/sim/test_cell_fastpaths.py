"""The controller's per-tick shortcuts compute exactly (bit for bit) what the plain numpy
expressions they replace compute: the F/T payload compensation and filter, the TCP pose, the
Jacobian, the pose error towards a tool-down pose, the joint range and
settling tests (the IK tick's step and speed limits: tests/sim/test_kernels.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from nesytamp.sim.joint_checks import dot2, outside_test, within_test
from nesytamp.sim.kinematics import rotation_error, tool_down_rotation


def _bits(a) -> bytes:
    return np.ascontiguousarray(np.asarray(a, dtype=float)).tobytes()


@pytest.fixture(scope="module")
def twin():
    from nesytamp.sim.twin import Twin

    t = Twin.create(seed=5)
    yield t
    t.close()


def test_ft_wrench_and_filter_match_the_plain_expressions(twin):
    from nesytamp.execution.backend import TcpPose

    ft, d = twin.backend.ft, twin.scene.data
    x, y, z, yaw = twin.home_pose
    twin.backend.move_tcp(TcpPose(x + 0.02, y - 0.01, z - 0.02, yaw + 0.3), 0.3)  # tilted load
    site = twin.scene.model.site("ft_site").id
    body = twin.scene.index.tool_housing_body
    weight = ft._mass * twin.scene.model.opt.gravity
    r = d.site_xmat[site].reshape(3, 3)
    ax, ay, az = d.subtree_com[body] - d.site_xpos[site]
    wx, wy, wz = weight
    static = np.array([[wx, wy, wz], [ay * wz - az * wy, az * wx - ax * wz, ax * wy - ay * wx]]) @ r
    expected = -static.ravel() - d.sensordata[ft._ft]
    assert _bits(ft.exact()) == _bits(expected)
    before = ft.filtered()
    ft.update(0.002)
    alpha = 1.0 - math.exp(-0.002 / ft._tau)
    assert _bits(ft.filtered()) == _bits(before + alpha * (expected - before))


def test_tcp_pose_and_jacobian_match_fk(twin):
    kin = twin.backend.controller.kin
    rng = np.random.default_rng(0)
    for _ in range(20):
        q = twin.home_q + rng.uniform(-0.3, 0.3, 6)
        p, r = kin.fk(q)
        assert _bits(kin.tcp_pose(q)) == _bits([p[0], p[1], p[2], math.atan2(r[1, 0], r[0, 0])])
        jac, p2, r2 = kin.jacobian(q)
        view, _, _ = kin.jacobian_view(q)
        assert _bits(jac) == _bits(view) and _bits(p2) == _bits(p) and _bits(r2) == _bits(r)
        assert jac is not view and not np.shares_memory(jac, view)


def test_compiled_jacobian_is_the_bindings_jacobian(twin):
    """``jacobian_view`` (MuJoCo's C functions called from ``sim.kernels``) against the same
    functions called through the Python bindings."""
    import mujoco

    kin = twin.backend.controller.kin
    rng = np.random.default_rng(3)
    for _ in range(20):
        q = twin.home_q + rng.uniform(-0.5, 0.5, 6)
        p, _ = kin.fk(q)  # bindings: mj_kinematics
        jp, jr = np.zeros((3, kin.model.nv)), np.zeros((3, kin.model.nv))
        mujoco.mj_comPos(kin.model, kin.data)
        mujoco.mj_jac(kin.model, kin.data, jp, jr, p, kin._body)
        jac, p2, _ = kin.jacobian_view(q)
        assert _bits(jac) == _bits(np.vstack([jp, jr])[:, :6]) and _bits(p2) == _bits(p)


@pytest.mark.parametrize("yaw", [0.0, -0.0, 0.7, -2.9, math.pi, -math.pi])
def test_pose_error_matches_the_numpy_rotation_error(twin, yaw):
    kin = twin.backend.controller.kin
    rng = np.random.default_rng(1)
    for k in range(5):
        q = twin.home_q + rng.uniform(-0.2, 0.2, 6)
        p, r = kin.fk(q)
        y = -yaw if (k % 2 and yaw == 0.0) else yaw  # both signs of zero
        x, y_, z = (p + rng.normal(0.0, 0.01, 3)).tolist()
        jac, e = kin.pose_error_view(q, x, y_, z, y)
        assert _bits(e[:3]) == _bits(np.array([x, y_, z]) - p)
        assert _bits(e[3:]) == _bits(rotation_error(tool_down_rotation(y), r))
        assert _bits(jac) == _bits(kin.jacobian(q)[0])


def test_joint_range_and_settling_helpers_match_numpy():
    rng = np.random.default_rng(2)
    lo, hi = rng.uniform(-4.0, -1.0, 6), rng.uniform(1.0, 4.0, 6)
    outside = outside_test(lo.tolist(), hi.tolist())
    within = within_test(0.5)
    for k in range(2000):
        v = rng.normal(0.0, 2.0, 6)
        if k % 5 == 0:  # right at a bound
            i = rng.integers(6)
            v[i] = math.nextafter(hi[i], rng.choice([0.0, math.inf]))
        if k % 7 == 0:
            v[rng.integers(6)] = rng.choice([np.nan, np.inf, -np.inf])
        assert outside(v.tolist()) == bool((v < lo).any() or (v > hi).any())
        assert within(v.tolist()) == bool(np.abs(v).max() <= 0.5)


def test_dot2_is_numpys_dot_of_two():
    rng = np.random.default_rng(4)
    for _ in range(20000):
        v = rng.standard_normal(4) * 10.0 ** rng.uniform(-3, 3, 4)
        zero = rng.random(4) < 0.4
        v[zero] = np.where(rng.random(4) < 0.5, 0.0, -0.0)[zero]
        got = dot2(v[0], v[1], v[2], v[3])
        assert _bits(got) == _bits(float(np.dot(v[:2], v[2:])))


def test_ndarray_dot_is_the_matmul_the_tick_replaced():
    """The compiled tick is checked against numpy's ``a.dot(b)`` (tests/sim/test_kernels.py)
    where the controller once wrote ``a @ b``: the same BLAS routine, so the same bits, for
    every shape it uses."""
    rng = np.random.default_rng(4)
    for _ in range(300):
        j, a = rng.normal(size=(6, 6)), rng.normal(size=(6, 6))
        v, v3, w2, u2 = (rng.normal(size=n) for n in (6, 3, 2, 2))
        s23, r33 = rng.normal(size=(2, 3)), rng.normal(size=(3, 3))
        pairs = [
            (j @ j.T, j.dot(j.T)),
            (j.T @ a, j.T.dot(a)),
            (j @ v, j.dot(v)),
            (j[:, :3] @ v3, j[:, :3].dot(v3)),
            (s23 @ r33, s23.dot(r33, out=np.empty((2, 3)))),
            (r33 @ r33.T, r33.dot(r33.T, out=np.empty((3, 3)))),
            (w2 @ u2, w2.dot(u2)),
        ]
        for ref, got in pairs:
            assert _bits(ref) == _bits(got)
