"""The context one task runs in: the task, the blackboard primitives and perception share, and
the interface through which the forward flow and the primitives perceive.

The context and the perception interface refer to each other (the context carries a
``Perception``; perceiving reads the context), so they are defined together here, below both
the primitives and the perception that implements the interface.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Protocol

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
class TaskContext:
    """Mutable per-task blackboard shared by primitives and perception during one task.

    ``pose_estimate`` is the screw pose the tool is currently aligned to (set by Move from the
    coarse pose, then by Mate_vision / Mate_force). ``logs`` keeps the last sensor records each
    primitive left behind (e.g. the Insert F/T trace that the socketed classifier reads), keyed
    by primitive name. ``executed`` lists the primitives the flow has executed in this task, in
    order (the last one is the motion that put the tool where it is). The oracles of a
    simulator are never reachable from here.
    """

    task: TaskSpec
    backend: RobotBackend
    perception: Perception
    rng: np.random.Generator
    pose_estimate: PoseEstimate | None = None
    logs: dict[str, Any] = field(default_factory=dict)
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
