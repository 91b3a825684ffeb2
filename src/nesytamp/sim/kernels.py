"""The arithmetic of a control tick, compiled (numba): the F/T sensor's contact wrench, filter
and sample; the pack hook's skip test; the simulator-state check; the IK tick (the TCP's FK,
Jacobian and pose error through MuJoCo's own C functions, the damped pseudo-inverse through
numpy's own OpenBLAS, the step and speed limits); the servo set points.

They run after every physics step (1 kHz) or control tick (500 Hz), and each is a handful of
float operations on a few small arrays: in Python, every numpy call costs more than its
arithmetic; compiled, a call costs its dispatch (docs/benchmarks.md, "Throughput against the
baseline"). Each function computes the numbers of the numpy expression its docstring names,
bit for bit: IEEE operations in the same order, no a·b + c contracted into a fused
multiply-add (numba's ``fastmath`` stays off), and where numpy's BLAS fuses (OpenBLAS's
small matrix and vector kernels) the same order written out, with an explicit fused
multiply-add: the orders were read off by comparing candidate orders with numpy's results,
signed zeros included, and tests/sim/test_kernels.py compares every function with the numpy
it replaced. What is not written out (the inverse) calls the very routines numpy calls.

Compiled code is cached beside this module (``cache=True``): the first process after an
install compiles it, later ones load it. The C functions the kernels call (MuJoCo's, from the
library the ``mujoco`` bindings loaded; OpenBLAS's, from the one numpy loaded) are named by
symbol and resolved when a kernel is linked.
"""

from __future__ import annotations

import math
from pathlib import Path

import llvmlite.binding as llvm
import mujoco
import numpy as np
from numba import njit, types
from numba.extending import intrinsic

# The sensor's working memory (one float64 array, ``ForceTorqueSensor``): the payload's weight
# (world frame, N), the last contact wrench, the filter's state, the filter's gain.
WEIGHT, EXACT, FILTERED, GAIN = slice(0, 3), slice(3, 9), slice(9, 15), 15
SENSOR_MEMORY = 16
# ``state_fault``'s answers.
STATE_OK, WARNINGS_CHANGED, NOT_FINITE = 0, 1, 2


def _mujoco_library() -> Path:
    """The MuJoCo library the ``mujoco`` bindings loaded (the same file: the same code and
    state), for the C functions a kernel calls itself."""
    name = f"libmujoco.so.{mujoco.__version__}"
    path = Path(mujoco.__file__).parent / name
    if not path.is_file():
        raise ImportError(f"nesytamp.sim.kernels: no {name} beside the mujoco bindings ({path})")
    return path


def _blas_library() -> Path:
    """NumPy's own OpenBLAS (its wheel's ``numpy.libs/libscipy_openblas64_*.so``, already loaded
    by numpy): the BLAS and LAPACK routines numpy's ``dot`` and ``linalg.inv`` call, called
    here with the same arguments, so with the same results."""
    libs = Path(np.__file__).parent.parent / "numpy.libs"
    found = sorted(libs.glob("libscipy_openblas64_*.so"))
    if not found:
        raise ImportError(
            "nesytamp.sim.kernels: numpy's bundled OpenBLAS (numpy.libs/libscipy_openblas64_*.so)"
            f" not found beside {np.__file__}: install numpy's wheel from PyPI (make venv)"
        )
    return found[0]


# The C functions a kernel calls, by symbol: LLVM resolves them in the two libraries when it
# links the kernel (compiled or loaded from the cache), so no address is baked into the
# cached code. Pointers go as addresses (``array.ctypes.data``, the bindings' ``_address``).
for _library in (_mujoco_library(), _blas_library()):
    llvm.load_library_permanently(str(_library))
_P, _I32, _I64, _F64, _VOID = types.uintp, types.int32, types.int64, types.float64, types.void
_mj_kinematics = types.ExternalFunction("mj_kinematics", _VOID(_P, _P))
_mj_com_pos = types.ExternalFunction("mj_comPos", _VOID(_P, _P))
_mj_jac = types.ExternalFunction("mj_jac", _VOID(_P, _P, _P, _P, _P, _I32))
_mju_mat2quat = types.ExternalFunction("mju_mat2Quat", _VOID(_P, _P))
_mju_quat2vel = types.ExternalFunction("mju_quat2Vel", _VOID(_P, _P, _F64))
# ILP64 OpenBLAS: dimensions are 64-bit, CBLAS's enumerations C ints.
_ROW_MAJOR, _UPPER, _NO_TRANS, _TRANS = 101, 121, 111, 112
_dsyrk = types.ExternalFunction(
    "scipy_cblas_dsyrk64_",
    _VOID(_I32, _I32, _I32, _I64, _I64, _F64, _P, _I64, _F64, _P, _I64),
)
_dgemm = types.ExternalFunction(
    "scipy_cblas_dgemm64_",
    _VOID(_I32, _I32, _I32, _I64, _I64, _I64, _F64, _P, _I64, _P, _I64, _F64, _P, _I64),
)
_dgesv = types.ExternalFunction("scipy_dgesv_64_", _VOID(_P, _P, _P, _P, _P, _P, _P, _P))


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
    computes it: a fused multiply-add chain from a zero, k = 0, 1, 2 (so a product of -0
    leaves +0, as numpy's does)."""
    return _fma(v2, m[2, j], _fma(v1, m[1, j], _fma(v0, m[0, j], 0.0)))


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
    row: int,
    scale: float,
    out: np.ndarray,
) -> float:
    """One control tick of the sensor: ``filter_step``, then ``noisy`` with row ``row`` of the
    noise block ``noise`` into ``out``; returns |F| (N) of the contact wrench it filtered
    (fx·fx + fy·fy + fz·fz, then the root)."""
    filter_step(r, com, pos, reading, mem)
    noisy(mem, noise[row], scale, out)
    fx, fy, fz = mem[3], mem[4], mem[5]
    return math.sqrt(fx * fx + fy * fy + fz * fz)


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


@njit(cache=True)
def gemv6(a: np.ndarray, x: np.ndarray, out: np.ndarray) -> None:
    """``a.dot(x)`` into ``out`` for a C-contiguous 6x6 ``a``, as OpenBLAS's ``dgemv``
    computes it: per row, the first four products summed in pairs (0 + 2, 1 + 3), the last
    two in one fused multiply-add, added to the zeroed output."""
    for i in range(6):
        h = (a[i, 0] * x[0] + a[i, 2] * x[2]) + (a[i, 1] * x[1] + a[i, 3] * x[3])
        out[i] = (0.0 + h) + _fma(a[i, 4], x[4], a[i, 5] * x[5])


@njit(cache=True)
def _over(v: np.ndarray, bounds: np.ndarray) -> bool:
    """Some |v_i| > bounds_i (False for a NaN): with ``bounds`` = ``joint_checks.ratio_bound``
    of each k_i, exactly the test fl(|v_i| · k_i) > 1."""
    for i in range(v.size):  # noqa: SIM110 (numba compiles no generator expressions)
        if abs(v[i]) > bounds[i]:
            return True
    return False


@njit(cache=True)
def _peak_ratio(v: np.ndarray, inv_limits: np.ndarray) -> float:
    """``np.max(np.abs(v) * inv_limits)`` (NaN if a product is NaN)."""
    peak = abs(v[0]) * inv_limits[0]
    for i in range(v.size):
        r = abs(v[i]) * inv_limits[i]
        if r != r:
            return math.nan
        if r > peak:
            peak = r
    return peak


@njit(cache=True)
def _limit(v: np.ndarray, bounds: np.ndarray, inv_limits: np.ndarray) -> None:
    """``v /= peak_ratio`` in place when some element is over its limit (ratio above 1)."""
    if _over(v, bounds):
        scale = _peak_ratio(v, inv_limits)
        if scale > 1.0:
            for i in range(v.size):
                v[i] = v[i] / scale


@njit(cache=True)
def ik_apply(
    jinv: np.ndarray,
    q_ref: np.ndarray,
    dq: np.ndarray,
    v_ff: np.ndarray,
    with_ff: bool,
    limits: np.ndarray,
    q_out: np.ndarray,
    qd_out: np.ndarray,
) -> None:
    """The end of an IK tick: the joint step ``dq`` scaled into the step limits (in place),
    ``q_out`` = q_ref + dq; with ``with_ff``, ``qd_out`` = jinv · v_ff scaled into the speed
    limits. ``limits`` (4, 6): the step bounds, 1 / step limits, the speed bounds, 1 / speed
    limits (``CellController``)."""
    _limit(dq, limits[0], limits[1])
    for i in range(6):
        q_out[i] = q_ref[i] + dq[i]
    if with_ff:
        gemv6(jinv, v_ff, qd_out)
        _limit(qd_out, limits[2], limits[3])


@njit(cache=True)
def ik_full(
    jinv: np.ndarray,
    q_ref: np.ndarray,
    e: np.ndarray,
    v_ff: np.ndarray,
    with_ff: bool,
    limits: np.ndarray,
    dq: np.ndarray,
    q_out: np.ndarray,
    qd_out: np.ndarray,
) -> None:
    """An IK tick at a Jacobian refresh: the pose error ``e`` mapped through ``jinv``
    (``gemv6``) into ``dq``, then ``ik_apply``."""
    gemv6(jinv, e, dq)
    ik_apply(jinv, q_ref, dq, v_ff, with_ff, limits, q_out, qd_out)


@njit(cache=True)
def ik_between(
    jinv: np.ndarray,
    q_ref: np.ndarray,
    last: np.ndarray,
    px: float,
    py: float,
    pz: float,
    yaw: float,
    v_ff: np.ndarray,
    with_ff: bool,
    limits: np.ndarray,
    dq: np.ndarray,
    q_out: np.ndarray,
    qd_out: np.ndarray,
) -> None:
    """An IK tick between Jacobian refreshes: only the change of the desired pose since
    ``last`` (x, y, z, yaw; then set to the new one) mapped through ``jinv``, then
    ``ik_apply``. The position change goes through columns 0-2 (OpenBLAS's ``dgemv`` on
    three columns: fma(a2, x2, fma(a0, x0, a1 · x1)), added to the zeroed output), the yaw
    change through column 5, which is skipped when it is 0 and no element is 0 (it would add
    signed zeros that change nothing)."""
    dx, dy, dz = px - last[0], py - last[1], pz - last[2]
    dyaw = yaw - last[3]
    zero = False
    for i in range(6):
        dq[i] = 0.0 + _fma(jinv[i, 2], dz, _fma(jinv[i, 0], dx, jinv[i, 1] * dy))
        if dq[i] == 0.0:
            zero = True
    if dyaw != 0.0 or zero:
        for i in range(6):
            dq[i] = dq[i] + jinv[i, 5] * dyaw
    last[0], last[1], last[2], last[3] = px, py, pz, yaw
    ik_apply(jinv, q_ref, dq, v_ff, with_ff, limits, q_out, qd_out)


@njit(cache=True)
def servo_command(
    q_ref: np.ndarray,
    ff: np.ndarray,
    qd: np.ndarray,
    arm_ctrl: np.ndarray,
    ctrl: np.ndarray,
    spindle_act: int,
    spindle: float,
) -> None:
    """The servos' set points: ``arm_ctrl`` (a view of ``ctrl``) = q_ref + ff · qd (joint
    references with velocity feed-forward through the position servo, rad), and
    ``ctrl[spindle_act]`` = ``spindle``."""
    for i in range(q_ref.size):
        arm_ctrl[i] = q_ref[i] + ff[i] * qd[i]
    ctrl[spindle_act] = spindle


@njit(cache=True)
def tcp_pose(
    model: int,
    data: int,
    qpos: np.ndarray,
    q: np.ndarray,
    xpos: np.ndarray,
    xmat: np.ndarray,
    offset: float,
) -> tuple[float, float, float, float]:
    """(x, y, z, yaw) of the nominal TCP on the arm-only model at ``model``/``data``
    (``ArmKinematics``): ``q`` into its ``qpos``, ``mj_kinematics``; the flange position
    ``xpos`` + ``offset`` × the flange z axis (column 2 of ``xmat``, row-major 9), element by
    element, and the heading of the flange x axis, atan2(xmat[3], xmat[0])."""
    for i in range(q.size):
        qpos[i] = q[i]
    _mj_kinematics(model, data)
    return (
        xpos[0] + offset * xmat[2],
        xpos[1] + offset * xmat[5],
        xpos[2] + offset * xmat[8],
        math.atan2(xmat[3], xmat[0]),
    )


@njit(cache=True)
def tcp_jacobian(
    model: int,
    data: int,
    qpos: np.ndarray,
    q: np.ndarray,
    xpos: np.ndarray,
    xmat: np.ndarray,
    offset: float,
    body: int,
    jac: np.ndarray,
    p: np.ndarray,
) -> None:
    """FK and Jacobian of the nominal TCP on the arm-only model at ``model``/``data``
    (``ArmKinematics``): ``q`` into its ``qpos``, ``mj_kinematics``; ``p`` = flange position
    ``xpos`` + ``offset`` × the flange z axis (column 2 of ``xmat``, row-major 9), element by
    element; ``mj_comPos``, then ``mj_jac`` of the point ``p`` on ``body`` into ``jac`` (6,
    nv: linear rows, then angular)."""
    for i in range(q.size):
        qpos[i] = q[i]
    _mj_kinematics(model, data)
    p[0] = xpos[0] + offset * xmat[2]
    p[1] = xpos[1] + offset * xmat[5]
    p[2] = xpos[2] + offset * xmat[8]
    _mj_com_pos(model, data)
    rows = jac.ctypes.data
    _mj_jac(model, data, rows, rows + 8 * 3 * jac.shape[1], p.ctypes.data, body)


@njit(cache=True)
def _product3(a: np.ndarray, b: np.ndarray, b_transposed: bool, out: np.ndarray) -> None:
    """``a @ b`` (or ``a @ b.T``) of 3x3 matrices into ``out``, as OpenBLAS's ``dgemm``:
    each element the fused chain over k = 0, 1, 2."""
    for i in range(3):
        for j in range(3):
            if b_transposed:
                out[i, j] = _dot3(a[i, 0], a[i, 1], a[i, 2], b.T, j)
            else:
                out[i, j] = _dot3(a[i, 0], a[i, 1], a[i, 2], b, j)


@njit(cache=True)
def rotation_error(yaw: float, r: np.ndarray, work: np.ndarray, out: np.ndarray) -> None:
    """The rotation vector (world frame, rad) that turns the flange rotation ``r`` (3x3) into
    the tool-down rotation of ``yaw`` into ``out`` (3,): ``kinematics.rotation_error(
    kinematics.tool_down_rotation(yaw), r)``, the same products and MuJoCo's conversions.
    ``work``: scratch of ``WORK`` doubles."""
    c, s = math.cos(yaw), math.sin(yaw)
    rz, down = work[0:9].reshape(3, 3), work[9:18].reshape(3, 3)
    r_des, rel, quat = work[18:27].reshape(3, 3), work[27:36].reshape(3, 3), work[36:40]
    rz[0, 0], rz[0, 1], rz[0, 2] = c, -s, 0.0
    rz[1, 0], rz[1, 1], rz[1, 2] = s, c, 0.0
    rz[2, 0], rz[2, 1], rz[2, 2] = 0.0, 0.0, 1.0
    down[:] = 0.0
    down[0, 0], down[1, 1], down[2, 2] = 1.0, -1.0, -1.0
    _product3(rz, down, False, r_des)
    _product3(r_des, r, True, rel)
    _mju_mat2quat(quat.ctypes.data, rel.ctypes.data)
    _mju_quat2vel(out.ctypes.data, quat.ctypes.data, 1.0)


WORK = 40  # doubles of ``rotation_error``'s scratch


@njit(cache=True)
def ik_pose_error(
    model: int,
    data: int,
    qpos: np.ndarray,
    q: np.ndarray,
    xpos: np.ndarray,
    xmat: np.ndarray,
    offset: float,
    body: int,
    target: np.ndarray,
    work: np.ndarray,
    jac: np.ndarray,
    p: np.ndarray,
    e: np.ndarray,
) -> None:
    """The full IK step's inputs at the reference ``q``: ``tcp_jacobian`` (``jac``, ``p``),
    and the pose error ``e`` (6,) towards ``target`` (x, y, z, yaw): position target - p
    (m), then ``rotation_error`` (rad)."""
    tcp_jacobian(model, data, qpos, q, xpos, xmat, offset, body, jac, p)
    e[0], e[1], e[2] = target[0] - p[0], target[1] - p[1], target[2] - p[2]
    rotation_error(target[3], xmat.reshape(3, 3), work, e[3:])


PINV_WORK = 3 * 36  # doubles of ``damped_pinv``'s scratch
PINV_INTS = 12  # int64s of ``damped_pinv``'s scratch


@njit(cache=True)
def damped_pinv(
    jac: np.ndarray, damping: np.ndarray, work: np.ndarray, ints: np.ndarray, out: np.ndarray
) -> None:
    """``jac.T.dot(inv(jac.dot(jac.T) + damping))`` into ``out`` for a C-contiguous 6x6
    ``jac`` and a symmetric ``damping`` (λ²I), through the routines numpy calls with the
    arguments numpy gives them: ``jac.dot(jac.T)`` is ``dsyrk`` (upper triangle, then
    mirrored), ``inv`` is ``dgesv`` on the column-major matrix (here the same buffer: it is
    symmetric) with the identity on the right (NaN everywhere if it fails, as numpy's gufunc
    leaves it), the last product ``dgemm`` with the first factor transposed.
    ``work``/``ints``: scratch of ``PINV_WORK`` doubles and ``PINV_INTS`` int64s."""
    a, b, inv = work[0:36].reshape(6, 6), work[36:72].reshape(6, 6), work[72:108].reshape(6, 6)
    _dsyrk(_ROW_MAJOR, _UPPER, _NO_TRANS, 6, 6, 1.0, jac.ctypes.data, 6, 0.0, a.ctypes.data, 6)
    for i in range(6):
        for j in range(i + 1, 6):
            a[j, i] = a[i, j]
    for i in range(6):
        for j in range(6):
            a[i, j] = a[i, j] + damping[i, j]
            b[i, j] = 1.0 if i == j else 0.0
    ints[0], ints[1], ints[2] = 6, 6, 0  # n (= lda = ldb), nrhs, info; ints[3:9]: pivots
    n, info, pivots = ints[0:1].ctypes.data, ints[2:3].ctypes.data, ints[3:9].ctypes.data
    _dgesv(n, ints[1:2].ctypes.data, a.ctypes.data, n, pivots, b.ctypes.data, n, info)
    for i in range(6):
        for j in range(6):
            inv[i, j] = b[j, i] if ints[2] == 0 else math.nan  # column-major back to rows
    _dgemm(
        _ROW_MAJOR,
        _TRANS,
        _NO_TRANS,
        6,
        6,
        6,
        1.0,
        jac.ctypes.data,
        6,
        inv.ctypes.data,
        6,
        0.0,
        out.ctypes.data,
        6,
    )
