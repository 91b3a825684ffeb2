"""Transition priors: how often a vision precondition truly held after the motion that put the
tool where it is, learnt from the robot's own verified traces and fused with the classifier.

The paper's conclusion proposes "action success rates and state-transition probabilities" for
probabilistic reasoning as future work. This is that reasoning at the one place where it changes
what the robot does: the precondition check. Why it matters: after the vision pose model has
adapted to a displaced camera, Mate_vision puts the tool within the socket's capture tolerance
in ~97 % of tasks, but the vision classifiers, which mostly stay pretrained (their updates
tend to forget the nominal camera, and the anchor rejects them), see a good share of those
aims near their decision boundary and refuse Insert: measured on seed 0 of
``all_then_nominal``, 34 of the 35 Insert refusals of the improved mode's last iteration were
such false negatives, each costing a replan. Conversely, right after Move (the coarse pose,
a few millimetres off) the classifier now and then sees the tool aimed and refuses
Mate_vision, although an aim there is rare.

**The model.** For a vision predicate P perceived when the last executed primitive was ``a``
and the tool is aligned to a pose of modality m from model version v (``ctx.pose_estimate``),
the prior is π = P(P holds | a, m, v). A classifier output p is read as evidence with
likelihood ratio p / (1 - p), so the posterior odds are

    odds(P | p, a, m, v) = p / (1 - p) · π / (1 - π)

and the flow acts on the posterior (true iff >= 0.5: a false negative and a false positive cost
about the same, one replan; Insert is guarded and ``socketed`` is verified by force after it, so
a wrong "aimed" costs one Insert and a replan, as a wrong refusal does). Taking p / (1 - p) as the
likelihood ratio ignores the classifier's training base rate; for ``target_aim`` (38 % positive
in pretraining) that errs towards the classifier's "no".

**The evidence** (``TransitionPriors.learn``, after each task): a task that succeeded, and whose
verified pose the disagreement check trusts (``learning.evidence.assess``), gives geometry's
verdict (``learning.rules.geometric.judge``: the TCP at capture against the verified axis) on
every vision precondition it perceived, at every step, failed or not. Each decided verdict is
one Bernoulli outcome under the key the value was perceived with (the wrapper remembers it per
input); undecided ones (near the tolerance) count nothing. The oracle is never read.

π is the posterior mean of a Beta(1, 1) over the last ``window`` outcomes of the key, clipped
to [1 - ``max_prior``, ``max_prior``] so that no prior alone can overrule a classifier that is
very sure; with fewer than ``min_evidence`` outcomes the classifier's value is used unchanged. A
new pose model version is a new key: its prior is learnt afresh.

**Calibration: the classifier's reliability under the key.** Reading p / (1 - p) as the
likelihood ratio assumes the classifier is calibrated, and under conditions it was not trained
for it is not: with the camera displaced beyond its pretraining range, target_aim reads p < 0.05
on frames where the tool is aimed (``both_disturbed``: online accuracy 47.6 %). Each outcome
therefore also records the classifier's own output, and the decision uses the key's record at
that reading: with ``holds`` of ``n`` outcomes in the same bin of p (``bins``), the posterior is

    (holds + s · q) / (n + s),   q = the odds product above, s = ``calibration_strength``

a Beta estimate of P(P | key, bin) whose prior mean is q, worth s outcomes. With no record at
that reading it is q; where the key's record shows the classifier's reading was usually wrong,
the record outweighs it.

The fused ``PredicateValue`` keeps the classifier's output (``p_model``) and the prior π
(``prior``) beside the posterior (``p_true``), so the trace shows them and the learning rules
still label the classifier's own input.
"""

from __future__ import annotations

import bisect
import itertools
import json
import math
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass, replace
from pathlib import Path
from typing import Any

from nesytamp.atomic import write_text_atomic
from nesytamp.domain import Domain
from nesytamp.domain.predicates import region_predicates
from nesytamp.errors import NesytampError
from nesytamp.execution.context import Perception, PerceptionWrapper, TaskContext
from nesytamp.learning.evidence import StoreReader, TrustConfig, assess
from nesytamp.learning.rules.geometric import (
    GeometryConfig,
    judge_trace,
    verified_axis,
)
from nesytamp.trace import TaskStatus, Trace
from nesytamp.values import PredicateValue

STATE_FORMAT = "nesytamp.transition_priors/2"

PriorKey = tuple[str, str, str, str]
"""(predicate, last executed primitive, modality of the aligned pose, its model version);
"" stands for none (nothing executed yet, no pose, a symbolic pose without a version)."""


class PriorStateError(NesytampError, ValueError):
    """A saved prior state that cannot be loaded (wrong format or malformed entries)."""


@dataclass(frozen=True)
class PriorConfig:
    """``window``: outcomes kept per key; ``min_evidence``: outcomes needed before a prior is
    used; ``max_prior``: the prior is clipped to [1 - max_prior, max_prior];
    ``calibration_strength``: how many outcomes the odds-product posterior counts as against
    the key's own record at the classifier's reading (0 = no calibration: the odds product
    alone); ``bins``: the interior edges of the classifier-output bins of that record."""

    window: int = 50
    min_evidence: int = 10
    max_prior: float = 0.95
    calibration_strength: float = 5.0
    bins: tuple[float, ...] = (0.05, 0.2, 0.5, 0.8, 0.95)

    def __post_init__(self) -> None:
        for name in ("window", "min_evidence"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"PriorConfig.{name} must be an int >= 1, got {v!r}")
        if self.min_evidence > self.window:
            raise ValueError(
                f"PriorConfig.min_evidence ({self.min_evidence}) cannot exceed window "
                f"({self.window}): the prior would never be used"
            )
        m = self.max_prior
        if isinstance(m, bool) or not (isinstance(m, int | float) and 0.5 <= m < 1.0):
            raise ValueError(f"PriorConfig.max_prior must be in [0.5, 1), got {m!r}")
        a = self.calibration_strength
        if isinstance(a, bool) or not (isinstance(a, int | float) and math.isfinite(a) and a >= 0):
            raise ValueError(f"PriorConfig.calibration_strength must be >= 0, got {a!r}")
        b = tuple(self.bins)
        if not all(isinstance(x, int | float) and 0.0 < x < 1.0 for x in b) or any(
            x >= y for x, y in itertools.pairwise(b)
        ):
            raise ValueError(
                f"PriorConfig.bins must rise strictly inside (0, 1), got {self.bins!r}"
            )
        object.__setattr__(self, "bins", tuple(float(x) for x in b))


def fuse(p_model: float, prior: float) -> float:
    """The posterior p(P | classifier output, prior): odds multiply (module docstring)."""
    eps = 1e-9
    p = min(max(p_model, eps), 1.0 - eps)
    logit = math.log(p / (1.0 - p)) + math.log(prior / (1.0 - prior))
    return 1.0 / (1.0 + math.exp(-logit))


def calibrated(q: float, holds: int, n: int, strength: float) -> float:
    """The posterior at one classifier reading: ``q`` (the odds product) counted as
    ``strength`` outcomes beside the ``holds`` of ``n`` the key recorded at that reading."""
    if n == 0:
        return q
    return (holds + strength * q) / (n + strength)


def prior_key(predicate: str, ctx: Any) -> PriorKey:
    """The key a value of ``predicate`` is perceived under in task context ``ctx``."""
    last = ctx.executed[-1] if ctx.executed else ""
    pose = ctx.pose_estimate
    modality = "" if pose is None else str(pose.modality)
    version = "" if pose is None or pose.model_version is None else pose.model_version
    return (predicate, last, modality, version)


class TransitionPriors:
    """The per-key outcome windows, the priors read from them, and how they learn."""

    def __init__(self, config: PriorConfig | None = None) -> None:
        self.config = config or PriorConfig()
        # Per key: (held, the classifier's own output) of its last ``window`` judged values.
        self._outcomes: dict[PriorKey, deque[tuple[bool, float]]] = {}
        self.observed = 0  # outcomes counted since construction (or load)

    def observe(self, key: PriorKey, holds: bool, p_model: float) -> None:
        """Count one outcome: under ``key`` the predicate ``holds`` (geometry's verdict) where
        the classifier had read ``p_model``."""
        if not (0.0 <= p_model <= 1.0):
            raise ValueError(f"p_model must be in [0, 1], got {p_model!r}")
        window = self._outcomes.setdefault(key, deque(maxlen=self.config.window))
        window.append((bool(holds), float(p_model)))
        self.observed += 1

    def prior(self, key: PriorKey) -> tuple[float, int]:
        """(π, number of outcomes behind it); π = 0.5 without evidence."""
        window = self._outcomes.get(key, ())
        n, k = len(window), sum(h for h, _ in window)
        m = self.config.max_prior
        return min(max((k + 1.0) / (n + 2.0), 1.0 - m), m), n

    def bin_of(self, p: float) -> int:
        """The index of the classifier-output bin of ``p`` (``PriorConfig.bins``)."""
        return bisect.bisect_right(self.config.bins, p)

    def record_at(self, key: PriorKey, p_model: float) -> tuple[int, int]:
        """(held, n) of the key's outcomes whose classifier output fell in ``p_model``'s bin."""
        b = self.bin_of(p_model)
        same = [h for h, p in self._outcomes.get(key, ()) if self.bin_of(p) == b]
        return sum(same), len(same)

    def posterior(self, p_model: float, key: PriorKey) -> float | None:
        """The decision's probability for a classifier output ``p_model`` under ``key``, or
        None while the key has fewer than ``min_evidence`` outcomes (module docstring)."""
        pi, n = self.prior(key)
        if n < self.config.min_evidence:
            return None
        q = fuse(p_model, pi)
        if self.config.calibration_strength == 0:
            return q
        held, n_bin = self.record_at(key, p_model)
        return calibrated(q, held, n_bin, self.config.calibration_strength)

    def fused(self, pv: PredicateValue, key: PriorKey) -> PredicateValue:
        """``pv`` decided on its posterior, or ``pv`` unchanged while the key has fewer than
        ``min_evidence`` outcomes."""
        post = self.posterior(pv.p_true, key)
        if post is None:
            return pv
        pi, _ = self.prior(key)
        return replace(pv, value=post >= 0.5, p_true=post, p_model=pv.p_true, prior=pi)

    def learn(
        self,
        trace: Trace,
        keys: Mapping[str, PriorKey],
        domain: Domain,
        geometry: GeometryConfig,
        store: StoreReader | None,
        trust: TrustConfig | None,
    ) -> int:
        """Count geometry's verdicts on ``trace``'s perceived vision preconditions (module
        docstring); ``keys`` maps each perceived input to the key it was perceived under.
        Returns how many outcomes were counted."""
        if trace.status is not TaskStatus.SUCCESS:
            return 0
        if trust is not None and not assess(trace, trust, store).trusted:
            return 0
        axis = verified_axis(trace, store, geometry)
        counted = 0
        for j in judge_trace(trace, domain, axis, store, geometry, steps="all"):
            key = keys.get(j.value.input_ref or "")
            if j.truth is None or key is None:
                continue
            v = j.value
            self.observe(key, j.truth, v.p_true if v.p_model is None else v.p_model)
            counted += 1
        return counted

    def table(self) -> list[dict[str, Any]]:
        """Every key with its evidence and prior (reports, ``save``)."""
        rows = []
        for key in sorted(self._outcomes):
            pi, n = self.prior(key)
            rows.append(
                {
                    "predicate": key[0],
                    "after": key[1],
                    "pose_modality": key[2],
                    "pose_version": key[3],
                    "outcomes": [[int(h), p] for h, p in self._outcomes[key]],
                    "holds": sum(h for h, _ in self._outcomes[key]),
                    "n": n,
                    "prior": pi,
                    "used": n >= self.config.min_evidence,
                }
            )
        return rows

    def save(self, path: str | Path) -> None:
        """Write the state atomically as JSON."""
        state = {
            "format": STATE_FORMAT,
            "config": asdict(self.config),
            "observed": self.observed,
            "keys": self.table(),
        }
        write_text_atomic(Path(path), json.dumps(state, indent=1))

    @classmethod
    def load(cls, path: str | Path) -> TransitionPriors:
        """Read a state written by ``save``; ``PriorStateError`` names what is wrong."""
        try:
            state = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise PriorStateError(f"{path}: cannot read a prior state: {exc}") from exc
        if not isinstance(state, dict) or state.get("format") != STATE_FORMAT:
            raise PriorStateError(f"{path}: not a {STATE_FORMAT} state")
        try:
            priors = cls(PriorConfig(**state["config"]))  # bins: a JSON list, made a tuple
            for row in state["keys"]:
                key = (row["predicate"], row["after"], row["pose_modality"], row["pose_version"])
                if not all(isinstance(k, str) for k in key):
                    raise PriorStateError(f"{path}: malformed key {key!r}")
                outcomes = row["outcomes"]
                if not all(
                    isinstance(o, list) and len(o) == 2 and o[0] in (0, 1)
                    and isinstance(o[1], int | float) and 0.0 <= o[1] <= 1.0
                    for o in outcomes
                ):  # fmt: skip
                    raise PriorStateError(
                        f"{path}: outcomes of {key} must be [held 0/1, p_model in [0, 1]] pairs"
                    )
                priors._outcomes[key] = deque(
                    ((bool(h), float(p)) for h, p in outcomes), maxlen=priors.config.window
                )
            observed = state["observed"]
            if isinstance(observed, bool) or not isinstance(observed, int) or observed < 0:
                raise PriorStateError(f"{path}: observed must be an int >= 0, got {observed!r}")
            priors.observed = observed
        except PriorStateError:
            raise
        except (KeyError, TypeError, ValueError) as exc:
            raise PriorStateError(f"{path}: malformed prior state: {exc!r}") from exc
        return priors


class PriorFusion(PerceptionWrapper):
    """A ``Perception`` wrapper fusing each vision precondition's classifier output with its
    transition prior, and a ``FlowHook`` that learns the priors after each task.

    ``predicates``: the vision predicates fused (default: those geometry can verify,
    ``target_aim`` and ``above_screw``; the force predicates are the cross-validation and are
    never fused). ``fused`` counts the values a prior was fused into; ``turned`` lists those
    whose decision it changed, as (input_ref, predicate, decision), for grading after the fact."""

    def __init__(
        self,
        inner: Perception,
        domain: Domain,
        geometry: GeometryConfig,
        store: StoreReader | None,
        priors: TransitionPriors | None = None,
        trust: TrustConfig | None = None,
        predicates: Iterable[str] | None = None,
    ) -> None:
        super().__init__(inner)
        self.domain = domain
        self.geometry = geometry
        self.store = store
        self.priors = priors or TransitionPriors()
        self.trust = trust if trust is not None else TrustConfig()
        # By default the predicates geometry decides (those judged by a region).
        self.predicates = frozenset(region_predicates() if predicates is None else predicates)
        self.fused = 0
        self.turned: list[tuple[str, str, bool]] = []
        self._keys: dict[str, PriorKey] = {}  # input_ref -> key, for the task in progress

    # --- Perception -----------------------------------------------------------------------
    def evaluate(self, predicate: str, ctx: TaskContext) -> PredicateValue | None:
        pv = self.inner.evaluate(predicate, ctx)
        if pv is None or predicate not in self.predicates or pv.input_ref is None:
            return pv
        key = prior_key(predicate, ctx)
        self._keys[pv.input_ref] = key
        out = self.priors.fused(pv, key)
        if out is not pv:
            self.fused += 1
            if out.value != pv.value:
                self.turned.append((pv.input_ref, predicate, out.value))
        return out

    # --- FlowHook -------------------------------------------------------------------------
    def after_preconditions(self, primitive: str, values: Any, ctx: Any) -> None:
        """Nothing per check: the verdicts need the task's verified pose."""

    def after_step(self, record: Any, ctx: Any) -> None:
        """Nothing per step: the verdicts need the task's verified pose."""

    def after_task(self, trace: Trace, ctx: Any) -> None:
        keys, self._keys = self._keys, {}
        self.priors.learn(trace, keys, self.domain, self.geometry, self.store, self.trust)


__all__ = [
    "PriorConfig",
    "PriorFusion",
    "PriorKey",
    "PriorStateError",
    "TransitionPriors",
    "fuse",
    "prior_key",
]
