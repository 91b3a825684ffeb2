"""The twin's per-step arithmetic, compiled (numba): the F/T sensor's wrench and filter, the
pack hook's skip test and the simulator-state check.

They run after every physics step (1 kHz) or control tick (500 Hz), and each is a handful of
float operations on a few small arrays: in Python, every numpy call costs more than its
arithmetic. Compiled, a call costs its dispatch (docs/benchmarks.md, "Throughput against the
baseline"). Each function computes the numbers of the numpy expression its docstring names,
bit for bit: IEEE operations in the same order, no a·b + c contracted into a fused
multiply-add (numba's ``fastmath`` stays off), and where NumPy's matrix product fused (its
BLAS computes each dot product as a chain of fused multiply-adds) the same chain, written
out (tests/sim/test_kernels.py compares every function with the numpy it replaced).

Compiled code is cached beside this module (``cache=True``): the first process after an
install compiles it (about a second per function), later ones load it.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, types
from numba.extending import intrinsic

# The sensor's working memory (one float64 array, ``ForceTorqueSensor``): the payload's weight
# (world frame, N), the last contact wrench, the filter's state, the filter's gain.
WEIGHT, EXACT, FILTERED, GAIN = slice(0, 3), slice(3, 9), slice(9, 15), 15
SENSOR_MEMORY = 16
# ``state_fault``'s answers.
STATE_OK, WARNINGS_CHANGED, NOT_FINITE = 0, 1, 2


@intrinsic
def _fma(typingctx, a, b, c):
    """a·b + c rounded once (LLVM's ``llvm.fma.f64``)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        return builder.fma(*args)

    return sig, codegen


@njit(cache=True)
def _dot3(v0: float, v1: float, v2: float, m: np.ndarray, j: int) -> float:
    """Row vector (v0, v1, v2) times column j of the 3x3 ``m``, as OpenBLAS's ``dgemm``
    computes it: fma(v2, m[2, j], fma(v1, m[1, j], v0·m[0, j]))."""
    return _fma(v2, m[2, j], _fma(v1, m[1, j], v0 * m[0, j]))


@njit(cache=True)
def contact_wrench(
    r: np.ndarray, com: np.ndarray, pos: np.ndarray, reading: np.ndarray, mem: np.ndarray
) -> None:
    """The noise-free contact wrench [F; T] (N, N·m, sensor frame) into ``mem[EXACT]``:
    ``-(static @ r) - reading`` flattened, with ``static`` = [weight; (com - pos) × weight]
    (world frame) and ``r`` the sensor site's rotation (3x3, site to world), ``reading`` the
    MuJoCo force and torque sensors (6,)."""
    wx, wy, wz = mem[0], mem[1], mem[2]
    ax, ay, az = com[0] - pos[0], com[1] - pos[1], com[2] - pos[2]
    mx, my, mz = ay * wz - az * wy, az * wx - ax * wz, ax * wy - ay * wx
    for j in range(3):
        mem[3 + j] = -_dot3(wx, wy, wz, r, j) - reading[j]
        mem[6 + j] = -_dot3(mx, my, mz, r, j) - reading[3 + j]


@njit(cache=True)
def raw_force(r: np.ndarray, reading: np.ndarray, mem: np.ndarray) -> float:
    """|F| (N) of the contact wrench of ``contact_wrench``'s inputs, in plain floats: the
    force rows only, -(weight rotated into the sensor frame) - reading, summed left to
    right."""
    wx, wy, wz = mem[0], mem[1], mem[2]
    fx = -(wx * r[0, 0] + wy * r[1, 0] + wz * r[2, 0]) - reading[0]
    fy = -(wx * r[0, 1] + wy * r[1, 1] + wz * r[2, 1]) - reading[1]
    fz = -(wx * r[0, 2] + wy * r[1, 2] + wz * r[2, 2]) - reading[2]
    return math.sqrt(fx * fx + fy * fy + fz * fz)


@njit(cache=True)
def filter_step(
    r: np.ndarray, com: np.ndarray, pos: np.ndarray, reading: np.ndarray, mem: np.ndarray
) -> None:
    """The low-pass's step on the current contact wrench: ``contact_wrench``, then
    filtered += (exact - filtered) · gain, element by element."""
    contact_wrench(r, com, pos, reading, mem)
    gain = mem[GAIN]
    for i in range(6):
        f = mem[9 + i]
        mem[9 + i] = f + (mem[3 + i] - f) * gain


@njit(cache=True)
def noisy(mem: np.ndarray, noise: np.ndarray, scale: float, out: np.ndarray) -> None:
    """filtered + noise into ``out`` (6,) (``scale`` 1: the noise as drawn, else noise ·
    scale). The caller allocates ``out``: a sample is kept, so each tick needs its own array,
    and numpy makes one faster than a compiled function can hand one back."""
    if scale == 1.0:
        for i in range(6):
            out[i] = mem[9 + i] + noise[i]
    else:
        for i in range(6):
            out[i] = mem[9 + i] + noise[i] * scale


@njit(cache=True)
def step_and_read(
    r: np.ndarray,
    com: np.ndarray,
    pos: np.ndarray,
    reading: np.ndarray,
    mem: np.ndarray,
    noise: np.ndarray,
    scale: float,
    out: np.ndarray,
) -> None:
    """``filter_step`` then ``noisy``: one control tick of the sensor in one call."""
    filter_step(r, com, pos, reading, mem)
    noisy(mem, noise, scale, out)


@njit(cache=True)
def screws_unchanged(
    x: np.ndarray, lo: np.ndarray, hi: np.ndarray, has_lo: bool, eq: np.ndarray, eq_want: np.ndarray
) -> bool:
    """Every thread switch as wanted (``eq == eq_want``, bytes) and every joint value inside
    its box (``x < hi`` and, if ``has_lo``, ``x >= lo``; False for a NaN)."""
    for i in range(eq.size):
        if eq[i] != eq_want[i]:
            return False
    for i in range(x.size):
        if not x[i] < hi[i]:
            return False
    if has_lo:
        for i in range(x.size):
            if not x[i] >= lo[i]:
                return False
    return True


@njit(cache=True)
def state_fault(warnings: np.ndarray, seen: np.ndarray, qpos: np.ndarray) -> int:
    """WARNINGS_CHANGED when a MuJoCo warning counter differs from ``seen``, else NOT_FINITE
    when a joint position is NaN or infinite, else STATE_OK."""
    for i in range(warnings.size):
        if warnings[i] != seen[i]:
            return WARNINGS_CHANGED
    for i in range(qpos.size):
        if not math.isfinite(qpos[i]):
            return NOT_FINITE
    return STATE_OK
