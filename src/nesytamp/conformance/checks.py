"""The checks as data, and the run: ``run_checks(factory, options) -> ConformanceReport``."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from nesytamp.conformance import determinism, motion, sensing
from nesytamp.conformance.context import CheckContext
from nesytamp.conformance.factory import BackendFactory, make_backend
from nesytamp.conformance.options import CheckOptions
from nesytamp.conformance.result import (
    CheckFailed,
    CheckResult,
    CheckSkipped,
    ConformanceReport,
    Verdict,
)


@dataclass(frozen=True)
class Check:
    """One check: ``name``, the contract ``clause`` it tests, whether it commands ``motion``
    (then it runs only with ``allow_motion``) and ``run``, which returns what it found, or
    raises ``CheckFailed`` / ``CheckSkipped``."""

    name: str
    clause: str
    motion: bool
    run: Callable[[CheckContext], str]


CHECKS: tuple[Check, ...] = (
    Check(
        "frames_units",
        "tcp_pose() is a finite TcpPose in metres and radians; joint_positions() (6,) radians; "
        "read_wrench() (6,) finite, in N and N·m",
        False,
        sensing.frames_and_units,
    ),
    Check(
        "camera_frame",
        "capture_rgbd(): rgb (H, W, 3) uint8, depth (H, W) float32 metric metres (0 = none), "
        "positive intrinsics in pixels, a stamp of the call's time",
        False,
        sensing.camera_frame,
    ),
    Check("clock", "time_s() is finite seconds, never going back", False, sensing.clock),
    Check(
        "sensor_faults",
        "a sensor that gives no valid data raises SensorFault naming the sensor, never another "
        "exception or a stale sample (where capabilities.sensor_faults can strike one)",
        False,
        sensing.sensor_faults,
    ),
    Check(
        "refuses_invalid",
        "malformed arguments raise ValueError and a target outside the workspace gives "
        "ValueError or WORKSPACE, before anything is commanded: TCP, joints and clock unchanged",
        True,
        motion.refuses_invalid,
    ),
    Check(
        "move_to_target",
        "move_tcp to a target in the workspace ends REACHED with tcp_pose() and "
        "MotionResult.tcp at the target (world frame, metres)",
        True,
        motion.move_to_target,
    ),
    Check(
        "outcomes",
        "every motion returns a MotionResult/SpindleResult: a MotionStatus, ok iff REACHED or "
        "CONTACT, finite (T, 6)/(T, 4) logs, 0 ≤ duration_s ≤ the clock's advance",
        True,
        motion.outcomes,
    ),
    Check(
        "guarded_contact",
        "guarded_move down onto a rigid surface stops with CONTACT at a max force within the "
        "tolerance of its threshold",
        True,
        motion.guarded_contact,
    ),
    Check(
        "determinism",
        "a backend declaring capabilities.deterministic gives identical results for the same "
        "commands from two fresh instances",
        False,
        determinism.determinism,
    ),
)


def run_one(check: Check, ctx: CheckContext) -> CheckResult:
    """Run ``check``; anything the backend raises that the clause does not allow is FAILED,
    named."""
    if check.motion and not ctx.options.allow_motion:
        verdict, reason = Verdict.SKIPPED, "dry run: it moves the robot (--allow-motion)"
    else:
        try:
            verdict, reason = Verdict.PASSED, check.run(ctx)
        except CheckSkipped as exc:
            verdict, reason = Verdict.SKIPPED, str(exc)
        except CheckFailed as exc:
            verdict, reason = Verdict.FAILED, str(exc)
        except Exception as exc:  # a backend's exception the contract does not allow
            verdict, reason = Verdict.FAILED, f"raised {type(exc).__name__}: {exc}"
    return CheckResult(check.name, check.clause, verdict, reason)


def run_checks(
    factory: BackendFactory,
    options: CheckOptions | None = None,
    checks: tuple[Check, ...] = CHECKS,
) -> ConformanceReport:
    """Build one backend from ``factory`` (``BackendLoadError`` if it gives no
    ``RobotBackend``) and run ``checks`` on it in order; the fault and determinism checks build
    fresh ones. The checks share the first backend: a check that leaves it faulted fails the
    motion checks after it too."""
    options = options or CheckOptions()
    ctx = CheckContext(make_backend(factory), factory, options)
    return ConformanceReport(tuple(run_one(check, ctx) for check in checks))
