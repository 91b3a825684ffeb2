"""Scripted stand-ins for the robot and perception, for unit tests of the flow's control logic
only (the real ones run on the MuJoCo twin in the integration tests)."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from nesytamp.execution.context import TaskContext, TaskSpec
from nesytamp.execution.primitive import OutcomeStatus, PrimitiveOutcome
from nesytamp.values import Modality, PoseEstimate, PredicateValue

MODALITY = {
    "above_screw": Modality.VISION,
    "target_aim": Modality.VISION,
    "socketed": Modality.FORCE,
    "disassembled": Modality.FORCE,
}

# p_true a scripted sensor reports for a predicate, given how often it was asked before.
Script = Callable[[int, TaskContext], float | None]


@dataclass
class ScriptedPerception:
    """Answers each neural predicate from a script; by default a perfect sensor of the ideal
    outcome (aim and above hold after a Mate, socketed after Insert, disassembled after
    Disassemble)."""

    scripts: dict[str, Script] = field(default_factory=dict)
    calls: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    log: list[str] = field(default_factory=list)

    def evaluate(self, predicate: str, ctx: TaskContext) -> PredicateValue | None:
        k = self.calls[predicate]
        self.calls[predicate] += 1
        self.log.append(predicate)
        script = self.scripts.get(predicate, _ideal(predicate))
        p = script(k, ctx)
        if p is None:
            return None
        return PredicateValue(
            predicate, p >= 0.5, p, MODALITY[predicate], f"ref:{predicate}:{k}", "v0"
        )

    def estimate_pose_vision(self, frame, ctx):  # pragma: no cover - primitives are scripted
        raise NotImplementedError

    def estimate_pose_force(self, probe, ctx):  # pragma: no cover
        raise NotImplementedError


def _ideal(predicate: str) -> Script:
    def script(k: int, ctx: TaskContext) -> float | None:
        last = ctx.executed[-1] if ctx.executed else None
        if predicate in ("above_screw", "target_aim"):
            return 0.9 if last in ("Mate_vision", "Mate_force") else 0.1
        if predicate == "socketed":
            return 0.95 if last == "Insert" else None
        if predicate == "disassembled":
            return 0.95 if last == "Disassemble" else None
        raise KeyError(predicate)

    return script


@dataclass
class ScriptedPrimitive:
    """Does nothing on a robot; Mate primitives set a pose estimate of their modality."""

    name: str
    status: OutcomeStatus = OutcomeStatus.DONE
    runs: int = 0

    def execute(self, ctx: TaskContext) -> PrimitiveOutcome:
        self.runs += 1
        estimate = None
        if self.name in ("Mate_vision", "Mate_force"):
            modality = Modality.VISION if self.name == "Mate_vision" else Modality.FORCE
            offset = 0.002 if modality is Modality.VISION else 0.0
            estimate = PoseEstimate(
                (0.5 + offset, 0.0, 0.05, 0.0), modality, "v0", f"ref:{self.name}:{self.runs}"
            )
            ctx.pose_estimate = estimate
        return PrimitiveOutcome(self.status, pose_estimate=estimate)


def primitives(**status: OutcomeStatus) -> dict[str, ScriptedPrimitive]:
    names = ("Move", "Mate_vision", "Mate_force", "Insert", "Disassemble")
    return {n: ScriptedPrimitive(n, status.get(n, OutcomeStatus.DONE)) for n in names}


def context(perception: ScriptedPerception) -> TaskContext:
    task = TaskSpec("t0", "s0", (0.5, 0.0, 0.05, 0.0))
    return TaskContext(task, backend=None, perception=perception, rng=np.random.default_rng(0))
