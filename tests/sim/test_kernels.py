"""The compiled per-step arithmetic (``sim.kernels``) gives the bits of the numpy expressions it
stands for, on random inputs over many magnitudes, with NaN and infinities where a check must
see them."""

from __future__ import annotations

import math

import mujoco
import numpy as np

from nesytamp.sim import kernels


def _bits(a) -> bytes:
    return np.ascontiguousarray(np.asarray(a, dtype=float)).tobytes()


def _zero_heavy(rng: np.random.Generator, shape) -> np.ndarray:
    """Normal values over many magnitudes, with +0 and -0 mixed in (a motion along one axis
    leaves the others' differences at exactly zero)."""
    v = rng.standard_normal(shape) * 10.0 ** rng.uniform(-3, 3, shape)
    zero = rng.random(shape) < 0.25
    v[zero] = np.where(rng.random(shape) < 0.5, 0.0, -0.0)[zero]
    return v


def _inputs(rng: np.random.Generator):
    scale = 10.0 ** rng.uniform(-3, 3)
    r = _zero_heavy(rng, (3, 3))
    com, pos = rng.standard_normal(3), _zero_heavy(rng, 3) * scale
    reading = _zero_heavy(rng, 6) * scale
    weight = _zero_heavy(rng, 3) * 10.0 ** rng.uniform(-1, 2)  # gravity's x and y: zeros
    mem = np.zeros(kernels.SENSOR_MEMORY)
    mem[kernels.WEIGHT] = weight
    mem[kernels.FILTERED] = rng.standard_normal(6) * scale
    mem[kernels.GAIN] = rng.uniform(0.0, 1.0)
    return r, com, pos, reading, weight, mem


def _static(r, com, pos, weight) -> np.ndarray:
    """The payload's static wrench in the sensor frame, as numpy's matrix product gives it."""
    wx, wy, wz = weight.tolist()
    ax, ay, az = (com - pos).tolist()
    return np.array([[wx, wy, wz], [ay * wz - az * wy, az * wx - ax * wz, ax * wy - ay * wx]]) @ r


def test_contact_wrench_is_the_numpy_product():
    rng = np.random.default_rng(0)
    for _ in range(5000):
        r, com, pos, reading, weight, mem = _inputs(rng)
        kernels.contact_wrench(r, com, pos, reading, mem)
        expected = -_static(r, com, pos, weight).ravel() - reading
        assert _bits(mem[kernels.EXACT]) == _bits(expected)


def test_raw_force_is_the_plain_float_sum():
    rng = np.random.default_rng(1)
    for _ in range(5000):
        r, _, _, reading, weight, mem = _inputs(rng)
        (a, b, c), (e, f, g), (h, i, j) = r.tolist()
        wx, wy, wz = weight.tolist()
        s0, s1, s2 = reading[:3].tolist()
        fx = -(wx * a + wy * e + wz * h) - s0
        fy = -(wx * b + wy * f + wz * i) - s1
        fz = -(wx * c + wy * g + wz * j) - s2
        assert kernels.raw_force(r, reading, mem) == math.sqrt(fx * fx + fy * fy + fz * fz)


def test_filter_step_and_noisy_read_are_the_numpy_updates():
    rng = np.random.default_rng(2)
    for k in range(3000):
        r, com, pos, reading, weight, mem = _inputs(rng)
        before, gain = mem[kernels.FILTERED].copy(), mem[kernels.GAIN]
        block, row = rng.standard_normal((4, 6)), int(rng.integers(4))
        noise = block[row]
        scale = 1.0 if k % 2 else rng.uniform(0.0, 3.0)
        out = np.empty(6)
        raw = kernels.step_and_read(r, com, pos, reading, mem, block, row, scale, out)
        exact = -_static(r, com, pos, weight).ravel() - reading
        filtered = before + (exact - before) * np.full(6, gain)
        assert _bits(mem[kernels.FILTERED]) == _bits(filtered)
        assert _bits(out) == _bits(filtered + (noise if scale == 1.0 else noise * scale))
        fx, fy, fz = exact[:3].tolist()
        assert raw == math.sqrt(fx * fx + fy * fy + fz * fz)


def test_screws_unchanged_is_the_box_test():
    rng = np.random.default_rng(3)
    for k in range(3000):
        n = 16
        x = rng.uniform(-1.0, 1.0, n)
        lo = np.where(rng.random(n) < 0.5, -np.inf, rng.uniform(-1.5, 0.0, n))
        hi = np.where(rng.random(n) < 0.2, np.inf, rng.uniform(0.0, 1.5, n))
        if k % 4 == 0:  # mostly inside: the common answer
            x = rng.uniform(np.maximum(lo, -1.0), np.minimum(hi, 1.0))
        if k % 9 == 0:
            x[rng.integers(n)] = rng.choice([np.nan, np.inf, -np.inf])
        eq = rng.random(8) < 0.8
        want = eq.copy() if k % 3 else rng.random(8) < 0.8
        has_lo = bool(np.isfinite(lo).any())
        expected = (
            eq.tobytes() == want.tobytes()
            and bool(np.less(x, hi).all())
            and (not has_lo or bool(np.greater_equal(x, lo).all()))
        )
        assert kernels.screws_unchanged(x, lo, hi, has_lo, eq, want) is expected


def test_state_fault_sees_counters_then_nonfinite_state():
    seen = np.zeros(7, dtype=np.int32)
    qpos = np.zeros(24)
    assert kernels.state_fault(seen.copy(), seen, qpos) == kernels.STATE_OK
    grown = seen.copy()
    grown[3] = 1
    assert kernels.state_fault(grown, seen, qpos) == kernels.WARNINGS_CHANGED
    for bad in (np.nan, np.inf, -np.inf):
        q = qpos.copy()
        q[17] = bad
        assert kernels.state_fault(seen.copy(), seen, q) == kernels.NOT_FINITE
        assert kernels.state_fault(grown, seen, q) == kernels.WARNINGS_CHANGED  # counters first


def test_gemv6_is_numpys_dot():
    rng = np.random.default_rng(5)
    out = np.empty(6)
    for _ in range(5000):
        a, x = _zero_heavy(rng, (6, 6)), _zero_heavy(rng, 6)
        kernels.gemv6(a, x, out)
        assert _bits(out) == _bits(a.dot(x))


def _limits(rng: np.random.Generator) -> np.ndarray:
    from nesytamp.sim.joint_checks import ratio_bound

    inv_step = (1.0 / (rng.uniform(1.0, 4.0, 6) * 0.002)).tolist()
    inv_speed = (1.0 / rng.uniform(1.0, 4.0, 6)).tolist()
    return np.array(
        [
            [ratio_bound(k) for k in inv_step],
            inv_step,
            [ratio_bound(k) for k in inv_speed],
            inv_speed,
        ]
    )


def _limited(v: np.ndarray, inv: np.ndarray) -> np.ndarray:
    """The controller's scaling into limits, in numpy: divided by the peak ratio when a
    rounded ratio is above 1 (a NaN ratio scales nothing)."""
    ratios = np.abs(v) * inv
    if (ratios > 1.0).any():
        scale = float(np.max(ratios))
        if scale > 1.0:
            with np.errstate(invalid="ignore"):  # inf / inf: NaN, as the kernel's
                return v / scale
    return v


def _vector(rng: np.random.Generator, k: int, limits: np.ndarray, row: int) -> np.ndarray:
    v = rng.normal(0.0, 1.0 / limits[row], 6) * rng.choice([0.5, 1.0, 3.0])
    if k % 5 == 0:  # right at a bound: the rounded product decides
        i = rng.integers(6)
        v[i] = math.nextafter(limits[row - 1][i], rng.choice([0.0, math.inf]))
    if k % 11 == 0:
        v[rng.integers(6)] = rng.choice([np.nan, np.inf, -np.inf])
    return v


def test_ik_apply_is_the_numpy_limited_step():
    rng = np.random.default_rng(6)
    q, qd = np.empty(6), np.empty(6)
    for k in range(4000):
        limits = _limits(rng)
        jinv, q_ref = rng.standard_normal((6, 6)), rng.uniform(-3.0, 3.0, 6)
        dq = _vector(rng, k, limits, 1)
        v_ff = rng.standard_normal(6) * 0.5
        expected_q = q_ref + _limited(dq.copy(), limits[1])
        expected_qd = _limited(jinv.dot(v_ff), limits[3])
        kernels.ik_apply(jinv, q_ref, dq, v_ff, True, limits, q, qd)
        assert _bits(q) == _bits(expected_q)
        assert _bits(qd) == _bits(expected_qd)


def test_ik_between_is_the_numpy_quasi_newton_step():
    rng = np.random.default_rng(7)
    q, qd, scratch = np.empty(6), np.empty(6), np.empty(6)
    for k in range(4000):
        limits = _limits(rng)
        jinv, q_ref = _zero_heavy(rng, (6, 6)) * 1e-3, rng.uniform(-3.0, 3.0, 6)
        last = rng.uniform(-1.0, 1.0, 4)
        target = last + _zero_heavy(rng, 4) * 1e-3  # some coordinates unchanged
        if k % 3 == 0:
            target[3] = last[3]  # no turn: the yaw column is skipped unless an element is 0
        px, py, pz, yaw = target.tolist()
        lx, ly, lz, lyaw = last.tolist()
        dq = jinv[:, :3].dot(np.array((px - lx, py - ly, pz - lz)))
        if yaw - lyaw != 0.0 or 0.0 in dq.tolist():
            dq = dq + jinv[:, 5] * (yaw - lyaw)
        v_ff = rng.standard_normal(6) * 0.5
        with_ff = bool(k % 2)
        expected_q = q_ref + _limited(dq, limits[1])
        kernels.ik_between(
            jinv, q_ref, last, px, py, pz, yaw, v_ff, with_ff, limits, scratch, q, qd
        )
        assert _bits(q) == _bits(expected_q)
        assert _bits(last) == _bits(target)
        if with_ff:
            assert _bits(qd) == _bits(_limited(jinv.dot(v_ff), limits[3]))


def test_servo_command_is_the_numpy_set_point():
    rng = np.random.default_rng(8)
    ctrl = np.zeros(9)
    for k in range(2000):
        q_ref, ff = rng.uniform(-3.0, 3.0, 6), rng.uniform(0.0, 0.1, 6)
        qd = np.zeros(6) if k % 4 == 0 else _zero_heavy(rng, 6)  # a hold: zero feed-forward
        spindle = float(rng.normal())
        kernels.servo_command(q_ref, ff, qd, ctrl[1:7], ctrl, 8, spindle)
        assert _bits(ctrl[1:7]) == _bits(q_ref + ff * qd)
        assert ctrl[8] == spindle


def _rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.standard_normal(4)
    m = np.empty(9)
    mujoco.mju_quat2Mat(m, q / np.linalg.norm(q))
    return m.reshape(3, 3)


def test_rotation_error_is_the_numpy_one():
    from nesytamp.sim.kinematics import rotation_error, tool_down_rotation

    rng = np.random.default_rng(9)
    work, out = np.zeros(kernels.WORK), np.empty(3)
    special = [0.0, -0.0, math.pi, -math.pi, math.pi / 2, 1e-300, 40.0]
    for k in range(3000):
        yaw = special[k] if k < len(special) else float(rng.uniform(-7.0, 7.0))
        r = _rotation(rng) if k % 3 else tool_down_rotation(yaw + rng.normal(0.0, 1e-3))
        kernels.rotation_error(yaw, r, work, out)
        assert _bits(out) == _bits(rotation_error(tool_down_rotation(yaw), r))


def test_damped_pinv_is_the_numpy_expression():
    rng = np.random.default_rng(10)
    work, ints = np.empty(kernels.PINV_WORK), np.zeros(kernels.PINV_INTS, dtype=np.int64)
    out = np.empty((6, 6))
    for _ in range(3000):
        jac = _zero_heavy(rng, (6, 6))
        damping = 10.0 ** rng.uniform(-8, -2) * np.eye(6)
        kernels.damped_pinv(jac, damping, work, ints, out)
        assert _bits(out) == _bits(jac.T.dot(np.linalg.inv(jac.dot(jac.T) + damping)))
