"""The context one task runs in: the task, the blackboard primitives and perception share, and
the interface through which the forward flow and the primitives perceive.

The context and the perception interface refer to each other (the context carries a
``Perception``; perceiving reads the context), so they are defined together here, below both
the primitives and the perception that implements the interface.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from nesytamp.execution.backend import RGBDFrame, RobotBackend
from nesytamp.values import PoseEstimate, PredicateValue


@dataclass(frozen=True)
class TaskSpec:
    """One task = remove one screw. ``coarse_pose`` is what the pack layout says (world frame,
    [x, y, z, θ]); the real screw may sit several millimetres away from it."""

    task_id: str
    screw_id: str
    coarse_pose: tuple[float, float, float, float]


@dataclass
class TaskLogs:
    """What a task's primitives left behind, for perception and for each other.

    ``records``: the last sensor record each primitive left, by its PDDL name (``Mate_force`` →
    ``ForceProbe``, ``Insert`` → ``InsertRecord``, ``Disassemble`` → ``UnscrewRecord``; see
    ``execution.records``); a force predicate reads its primitive's
    (``perception.specs.ModelSpec.log_key``). ``mates``: how many Mates (vision or force) the
    task has run. ``probe_failed_at``: the centres (x, y, z, θ; world frame, m, rad) from which
    a Mate_force probe of the task failed. ``explored``: the estimate the last exploratory
    Mate_force aligned the tool to (improved mode), None before one."""

    records: dict[str, object] = field(default_factory=dict)
    mates: int = 0
    probe_failed_at: list[tuple[float, ...]] = field(default_factory=list)
    explored: PoseEstimate | None = None


@dataclass
class TaskContext:
    """Mutable per-task blackboard shared by primitives and perception during one task.

    ``pose_estimate`` is the screw pose the tool is currently aligned to (set by Move from the
    coarse pose, then by Mate_vision / Mate_force). ``logs`` keeps what the primitives left
    behind (``TaskLogs``: e.g. the Insert F/T trace that the socketed classifier reads).
    ``executed`` lists the primitives the flow has executed in this task, in
    order (the last one is the motion that put the tool where it is). The oracles of a
    simulator are never reachable from here.
    """

    task: TaskSpec
    backend: RobotBackend
    perception: Perception
    rng: np.random.Generator
    pose_estimate: PoseEstimate | None = None
    logs: TaskLogs = field(default_factory=TaskLogs)
    executed: list[str] = field(default_factory=list)


class Perception(Protocol):
    """Neural predicates with confidences, and screw-pose estimates, from sensed data only.

    ``evaluate`` is called by the forward flow for neural predicates only (non-neural ones come
    from the flow's own belief). A vision predicate captures a fresh frame from
    ``ctx.backend``; a force predicate reads the contact record the last primitive left in
    ``ctx.logs``. Every value carries ``input_ref``: the stored sensor sample it came from.
    """

    def evaluate(self, predicate: str, ctx: TaskContext) -> PredicateValue | None:
        """Perceive ``predicate`` now. ``None`` means the modality has nothing to observe it
        from at this moment (e.g. ``disassembled`` before the spindle ever turned): the flow
        then keeps its belief for that atom."""
        ...

    def estimate_pose_vision(self, frame: RGBDFrame, ctx: TaskContext) -> PoseEstimate: ...

    def estimate_pose_force(self, probe: object, ctx: TaskContext) -> PoseEstimate: ...


class PerceptionWrapper:
    """A ``Perception`` around another (``inner``): every call goes to ``inner`` unless a
    subclass overrides it, the way Gymnasium's ``Wrapper`` wraps an environment. A wrapper
    changes what the flow perceives (withholds a value, fuses a prior) or only watches
    (times the calls); the order the harness stacks them in is declared in one place,
    ``nesytamp.experiments.closed_loop.ClosedLoopRun._stack_perception``."""

    def __init__(self, inner: Perception) -> None:
        self.inner = inner

    def evaluate(self, predicate: str, ctx: TaskContext) -> PredicateValue | None:
        return self.inner.evaluate(predicate, ctx)

    def estimate_pose_vision(self, frame: RGBDFrame, ctx: TaskContext) -> PoseEstimate:
        return self.inner.estimate_pose_vision(frame, ctx)

    def estimate_pose_force(self, probe: object, ctx: TaskContext) -> PoseEstimate:
        return self.inner.estimate_pose_force(probe, ctx)

    @property
    def unwrapped(self) -> Perception:
        """The perception at the bottom of the stack (the one that runs the models)."""
        inner = self.inner
        while isinstance(inner, PerceptionWrapper):
            inner = inner.inner
        return inner
