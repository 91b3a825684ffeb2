"""The checks that command no motion: readings in their frames and units, the camera frame,
the clock, typed sensor faults (``nesytamp.execution.backend``'s docstrings are the clauses)."""

from __future__ import annotations

import itertools
import math

import numpy as np

from nesytamp.conformance.context import CheckContext
from nesytamp.conformance.result import CheckFailed, CheckSkipped, expect
from nesytamp.execution.backend import (
    SENSORS,
    RGBDFrame,
    SensorFault,
    SensorFaultInjection,
    TcpPose,
)

# Plausibility bounds that tell the interface's units from their usual mistakes: a TCP in
# millimetres lies hundreds of units from the origin (a UR10e reaches 1.3 m), joint angles in
# degrees exceed a turn, a force in mN is thousands, a depth in mm is tens at least.
MAX_TCP_M = 3.0
MAX_JOINT_RAD = 2.0 * math.pi + 1e-3
MAX_FORCE_N = 1000.0
MAX_TORQUE_NM = 200.0
DEPTH_RANGE_M = (0.01, 10.0)
# A frame may have been exposed a little before the call that returned it, never earlier.
MAX_FRAME_AGE_S = 0.1


def real(value: object) -> bool:
    """A finite real number (bools excluded)."""
    return (
        not isinstance(value, bool)
        and isinstance(value, int | float | np.floating | np.integer)
        and math.isfinite(float(value))
    )


def finite_array(name: str, value: object, shape: tuple[int | None, ...]) -> np.ndarray:
    """``value`` as a finite float array of ``shape`` (None: any length); ``CheckFailed``."""
    expect(isinstance(value, np.ndarray), f"{name} is a {type(value).__name__}, not an ndarray")
    assert isinstance(value, np.ndarray)
    ok_shape = value.ndim == len(shape) and all(
        n is None or n == m for n, m in zip(shape, value.shape, strict=True)
    )
    want = str(tuple("T" if n is None else n for n in shape)).replace("'", "")
    expect(ok_shape, f"{name} has shape {value.shape}, expected {want}")
    expect(np.issubdtype(value.dtype, np.floating), f"{name} has dtype {value.dtype}, not float")
    expect(bool(np.isfinite(value).all()), f"{name} holds NaN or Inf")
    return value


def check_tcp_pose(name: str, pose: object) -> TcpPose:
    """``pose`` is a ``TcpPose`` of finite, plausible metres and radians; ``CheckFailed``."""
    expect(isinstance(pose, TcpPose), f"{name} is a {type(pose).__name__}, not a TcpPose")
    assert isinstance(pose, TcpPose)
    for axis in ("x", "y", "z", "yaw"):
        v = getattr(pose, axis)
        expect(real(v), f"{name}.{axis} is {v!r}, not a finite number")
    far = max(abs(pose.x), abs(pose.y), abs(pose.z))
    expect(
        far <= MAX_TCP_M,
        f"{name} ({pose.x:g}, {pose.y:g}, {pose.z:g}) lies {far:g} from the world origin: "
        f"more than {MAX_TCP_M} m (millimetres instead of metres?)",
    )
    expect(
        abs(pose.yaw) <= MAX_JOINT_RAD,
        f"{name}.yaw {pose.yaw:g} is more than a turn (degrees instead of radians?)",
    )
    return pose


def frames_and_units(ctx: CheckContext) -> str:
    b = ctx.backend
    pose = check_tcp_pose("tcp_pose()", b.tcp_pose())
    q = finite_array("joint_positions()", b.joint_positions(), (6,))
    expect(
        float(np.abs(q).max()) <= MAX_JOINT_RAD,
        f"joint_positions() {np.round(q, 3).tolist()} exceeds a turn (degrees, not radians?)",
    )
    w = finite_array("read_wrench()", b.read_wrench(), (6,))
    force, torque = float(np.linalg.norm(w[:3])), float(np.linalg.norm(w[3:]))
    expect(
        force <= MAX_FORCE_N and torque <= MAX_TORQUE_NM,
        f"read_wrench() |F| = {force:g}, |T| = {torque:g}: above {MAX_FORCE_N:g} N or "
        f"{MAX_TORQUE_NM:g} N·m at rest (mN or N·mm instead of N and N·m?)",
    )
    return (
        f"TCP ({pose.x:.4f}, {pose.y:.4f}, {pose.z:.4f}) m, yaw {pose.yaw:.3f} rad; joints "
        f"(6,) within ±{float(np.abs(q).max()):.2f} rad; wrench (6,) |F| {force:.1f} N, "
        f"|T| {torque:.2f} N·m"
    )


def camera_frame(ctx: CheckContext) -> str:
    b = ctx.backend
    t0 = b.time_s()
    frame = b.capture_rgbd()
    t1 = b.time_s()
    expect(isinstance(frame, RGBDFrame), f"capture_rgbd() returned a {type(frame).__name__}")
    rgb, depth = frame.rgb, frame.depth
    expect(
        isinstance(rgb, np.ndarray) and rgb.ndim == 3 and rgb.shape[2] == 3 and rgb.size > 0,
        f"rgb is {getattr(rgb, 'shape', type(rgb).__name__)}, expected (H, W, 3)",
    )
    expect(rgb.dtype == np.uint8, f"rgb has dtype {rgb.dtype}, expected uint8")
    h, w = rgb.shape[:2]
    expect(
        isinstance(depth, np.ndarray) and depth.shape == (h, w),
        f"depth is {getattr(depth, 'shape', type(depth).__name__)}, expected ({h}, {w})",
    )
    expect(depth.dtype == np.float32, f"depth has dtype {depth.dtype}, expected float32")
    expect(bool(np.isfinite(depth).all()), "depth holds NaN or Inf (0 is 'no depth')")
    expect(bool((depth >= 0.0).all()), "depth holds negative values")
    hits = depth[depth > 0.0]
    expect(hits.size > 0, "depth is 0 everywhere: a black frame is a SensorFault, not a frame")
    median = float(np.median(hits))
    lo, hi = DEPTH_RANGE_M
    expect(
        lo <= median <= hi,
        f"median depth {median:g} outside [{lo}, {hi}] (metres expected: millimetres?)",
    )
    for name in ("fx", "fy", "cx", "cy"):
        v = getattr(frame, name)
        expect(real(v) and v > 0.0, f"intrinsic {name} = {v!r}: not a positive number")
    expect(
        frame.cx < w and frame.cy < h,
        f"principal point ({frame.cx:g}, {frame.cy:g}) px outside the {w}x{h} image",
    )
    expect(real(frame.stamp_s), f"stamp_s {frame.stamp_s!r} is not a finite number")
    expect(
        t0 - MAX_FRAME_AGE_S <= frame.stamp_s <= t1 + 1e-9,
        f"stamp_s {frame.stamp_s:g} s outside the call's clock window [{t0:g}, {t1:g}] s "
        "(a stale frame, or another clock?)",
    )
    return (
        f"rgb {h}x{w}x3 uint8, depth float32, median {median:.3f} m; fx {frame.fx:.1f} "
        f"fy {frame.fy:.1f} cx {frame.cx:.1f} cy {frame.cy:.1f} px; stamp {frame.stamp_s:.3f} s"
    )


def clock(ctx: CheckContext) -> str:
    b = ctx.backend
    stamps = []
    for call in (None, b.tcp_pose, b.read_wrench, b.joint_positions, b.capture_rgbd, None):
        if call is not None:
            call()
        t = b.time_s()
        expect(real(t), f"time_s() returned {t!r}, not a finite number")
        stamps.append(float(t))
    expect(stamps[0] >= 0.0, f"time_s() {stamps[0]:g} is negative")
    for a, c in itertools.pairwise(stamps):
        expect(c >= a, f"time_s() went backwards: {a:g} s then {c:g} s")
    return f"time_s() monotone over 6 reads and a frame: {stamps[0]:.3f} → {stamps[-1]:.3f} s"


_READER = {"camera": "capture_rgbd", "force_torque": "read_wrench"}
assert set(_READER) == set(SENSORS)


def sensor_faults(ctx: CheckContext) -> str:
    declared = sorted(ctx.backend.capabilities.sensor_faults)
    if not declared:
        raise CheckSkipped("the backend declares no fault injection (capabilities.sensor_faults)")
    for sensor in declared:
        backend = ctx.fresh()  # a struck fault lasts for the backend's life
        if not isinstance(backend, SensorFaultInjection):
            raise CheckFailed(
                f"capabilities.sensor_faults names {sensor!r} but the backend has no "
                "inject_sensor_fault(sensor)"
            )
        backend.inject_sensor_fault(sensor)
        reader = _READER[sensor]
        try:
            value = getattr(backend, reader)()
        except SensorFault as exc:
            expect(
                exc.sensor == sensor,
                f"after a {sensor} fault {reader}() raised a SensorFault naming sensor "
                f"{exc.sensor!r}, not {sensor!r}",
            )
        except Exception as exc:  # the clause: SensorFault and nothing else
            raise CheckFailed(
                f"after a {sensor} fault {reader}() raised {type(exc).__name__}({exc}), not "
                f"SensorFault({sensor!r}, ...)"
            ) from exc
        else:
            raise CheckFailed(
                f"after a {sensor} fault {reader}() returned a {type(value).__name__} (a stale "
                "or invalid sample) instead of raising SensorFault"
            )
    return f"a struck fault of {', '.join(declared)} raised SensorFault naming the sensor"
