"""The nominal anchor: a candidate must still know the condition the models were pretrained on.

Replay mixes pretraining data into every update, but nothing checks what an update cost there:
the gate compares candidate and served model on held-out *buffer* samples, which all come from
the disturbed condition the run adapts to. A candidate can win there and still forget the
nominal condition (the first ``make compare`` measured -2.6 points for above_screw and -1.3 for
target_aim on the return to nominal, against a goal of at most 1).

``NominalAnchor`` is a fixed, seeded slice of the pretraining run's ``train`` split
(``anchor_slice``: ``per_model`` samples per model, disjoint from the replay slice so that no
update ever trains on it), with the pretraining's oracle labels, its inputs copied into the
run's sensor store. ``check(model, candidate)`` scores the candidate there against the
**reference**: the version each model served when the anchor was built (the pretrained one). The
reference is fixed, so small losses cannot add up over updates as they could against each
served version in turn.

- Classifiers: rejected if the candidate's accuracy on the anchor is more than
  ``tolerance_points`` (percentage points) below the reference's.
- Pose models: rejected if the candidate's median planar error on the anchor is more than
  ``pose_tolerance_mm`` above the reference's; ``None`` leaves pose models unchecked.

The forgetting measurement (``experiments.forgetting``) scores the pretraining run's ``test``
split, which the anchor never draws from: the gate does not see the figures that grade it.

Labels here are the pretraining's oracle labels, as in replay: pretraining may use the twin's
truth; the task loop and the backward flow never read it.
"""

from __future__ import annotations

import threading
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nesytamp.errors import NesytampError
from nesytamp.learning.samples import Sample
from nesytamp.learning.training.replay import ReplayError, Store, copy_inputs, pretrain_slice

ANCHOR_RULE = "anchor.pretrain"
"""``source_rule`` of the anchor's samples (their labels are the pretraining oracle's)."""


class AnchorError(NesytampError, ValueError):
    """An anchor that cannot be built (no pretraining labels, bad tolerances)."""


@dataclass(frozen=True)
class AnchorVerdict:
    """Whether a candidate kept the reference's figures on the anchor, why, and the figures."""

    accepted: bool
    reason: str
    metrics: Mapping[str, float]


def anchor_slice(
    pretrain_dir: str | Path,
    models: Iterable[str],
    per_model: int,
    seed: int,
    exclude: Iterable[str] = (),
    split: str = "train",
) -> dict[str, list[Sample]]:
    """``per_model`` samples per model (seeded, without replacement) from the ``split`` rows of
    a pretraining run's ``data/labels.jsonl``, leaving out the inputs in ``exclude`` (the
    replay slice's refs); fewer if fewer remain."""
    if isinstance(per_model, bool) or not isinstance(per_model, int) or per_model < 1:
        raise AnchorError(f"anchor: per_model must be an int >= 1, got {per_model!r}")
    try:
        # A stream of its own ("anchor/"): the replay slice draws from the same rows.
        return pretrain_slice(
            pretrain_dir, models, per_model, seed, split, exclude, ANCHOR_RULE, "anchor/"
        )
    except ReplayError as exc:
        raise AnchorError(str(exc).replace("replay:", "anchor:", 1)) from exc


class NominalAnchor:
    """The updater's ``anchor`` check (module docstring). Thread-safe: updates of different
    models may check at once; each model's reference figures are computed once."""

    def __init__(
        self,
        registry: Any,
        store: Any,
        samples: Mapping[str, Sequence[Sample]],
        tolerance_points: float = 1.0,
        pose_tolerance_mm: float | None = None,
    ) -> None:
        if not (tolerance_points >= 0.0):
            raise AnchorError(f"anchor: tolerance_points must be >= 0, got {tolerance_points}")
        if pose_tolerance_mm is not None and not (pose_tolerance_mm >= 0.0):
            raise AnchorError(f"anchor: pose_tolerance_mm must be >= 0, got {pose_tolerance_mm}")
        self.registry = registry
        self.store = store
        self.samples = {m: list(v) for m, v in samples.items()}
        for m, v in self.samples.items():
            if not v or any(s.model != m for s in v):
                raise AnchorError(f"anchor: samples under {m!r} empty or for another model")
        self.tolerance_points = float(tolerance_points)
        self.pose_tolerance_mm = pose_tolerance_mm
        # The reference: what each model serves now, when the run starts.
        self.reference = {m: registry.current_version(m) for m in self.samples}
        self._lock = threading.Lock()
        self._ref_metrics: dict[str, dict[str, float]] = {}

    def _score(self, model: str, module: Any) -> dict[str, float]:
        from nesytamp.perception.training import dataset_from_samples, evaluate

        spec = self.registry.spec(model)
        data = dataset_from_samples(spec, self.samples[model], self.store)
        return evaluate(spec, module, data)

    def input_refs(self) -> set[str]:
        """The sensor-store refs of the anchor's samples: what a retention policy keeps."""
        return {s.input_ref for samples in self.samples.values() for s in samples}

    def reference_metrics(self, model: str) -> dict[str, float]:
        """The reference version's figures on the anchor (computed once)."""
        with self._lock:
            if model not in self._ref_metrics:
                version = self.reference[model]
                if version is None:
                    raise AnchorError(f"anchor: no reference version of {model!r} was served")
                loaded = self.registry.load(model, version)
                self._ref_metrics[model] = self._score(model, loaded.module)
            return self._ref_metrics[model]

    def check(self, model: str, candidate: Any) -> AnchorVerdict:
        """Score ``candidate`` (a ``perception.registry.Candidate``) on ``model``'s anchor."""
        if model not in self.samples:
            return AnchorVerdict(True, f"anchor: {model} has no anchor samples", {})
        spec = self.registry.spec(model)
        ref = self.reference_metrics(model)
        cand = self._score(model, candidate.loaded(spec).module)
        ref_v = self.reference[model]
        if "accuracy" in cand:
            r, c = 100.0 * ref["accuracy"], 100.0 * cand["accuracy"]
            metrics = {"anchor_accuracy_reference": r, "anchor_accuracy_candidate": c}
            drop = r - c
            if not np.isfinite(c) or drop > self.tolerance_points:
                return AnchorVerdict(
                    False,
                    f"anchor: nominal accuracy {c:.1f} % < {r:.1f} % of {ref_v} by {drop:.1f} "
                    f"points (tolerance {self.tolerance_points:g}): forgets",
                    metrics,
                )
            return AnchorVerdict(
                True,
                f"anchor: nominal accuracy {c:.1f} % (reference {ref_v} {r:.1f} %)",
                metrics,
            )
        r, c = ref["err_xy_mm_median"], cand["err_xy_mm_median"]
        metrics = {"anchor_err_xy_mm_reference": r, "anchor_err_xy_mm_candidate": c}
        if self.pose_tolerance_mm is None:
            return AnchorVerdict(
                True, f"anchor: pose models unchecked (nominal error {c:.2f} mm)", metrics
            )
        if not np.isfinite(c) or c - r > self.pose_tolerance_mm:
            return AnchorVerdict(
                False,
                f"anchor: nominal pose error {c:.2f} mm > {r:.2f} mm of {ref_v} by more than "
                f"{self.pose_tolerance_mm:g} mm: forgets",
                metrics,
            )
        return AnchorVerdict(
            True, f"anchor: nominal pose error {c:.2f} mm (reference {ref_v} {r:.2f} mm)", metrics
        )


def make_anchor(
    registry: Any,
    store: Store,
    pretrain_dir: str | Path,
    models: Iterable[str],
    per_model: int,
    seed: int,
    exclude: Iterable[str] = (),
    tolerance_points: float = 1.0,
    pose_tolerance_mm: float | None = None,
) -> NominalAnchor:
    """Draw the anchor slice from ``pretrain_dir``, copy its inputs into ``store`` and build
    the check against the versions ``registry`` serves now."""
    from nesytamp.perception.store import SensorStore

    sl = anchor_slice(pretrain_dir, models, per_model, seed, exclude)
    try:
        with SensorStore(Path(pretrain_dir) / "data" / "sensors.sqlite") as source:
            copy_inputs([s for v in sl.values() for s in v], source, store)
    except ReplayError as exc:
        raise AnchorError(str(exc).replace("replay:", "anchor:", 1)) from exc
    return NominalAnchor(registry, store, sl, tolerance_points, pose_tolerance_mm)


__all__ = [
    "ANCHOR_RULE",
    "AnchorError",
    "AnchorVerdict",
    "NominalAnchor",
    "anchor_slice",
    "make_anchor",
]
