"""The controller's joint checks in plain floats: the bound of a rounded ratio, joint range,
settling, and views of MuJoCo's arrays. They run at the control rate, where numpy's per-call
overhead on six values would cost more than the arithmetic; each gives exactly the result of
the numpy expression its docstring names. (The step and speed limits of the IK tick are
compiled with it: ``sim.kernels.ik_apply``.)"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np


def run_view(array: np.ndarray, index: np.ndarray) -> np.ndarray | None:
    """``array[index]`` as a view (writes go through, reads follow the array) when ``index``
    is a run of consecutive addresses, else None (the caller then indexes every time)."""
    if len(index) and np.array_equal(index, index[0] + np.arange(len(index))):
        return array[int(index[0]) : int(index[0]) + len(index)]
    return None


def ratio_bound(k: float) -> float:
    """The largest x >= 0 with fl(x · k) <= 1 (k > 0 finite): as the rounded product grows
    with x, fl(|v| · k) > 1 exactly when |v| > this bound."""
    x = 1.0 / k
    while x * k > 1.0:
        x = math.nextafter(x, 0.0)
    while math.nextafter(x, math.inf) * k <= 1.0:
        x = math.nextafter(x, math.inf)
    return x


def dot2(x0: float, x1: float, y0: float, y1: float) -> float:
    """``float(np.dot((x0, x1), (y0, y1)))``: OpenBLAS's ``ddot`` on two elements adds both
    products, in order, to a zero (so -0 · 1 + -0 · 1 is +0)."""
    return (0.0 + x0 * y0) + x1 * y1


def outside_test(lower: list[float], upper: list[float]) -> Callable[[list[float]], bool]:
    """``outside(q)``: ``(q < lower).any() or (q > upper).any()`` for the six joints, in plain
    floats (written out, see ``over_test``)."""
    l0, l1, l2, l3, l4, l5 = lower
    u0, u1, u2, u3, u4, u5 = upper

    def outside(q: list[float]) -> bool:
        q0, q1, q2, q3, q4, q5 = q
        return (  # a NaN compares False both ways: inside, as numpy's comparisons make it
            q0 < l0
            or q0 > u0
            or q1 < l1
            or q1 > u1
            or q2 < l2
            or q2 > u2
            or q3 < l3
            or q3 > u3
            or q4 < l4
            or q4 > u4
            or q5 < l5
            or q5 > u5
        )

    return outside


def within_test(limit: float) -> Callable[[list[float]], bool]:
    """``within(v)``: every |v_i| <= ``limit`` for six values (False for a NaN)."""

    def within(v: list[float]) -> bool:
        v0, v1, v2, v3, v4, v5 = v
        return (
            abs(v0) <= limit
            and abs(v1) <= limit
            and abs(v2) <= limit
            and abs(v3) <= limit
            and abs(v4) <= limit
            and abs(v5) <= limit
        )

    return within
