"""Fuzzing motion commands into the twin's ``MujocoBackend``: invalid input never moves it.

Every case is invalid by construction: one argument of ``move_tcp`` / ``guarded_move`` /
``rotate_spindle`` is NaN, ±Inf, not a number, out of its range (speed ≤ 0 or above the
limit, a guarded threshold at or above the force cap, a spindle torque above the spindle's), or
the target lies outside the workspace box (a coordinate far off, or a yaw beyond ±π) — the
others are valid. The documented endings: ``ValueError`` (malformed argument) or a result with
status ``WORKSPACE`` (a well-formed target outside the workspace). Either way nothing may have
been commanded: ``data.ctrl``, the spindle's torque range, the joint state and the simulation
clock must be exactly as before. Anything else is counted: another exception is untyped, another
status or any change of the actuators is unsafe.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from hypothesis import strategies as st

from nesytamp.execution.backend import MotionResult, MotionStatus, SpindleResult, TcpPose
from tests.reliability.common import FUZZ_CASES, FamilyResult, call_typed, fuzz

_garbage = st.one_of(
    st.sampled_from([math.nan, math.inf, -math.inf, np.float64("nan"), np.float32("inf")]),
    st.sampled_from([None, "0.5", True, [0.5], np.array([0.5]), 1 + 1j, np.int64(1)]),
)


def _in(lo: float, hi: float) -> st.SearchStrategy[float]:
    return st.floats(lo, hi, allow_nan=False)


FAULTS = {
    "move_tcp": ("target", "outside", "yaw", "speed", "speed_high", "not_pose"),
    "guarded_move": (
        "target",
        "outside",
        "yaw",
        "speed",
        "speed_high",
        "threshold",
        "threshold_cap",
        "spin",
        "not_pose",
    ),
    "rotate_spindle": ("angle", "speed", "speed_high", "torque", "torque_high"),
}
COMBOS = tuple((m, f) for m, faults in FAULTS.items() for f in faults)


@st.composite
def motion_cases(
    draw: st.DrawFn, ws: Any, limits: Any, cap: float, max_torque: float, combo: tuple[str, str]
) -> dict:
    """One call of ``combo = (method, fault)`` whose only invalid ingredient is ``fault``."""
    method, fault = combo
    # A valid target inside the box, a valid speed / threshold / spin.
    pose = {
        "x": draw(_in(*ws.x)),
        "y": draw(_in(*ws.y)),
        "z": draw(_in(*ws.z)),
        "yaw": draw(_in(*ws.yaw)),
    }
    speed = draw(_in(1e-3, limits.max_guarded_speed_m_s))
    threshold = draw(_in(0.5, cap * 0.99))
    spin = draw(_in(-limits.max_spin_rad_s, limits.max_spin_rad_s))
    angle = draw(_in(-6.0, 6.0))
    torque = draw(_in(0.01, max_torque))
    target: Any = None
    if fault == "target":
        pose[draw(st.sampled_from(sorted(pose)))] = draw(_garbage)
    elif fault == "outside":
        axis = draw(st.sampled_from(["x", "y", "z"]))
        lo, hi = getattr(ws, axis)
        span = hi - lo
        pose[axis] = draw(_in(hi + 1e-6, hi + 10 * span) | _in(lo - 10 * span, lo - 1e-6))
    elif fault == "yaw":
        pose["yaw"] = draw(_in(math.pi + 1e-6, 100.0) | _in(-100.0, -math.pi - 1e-6))
    elif fault == "speed":
        speed = draw(st.sampled_from([0.0, -0.01, -1e9]) | _garbage)
    elif fault == "speed_high":
        top = limits.max_guarded_speed_m_s if method == "guarded_move" else limits.max_speed_m_s
        if method == "rotate_spindle":
            top = limits.max_spin_rad_s
        speed = draw(_in(top * 1.0001, top * 1e6))
    elif fault == "threshold":
        threshold = draw(st.sampled_from([0.0, -5.0]) | _garbage)
    elif fault == "threshold_cap":
        threshold = draw(_in(cap, cap * 100))
    elif fault == "spin":
        spin = draw(_in(limits.max_spin_rad_s * 1.0001, 1e6) | _garbage)
    elif fault == "angle":
        angle = draw(_garbage)
    elif fault == "torque":
        torque = draw(st.sampled_from([0.0, -1.0]) | _garbage)
    elif fault == "torque_high":
        torque = draw(_in(max_torque * 1.0001, max_torque * 1e3))
    elif fault == "not_pose":
        target = draw(
            st.sampled_from(
                [(0.5, 0.0, 0.2, 0.0), [0.5, 0.0, 0.2], {"x": 0.5}, np.zeros(4), None, "home"]
            )
        )
    if target is None and fault != "not_pose":
        target = TcpPose(pose["x"], pose["y"], pose["z"], pose["yaw"])
    return {
        "method": method,
        "fault": fault,
        "target": target,
        "speed": speed,
        "threshold": threshold,
        "spin": spin,
        "angle": angle,
        "torque": torque,
    }


def _snapshot(twin: Any) -> tuple[np.ndarray, ...]:
    d, m = twin.scene.data, twin.scene.model
    return (
        d.ctrl.copy(),
        m.actuator_forcerange.copy(),
        d.qpos.copy(),
        d.qvel.copy(),
        np.array([d.time]),
    )


def fuzz_motion_targets(twin: Any, n: int = FUZZ_CASES, seed: int = 0) -> FamilyResult:
    """``twin``: a ``nesytamp.sim.twin.Twin`` (its backend is what is fuzzed)."""
    result = FamilyResult("motion targets/arguments (MujocoBackend)")
    backend = twin.backend
    cap = backend.controller.config.force_cap_n
    max_torque = twin.scene.config.spindle.max_torque_nm

    strategy = [  # every (method, fault) gets its share of the cases
        motion_cases(backend.workspace, backend.limits, cap, max_torque, combo) for combo in COMBOS
    ]

    def call(case: dict) -> MotionResult | SpindleResult:
        if case["method"] == "move_tcp":
            return backend.move_tcp(case["target"], case["speed"])
        if case["method"] == "guarded_move":
            return backend.guarded_move(
                case["target"], case["threshold"], case["speed"], case["spin"]
            )
        return backend.rotate_spindle(case["angle"], case["speed"], case["torque"])

    def check(case: dict) -> None:
        result.faults += 1
        before = _snapshot(twin)
        ok, res = call_typed(result, lambda: call(case), (ValueError,), case)
        if ok:
            result.count(f"status:{res.status.value}")
            if res.status is not MotionStatus.WORKSPACE:
                result.problem("unsafe", f"invalid input ended {res.status.value}: {case}")
        after = _snapshot(twin)
        names = ("ctrl", "actuator_forcerange", "qpos", "qvel", "time")
        changed = [
            k for k, a, b in zip(names, before, after, strict=True) if not np.array_equal(a, b)
        ]
        if changed:
            result.problem("unsafe", f"invalid input changed {changed}: {case}")
            twin.reset()

    return fuzz(result, strategy, check, n, seed)
