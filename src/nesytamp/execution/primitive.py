"""Primitives: motion programs bound to PDDL action names, and what they report."""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from nesytamp.execution.backend import TcpPose
from nesytamp.execution.context import TaskContext
from nesytamp.values import PoseEstimate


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
