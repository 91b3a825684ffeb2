"""The compiled per-step arithmetic (``sim.kernels``) gives the bits of the numpy expressions it
stands for, on random inputs over many magnitudes, with NaN and infinities where a check must
see them."""

from __future__ import annotations

import math

import numpy as np

from nesytamp.sim import kernels


def _bits(a) -> bytes:
    return np.ascontiguousarray(np.asarray(a, dtype=float)).tobytes()


def _inputs(rng: np.random.Generator):
    scale = 10.0 ** rng.uniform(-3, 3)
    r = rng.standard_normal((3, 3))
    com, pos = rng.standard_normal(3), rng.standard_normal(3) * scale
    reading = rng.standard_normal(6) * scale
    weight = rng.standard_normal(3) * 10.0 ** rng.uniform(-1, 2)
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
        noise = rng.standard_normal(6)
        scale = 1.0 if k % 2 else rng.uniform(0.0, 3.0)
        out = np.empty(6)
        kernels.step_and_read(r, com, pos, reading, mem, noise, scale, out)
        exact = -_static(r, com, pos, weight).ravel() - reading
        filtered = before + (exact - before) * np.full(6, gain)
        assert _bits(mem[kernels.FILTERED]) == _bits(filtered)
        assert _bits(out) == _bits(filtered + (noise if scale == 1.0 else noise * scale))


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
