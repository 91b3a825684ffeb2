"""The backward learning flow: a finished task's ``Trace`` → corrected training ``Sample``s.

The flow runs after every task. What it may use is what the robot itself sensed and did (the
trace); the twin's oracles are never read here. Which corrections are drawn is decided by a
*rule set*, chosen by name, so improved rule sets slot in beside the paper's and are compared in
the same run:

- ``"paper"`` — exactly the rules of He et al. (§III-D and §IV-B, "Perception Mismatch and
  Backward Correction"). Only a task that succeeded after n > 0 replans is used; a failed task
  (n = n_th), a faulted one, and one without replans add nothing.

  (a) ``paper.cross_modal``: the pose that finally succeeded (``Trace.final_pose``, the estimate
      the successful Insert was aligned to) is taken as ground truth for every earlier pose
      estimate of the *other* modality, i.e. each estimate produced by an executed
      ``Mate_vision`` / ``Mate_force`` step (its ``outcome.pose_estimate``) whose modality
      differs from the final pose's. Each gives
      ``Sample(model=<that modality's pose model>, input_ref=<its input>, label=<final pose>)``.
      Earlier estimates of the final pose's own modality are not corrected: the paper corrects
      "the other modality" only.
  (b) ``paper.flip_lowest_confidence``: the first failed action is taken — the first executed
      step that failed to achieve its expected effects (an effect mismatch after the primitive,
      e.g. Insert without ``socketed``, or a primitive that could not complete). The paper
      backtracks "when an action fails to achieve its expected effects" (§III-D); a step whose
      perceived preconditions did not hold never ran, so it is not a failed action (its failing
      precondition is itself the perception under suspicion, and flipping another one of its
      preconditions was wrong 61 times in 92 in a paper-mode run of 215 tasks, seed 0, before
      this reading). Among its *neural* preconditions (non-neural ones are assumed reliable,
      as the paper does) the one with the lowest confidence c = max(p0, p1) is assumed
      misjudged and its prediction flipped: label = 1 - argmax(p0, p1). One sample; the
      traceback stops there (later failed actions are not looked at). Ties in c go to the
      first precondition in the order the trace recorded them. A neural precondition whose
      value has no stored input (it was not perceived at that step) cannot be relabelled and
      is not a candidate.

Extension point: a rule set is any object with a ``name`` and ``process(trace) -> Corrections``
(the ``RuleSet`` protocol), built by a factory ``(domain, **options) -> RuleSet`` registered
under its name with ``register_rule_set``. ``process`` is called for *every* finished trace, so
a rule set that learns from all tasks (e.g. per-primitive success rates) sees the failed ones
too; it alone decides which traces yield samples. Each rule reports a ``RuleDecision`` — what it
decided and why — so reports can count labels per rule and labels a rule withheld.
"""

from __future__ import annotations

import enum
import importlib
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

from nesytamp.domain import Domain
from nesytamp.errors import UnknownNameError
from nesytamp.learning.samples import Sample, check_label, model_kinds, pose_model
from nesytamp.trace import StepKind, StepRecord, TaskStatus, Trace
from nesytamp.values import Modality, PoseEstimate, PredicateValue


class Verdict(enum.StrEnum):
    """What one rule decided for one trace."""

    LABELLED = "labelled"  # it produced samples
    WITHHELD = "withheld"  # it could have labelled but chose not to (e.g. too uncertain)
    NOT_APPLICABLE = "not_applicable"  # its conditions did not hold (task failed, n = 0, ...)


@dataclass(frozen=True)
class RuleDecision:
    """One rule's decision on one trace: the verdict, why, the step it looked at (if any), how
    many samples it produced, and rule-specific ``details`` (e.g. the confidences compared)."""

    rule: str
    verdict: Verdict
    reason: str
    step_index: int | None = None
    n_samples: int = 0
    details: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if (self.verdict is Verdict.LABELLED) != (self.n_samples > 0):
            raise ValueError(
                f"rule {self.rule}: verdict {self.verdict} with {self.n_samples} samples"
            )


@dataclass(frozen=True)
class Corrections:
    """The backward flow's result for one trace: the samples and every rule's decision."""

    task_id: str
    rule_set: str
    samples: tuple[Sample, ...]
    decisions: tuple[RuleDecision, ...]

    def by_model(self) -> dict[str, list[Sample]]:
        out: dict[str, list[Sample]] = {}
        for s in self.samples:
            out.setdefault(s.model, []).append(s)
        return out

    def count(self, verdict: Verdict, rule: str | None = None) -> int:
        """How many decisions (of ``rule``, or of all rules) had ``verdict``."""
        return sum(
            1 for d in self.decisions if d.verdict is verdict and (rule is None or d.rule == rule)
        )


class RuleSet(Protocol):
    """A named set of correction rules. ``process`` sees every finished trace."""

    name: str

    def process(self, trace: Trace) -> Corrections: ...


RuleSetFactory = Callable[..., RuleSet]
"""``factory(domain, **options) -> RuleSet``."""

RULE_SETS: dict[str, RuleSetFactory] = {}
"""Registered rule sets by name (``"paper"`` and whatever ``register_rule_set`` adds)."""

BUILTIN_RULE_MODULES = (
    "nesytamp.learning.rules_geometric",
    "nesytamp.learning.rules_probabilistic",
    "nesytamp.learning.rules_improved",
)
"""The project's own improved rule sets (issue 7), registered when first needed: they import
this module, so it cannot import them while it loads."""


def load_builtin_rule_sets() -> None:
    """Import ``BUILTIN_RULE_MODULES`` so their rule sets are in ``RULE_SETS``."""
    for module in BUILTIN_RULE_MODULES:
        importlib.import_module(module)


def register_rule_set(name: str) -> Callable[[RuleSetFactory], RuleSetFactory]:
    """Decorator registering a rule-set factory under ``name`` (a duplicate name is an error)."""

    def deco(factory: RuleSetFactory) -> RuleSetFactory:
        if name in RULE_SETS:
            raise ValueError(f"rule set {name!r} is already registered")
        RULE_SETS[name] = factory
        return factory

    return deco


class BackwardFlow:
    """Runs the chosen rule set on finished traces and checks what it returns.

    ``rules`` names a registered rule set; ``options`` go to its factory. Every sample is
    checked against the models the domain defines (a pose model or a neural predicate's
    classifier, with a label of the right kind) and must carry the trace's task id.
    """

    def __init__(self, domain: Domain, rules: str = "paper", **options: Any) -> None:
        if rules not in RULE_SETS:
            load_builtin_rule_sets()
        if rules not in RULE_SETS:
            raise UnknownNameError("rule set", rules, sorted(RULE_SETS))
        self.domain = domain
        self.models = model_kinds(domain.neural())
        self.rule_set: RuleSet = RULE_SETS[rules](domain, **options)

    @property
    def name(self) -> str:
        return self.rule_set.name

    def process(self, trace: Trace) -> Corrections:
        result = self.rule_set.process(trace)
        if result.task_id != trace.task_id:
            raise ValueError(
                f"rule set {self.name}: result for {result.task_id!r}, not {trace.task_id!r}"
            )
        for s in result.samples:
            kind = self.models.get(s.model)
            if kind is None:
                raise ValueError(
                    f"rule set {self.name}: sample for unknown model {s.model!r}; "
                    f"known: {sorted(self.models)}"
                )
            problem = check_label(kind, s.label)
            if problem is not None:
                raise ValueError(f"rule set {self.name}: sample for {s.model}: {problem}")
            if s.task_id != trace.task_id:
                raise ValueError(f"rule set {self.name}: sample of task {s.task_id!r} in trace")
        return result


# ---------------------------------------------------------------------------------------------
# The paper's rules, as reusable functions (improved rule sets may call them as fallbacks).

CROSS_MODAL = "paper.cross_modal"
FLIP_LOWEST = "paper.flip_lowest_confidence"
POSE_PRODUCERS = ("Mate_vision", "Mate_force")
"""Primitives that produce their ``pose_estimate`` (the others record the pose they aligned to)."""


def admits_paper(trace: Trace) -> str | None:
    """Why the paper's flow does not use ``trace``, or ``None`` if it does (success, n > 0)."""
    if trace.status is TaskStatus.FAILED:
        return f"task failed (n = {trace.replans}): failed tasks add nothing"
    if trace.status is not TaskStatus.SUCCESS:
        return f"task ended {trace.status}: only successful tasks are used"
    if trace.replans <= 0:
        return "task succeeded without replans: nothing was misjudged"
    return None


def cross_modal(trace: Trace, rule: str = CROSS_MODAL) -> tuple[RuleDecision, list[Sample]]:
    """Rule (a): the final pose labels the other modality's earlier estimates."""
    final: PoseEstimate | None = trace.final_pose
    if final is None:
        return RuleDecision(rule, Verdict.NOT_APPLICABLE, "trace has no final pose"), []
    if final.modality not in (Modality.VISION, Modality.FORCE):
        reason = f"final pose came from {final.modality}, not from a sensing modality"
        return RuleDecision(rule, Verdict.NOT_APPLICABLE, reason), []
    samples: list[Sample] = []
    seen: set[str] = set()
    no_input: list[int] = []
    for step in trace.steps:
        if step.primitive not in POSE_PRODUCERS or step.kind is not StepKind.EXECUTED:
            continue
        # What the Mate primitive itself estimated (``StepRecord.pose_estimate`` falls back to
        # the pose the tool was already aligned to when the primitive produced none); every
        # look of a refined Mate_vision.
        if step.outcome is None:
            continue
        for est in step.outcome.all_estimates():
            if est.modality is final.modality or est.modality not in (
                Modality.VISION,
                Modality.FORCE,
            ):
                continue
            if est.input_ref is None:
                no_input.append(step.index)
                continue
            if est.input_ref in seen:
                continue
            seen.add(est.input_ref)
            samples.append(
                Sample(
                    model=pose_model(est.modality),
                    input_ref=est.input_ref,
                    label=final.pose,
                    source_rule=rule,
                    task_id=trace.task_id,
                    model_version=est.model_version,
                    meta={
                        "step_index": step.index,
                        "estimate": list(est.pose),
                        "label_modality": str(final.modality),
                        "label_model_version": final.model_version,
                    },
                )
            )
    details = {"final_modality": str(final.modality), "estimates_without_input": no_input}
    if not samples:
        reason = f"no earlier {'force' if final.modality is Modality.VISION else 'vision'} "
        reason += "estimate with a stored input"
        return RuleDecision(rule, Verdict.NOT_APPLICABLE, reason, details=details), []
    reason = f"{final.modality} pose succeeded: labels {len(samples)} earlier estimate(s)"
    decision = RuleDecision(
        rule, Verdict.LABELLED, reason, samples[0].meta["step_index"], len(samples), details
    )
    return decision, samples


def neural_candidates(step: StepRecord, domain: Domain) -> tuple[list[PredicateValue], list[str]]:
    """The step's neural preconditions (per the domain's action schema) that can be relabelled
    (perceived, with a stored input), in recorded order, and the names of those that cannot."""
    required = domain.action(step.primitive).preconditions
    neural = {name for name in required if domain.is_neural(name)}
    usable: list[PredicateValue] = []
    unusable = sorted(neural - set(step.preconditions))
    for name, pv in step.preconditions.items():
        if name not in neural:
            continue
        if pv.input_ref is None or pv.modality is Modality.SYMBOLIC:
            unusable.append(name)
        else:
            usable.append(pv)
    return usable, unusable


def flip_sample(trace: Trace, step: StepRecord, pick: PredicateValue, rule: str) -> Sample:
    """The flipped label of precondition ``pick`` of ``step``: its stored input, labelled with
    the opposite of the value it was perceived as, for the model version that perceived it."""
    assert pick.input_ref is not None  # callers pick among neural_candidates
    return Sample(
        model=pick.name,
        input_ref=pick.input_ref,
        label=(0.0 if pick.value else 1.0,),
        source_rule=rule,
        task_id=trace.task_id,
        model_version=pick.model_version,
        meta={
            "step_index": step.index,
            "primitive": step.primitive,
            "p_true": pick.p_true,
            "confidence": pick.confidence,
        },
    )


def flip_lowest_confidence(
    trace: Trace, domain: Domain, rule: str = FLIP_LOWEST
) -> tuple[RuleDecision, list[Sample]]:
    """Rule (b): flip the least confident neural precondition of the first failed action."""
    step = trace.first_failed_action()
    if step is None:
        reason = "no executed action failed to achieve its effects"
        return RuleDecision(rule, Verdict.NOT_APPLICABLE, reason), []
    usable, unusable = neural_candidates(step, domain)
    details: dict[str, Any] = {
        "primitive": step.primitive,
        "kind": str(step.kind),
        "confidences": {pv.name: pv.confidence for pv in usable},
        "not_perceived": unusable,
    }
    if step.kind is StepKind.EXECUTED and step.effect_check is not None:
        details["mismatched_effects"] = list(step.effect_check.mismatched)
    if not usable:
        reason = f"first failed action {step.primitive} has no perceived neural precondition"
        return RuleDecision(rule, Verdict.NOT_APPLICABLE, reason, step.index, details=details), []
    pick = min(usable, key=lambda pv: pv.confidence)  # min keeps the first of equal ones
    sample = flip_sample(trace, step, pick, rule)
    flipped = sample.label[0]
    reason = (
        f"first failed action {step.primitive} (#{step.index}): "
        f"{pick.name} had the lowest confidence {pick.confidence:.3f}; flipped to {int(flipped)}"
    )
    return RuleDecision(rule, Verdict.LABELLED, reason, step.index, 1, details), [sample]


class PaperRules:
    """The paper's rule set (see the module docstring)."""

    name = "paper"

    def __init__(self, domain: Domain) -> None:
        self.domain = domain

    def process(self, trace: Trace) -> Corrections:
        refusal = admits_paper(trace)
        if refusal is not None:
            decisions = tuple(
                RuleDecision(r, Verdict.NOT_APPLICABLE, refusal) for r in (CROSS_MODAL, FLIP_LOWEST)
            )
            return Corrections(trace.task_id, self.name, (), decisions)
        d_a, s_a = cross_modal(trace)
        d_b, s_b = flip_lowest_confidence(trace, self.domain)
        return Corrections(trace.task_id, self.name, (*s_a, *s_b), (d_a, d_b))


@register_rule_set("paper")
def _paper(domain: Domain, **options: Any) -> RuleSet:
    if options:
        raise TypeError(f"rule set 'paper' takes no options, got {sorted(options)}")
    return PaperRules(domain)


__all__ = [
    "CROSS_MODAL",
    "FLIP_LOWEST",
    "RULE_SETS",
    "BackwardFlow",
    "Corrections",
    "PaperRules",
    "RuleDecision",
    "RuleSet",
    "Verdict",
    "admits_paper",
    "cross_modal",
    "flip_lowest_confidence",
    "register_rule_set",
]
