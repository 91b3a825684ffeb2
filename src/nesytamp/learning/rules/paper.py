"""Rule set ``"paper"``: exactly the rules of He et al. (§III-D and §IV-B, "Perception Mismatch
and Backward Correction"), as reusable functions (the project's rule sets call them as
fallbacks) and as the registered rule set.

Only a task that succeeded after n > 0 replans is used; a failed task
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

"""

from __future__ import annotations

from typing import Any

from nesytamp.domain import Domain
from nesytamp.learning.backward import (
    Corrections,
    RuleDecision,
    RuleSet,
    Verdict,
    register_rule_set,
)
from nesytamp.learning.evidence import POSE_PRODUCERS, neural_candidates
from nesytamp.learning.samples import Sample, pose_model
from nesytamp.trace import StepKind, StepRecord, TaskStatus, Trace
from nesytamp.values import Modality, PoseEstimate, PredicateValue

CROSS_MODAL = "paper.cross_modal"
FLIP_LOWEST = "paper.flip_lowest_confidence"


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
def _paper(domain: Domain, config: Any) -> RuleSet:
    return PaperRules(domain)


__all__ = [
    "CROSS_MODAL",
    "FLIP_LOWEST",
    "PaperRules",
    "admits_paper",
    "cross_modal",
    "flip_lowest_confidence",
    "flip_sample",
]
