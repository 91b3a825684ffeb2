"""The forward working flow (paper §III-C): plan, check, execute, verify, replan.

One task removes one screw. The flow owns the task loop; everything else hangs off it:

    S0 ──► plan ──► for each primitive in the plan:
                      check its preconditions (neural ones perceived now)
                        └─ not holding → S0' := perceived state ─────────────┐
                      execute it on the robot                                │
                      verify its verified effects (after Insert: socketed,   │
                      by force — the cross-validation)                       │
                        └─ mismatch → abnormal-state handler builds S0' ─────┤
                                                                             ▼
                                                         n += 1; n = n_th → task failed
                                                         else replan from S0'

The belief is the flow's symbolic state: it starts at S0 and advances by each executed
primitive's PDDL effects, overwritten by whatever was perceived. A task succeeds when its plan
runs to the end and the goal holds in the belief (every verified effect having been confirmed),
with n < n_th replans. A value perceived stands until the next motion (the next primitive
executed); so does the retraction of a failed primitive's neural preconditions after a mismatch.
A task that reaches n_th replans fails and is recorded with n = n_th, as
the paper counts it. A primitive reporting a fault stops the task at once (status FAULTED), and
so does a sensor that gives no valid data while perception reads it for a check (a
``SensorFault``: no camera frame, no F/T reading); the trace's message names the cause.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Protocol

from nesytamp.domain.model import Domain
from nesytamp.errors import NesytampError
from nesytamp.execution.backend import SensorFault
from nesytamp.execution.context import TaskContext, TaskSpec
from nesytamp.execution.primitive import OutcomeStatus, Primitive
from nesytamp.planning.result import Planner, PlanResult
from nesytamp.trace import EffectCheck, StepKind, StepRecord, TaskStatus, Trace
from nesytamp.values import PredicateValue, SymbolicState
from nesytamp.verification.abnormal import recover
from nesytamp.verification.checks import check_effects, check_preconditions


class FlowError(NesytampError, RuntimeError):
    """The flow cannot start: the domain and the registered primitives disagree."""


@dataclass(frozen=True)
class FlowConfig:
    """``n_th``: the replanning threshold (paper: 10); a task with n = n_th replans fails.
    ``max_steps`` bounds the steps of one task as a guard against a primitive that reports
    success without changing anything (it is never reached with n_th = 10 and this domain)."""

    n_th: int = 10
    max_steps: int = 200

    def __post_init__(self) -> None:
        if self.n_th < 1:
            raise ValueError(f"n_th must be >= 1, got {self.n_th}")
        if self.max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {self.max_steps}")


class FlowHook(Protocol):
    """Observers of the loop (trace recording, metrics, progress, learning hang off these).

    ``after_preconditions`` runs right after a precondition check, before the primitive moves
    anything (what was perceived still describes the world); ``after_step`` after the step's
    effect check; ``after_task`` once the trace is complete. Hooks observe; they do not steer.
    """

    def after_preconditions(
        self, primitive: str, values: Mapping[str, PredicateValue], ctx: TaskContext
    ) -> None: ...

    def after_step(self, record: StepRecord, ctx: TaskContext) -> None: ...

    def after_task(self, trace: Trace, ctx: TaskContext) -> None: ...


def initial_state(domain: Domain, task: TaskSpec) -> SymbolicState:
    """The paper's S0: the coarse pose is known (from the pack layout), the tool is away from
    the screw, the last alignment counts as force (¬pattern), so vision is tried first."""
    return domain.state({"have_coarse_pose": task.coarse_pose is not None})


class ForwardFlow:
    """Runs tasks through plan → check → execute → verify → replan.

    ``primitives`` maps every PDDL action name to its motion program; a missing or extra
    name is a ``FlowError`` at construction, listing what exists.
    """

    def __init__(
        self,
        domain: Domain,
        planner: Planner,
        primitives: Mapping[str, Primitive],
        config: FlowConfig | None = None,
        hooks: Sequence[FlowHook] = (),
    ) -> None:
        missing = sorted(set(domain.actions) - set(primitives))
        extra = sorted(set(primitives) - set(domain.actions))
        if missing or extra:
            raise FlowError(
                f"primitives do not match the domain {domain.name!r}: missing {missing}, "
                f"unknown {extra}; the domain's actions are {sorted(domain.actions)}"
            )
        self.domain = domain
        self.planner = planner
        self.primitives = dict(primitives)
        self.config = config or FlowConfig()
        self.hooks = tuple(hooks)

    def run(self, ctx: TaskContext, start: SymbolicState | None = None) -> Trace:
        """Run one task to success, failure (n = n_th or no plan) or fault."""
        domain, n_th = self.domain, self.config.n_th
        belief = start if start is not None else initial_state(domain, ctx.task)
        steps: list[StepRecord] = []
        executed: list[str] = []
        plans: list[tuple[str, ...]] = []
        fresh: dict[str, PredicateValue] = {}  # perceived since the last motion
        final_pose = None
        replans = 0

        def finish(status: TaskStatus, message: str) -> Trace:
            trace = Trace(
                task_id=ctx.task.task_id,
                screw_id=ctx.task.screw_id,
                steps=tuple(steps),
                status=status,
                replans=n_th if status is TaskStatus.FAILED else replans,
                plans=tuple(plans),
                message=message,
                final_pose=final_pose if status is TaskStatus.SUCCESS else None,
            )
            for hook in self.hooks:
                hook.after_task(trace, ctx)
            return trace

        plan = self.planner.plan(belief, domain.goal)
        if not plan.solved:
            return finish(TaskStatus.FAILED, f"no plan from S0 ({plan.status}): {plan.message}")
        plans.append(plan.steps)
        cursor = 0

        while True:
            if len(steps) >= self.config.max_steps:
                return finish(TaskStatus.FAILED, f"step limit {self.config.max_steps} reached")
            if cursor == len(plan.steps):
                unmet = [p for p, v in domain.goal.items() if belief[p] != v]
                if not unmet:
                    return finish(TaskStatus.SUCCESS, f"goal reached with n={replans}")
                # The plan ran out without the goal (cannot happen with verified goal atoms,
                # but a domain without them could): treat it as a mismatch.
                observed, suspects = {}, ()
                mismatch_reason = f"plan ended with goal atoms unmet: {unmet}"
            else:
                name = plan.steps[cursor]
                try:
                    pre = check_preconditions(domain, name, belief, ctx.perception, ctx, fresh)
                except SensorFault as exc:
                    return finish(
                        TaskStatus.FAULTED,
                        f"{name}: preconditions not perceived: sensor fault ({exc.sensor}): {exc}",
                    )
                for hook in self.hooks:
                    hook.after_preconditions(name, pre.values, ctx)
                base = dict(
                    index=len(steps),
                    primitive=name,
                    state_before=belief,
                    preconditions=pre.values,
                    plan=plan.steps,
                    plan_index=cursor,
                    replans_before=replans,
                    pose_estimate=ctx.pose_estimate,
                )
                if not pre.ok:
                    record = StepRecord(
                        kind=StepKind.PRECONDITION_FAILED, failed_preconditions=pre.failed, **base
                    )
                    self._record(steps, record, ctx)
                    observed = {n: v for n, v in pre.values.items() if domain.is_neural(n)}
                    suspects = ()
                    mismatch_reason = f"{name}: preconditions {list(pre.failed)} do not hold"
                else:
                    outcome = self.primitives[name].execute(ctx)
                    fresh = {}
                    if outcome.status is OutcomeStatus.FAULT:
                        record = StepRecord(kind=StepKind.EXECUTED, outcome=outcome, **base)
                        self._record(steps, record, ctx)
                        return finish(TaskStatus.FAULTED, f"{name}: {outcome.message}")
                    executed.append(name)
                    ctx.executed.append(name)
                    expected = belief.with_values(domain.actions[name].apply(belief))
                    if outcome.status is OutcomeStatus.DONE:
                        try:
                            check = check_effects(domain, name, expected, ctx.perception, ctx)
                        except SensorFault as exc:
                            record = StepRecord(kind=StepKind.EXECUTED, outcome=outcome, **base)
                            self._record(steps, record, ctx)
                            return finish(
                                TaskStatus.FAULTED,
                                f"{name}: effects not perceived: sensor fault ({exc.sensor}): "
                                f"{exc}",
                            )
                    else:  # FAILED: the motion could not complete; no effect can be assumed
                        check = EffectCheck(expected={}, observed={}, ok=False)
                    record = StepRecord(
                        kind=StepKind.EXECUTED,
                        outcome=outcome,
                        effect_check=check,
                        **{**base, "pose_estimate": outcome.pose_estimate or ctx.pose_estimate},
                    )
                    self._record(steps, record, ctx)
                    if check.ok:
                        belief = expected.with_values(check.observed)
                        fresh = dict(check.observed)
                        if check.observed:
                            # The pose the tool was aligned to when a verified step succeeded
                            # (Insert: force confirmed the socket is on the screw).
                            final_pose = ctx.pose_estimate
                        cursor += 1
                        continue
                    belief = expected if outcome.status is OutcomeStatus.DONE else belief
                    observed = dict(check.observed)
                    action = domain.actions[name]
                    suspects = tuple(a for a in sorted(action.pre_true) if domain.is_neural(a))
                    mismatch_reason = (
                        f"{name}: expected {check.expected}, observed "
                        f"{ {n: v.value for n, v in check.observed.items()} }"
                        if outcome.status is OutcomeStatus.DONE
                        else f"{name} failed: {outcome.message}"
                    )

            # A mismatch: count the replan, stop at n_th, else build S0' and replan.
            replans += 1
            if replans >= n_th:
                return finish(
                    TaskStatus.FAILED, f"n_th={n_th} replans reached; last: {mismatch_reason}"
                )
            recovery = recover(domain, self.planner, belief, observed, executed, suspects)
            if recovery.state is None:
                return finish(
                    TaskStatus.FAILED,
                    f"no S0' has a plan after {mismatch_reason} ({recovery.plan.status})",
                )
            belief = recovery.state
            # Nothing has moved since the observation: its values stand until the next motion,
            # except where the handler chose to distrust it (the retracted value stands then).
            fresh = {
                a: PredicateValue.symbolic(a, belief[a]) if a in recovery.overridden else v
                for a, v in observed.items()
            }
            # The failed primitive's neural preconditions, retracted because its outcome
            # contradicted them: nothing has re-aligned the tool since, so the retraction stands
            # until the next motion too. Asking the modality that erred again, from where it
            # erred, would only repeat the error (the paper's S0' goes on to Mate_force).
            fresh.update(
                {
                    a: PredicateValue.symbolic(a, False)
                    for a in suspects
                    if a not in observed and not belief[a]
                }
            )
            plan = recovery.plan
            plans.append(plan.steps)
            cursor = 0

    def _record(self, steps: list[StepRecord], record: StepRecord, ctx: TaskContext) -> None:
        steps.append(record)
        for hook in self.hooks:
            hook.after_step(record, ctx)


def describe_plan(plan: PlanResult) -> str:
    """``Move → Mate_vision → Insert → Disassemble`` (or the status when unsolved)."""
    return " → ".join(plan.steps) if plan.solved else f"<{plan.status}>"
