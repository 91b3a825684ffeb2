"""Primitives: motion programs bound to PDDL action names, and the context they run in."""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from nesytamp.execution.backend import RobotBackend, TcpPose
from nesytamp.values import PoseEstimate

if TYPE_CHECKING:
    from nesytamp.perception.interface import Perception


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


class OutcomeStatus(enum.StrEnum):
    DONE = "done"  # the motion program ran to its end (its effects are still to be verified)
    FAILED = "failed"  # it could not complete (e.g. a motion stopped on a limit)
    FAULT = "fault"  # sensor or simulator fault: the task must stop in a safe state


@dataclass(frozen=True)
class PrimitiveOutcome:
    status: OutcomeStatus
    message: str = ""
    pose_estimate: PoseEstimate | None = None  # the pose estimate this primitive produced/used
    input_refs: tuple[str, ...] = ()  # stored sensor samples it recorded
    sim_seconds: float = 0.0  # robot-clock time it took
    tcp_after: TcpPose | None = None
    # Every pose estimate the primitive made, in order, when it made more than one (a refined
    # Mate_vision); the last is ``pose_estimate``. Empty: ``pose_estimate`` is the only one.
    estimates: tuple[PoseEstimate, ...] = ()

    def all_estimates(self) -> tuple[PoseEstimate, ...]:
        """Every estimate the primitive made, in order (``estimates``, or ``pose_estimate``
        alone)."""
        if self.estimates:
            return self.estimates
        return () if self.pose_estimate is None else (self.pose_estimate,)


class Primitive(Protocol):
    """A motion program named after a PDDL action. ``execute`` never plans and never checks
    preconditions: the forward flow does that before calling it."""

    name: str

    def execute(self, ctx: TaskContext) -> PrimitiveOutcome: ...


PrimitiveFactory = Callable[..., Primitive]
