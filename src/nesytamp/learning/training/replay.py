"""Replay against forgetting: every continual update mixes its new samples with earlier data.

The paper cites catastrophic forgetting as the core risk of continual learning, but fine-tunes
on the new self-labelled samples alone. Those samples are skewed (the corrections of one
disturbance, often mostly one label), so the model drifts away from what pretraining taught it.
``ReplayReservoir`` is the updater's ``replay`` source (``ContinualUpdater(replay=...)``): for
the model being updated it returns

- a **reservoir** of earlier buffer samples: every sample an earlier update consumed enters a
  uniform reservoir sample of ``capacity`` (Vitter's algorithm R, seeded per model, fed in
  buffer-id order, so the same run gives the same reservoir); samples held out for the gate
  (``holdout_every``, the updater's rule) never enter it, so the gate never validates on data a
  candidate trained on;
- a **fixed slice of the pretraining data** (``pretrain``: ``Sample``s whose inputs are in the
  run's sensor store), the same for every update: the anchor to the nominal condition.

``perception.training.finetune`` appends them to the new samples (one epoch sees each once).
The pretraining slice is read from a pretraining run's ``data/labels.jsonl`` by
``pretrain_slice`` and its inputs copied into the run's store by ``copy_inputs`` (refs are
content hashes, so a copied input keeps its ref).
"""

from __future__ import annotations

import json
import threading
import zlib
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from nesytamp.errors import NesytampError
from nesytamp.learning.buffer import SampleBuffer
from nesytamp.learning.evidence import StoreReader
from nesytamp.learning.samples import Sample

PRETRAIN_RULE = "replay.pretrain"
"""``source_rule`` of the pretraining samples replayed (their labels are the oracle's)."""


class ReplayError(NesytampError, ValueError):
    """Replay data that cannot be used (missing pretraining labels, an input that cannot be
    copied between stores)."""


class Store(StoreReader, Protocol):
    """The sensor store operations replay needs (``perception.store.SensorStore``): reading,
    and copying records in."""

    def put_many(self, items: Sequence[tuple[str, Any, Any]]) -> list[str]: ...


def seed_sequence(seed: int, model: str) -> np.random.SeedSequence:
    """The seeded stream of ``model``'s draws (replay; the anchor salts ``model``)."""
    return np.random.SeedSequence([seed, zlib.crc32(model.encode())])


def pretrain_slice(
    pretrain_dir: str | Path,
    models: Iterable[str],
    per_model: int,
    seed: int = 0,
    split: str = "train",
    exclude: Iterable[str] = (),
    rule: str = PRETRAIN_RULE,
    stream: str = "",
) -> dict[str, list[Sample]]:
    """``per_model`` samples of each model drawn (seeded, without replacement) from the
    ``split`` rows of a pretraining run's ``data/labels.jsonl`` (``pretraining.pretrain``),
    leaving out the inputs in ``exclude``; fewer if the run has fewer. Inputs are refs into
    that run's ``data/sensors.sqlite``. ``rule`` is the samples' ``source_rule``; ``stream``
    salts the draw (the nominal anchor draws its own slice, ``learning.training.anchor``)."""
    if per_model < 0:
        raise ReplayError(f"replay: per_model must be >= 0, got {per_model}")
    path = Path(pretrain_dir) / "data" / "labels.jsonl"
    if not path.is_file():
        raise ReplayError(f"replay: no pretraining labels at {path}")
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    skip = set(exclude)
    out: dict[str, list[Sample]] = {}
    for model in sorted(set(models)):
        mine = [
            r
            for r in rows
            if r.get("split") == split and model in r.get("labels", {}) and r["ref"] not in skip
        ]
        if not mine:
            raise ReplayError(f"replay: {path} has no {split!r} rows labelling {model!r}")
        rng = np.random.default_rng(seed_sequence(seed, stream + model))
        pick = sorted(rng.choice(len(mine), size=min(per_model, len(mine)), replace=False))
        out[model] = [
            Sample(
                model=model,
                input_ref=mine[i]["ref"],
                label=tuple(mine[i]["labels"][model]),
                source_rule=rule,
                task_id=f"pretrain/{mine[i]['job']}/{mine[i]['task_index']}",
                meta={"split": split},
            )
            for i in pick
        ]
    return out


def copy_inputs(samples: Iterable[Sample], source: Store, target: Store) -> int:
    """Copy the stored inputs of ``samples`` from ``source`` into ``target`` (one transaction)
    unless already there; returns how many were copied. The copy must keep its ref."""
    refs = sorted({s.input_ref for s in samples if s.input_ref not in target})
    items = []
    for ref in refs:
        stored = source.get(ref)
        items.append((stored.kind, dict(stored.arrays), dict(stored.meta)))
    new = target.put_many(items) if items else []
    for old, got in zip(refs, new, strict=True):
        if old != got:
            raise ReplayError(f"replay: input {old} got ref {got} in the target store")
    return len(refs)


class ReplayReservoir:
    """The updater's ``replay`` source (module docstring): ``reservoir(model)`` returns the
    earlier samples to mix into model's update. Thread-safe (updates run in background
    threads)."""

    def __init__(
        self,
        buffer: SampleBuffer,
        capacity: int = 75,
        pretrain: Mapping[str, Sequence[Sample]] | None = None,
        seed: int = 0,
        holdout_every: int | None = None,
    ) -> None:
        if isinstance(capacity, bool) or not isinstance(capacity, int) or capacity < 0:
            raise ValueError(f"replay: capacity must be an int >= 0, got {capacity!r}")
        if holdout_every is not None and holdout_every < 2:
            raise ValueError(f"replay: holdout_every must be >= 2 or None, got {holdout_every}")
        self.buffer = buffer
        self.capacity = capacity
        self.pretrain = {m: list(v) for m, v in (pretrain or {}).items()}
        for m, samples in self.pretrain.items():
            if any(s.model != m for s in samples):
                raise ValueError(f"replay: pretraining samples under {m!r} for another model")
        self.seed = seed
        self.holdout_every = holdout_every
        self._lock = threading.Lock()
        self._reservoir: dict[str, list[Sample]] = {}
        self._seen: dict[str, int] = {}  # model -> samples offered to the reservoir
        self._offered: dict[str, set[int]] = {}  # model -> buffer ids offered
        self._rng: dict[str, np.random.Generator] = {}

    def _offer(self, model: str, sample: Sample) -> None:
        res = self._reservoir.setdefault(model, [])
        n = self._seen.get(model, 0)
        if n < self.capacity:
            res.append(sample)
        else:
            rng = self._rng.setdefault(
                model, np.random.default_rng(seed_sequence(self.seed, model))
            )
            j = int(rng.integers(0, n + 1))
            if j < self.capacity:
                res[j] = sample
        self._seen[model] = n + 1

    def refresh(self, model: str) -> None:
        """Offer every sample of ``model`` consumed by an update since the last refresh."""
        offered = self._offered.setdefault(model, set())
        for stored in self.buffer.all(model):  # id order: the same reservoir in a re-run
            if stored.id in offered or stored.pending:
                continue
            offered.add(stored.id)
            if self.holdout_every is not None and stored.id % self.holdout_every == 0:
                continue
            self._offer(model, stored.sample)

    def __call__(self, model: str) -> list[Sample]:
        with self._lock:
            self.refresh(model)
            return [*self._reservoir.get(model, []), *self.pretrain.get(model, [])]

    def input_refs(self) -> set[str]:
        """The sensor-store refs of every sample replay may still draw (reservoir and
        pretraining slice): what a retention policy keeps."""
        with self._lock:
            held = [*self._reservoir.values(), *self.pretrain.values()]
            return {s.input_ref for samples in held for s in samples}

    def sizes(self) -> dict[str, dict[str, int]]:
        """Per model: reservoir size, samples offered so far, pretraining slice size."""
        with self._lock:
            models = sorted(set(self._reservoir) | set(self.pretrain))
            return {
                m: {
                    "reservoir": len(self._reservoir.get(m, [])),
                    "offered": self._seen.get(m, 0),
                    "pretrain": len(self.pretrain.get(m, [])),
                }
                for m in models
            }


__all__ = [
    "PRETRAIN_RULE",
    "ReplayError",
    "ReplayReservoir",
    "copy_inputs",
    "pretrain_slice",
]
