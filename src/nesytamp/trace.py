"""What the forward flow records about a task: the input of the backward learning flow."""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

from nesytamp.execution.primitive import PrimitiveOutcome
from nesytamp.values import PoseEstimate, PredicateValue, SymbolicState


class StepKind(enum.StrEnum):
    EXECUTED = "executed"  # preconditions held; the primitive ran; effects were checked
    PRECONDITION_FAILED = "precondition_failed"  # perceived preconditions did not hold: not run


class TaskStatus(enum.StrEnum):
    SUCCESS = "success"  # goal verified with n < n_th replans
    FAILED = "failed"  # n reached n_th (or no plan exists from the perceived state)
    FAULTED = "faulted"  # a sensor/simulator fault stopped the task in a safe state


@dataclass(frozen=True)
class EffectCheck:
    """Verification of a primitive's expected effects.

    ``observed`` holds the re-perceived values of the verified effects (after Insert: socketed,
    judged by force: the cross-validation); ``ok`` is True iff every one matched the expectation.
    """

    expected: dict[str, bool]
    observed: dict[str, PredicateValue]
    ok: bool

    @property
    def mismatched(self) -> tuple[str, ...]:
        return tuple(n for n, v in self.observed.items() if v.value != self.expected[n])


@dataclass(frozen=True)
class StepRecord:
    """One step of the forward flow.

    ``state_before`` is the flow's belief before the step; ``preconditions`` the values used to
    decide whether to run it (neural ones perceived now, with confidences and sensor refs);
    ``pose_estimate`` the screw pose the tool was aligned to when the step ran (or produced by
    it, for Mate_*); ``plan`` the plan this step belonged to and ``plan_index`` its position.
    """

    index: int
    primitive: str
    kind: StepKind
    state_before: SymbolicState
    preconditions: dict[str, PredicateValue]
    plan: tuple[str, ...]
    plan_index: int
    replans_before: int
    outcome: PrimitiveOutcome | None = None
    effect_check: EffectCheck | None = None
    pose_estimate: PoseEstimate | None = None
    failed_preconditions: tuple[str, ...] = ()

    @property
    def failed(self) -> bool:
        """True when this step triggered a replan (precondition or effect mismatch, or a
        primitive that could not complete)."""
        if self.kind is StepKind.PRECONDITION_FAILED:
            return True
        if self.outcome is not None and self.outcome.status != "done":
            return True
        return self.effect_check is not None and not self.effect_check.ok


@dataclass(frozen=True)
class Trace:
    """All steps of one task, in order, and how it ended. ``replans`` is the paper's n."""

    task_id: str
    screw_id: str
    steps: tuple[StepRecord, ...]
    status: TaskStatus
    replans: int
    plans: tuple[tuple[str, ...], ...]
    message: str = ""
    final_pose: PoseEstimate | None = None
    meta: dict[str, object] = field(default_factory=dict)

    @property
    def success(self) -> bool:
        return self.status is TaskStatus.SUCCESS

    def first_failed_step(self) -> StepRecord | None:
        return next((s for s in self.steps if s.failed), None)
