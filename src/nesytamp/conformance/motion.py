"""The checks that command motion (only with ``--allow-motion``, inside ``--workspace``, at the
options' reduced speeds): refusal of invalid commands, a move that reaches its target, the
outcome of each motion, a guarded move stopping at its threshold on the declared fixture."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from nesytamp.conformance.context import CheckContext, pose_text
from nesytamp.conformance.result import CheckSkipped, expect
from nesytamp.conformance.sensing import check_tcp_pose, finite_array, real
from nesytamp.execution.backend import (
    MotionResult,
    MotionStatus,
    RobotBackend,
    SpindleResult,
    TcpPose,
)

# A refused command leaves the arm where it was: measured TCP and joints within these (encoder
# noise of a real arm is ~1e-5 rad), and the backend's clock not ahead of the wall clock.
STILL_M = 1e-4
STILL_RAD = 1e-3
STILL_CLOCK_S = 0.05
# Where a REACHED move ends: the commanded target within these.
REACHED_M = 2e-3
REACHED_RAD = 0.01
# duration_s is the motion's time on the backend's clock: at most the clock's advance during
# the call, and most of it (the rest is the call's overhead).
OVERHEAD_S = 0.5


def _yaw_error(a: float, b: float) -> float:
    return abs(math.remainder(a - b, 2.0 * math.pi))


def _distance(a: TcpPose, b: TcpPose) -> float:
    return math.dist((a.x, a.y, a.z), (b.x, b.y, b.z))


# --- refusal of invalid commands ---------------------------------------------------------------
def _invalid_commands(
    b: RobotBackend, ctx: CheckContext, target: TcpPose
) -> list[tuple[str, Callable[[], object], bool]]:
    """(what, call, may_return_workspace): commands the contract says must be refused before
    anything moves; only the last two, outside every workspace, may return a WORKSPACE result."""
    o, nan = ctx.options, math.nan
    bad = TcpPose(nan, target.y, target.z, 0.0)
    # 1 km away: outside any cell's workspace and any arm's reach.
    far = TcpPose(target.x + 1000.0, target.y, target.z, 0.0)
    # Arguments of the wrong type (typed Any: the point is to pass them).
    as_tuple: Any = (target.x, target.y, target.z, target.yaw)
    as_text: Any = "0.5"
    thr, gs, s = o.contact_threshold_n, o.guarded_speed_m_s, o.speed_m_s
    return [
        ("move_tcp to a NaN target", lambda: b.move_tcp(bad, s), False),
        ("move_tcp to a target given as a tuple", lambda: b.move_tcp(as_tuple, s), False),
        ("move_tcp at a negative speed", lambda: b.move_tcp(target, -s), False),
        ("move_tcp at a NaN speed", lambda: b.move_tcp(target, nan), False),
        ("guarded_move to a NaN target", lambda: b.guarded_move(bad, thr, gs), False),
        ("guarded_move with a negative threshold", lambda: b.guarded_move(target, -thr, gs), False),
        ("guarded_move at a negative speed", lambda: b.guarded_move(target, thr, -gs), False),
        ("rotate_spindle by a NaN angle", lambda: b.rotate_spindle(nan), False),
        ("rotate_spindle by a string angle", lambda: b.rotate_spindle(as_text), False),
        ("rotate_spindle at a negative speed", lambda: b.rotate_spindle(0.5, -1.0), False),
        ("move_tcp to a target 1 km outside the workspace", lambda: b.move_tcp(far, s), True),
        ("guarded_move to a target 1 km outside", lambda: b.guarded_move(far, thr, gs), True),
    ]


def _refusal(call: Callable[[], object], may_return_workspace: bool) -> str | None:
    """Why the outcome of ``call`` is not a refusal, or None."""
    try:
        out = call()
    except ValueError:
        return None
    except Exception as exc:  # the clause: ValueError, before anything moves
        return f"raised {type(exc).__name__}({exc}), not ValueError"
    status = getattr(out, "status", None)
    if may_return_workspace and status is MotionStatus.WORKSPACE:
        return None
    want = "ValueError or status WORKSPACE" if may_return_workspace else "ValueError"
    return f"returned {type(out).__name__} with status {status}, not {want}"


def refuses_invalid(ctx: CheckContext) -> str:
    b = ctx.backend
    ctx.motion_start()
    target = ctx.options.approach()
    problems = []
    cases = _invalid_commands(b, ctx, target)
    for what, call, may_return_workspace in cases:
        p0, q0, t0, wall0 = (
            b.tcp_pose(),
            np.asarray(b.joint_positions()),
            b.time_s(),
            time.monotonic(),
        )
        why = _refusal(call, may_return_workspace)
        p1, q1, t1, wall = (
            b.tcp_pose(),
            np.asarray(b.joint_positions()),
            b.time_s(),
            time.monotonic() - wall0,
        )
        moved = []
        if _distance(p0, p1) > STILL_M or _yaw_error(p0.yaw, p1.yaw) > STILL_RAD:
            moved.append(f"the TCP moved {_distance(p0, p1) * 1e3:.2f} mm")
        if q0.shape == q1.shape and float(np.abs(q1 - q0).max()) > STILL_RAD:
            moved.append(f"the joints moved {float(np.abs(q1 - q0).max()):.4f} rad")
        if t1 - t0 > wall + STILL_CLOCK_S:
            moved.append(f"the clock ran {t1 - t0:.3f} s in {wall:.3f} s of wall time")
        if why or moved:
            problems.append(f"{what}: {'; '.join(filter(None, [why, *moved]))}")
    expect(not problems, " | ".join(problems))
    return f"{len(cases)} invalid commands refused, nothing moved"


# --- one move to a target ----------------------------------------------------------------------
def move_to_target(ctx: CheckContext) -> str:
    b = ctx.backend
    ctx.motion_start()
    target, speed = ctx.options.approach(), ctx.options.speed_m_s
    result = b.move_tcp(target, speed)
    expect(isinstance(result, MotionResult), f"move_tcp returned a {type(result).__name__}")
    expect(
        result.status is MotionStatus.REACHED,
        f"move_tcp to {pose_text(target)} ended {result.status}: {result.message}",
    )
    pose = check_tcp_pose("tcp_pose()", b.tcp_pose())
    d = _distance(pose, target)
    expect(
        d <= REACHED_M and _yaw_error(pose.yaw, target.yaw) <= REACHED_RAD,
        f"after REACHED tcp_pose() is {pose_text(pose)}, {d * 1e3:.1f} mm from the target "
        f"{pose_text(target)} (another frame, or other units?)",
    )
    reported = check_tcp_pose("MotionResult.tcp", result.tcp)
    expect(
        _distance(reported, pose) <= REACHED_M,
        f"MotionResult.tcp {pose_text(reported)} differs from tcp_pose() {pose_text(pose)}",
    )
    return f"REACHED {pose_text(target)} at {speed} m/s, tcp_pose() {d * 1e3:.2f} mm from it"


# --- the outcome of each motion ------------------------------------------------------------------
def _common_outcome(name: str, r: MotionResult | SpindleResult, dt: float) -> None:
    expect(
        isinstance(r.status, MotionStatus),
        f"{name}: status {r.status!r} is a {type(r.status).__name__}, not a MotionStatus",
    )
    ordinary = r.status in (MotionStatus.REACHED, MotionStatus.CONTACT)
    expect(r.ok == ordinary, f"{name}: ok is {r.ok} for status {r.status}")
    expect(ordinary, f"{name}: ended {r.status} ({r.message}) where nothing was in the way")
    wrench = finite_array(f"{name}: wrench_log", r.wrench_log, (None, 6))
    tcp = finite_array(f"{name}: tcp_log", r.tcp_log, (None, 4))
    expect(
        len(wrench) == len(tcp),
        f"{name}: wrench_log has {len(wrench)} samples, tcp_log {len(tcp)}",
    )
    expect(real(r.duration_s) and r.duration_s >= 0.0, f"{name}: duration_s {r.duration_s!r}")
    expect(
        r.duration_s <= dt + 1e-6,
        f"{name}: duration_s {r.duration_s:g} s, but time_s() advanced only {dt:g} s",
    )
    expect(
        dt - r.duration_s <= max(OVERHEAD_S, 0.5 * dt),
        f"{name}: time_s() advanced {dt:g} s for a motion of duration_s {r.duration_s:g} s "
        "(another clock, or other units?)",
    )


def _timed(b: RobotBackend, call: Callable[[], object]) -> tuple[object, float]:
    t0 = b.time_s()
    out = call()
    return out, b.time_s() - t0


def _check_motion(name: str, r: object, dt: float) -> MotionResult:
    expect(isinstance(r, MotionResult), f"{name} returned a {type(r).__name__}")
    assert isinstance(r, MotionResult)
    _common_outcome(name, r, dt)
    check_tcp_pose(f"{name}: tcp", r.tcp)
    expect(real(r.max_force_n) and r.max_force_n >= 0.0, f"{name}: max_force_n {r.max_force_n!r}")
    return r


def _check_spindle(name: str, r: object, dt: float) -> SpindleResult:
    expect(isinstance(r, SpindleResult), f"{name} returned a {type(r).__name__}")
    assert isinstance(r, SpindleResult)
    _common_outcome(name, r, dt)
    for field_name in ("angle_rad", "max_torque_nm", "axial_travel_m"):
        v = getattr(r, field_name)
        expect(real(v), f"{name}: {field_name} {v!r} is not a finite number")
    expect(r.max_torque_nm >= 0.0, f"{name}: max_torque_nm {r.max_torque_nm} < 0")
    return r


def outcomes(ctx: CheckContext) -> str:
    b, o = ctx.backend, ctx.options
    ws = ctx.motion_start()
    base = o.approach()
    step = 0.01 if ws.contains(base.offset(dz=0.01)) else -0.01
    other = base.offset(dz=step)
    free_threshold = 2.0 * o.contact_threshold_n  # in free air only inertia loads the sensor
    runs: list[tuple[str, Callable[[], object], Callable]] = [
        ("move_tcp", lambda: b.move_tcp(base, o.speed_m_s), _check_motion),
        ("move_tcp", lambda: b.move_tcp(other, o.speed_m_s), _check_motion),
        (
            "guarded_move in free air",
            lambda: b.guarded_move(base, free_threshold, o.guarded_speed_m_s),
            _check_motion,
        ),
        (
            "rotate_spindle",
            lambda: b.rotate_spindle(o.spin_rad, o.spin_speed_rad_s, o.spin_torque_nm),
            _check_spindle,
        ),
    ]
    for name, call, check in runs:
        result, dt = _timed(b, call)
        check(name, result, dt)
    return (
        f"{len(runs)} motions (move_tcp ×2, guarded_move, rotate_spindle): typed statuses, "
        "(T, 6)/(T, 4) finite logs, durations on the clock"
    )


# --- a guarded move on the fixture ---------------------------------------------------------------
def guarded_contact(ctx: CheckContext) -> str:
    b, o = ctx.backend, ctx.options
    if o.fixture is None:
        raise CheckSkipped("no --fixture x,y,z declared: nothing the checker may press on")
    ctx.motion_start()
    approach, target = o.approach(), o.press_target()
    r = b.move_tcp(approach, o.speed_m_s)
    expect(
        getattr(r, "status", None) is MotionStatus.REACHED,
        f"the approach {pose_text(approach)} was not reached: {getattr(r, 'status', r)} "
        f"{getattr(r, 'message', '')}",
    )
    thr = o.contact_threshold_n
    r = b.guarded_move(target, thr, o.guarded_speed_m_s)
    expect(isinstance(r, MotionResult), f"guarded_move returned a {type(r).__name__}")
    try:
        expect(
            r.status is MotionStatus.CONTACT,
            f"guarded_move down onto the fixture ended {r.status} ({r.message}), not CONTACT; "
            f"max force {r.max_force_n:.1f} N",
        )
        expect(
            abs(r.max_force_n - thr) <= o.force_tolerance_n,
            f"guarded_move stopped on a max force of {r.max_force_n:.1f} N for a threshold of "
            f"{thr:g} N (tolerance ±{o.force_tolerance_n:g} N)",
        )
    finally:
        lift = b.move_tcp(approach, o.speed_m_s)
    expect(
        getattr(lift, "ok", False),
        f"lifting back to {pose_text(approach)} ended {getattr(lift, 'status', lift)}",
    )
    return (
        f"CONTACT at {r.max_force_n:.1f} N for a {thr:g} N threshold at "
        f"{o.guarded_speed_m_s * 1e3:g} mm/s; lifted back"
    )
