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

    @property
    def failed_action(self) -> bool:
        """True when this step ran its primitive and it failed to achieve its expected effects
        (an effect mismatch, or a primitive that could not complete): a "failed action" of the
        paper (§III-D), whose preconditions the backward flow suspects. A step whose perceived
        preconditions did not hold never ran, so it is not a failed action."""
        return self.kind is StepKind.EXECUTED and self.failed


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
        """The first step that triggered a replan, whatever the cause."""
        return next((s for s in self.steps if s.failed), None)

    def first_failed_action(self) -> StepRecord | None:
        """The first executed step that failed to achieve its effects (``failed_action``)."""
        return next((s for s in self.steps if s.failed_action), None)


# --- JSON form (results on disk, reports) -------------------------------------------------------


def _pv_to_dict(v: PredicateValue) -> dict:
    d = {
        "name": v.name,
        "value": v.value,
        "p_true": v.p_true,
        "modality": str(v.modality),
        "input_ref": v.input_ref,
        "model_version": v.model_version,
    }
    if v.prior is not None:  # a fused value (values.PredicateValue): keep both of its parts
        d |= {"p_model": v.p_model, "prior": v.prior}
    return d


def _pv_from_dict(d: dict) -> PredicateValue:
    from nesytamp.values import Modality

    return PredicateValue(
        d["name"],
        d["value"],
        d["p_true"],
        Modality(d["modality"]),
        d["input_ref"],
        d["model_version"],
        d.get("p_model"),
        d.get("prior"),
    )


def _pose_to_dict(p: PoseEstimate | None) -> dict | None:
    if p is None:
        return None
    return {
        "pose": list(p.pose),
        "modality": str(p.modality),
        "model_version": p.model_version,
        "input_ref": p.input_ref,
    }


def _pose_from_dict(d: dict | None) -> PoseEstimate | None:
    from nesytamp.values import Modality

    if d is None:
        return None
    return PoseEstimate(
        tuple(d["pose"]), Modality(d["modality"]), d["model_version"], d["input_ref"]
    )


def _state_to_dict(s: SymbolicState) -> dict:
    return {"truth": dict(s.truth), "values": {k: _pv_to_dict(v) for k, v in s.values.items()}}


def _state_from_dict(d: dict) -> SymbolicState:
    return SymbolicState(d["truth"], {k: _pv_from_dict(v) for k, v in d["values"].items()})


def _outcome_to_dict(o: PrimitiveOutcome | None) -> dict | None:
    if o is None:
        return None
    return {
        "status": str(o.status),
        "message": o.message,
        "pose_estimate": _pose_to_dict(o.pose_estimate),
        "input_refs": list(o.input_refs),
        "sim_seconds": o.sim_seconds,
        "tcp_after": None if o.tcp_after is None else list(vars(o.tcp_after).values()),
        # Written only when there are several, so the paper's traces stay as they were.
        **({"estimates": [_pose_to_dict(e) for e in o.estimates]} if o.estimates else {}),
    }


def _outcome_from_dict(d: dict | None) -> PrimitiveOutcome | None:
    from nesytamp.execution.backend import TcpPose
    from nesytamp.execution.primitive import OutcomeStatus

    if d is None:
        return None
    return PrimitiveOutcome(
        OutcomeStatus(d["status"]),
        d["message"],
        _pose_from_dict(d["pose_estimate"]),
        tuple(d["input_refs"]),
        d["sim_seconds"],
        None if d["tcp_after"] is None else TcpPose(*d["tcp_after"]),
        tuple(_pose_from_dict(e) for e in d.get("estimates", ())),
    )


def trace_to_dict(trace: Trace) -> dict:
    """A JSON-ready dict holding everything in the trace (``trace_from_dict`` inverts it)."""
    steps = []
    for s in trace.steps:
        check = s.effect_check
        steps.append(
            {
                "index": s.index,
                "primitive": s.primitive,
                "kind": str(s.kind),
                "state_before": _state_to_dict(s.state_before),
                "preconditions": {k: _pv_to_dict(v) for k, v in s.preconditions.items()},
                "plan": list(s.plan),
                "plan_index": s.plan_index,
                "replans_before": s.replans_before,
                "outcome": _outcome_to_dict(s.outcome),
                "effect_check": None
                if check is None
                else {
                    "expected": check.expected,
                    "observed": {k: _pv_to_dict(v) for k, v in check.observed.items()},
                    "ok": check.ok,
                },
                "pose_estimate": _pose_to_dict(s.pose_estimate),
                "failed_preconditions": list(s.failed_preconditions),
            }
        )
    return {
        "task_id": trace.task_id,
        "screw_id": trace.screw_id,
        "status": str(trace.status),
        "replans": trace.replans,
        "plans": [list(p) for p in trace.plans],
        "message": trace.message,
        "final_pose": _pose_to_dict(trace.final_pose),
        "meta": dict(trace.meta),
        "steps": steps,
    }


def trace_from_dict(d: dict) -> Trace:
    steps = []
    for s in d["steps"]:
        check = s["effect_check"]
        steps.append(
            StepRecord(
                index=s["index"],
                primitive=s["primitive"],
                kind=StepKind(s["kind"]),
                state_before=_state_from_dict(s["state_before"]),
                preconditions={k: _pv_from_dict(v) for k, v in s["preconditions"].items()},
                plan=tuple(s["plan"]),
                plan_index=s["plan_index"],
                replans_before=s["replans_before"],
                outcome=_outcome_from_dict(s["outcome"]),
                effect_check=None
                if check is None
                else EffectCheck(
                    check["expected"],
                    {k: _pv_from_dict(v) for k, v in check["observed"].items()},
                    check["ok"],
                ),
                pose_estimate=_pose_from_dict(s["pose_estimate"]),
                failed_preconditions=tuple(s["failed_preconditions"]),
            )
        )
    return Trace(
        task_id=d["task_id"],
        screw_id=d["screw_id"],
        steps=tuple(steps),
        status=TaskStatus(d["status"]),
        replans=d["replans"],
        plans=tuple(tuple(p) for p in d["plans"]),
        message=d["message"],
        final_pose=_pose_from_dict(d["final_pose"]),
        meta=dict(d["meta"]),
    )
