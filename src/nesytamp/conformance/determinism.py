"""Determinism, where the backend declares it: two fresh backends from the factory, the same
command sequence, identical results (``BackendCapabilities.deterministic``)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from nesytamp.conformance.context import CheckContext
from nesytamp.conformance.result import CheckSkipped, expect
from nesytamp.execution.backend import RobotBackend


def _sequence(b: RobotBackend, ctx: CheckContext) -> list[tuple[str, object]]:
    """What ``b`` returns for the check's commands: readings and a frame; with motion allowed,
    a move to the approach pose, a guarded press on the fixture (if declared), the lift."""
    out: list[tuple[str, object]] = []

    def record(label: str, value: object) -> None:
        out.append((label, value))

    for label, call in (
        ("time_s", b.time_s),
        ("tcp_pose", b.tcp_pose),
        ("joint_positions", b.joint_positions),
        ("read_wrench", b.read_wrench),
        ("capture_rgbd", b.capture_rgbd),
    ):
        record(label, call())
    o = ctx.options
    if not o.allow_motion:
        return out
    ctx.motion_start(b)
    approach = o.approach()
    record("move_tcp", b.move_tcp(approach, o.speed_m_s))
    if o.fixture is not None:
        record("guarded_move", b.guarded_move(o.press_target(), o.contact_threshold_n,
                                              o.guarded_speed_m_s))  # fmt: skip
        record("move_tcp (lift)", b.move_tcp(approach, o.speed_m_s))
    record("read_wrench after the motions", b.read_wrench())
    record("time_s after the motions", b.time_s())
    return out


def _difference(a: object, b: object, where: str) -> str | None:
    """Where ``a`` and ``b`` first differ (bit for bit), or None."""
    if type(a) is not type(b):
        return f"{where}: {type(a).__name__} vs {type(b).__name__}"
    if isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray)
        if a.shape != b.shape or a.dtype != b.dtype:
            return f"{where}: {a.shape} {a.dtype} vs {b.shape} {b.dtype}"
        if not np.array_equal(a, b, equal_nan=a.dtype.kind == "f"):
            bad = int(np.sum(a != b))
            return f"{where}: {bad} of {a.size} values differ"
        return None
    if dataclasses.is_dataclass(a) and not isinstance(a, type):
        for f in dataclasses.fields(a):
            why = _difference(getattr(a, f.name), getattr(b, f.name), f"{where}.{f.name}")
            if why:
                return why
        return None
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return None
    return None if a == b else f"{where}: {a!r} vs {b!r}"


def determinism(ctx: CheckContext) -> str:
    if not ctx.backend.capabilities.deterministic:
        raise CheckSkipped("the backend does not declare itself deterministic")
    first = _sequence(ctx.fresh(), ctx)
    second = _sequence(ctx.fresh(), ctx)
    expect(len(first) == len(second), "the two runs made different numbers of calls")
    for (label, a), (_, b) in zip(first, second, strict=True):
        why = _difference(a, b, label)
        expect(why is None, f"two fresh backends, the same commands, different results: {why}")
    labels = ", ".join(label for label, _ in first)
    return f"two fresh backends gave identical results for: {labels}"
