"""Rule set ``"improved"``: the project's improved mode, combining the three mechanisms that fix
the paper's named limitations, each where it applies.

For every finished trace, in this order:

1. **Admission** — labels come from a task that succeeded after n > 0 replans (as in the
   paper), and, from a task that failed (n = n_th), only the force-consensus labels of
   ``nesytamp.learning.rules.provisional`` (``provisional``, on by default: a disturbance that
   breaks a vision classifier outright otherwise deadlocks the loop, every task failing and
   none labelled); every trace, failed ones included, feeds the probabilistic model's statistics.
2. **Trust** (``improved.trust``, ``nesytamp.learning.evidence``) — the verified pose is the
   ground truth of everything below, so it must be trustworthy: when the task's force estimates
   contradict each other, or the final pose's own modality does, or both modalities disagree
   with each other and with the final pose (every modality disturbed at once), or the success
   is physically implausible (the final pose's height off the pack layout's, or the verifying
   Insert ending above the head: a ``socketed`` false positive), the rule set **abstains**:
   every rule is WITHHELD with the reasons, no sample is produced.
3. **Geometry where it decides** (``geometric.predicate``, ``nesytamp.learning.rules.geometric``)
   — at every failed step, each perceived vision precondition (``target_aim``, ``above_screw``)
   gets its truth from the TCP at capture and the verified axis, whenever the geometry is
   unambiguous. These truths also enter the probabilistic model as known values.
4. **Probabilistic blame elsewhere** (``probabilistic.blame``,
   ``nesytamp.learning.rules.probabilistic``) — every other perceived neural value of the failed
   steps (force preconditions such as ``socketed`` before Disassemble, a contradicting effect
   observation such as ``socketed`` after Insert, a vision value geometry left undecided) is
   labelled (flipped) only if its posterior of having been wrong, given the failure and what
   geometry established, exceeds ``threshold`` (0.9); otherwise WITHHELD with the posterior.
   There is no lowest-confidence flip.
5. **Pose correction only where explained** (``improved.pose``) — each pose estimate of the task
   other than the final one is labelled with the verified pose (x, y of the verified axis, z and
   θ of the final pose) unless its disagreement is not explained: an Insert aligned to it failed
   although it lies within the capture tolerance (plus the axis uncertainty) of the verified
   axis. Its pose error cannot explain that failure, so the failure lies elsewhere (the
   primitive, or the verification itself) and the estimate is WITHHELD.

Assumptions: the force classifier's confirmation of the final Insert is right unless the trust
check says otherwise; the socket's capture tolerance is known from CAD; TCPs at capture are
recorded (store meta or the trace). The statistics persist in the rule set's ``model``
(``BlameModel``: save/load as JSON).

Options: ``capture_tolerance_m`` (required), ``store`` (the run's ``SensorStore``), the geometry
options of ``"geometric"`` (``engaged_uncertainty_m``, ``height_uncertainty_m``,
``wear_bound_m``, ``steps``), ``trust`` (default on; False, or a mapping of ``TrustConfig``
fields), ``provisional`` (default on; False, or a mapping of ``ProvisionalConfig`` fields), and
the blame options of ``"probabilistic"`` (``threshold``, ``prior_strength``,
``primitive_prior``, ``bins``, ``effects``, ``label_failed_tasks``, ``state``).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

from nesytamp.domain import Domain
from nesytamp.domain.predicates import region_predicates
from nesytamp.learning.backward import (
    Corrections,
    RuleDecision,
    RuleSet,
    Verdict,
    register_rule_set,
)
from nesytamp.learning.evidence import (
    StoreReader,
    TrustConfig,
    assess,
    is_final,
    mate_estimates,
    planar,
    turned_after,
    verified_state_start,
)
from nesytamp.learning.rules.geometric import (
    GEOMETRY_OPTIONS,
    PREDICATE_RULE,
    GeometryConfig,
    VerifiedAxis,
    axis_pose,
    geometry_from_options,
    judge_trace,
    pose_sample,
    predicate_labels,
    trust_from_option,
    verified_axis,
    withheld_all,
)
from nesytamp.learning.rules.paper import admits_paper
from nesytamp.learning.rules.probabilistic import (
    BLAME_OPTIONS,
    BLAME_RULE,
    BlameModel,
    BlameOptions,
    Known,
    blame_labels,
    blame_model,
)
from nesytamp.learning.rules.provisional import ProvisionalConfig, provisional_labels
from nesytamp.learning.samples import Sample
from nesytamp.trace import StepKind, TaskStatus, Trace
from nesytamp.values import PoseEstimate

TRUST_RULE = "improved.trust"
POSE_RULE = "improved.pose"


def _same(a: PoseEstimate, b: PoseEstimate) -> bool:
    if a.input_ref is not None and b.input_ref is not None:
        return a.input_ref == b.input_ref
    return a.pose == b.pose


def explained_pose_labels(
    trace: Trace, axis: VerifiedAxis, tolerance_m: float, rule: str = POSE_RULE
) -> tuple[list[RuleDecision], list[Sample]]:
    """One decision per earlier estimate: labelled with the verified pose, or WITHHELD when a
    failed Insert aligned to it is not explained by its offset (see the module docstring)."""
    label = axis_pose(trace, axis)
    decisions: list[RuleDecision] = []
    samples: list[Sample] = []
    limit = tolerance_m + axis.lateral_uncertainty_m
    until = verified_state_start(trace)
    for step, est in mate_estimates(trace):
        if is_final(est, trace.final_pose):
            continue
        turn = turned_after(trace, step.index, until)
        if turn is not None:
            reason = (
                f"Disassemble #{turn} turned the screw after the estimate of #{step.index} was "
                "sensed: the screw may have moved since"
            )
            decisions.append(RuleDecision(rule, Verdict.WITHHELD, reason, step.index))
            continue
        offset = planar(est, label)
        failed_inserts = [
            s.index
            for s in trace.steps
            if s.primitive == "Insert"
            and s.kind is StepKind.EXECUTED
            and s.failed
            and s.pose_estimate is not None
            and _same(s.pose_estimate, est)
        ]
        details = {
            "step_index": step.index,
            "modality": str(est.modality),
            "offset_mm": round(offset * 1e3, 4),
            "limit_mm": round(limit * 1e3, 4),
            "failed_inserts": failed_inserts,
            "axis_source": axis.source,
        }
        if est.input_ref is None:
            reason = f"estimate of #{step.index} has no stored input"
            decisions.append(RuleDecision(rule, Verdict.NOT_APPLICABLE, reason, step.index))
            continue
        if failed_inserts and offset <= limit:
            reason = (
                f"Insert #{failed_inserts[0]} at the {est.modality} estimate of #{step.index} "
                f"failed although it lies {offset * 1e3:.2f} mm from the verified axis (<= "
                f"{limit * 1e3:.2f} mm): the failure is not explained by its pose error"
            )
            decisions.append(
                RuleDecision(rule, Verdict.WITHHELD, reason, step.index, details=details)
            )
            continue
        samples.append(pose_sample(trace, step, est, label, rule, axis))
        why = (
            f"its Insert(s) {failed_inserts} failed, explained by the offset"
            if failed_inserts
            else "no Insert was made at it"
        )
        reason = f"{est.modality} estimate of #{step.index}, {offset * 1e3:.2f} mm off: {why}"
        decisions.append(RuleDecision(rule, Verdict.LABELLED, reason, step.index, 1, details))
    if samples and axis.z_source == "unmeasured":
        # The axis decided x, y, but no label's height is known well enough: withhold them all.
        first = int(samples[0].meta["step_index"])  # type: ignore[call-overload]
        kept = [d for d in decisions if d.verdict is not Verdict.LABELLED]
        return [*kept, RuleDecision(rule, Verdict.WITHHELD, axis.z_unmeasured, first)], []
    if not decisions:
        decisions.append(
            RuleDecision(rule, Verdict.NOT_APPLICABLE, "no earlier pose estimate in the trace")
        )
    return decisions, samples


@dataclass
class ImprovedRules:
    """The ``"improved"`` rule set (module docstring)."""

    domain: Domain
    geometry: GeometryConfig
    model: BlameModel
    store: StoreReader | None = None
    trust: TrustConfig | None = field(default_factory=TrustConfig)
    steps: str = "failed"
    provisional: ProvisionalConfig | None = field(default_factory=ProvisionalConfig)
    name: str = field(default="improved", init=False)

    def __post_init__(self) -> None:
        if self.steps not in ("failed", "all"):
            raise ValueError(f"improved rules: steps is 'failed' or 'all', got {self.steps!r}")

    def process(self, trace: Trace) -> Corrections:
        rules = (PREDICATE_RULE, BLAME_RULE, POSE_RULE)
        refusal = admits_paper(trace)
        trusted = False
        decisions: list[RuleDecision] = []
        samples: list[Sample] = []
        known: Known = {}
        judgements = []
        axis = None
        if refusal is not None:
            decisions += [RuleDecision(r, Verdict.NOT_APPLICABLE, refusal) for r in rules]
            if self.provisional is not None and trace.status is TaskStatus.FAILED:
                d_prov, s_prov = provisional_labels(
                    trace, self.domain, self.store, self.geometry, self.provisional
                )
                decisions += d_prov
                samples += s_prov
                known = {
                    (s.model, s.input_ref): bool(s.meta["truth"] != s.meta["predicted"])
                    for s in s_prov
                    if s.model in region_predicates()
                }
        else:
            agreement = assess(trace, self.trust, self.store) if self.trust is not None else None
            if agreement is not None and not agreement.trusted:
                decisions += withheld_all(rules, agreement, TRUST_RULE)
            else:
                trusted = True
                if agreement is not None:
                    decisions.append(
                        RuleDecision(
                            TRUST_RULE,
                            Verdict.NOT_APPLICABLE,
                            "verified pose trusted: the modalities' disagreement is explained",
                            details=agreement.details(),
                        )
                    )
                axis = verified_axis(trace, self.store, self.geometry)
                judgements = judge_trace(
                    trace, self.domain, axis, self.store, self.geometry, self.steps
                )
                known = {
                    (j.value.name, j.value.input_ref): j.misjudged
                    for j in judgements
                    if j.truth is not None
                }
        failed = [s for s in trace.steps if s.failed]
        faulted = trace.status is TaskStatus.FAULTED
        blames = [] if faulted else [self.model.blame(s, known) for s in failed]
        if trusted:
            d_geo, s_geo = predicate_labels(trace, judgements, axis, PREDICATE_RULE)
            d_blame, s_blame = blame_labels(
                trace, blames, self.model.config.threshold, BLAME_RULE, self.model.config.effects
            )
            if not d_blame:
                d_blame = [
                    RuleDecision(
                        BLAME_RULE, Verdict.NOT_APPLICABLE, "nothing left undecided to blame"
                    )
                ]
            assert axis is not None  # a trusted, admitted trace has a final pose
            d_pose, s_pose = explained_pose_labels(trace, axis, self.geometry.capture_tolerance_m)
            decisions += [*d_geo, *d_blame, *d_pose]
            samples += [*s_geo, *s_blame, *s_pose]
        self.model.update(trace, blames, known)
        return Corrections(trace.task_id, self.name, tuple(samples), tuple(decisions))


@dataclass(frozen=True)
class ImprovedOptions:
    """The ``improved`` rule set's configuration, parsed from its options (module doc): the
    geometric rules' (``trust`` on by default), the blame model's, and ``provisional`` (on by
    default)."""

    geometry: GeometryConfig
    blame: BlameOptions
    store: StoreReader | None = None
    steps: str = "failed"
    trust: TrustConfig | None = field(default_factory=TrustConfig)
    provisional: ProvisionalConfig | None = field(default_factory=ProvisionalConfig)
    OPTIONS: ClassVar[tuple[str, ...]] = (
        *GEOMETRY_OPTIONS,
        *BLAME_OPTIONS,
        "store",
        "steps",
        "trust",
        "provisional",
    )

    @classmethod
    def from_options(cls, options: Mapping[str, Any]) -> ImprovedOptions:
        opts = dict(options)
        geometry = geometry_from_options(opts, "improved")
        store = opts.pop("store", None)
        steps = opts.pop("steps", "failed")
        trust = trust_from_option(opts.pop("trust", True))
        provisional = provisional_from_option(opts.pop("provisional", True))
        return cls(geometry, BlameOptions.from_options(opts), store, steps, trust, provisional)


@register_rule_set("improved", ImprovedOptions)
def _improved(domain: Domain, o: ImprovedOptions) -> RuleSet:
    model = blame_model(domain, o.blame)
    return ImprovedRules(domain, o.geometry, model, o.store, o.trust, o.steps, o.provisional)


def provisional_from_option(value: Any) -> ProvisionalConfig | None:
    """``provisional``: False/None (off), True (defaults), a mapping of fields, or a config."""
    if value is None or value is False:
        return None
    if value is True:
        return ProvisionalConfig()
    if isinstance(value, ProvisionalConfig):
        return value
    if isinstance(value, dict):
        return ProvisionalConfig(**value)
    raise TypeError(f"provisional must be a bool, a ProvisionalConfig or a dict, got {value!r}")


__all__ = ["POSE_RULE", "TRUST_RULE", "ImprovedRules", "explained_pose_labels"]
