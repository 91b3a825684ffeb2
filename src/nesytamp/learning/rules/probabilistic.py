"""Rule set ``"probabilistic"``: blame a failure on a precondition only when the posterior says so.

The paper flips the least confident precondition of the first failed action, but low confidence
does not mean a wrong prediction, so wrong labels enter the training set. Here a small explicit
Bayesian model, learnt from the robot's own past traces, computes for each perceived neural
precondition of a failed step the posterior probability that it was misjudged, and labels it
(flipped) only when that posterior exceeds ``threshold`` (default 0.9); below it the label is
WITHHELD, with the posterior in the decision's ``details``.

**The model of one failed executed step** (primitive a, perceived neural preconditions
i = 1..k, verified-effect observations that contradicted the expectation):

- W_i ~ Bernoulli(π_i), independent: precondition i's perceived value was wrong;
- F ~ Bernoulli(f_a): the primitive fails on its own (a motion that misses although every
  precondition held: the "action success rate" the paper proposes as future work);
- the step truly fails, T, iff some W_i or F (a wrong precondition makes the action inapplicable,
  so its effects cannot follow);
- the failure is *observed* (O) through the verified-effect classifier(s), which report the
  truth except with probability ε (the prior error of the contradicting observations; all of
  them must be wrong, so ε is the product of their π). A primitive that could not complete
  (outcome FAILED) is a failure observed without error (ε = 0).

Then, with P(T) = 1 - (1 - f_a) Π_j (1 - π_j) and P(O) = P(T)(1 - ε) + (1 - P(T)) ε:

    P(W_i | O) = π_i (1 - ε) / P(O)          (a precondition was wrong)
    P(E | O)   = (1 - P(T)) ε / P(O)          (the effect observation was wrong: nothing failed)
    P(F | O)   = f_a (1 - ε) / P(O)           (the primitive failed on its own)

A step whose perceived preconditions did not hold (PRECONDITION_FAILED) carries no physical
evidence beyond the perception itself: there P(W_i | observation) = π_i.

**Priors from reliability.** π_i is predicate i's calibrated error at the prediction's
confidence c = max(p0, p1): for each predicate and confidence bin (edges ``bins``, default
0.5/0.6/0.7/0.8/0.9/0.95/0.99/1) a Beta prior centred on the bin's mean error 1 - c̄ with
``prior_strength`` pseudo-observations (default 10), updated with the evidence below; π is its
posterior mean. With no evidence the model trusts the classifier's own confidence; evidence
recalibrates it. f_a is primitive a's own-failure rate: Beta(``primitive_prior`` = (1, 9):
10 % before any evidence) updated likewise.

**Evidence from past traces** (every trace is passed to ``process``, failed ones included;
a faulted one teaches nothing). Counts are expected values (the E step of EM, with the
posteriors computed before the trace is counted, so a trace does not confirm itself):

- an executed step whose verified effects were confirmed: primitive success; each perceived
  neural precondition was right (the effect happened, so the action was applicable);
- in a successful task, the confirmed effect observations after its last failure were right
  (the goal was reached through them);
- a failed executed step: primitive own failure += P(F | O); precondition i wrong += P(W_i | O),
  right += 1 - P(W_i | O); each contradicting effect observation wrong += P(E | O);
- a PRECONDITION_FAILED step: nothing (no evidence independent of the perception);
- values whose truth is known from elsewhere (the improved rule set passes geometry's verdicts
  as ``known``) count as hard evidence, and take π = 1 (misjudged) or 0 (right) in the model.

Each (predicate, input) is counted once per trace (a value reused without motion appears at
several steps).

Rules: ``probabilistic.blame`` (one decision per candidate: LABELLED when the posterior exceeds
the threshold, else WITHHELD; candidates are the perceived neural preconditions of every failed
step and, with ``effects=True``, the contradicting effect observations of failed executed steps)
and the paper's cross-modal pose correction, unchanged (``paper.cross_modal``). Labels come
only from tasks that succeeded after n > 0 replans, unless ``label_failed_tasks``.

State (the counts) persists across tasks within the rule-set instance; ``BlameModel.save`` /
``load`` write and read it as JSON (a run's results), and the ``state`` option starts from a
saved file. Options: ``threshold``, ``prior_strength``, ``primitive_prior``, ``bins``,
``effects``, ``label_failed_tasks``, ``state``.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any, ClassVar

from nesytamp.atomic import write_text_atomic
from nesytamp.domain import Domain
from nesytamp.errors import NesytampError
from nesytamp.execution.primitive import OutcomeStatus
from nesytamp.learning.backward import (
    Corrections,
    RuleDecision,
    RuleSet,
    Verdict,
    register_rule_set,
)
from nesytamp.learning.evidence import neural_candidates
from nesytamp.learning.rules.paper import cross_modal
from nesytamp.learning.samples import Sample
from nesytamp.trace import StepKind, StepRecord, TaskStatus, Trace
from nesytamp.values import Modality, PredicateValue

BLAME_RULE = "probabilistic.blame"
STATE_FORMAT = "nesytamp.blame/1"
DEFAULT_BINS = (0.5, 0.6, 0.7, 0.8, 0.9, 0.95, 0.99, 1.0)

Known = Mapping[tuple[str, str | None], bool]
"""(predicate, input_ref) -> True if that perceived value is known to be wrong, False if right."""


class BlameStateError(NesytampError, ValueError):
    """A saved blame state that cannot be loaded (wrong format, or priors that differ from the
    options given)."""


@dataclass(frozen=True)
class BlameConfig:
    """The Bayesian model's priors and the labelling threshold (module docstring)."""

    threshold: float = 0.9
    prior_strength: float = 10.0
    primitive_prior: tuple[float, float] = (1.0, 9.0)
    bins: tuple[float, ...] = DEFAULT_BINS
    effects: bool = True
    label_failed_tasks: bool = False

    def __post_init__(self) -> None:
        if not (isinstance(self.threshold, int | float) and 0.0 < self.threshold < 1.0):
            raise ValueError(f"probabilistic: threshold must be in (0, 1), got {self.threshold!r}")
        k = self.prior_strength
        if not (isinstance(k, int | float) and math.isfinite(k) and k > 0):
            raise ValueError(f"probabilistic: prior_strength must be > 0, got {k!r}")
        pp = tuple(self.primitive_prior)
        if len(pp) != 2 or not all(isinstance(v, int | float) and 0 < v < math.inf for v in pp):
            raise ValueError(
                f"probabilistic: primitive_prior must be two counts > 0 (own failures, "
                f"successes), got {self.primitive_prior!r}"
            )
        object.__setattr__(self, "primitive_prior", (float(pp[0]), float(pp[1])))
        b = tuple(float(v) for v in self.bins)
        if (
            len(b) < 2
            or b[0] != 0.5
            or b[-1] != 1.0
            or any(x >= y for x, y in itertools.pairwise(b))
        ):
            raise ValueError(
                f"probabilistic: bins must rise strictly from 0.5 to 1.0, got {self.bins!r}"
            )
        object.__setattr__(self, "bins", b)


def failure_posteriors(
    priors: Sequence[float], own_failure: float, effect_error: float
) -> tuple[float, list[float], float, float]:
    """The model's posteriors for an observed failure: (P(O), [P(W_i | O)], P(E | O),
    P(F | O)) from the precondition error priors π_i, the own-failure rate f and the effect
    observation's error ε (formulas: module docstring)."""
    clear = 1.0 - own_failure
    for p in priors:
        clear *= 1.0 - p
    p_t = 1.0 - clear
    eps = effect_error
    p_o = p_t * (1.0 - eps) + (1.0 - p_t) * eps
    if p_o <= 0.0:
        raise ValueError("probabilistic: the observed failure has zero probability under the model")
    post_w = [p * (1.0 - eps) / p_o for p in priors]
    return p_o, post_w, (1.0 - p_t) * eps / p_o, own_failure * (1.0 - eps) / p_o


@dataclass(frozen=True)
class Candidate:
    """One value the model may blame: a perceived precondition (``role="precondition"``) or a
    contradicting effect observation (``"effect"``), with its prior and posterior of being
    wrong; ``known`` is its truth from elsewhere (True = known wrong), None if not known."""

    role: str
    value: PredicateValue
    prior: float
    posterior: float
    known: bool | None = None

    def details(self) -> dict[str, Any]:
        return {
            "role": self.role,
            "predicate": self.value.name,
            "input_ref": self.value.input_ref,
            "p_true": self.value.p_true,
            "confidence": self.value.confidence,
            "prior": self.prior,
            "posterior": self.posterior,
            "known": self.known,
        }


@dataclass(frozen=True)
class StepBlame:
    """The model's reading of one failed step (probabilities; ``p_observed_failure`` and the
    own-failure posterior are None for a PRECONDITION_FAILED step)."""

    step_index: int
    primitive: str
    kind: StepKind
    candidates: tuple[Candidate, ...]
    own_failure_prior: float
    own_failure_posterior: float | None
    effect_error: float
    p_observed_failure: float | None

    def details(self) -> dict[str, Any]:
        return {
            "step_index": self.step_index,
            "primitive": self.primitive,
            "kind": str(self.kind),
            "own_failure_prior": self.own_failure_prior,
            "own_failure_posterior": self.own_failure_posterior,
            "effect_error": self.effect_error,
            "p_observed_failure": self.p_observed_failure,
        }


def _perceived(pv: PredicateValue) -> bool:
    return pv.input_ref is not None and pv.modality is not Modality.SYMBOLIC


class BlameModel:
    """Per-primitive own-failure rates and per-predicate, per-confidence-bin reliability
    (Beta posteriors), and the posteriors of blame (module docstring). Not thread-safe: the
    backward flow runs in the task loop's thread."""

    def __init__(self, domain: Domain, config: BlameConfig | None = None) -> None:
        self.domain = domain
        self.config = config or BlameConfig()
        # Observed (expected) counts, without the priors: predicate -> per bin [wrong, right].
        self.reliability: dict[str, list[list[float]]] = {}
        # primitive -> [own failures, successes].
        self.primitives: dict[str, list[float]] = {}
        self.traces_seen = 0

    # --- priors ------------------------------------------------------------------------------

    def bin_of(self, confidence: float) -> int:
        """Index of the confidence bin [edge_b, edge_b+1) holding ``confidence`` (1.0 in the
        last)."""
        edges = self.config.bins
        for b in range(len(edges) - 1):
            if confidence < edges[b + 1]:
                return b
        return len(edges) - 2

    def _counts(self, name: str) -> list[list[float]]:
        if name not in self.reliability:
            self.reliability[name] = [[0.0, 0.0] for _ in range(len(self.config.bins) - 1)]
        return self.reliability[name]

    def error_prior(self, name: str, confidence: float) -> float:
        """π: posterior mean error of predicate ``name`` at this confidence."""
        b = self.bin_of(confidence)
        lo, hi = self.config.bins[b], self.config.bins[b + 1]
        mean_conf = 0.5 * (lo + hi)
        k = self.config.prior_strength
        wrong, right = self.reliability.get(name, [[0.0, 0.0]] * (len(self.config.bins) - 1))[b]
        return (k * (1.0 - mean_conf) + wrong) / (k + wrong + right)

    def own_failure(self, primitive: str) -> float:
        """f: posterior mean rate at which ``primitive`` fails although its preconditions held."""
        a0, b0 = self.config.primitive_prior
        fail, ok = self.primitives.get(primitive, [0.0, 0.0])
        return (a0 + fail) / (a0 + b0 + fail + ok)

    # --- posteriors --------------------------------------------------------------------------

    def blame(self, step: StepRecord, known: Known | None = None) -> StepBlame:
        """The posteriors of one failed step (see the module docstring)."""
        if not step.failed:
            raise ValueError(f"step #{step.index} ({step.primitive}) did not fail")
        known = known or {}
        usable, _ = neural_candidates(step, self.domain)
        pre: list[tuple[PredicateValue, float, bool | None]] = []
        for pv in usable:
            k = known.get((pv.name, pv.input_ref))
            prior = self.error_prior(pv.name, pv.confidence)
            pre.append((pv, prior, k))
        f = self.own_failure(step.primitive)
        model_pi = [(1.0 if k else 0.0) if k is not None else p for _, p, k in pre]
        if step.kind is StepKind.PRECONDITION_FAILED:
            cands = tuple(
                Candidate("precondition", pv, p, mp, k)
                for (pv, p, k), mp in zip(pre, model_pi, strict=True)
            )
            return StepBlame(step.index, step.primitive, step.kind, cands, f, None, 0.0, None)
        effects: list[tuple[PredicateValue, float]] = []
        check = step.effect_check
        done = step.outcome is not None and step.outcome.status is OutcomeStatus.DONE
        if check is not None and done:
            for name in check.mismatched:
                pv = check.observed[name]
                if _perceived(pv):
                    effects.append((pv, self.error_prior(pv.name, pv.confidence)))
        eps = math.prod(p for _, p in effects) if effects else 0.0
        p_o, post_w, post_e, post_f = failure_posteriors(model_pi, f, eps)
        cands_list = [
            Candidate("precondition", pv, p, pw, k)
            for (pv, p, k), pw in zip(pre, post_w, strict=True)
        ]
        cands_list += [Candidate("effect", pv, p, post_e) for pv, p in effects]
        return StepBlame(
            step.index, step.primitive, step.kind, tuple(cands_list), f, post_f, eps, p_o
        )

    # --- evidence ----------------------------------------------------------------------------

    def observe(self, name: str, confidence: float, wrong: float) -> None:
        """Add evidence that a prediction of ``name`` at ``confidence`` was wrong with
        probability ``wrong`` (1 = surely wrong, 0 = surely right)."""
        if not 0.0 <= wrong <= 1.0:
            raise ValueError(f"probabilistic: evidence weight must be in [0, 1], got {wrong}")
        c = self._counts(name)[self.bin_of(confidence)]
        c[0] += wrong
        c[1] += 1.0 - wrong

    def observe_primitive(self, primitive: str, own_failure: float) -> None:
        """Add evidence that ``primitive`` failed on its own with probability ``own_failure``."""
        c = self.primitives.setdefault(primitive, [0.0, 0.0])
        c[0] += own_failure
        c[1] += 1.0 - own_failure

    def update(self, trace: Trace, blames: Sequence[StepBlame], known: Known | None = None) -> None:
        """Count ``trace``'s evidence (``blames``: its failed steps' readings, computed before
        this update)."""
        if trace.status is TaskStatus.FAULTED:
            return
        known = known or {}
        by_step = {b.step_index: b for b in blames}
        last_failed = max((s.index for s in trace.steps if s.failed), default=-1)
        counted: set[tuple[str, str | None]] = set()

        def count(pv: PredicateValue, wrong: float) -> None:
            key = (pv.name, pv.input_ref)
            if key in counted:
                return
            counted.add(key)
            k = known.get(key)
            self.observe(pv.name, pv.confidence, wrong if k is None else float(k))

        for step in trace.steps:
            usable, _ = neural_candidates(step, self.domain)
            check = step.effect_check
            if step.kind is StepKind.EXECUTED and not step.failed:
                self.observe_primitive(step.primitive, 0.0)
                if check is not None and check.observed:
                    for pv in usable:
                        count(pv, 0.0)
                    if trace.success and step.index > last_failed:
                        for pv in check.observed.values():
                            if _perceived(pv):
                                count(pv, 0.0)
            elif step.kind is StepKind.EXECUTED:
                b = by_step.get(step.index) or self.blame(step, known)
                if b.own_failure_posterior is not None:
                    self.observe_primitive(step.primitive, b.own_failure_posterior)
                for c in b.candidates:
                    count(c.value, c.posterior)
            else:  # PRECONDITION_FAILED: only values whose truth is known elsewhere
                for pv in usable:
                    if (pv.name, pv.input_ref) in known:
                        count(pv, 0.0)
        self.traces_seen += 1

    # --- persistence -------------------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        edges = self.config.bins
        return {
            "format": STATE_FORMAT,
            "priors": {
                "prior_strength": self.config.prior_strength,
                "primitive_prior": list(self.config.primitive_prior),
                "bins": list(edges),
            },
            "traces_seen": self.traces_seen,
            "primitives": {
                p: {"own_failures": c[0], "successes": c[1], "rate": self.own_failure(p)}
                for p, c in sorted(self.primitives.items())
            },
            "reliability": {
                name: [
                    {"bin": [edges[b], edges[b + 1]], "wrong": c[0], "right": c[1]}
                    for b, c in enumerate(counts)
                ]
                for name, counts in sorted(self.reliability.items())
            },
        }

    @classmethod
    def from_dict(
        cls, domain: Domain, doc: Mapping[str, Any], config: BlameConfig | None = None
    ) -> BlameModel:
        """Rebuild a model; ``config`` (default: the saved priors, the other fields' defaults)
        must have the saved priors."""
        if doc.get("format") != STATE_FORMAT:
            raise BlameStateError(f"not a blame state ({STATE_FORMAT}): {doc.get('format')!r}")
        try:
            priors = doc["priors"]
            saved = (
                float(priors["prior_strength"]),
                tuple(float(v) for v in priors["primitive_prior"]),
                tuple(float(v) for v in priors["bins"]),
            )
            if config is None:
                config = BlameConfig(
                    prior_strength=saved[0], primitive_prior=saved[1], bins=saved[2]
                )  # type: ignore[arg-type]
            mine = (config.prior_strength, config.primitive_prior, config.bins)
            if mine != saved:
                raise BlameStateError(
                    f"saved priors (prior_strength, primitive_prior, bins) {saved} differ from "
                    f"the options {mine}"
                )
            model = cls(domain, config)
            model.traces_seen = int(doc["traces_seen"])
            for p, c in doc["primitives"].items():
                model.primitives[p] = [float(c["own_failures"]), float(c["successes"])]
            for name, rows in doc["reliability"].items():
                if len(rows) != len(config.bins) - 1:
                    raise BlameStateError(
                        f"{name}: {len(rows)} bins, expected {len(config.bins) - 1}"
                    )
                model.reliability[name] = [[float(r["wrong"]), float(r["right"])] for r in rows]
        except (KeyError, TypeError, ValueError) as exc:
            if isinstance(exc, BlameStateError):
                raise
            raise BlameStateError(f"malformed blame state: {type(exc).__name__}: {exc}") from None
        return model

    def save(self, path: str | Path) -> None:
        """Write the state as JSON, atomically (temp file + rename)."""
        path = Path(path)
        write_text_atomic(
            path, json.dumps(self.to_dict(), indent=1, sort_keys=True, allow_nan=False)
        )

    @classmethod
    def load(
        cls, domain: Domain, path: str | Path, config: BlameConfig | None = None
    ) -> BlameModel:
        try:
            doc = json.loads(Path(path).read_text())
        except json.JSONDecodeError as exc:
            raise BlameStateError(f"{path}: not JSON: {exc}") from None
        return cls.from_dict(domain, doc, config)


def blame_labels(
    trace: Trace,
    blames: Sequence[StepBlame],
    threshold: float,
    rule: str = BLAME_RULE,
    effects: bool = True,
) -> tuple[list[RuleDecision], list[Sample]]:
    """A decision per candidate not known from elsewhere; a flipped label where the posterior
    exceeds ``threshold``. Each (predicate, input) is considered once (its first step)."""
    decisions: list[RuleDecision] = []
    samples: list[Sample] = []
    seen: set[tuple[str, str | None]] = set()
    for b in blames:
        for c in b.candidates:
            key = (c.value.name, c.value.input_ref)
            if c.known is not None or key in seen or (c.role == "effect" and not effects):
                continue
            seen.add(key)
            details = {**b.details(), **c.details(), "threshold": threshold}
            what = f"{c.value.name} ({c.role}) at {b.primitive} (#{b.step_index})"
            if c.posterior <= threshold:
                reason = f"{what}: P(wrong | failure) = {c.posterior:.3f} <= {threshold}: withheld"
                decisions.append(
                    RuleDecision(rule, Verdict.WITHHELD, reason, b.step_index, details=details)
                )
                continue
            assert c.value.input_ref is not None
            flipped = 0.0 if c.value.value else 1.0
            samples.append(
                Sample(
                    model=c.value.name,
                    input_ref=c.value.input_ref,
                    label=(flipped,),
                    source_rule=rule,
                    task_id=trace.task_id,
                    model_version=c.value.model_version,
                    meta=details,
                )
            )
            reason = (
                f"{what}: P(wrong | failure) = {c.posterior:.3f} > {threshold}: "
                f"flipped to {int(flipped)}"
            )
            decisions.append(RuleDecision(rule, Verdict.LABELLED, reason, b.step_index, 1, details))
    return decisions, samples


def admits_blame(trace: Trace, label_failed_tasks: bool) -> str | None:
    """Why ``trace`` gives no blame labels (None if it may)."""
    if trace.status is TaskStatus.FAULTED:
        return f"task ended {trace.status}: nothing is learnt from a fault"
    if trace.status is TaskStatus.FAILED and not label_failed_tasks:
        return f"task failed (n = {trace.replans}): labels only from successful tasks"
    if trace.replans <= 0 and trace.first_failed_step() is None:
        return "no step failed: nothing to blame"
    return None


@dataclass
class ProbabilisticRules:
    """The ``"probabilistic"`` rule set (module docstring). ``model`` holds the state."""

    domain: Domain
    model: BlameModel
    name: str = field(default="probabilistic", init=False)

    @property
    def config(self) -> BlameConfig:
        return self.model.config

    def process(self, trace: Trace) -> Corrections:
        failed = [s for s in trace.steps if s.failed]
        blames = [] if trace.status is TaskStatus.FAULTED else [self.model.blame(s) for s in failed]
        refusal = admits_blame(trace, self.config.label_failed_tasks)
        decisions: list[RuleDecision] = []
        samples: list[Sample] = []
        if refusal is not None:
            decisions.append(RuleDecision(BLAME_RULE, Verdict.NOT_APPLICABLE, refusal))
        else:
            d, s = blame_labels(trace, blames, self.config.threshold, effects=self.config.effects)
            decisions += d or [
                RuleDecision(BLAME_RULE, Verdict.NOT_APPLICABLE, "no perceived value to blame")
            ]
            samples += s
        if trace.success and trace.replans > 0:
            d_pose, s_pose = cross_modal(trace)
        else:
            d_pose, s_pose = (
                RuleDecision(
                    "paper.cross_modal", Verdict.NOT_APPLICABLE, "only successful tasks with n > 0"
                ),
                [],
            )
        self.model.update(trace, blames)
        return Corrections(trace.task_id, self.name, (*samples, *s_pose), (*decisions, d_pose))


def blame_config_from_options(opts: dict[str, Any]) -> BlameConfig:
    """Pop the ``BlameConfig`` options from ``opts``."""
    names = [f for f in asdict(BlameConfig())]
    return BlameConfig(**{k: opts.pop(k) for k in names if k in opts})


BLAME_OPTIONS = (*(f.name for f in fields(BlameConfig)), "state")
"""The option names of the blame model: ``BlameConfig``'s fields and ``state`` (a saved
model's file, read at start and written back by the harness)."""


@dataclass(frozen=True)
class BlameOptions:
    """The blame model's configuration, parsed from its options: the ``BlameConfig``, which
    of its fields were given (the others may come from a saved ``state``), and ``state``."""

    config: BlameConfig
    given: frozenset[str] = frozenset()
    state: str | None = None
    OPTIONS: ClassVar[tuple[str, ...]] = BLAME_OPTIONS

    @classmethod
    def from_options(cls, options: Mapping[str, Any]) -> BlameOptions:
        opts = dict(options)
        state = opts.pop("state", None)
        given = frozenset(k for k in asdict(BlameConfig()) if k in opts)
        return cls(blame_config_from_options(opts), given, None if state is None else str(state))


def blame_model(domain: Domain, o: BlameOptions) -> BlameModel:
    """The blame model ``o`` configures: fresh, or read from ``o.state`` (priors not given
    explicitly then come from the file)."""
    config, given, state = o.config, o.given, o.state
    if state is None:
        return BlameModel(domain, config)
    if not Path(state).exists():
        raise FileNotFoundError(f"probabilistic: no blame state at {state}")
    doc = json.loads(Path(state).read_text())
    saved = doc.get("priors", {}) if isinstance(doc, dict) else {}
    picked = {
        k: (getattr(config, k) if k in given else saved.get(k, getattr(config, k)))
        for k in ("prior_strength", "primitive_prior", "bins")
    }
    config = BlameConfig(
        threshold=config.threshold,
        effects=config.effects,
        label_failed_tasks=config.label_failed_tasks,
        prior_strength=picked["prior_strength"],
        primitive_prior=tuple(picked["primitive_prior"]),  # type: ignore[arg-type]
        bins=tuple(picked["bins"]),
    )
    return BlameModel.from_dict(domain, doc, config)


@register_rule_set("probabilistic", BlameOptions)
def _probabilistic(domain: Domain, o: BlameOptions) -> RuleSet:
    return ProbabilisticRules(domain, blame_model(domain, o))


__all__ = [
    "BLAME_RULE",
    "BlameConfig",
    "BlameModel",
    "BlameOptions",
    "BlameStateError",
    "Candidate",
    "ProbabilisticRules",
    "StepBlame",
    "blame_labels",
    "failure_posteriors",
]
