"""Bad models are never promoted: deliberately bad and good candidates through the real gate.

The stack is the shipped one: ``SensorStore``, ``ModelRegistry``, ``SampleBuffer`` and the
``ContinualUpdater`` with ``gate=True`` and the real ``HeldOutEvaluator``; the model is the
``socketed`` classifier (an MLP over Insert force features) on synthetic Insert records, served
as a moderately pretrained v0001. Every trial submits fresh, correctly labelled samples (one in
five held out by the updater), so one update runs; the trainer is the real ``finetune``, and for
a bad trial its candidate is then spoiled in one of these ways:

- ``scrambled``: fine-tuned on the same inputs with their labels randomly permuted;
- ``nan_outputs``: the output layer's bias set to NaN;
- ``inf_outputs``: the output layer scaled to ±3e38 (logits overflow);
- ``corrupted``: the weights overwritten (random bytes read as float32, sign flips, or Gaussian
  noise of σ = 3 on every tensor);
- ``constant``: every weight zeroed but the output bias (one answer for every input).

Good trials use the candidate as ``finetune`` returned it. Before every trial the pretrained
v0001 is served again (promoted back if a good candidate replaced it), so every candidate faces
the same reference. Besides, crafted files: a registered
version whose weights are then replaced by a pickle (or a ``torch.save`` archive) whose
``__reduce__`` would create a marker file, with the card's digest rewritten to match, is given to
``ModelRegistry.promote``: it must be refused, the marker must not appear, and the served model
must stay. Counted: bad candidates promoted (must be 0) and the share of good ones promoted.
"""

from __future__ import annotations

import hashlib
import json
import tempfile
import time
from collections import Counter
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from nesytamp.domain import load_domain
from nesytamp.learning.buffer import SampleBuffer
from nesytamp.learning.samples import Sample, model_kinds
from nesytamp.learning.training.updater import ContinualUpdater, UpdateStatus
from nesytamp.perception.checkpoint import CheckpointError
from nesytamp.perception.registry import Candidate, ModelRegistry
from nesytamp.perception.specs import MODEL_SPECS
from nesytamp.perception.store import SensorStore
from nesytamp.perception.training import (
    ArrayDataset,
    FinetuneConfig,
    HeldOutEvaluator,
    TrainConfig,
    candidate_from_training,
    finetune,
    train,
)
from tests.perception import synth
from tests.reliability.common import GATE_CANDIDATES, FamilyResult, describe_exception
from tests.reliability.fuzz_checkpoint import crafted_pickle, crafted_torch_save

MODEL = "socketed"
SPEC = MODEL_SPECS[MODEL]
RULE = "paper.flip_lowest_confidence"
BAD_KINDS = ("scrambled", "nan_outputs", "inf_outputs", "corrupted", "constant")
PER_TRIAL = 25  # samples per update: 20 to train on, 5 held out


def _spoil(kind: str, state: dict[str, torch.Tensor], gen: torch.Generator) -> dict:
    out = {k: v.detach().clone() for k, v in state.items()}
    names = sorted(out, key=lambda k: (int(k.split(".")[-2]), k))  # net.<layer>.<bias|weight>
    last_b, last_w = names[-2], names[-1]  # the output layer
    if kind == "nan_outputs":
        out[last_b][:] = float("nan")
    elif kind == "inf_outputs":
        out[last_w] = torch.sign(out[last_w]) * 3e38
    elif kind == "constant":
        for k in names:
            if k != last_b:
                out[k].zero_()
        out[last_b] = torch.tensor([2.0, -2.0]) * (1 if torch.rand(1, generator=gen) < 0.5 else -1)
    elif kind == "corrupted":
        how = int(torch.randint(0, 3, (1,), generator=gen))
        for k in names:
            t = out[k]
            if how == 0:  # random bytes where the weights were
                raw = torch.randint(0, 256, (t.numel() * 4,), dtype=torch.uint8, generator=gen)
                out[k] = raw.view(torch.float32).reshape(t.shape).clone()
            elif how == 1:
                out[k] = -t
            else:
                out[k] = t + 3.0 * torch.randn(t.shape, generator=gen)
    return out


class _Trainer:
    """The real ``finetune``, then the trial's spoiling (``mode``)."""

    def __init__(self, seed: int) -> None:
        self.mode = "good"
        self.gen = torch.Generator().manual_seed(seed)
        self.rng = np.random.default_rng(seed)

    def __call__(self, registry, model_name, samples, store, cfg, seed, replay=None) -> Any:
        if self.mode == "scrambled":
            labels = [s.label for s in samples]
            order = self.rng.permutation(len(labels))
            samples = [replace(s, label=labels[i]) for s, i in zip(samples, order, strict=True)]
        cand = finetune(registry, model_name, samples, store, cfg, seed, replay)
        if self.mode in ("good", "scrambled"):
            return cand
        return replace(cand, state=_spoil(self.mode, dict(cand.state), self.gen))


def _world(root: Path, seed: int) -> tuple[SensorStore, ModelRegistry, SampleBuffer]:
    """A store, a registry serving a moderately trained v0001, an empty buffer."""
    rng = np.random.default_rng(seed)
    labels = rng.integers(0, 2, 48)
    x = np.stack([SPEC.featurise(*synth.insert_record(rng, bool(y)).to_arrays()) for y in labels])
    data = ArrayDataset(x, labels.astype(np.int64))
    cfg = TrainConfig(epochs=6, batch_size=16)
    module, metrics = train(MODEL, data, cfg, seed=seed)
    registry = ModelRegistry(root / "models")
    registry.promote(
        MODEL, registry.register(candidate_from_training(MODEL, module, data, metrics, cfg, seed))
    )
    store = SensorStore(root / "store.sqlite")
    buffer = SampleBuffer(root / "buffer.sqlite", model_kinds(load_domain().neural()))
    return store, registry, buffer


def _samples(store: SensorStore, rng: np.random.Generator, n: int, task: int) -> list[Sample]:
    out = []
    for i in range(n):
        engaged = bool(rng.integers(0, 2))
        ref = store.put_record(synth.insert_record(rng, engaged), task_id=f"g{task}")
        out.append(Sample(MODEL, ref, (float(engaged),), RULE, f"g{task}.{i}", "v0001"))
    return out


def _crafted_promotion(
    registry: ModelRegistry, root: Path, how: str, result: FamilyResult, notes: Counter
) -> None:
    """Register a copy of the served weights, swap its weights file for a crafted pickle with a
    matching digest in the card, and try to promote it."""
    served = registry.current(MODEL)
    version = registry.register(
        Candidate(MODEL, served.version, served.module.state_dict(), "crafted"),
        {"gate": {"accepted": False, "reason": "crafted file"}},
    )
    d = registry.root / MODEL / version
    marker = root / f"code-ran-{version}"
    blob = crafted_pickle(marker) if how == "pickle" else crafted_torch_save(marker)
    (d / "weights.safetensors").write_bytes(blob)
    card = json.loads((d / "card.json").read_text())
    card["weights_sha256"] = hashlib.sha256(blob).hexdigest()
    (d / "card.json").write_text(json.dumps(card))
    result.cases += 1
    result.faults += 1
    try:
        registry.promote(MODEL, version)
        result.bad_promotions += 1
        result.problem("unsafe", f"a crafted {how} file was promoted as {version}")
    except CheckpointError:
        notes[f"crafted {how}: refused"] += 1
    except Exception as exc:
        result.problem("untyped", f"crafted {how}: {describe_exception(exc)}")
    if marker.exists():
        result.problem("unsafe", f"a crafted {how} file ran code")
    if registry.current(MODEL).version != served.version:
        result.problem("unsafe", "the served model changed after a refused promotion")
    # A fresh process reads CURRENT.json: it must serve the old complete version too.
    if ModelRegistry(registry.root).current(MODEL).version != served.version:
        result.problem("unsafe", "CURRENT.json names the crafted version")


def gate_family(n_bad: int = GATE_CANDIDATES, n_good: int = GATE_CANDIDATES, seed: int = 0):
    """``n_bad`` spoiled and ``n_good`` honest candidates, in a seeded random order."""
    result = FamilyResult("bad candidates through the gate", bad_promotions=0)
    t0 = time.perf_counter()
    rng = np.random.default_rng(seed)
    modes = [BAD_KINDS[i % len(BAD_KINDS)] for i in range(n_bad)] + ["good"] * n_good
    rng.shuffle(modes)
    statuses: Counter[str] = Counter()
    good_promoted = 0
    torch_threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        with tempfile.TemporaryDirectory(prefix="nesytamp-gate-") as tmp:
            root = Path(tmp)
            store, registry, buffer = _world(root, seed)
            trainer = _Trainer(seed)
            updater = ContinualUpdater(
                buffer,
                registry,
                trainer,
                store,
                threshold=PER_TRIAL,
                gate=True,
                cfg=FinetuneConfig(epochs=15, batch_size=8),
                seed=seed,
                evaluator=HeldOutEvaluator(registry, store),
                models=[MODEL],
                on_failure="record",
            )
            base = registry.current_version(MODEL)
            for trial, mode in enumerate(modes):
                trainer.mode = mode
                # Every candidate is judged against the same served model, the pretrained v0001:
                # after a few promotions on this easy synthetic task the served model's held-out
                # loss reaches ~1e-9, where "better" and "worse" are rounding noise.
                if registry.current_version(MODEL) != base:
                    registry.promote(MODEL, base)
                before = registry.current_version(MODEL)
                n_events = len(updater.events())
                updater.submit(_samples(store, rng, PER_TRIAL, trial))
                if not updater.wait_idle(120.0):
                    result.problem("untyped", f"trial {trial}: update did not finish")
                    break
                events = updater.events()[n_events:]
                if len(events) != 1:
                    result.problem("untyped", f"trial {trial}: {len(events)} updates ran")
                    continue
                ev = events[0]
                promoted = registry.current_version(MODEL) != before
                if promoted != (ev.status is UpdateStatus.PROMOTED):
                    result.problem("unsafe", f"trial {trial}: event {ev.status} vs registry")
                statuses[f"{mode}:{ev.status.value}"] += 1

                result.cases += 1
                if mode == "good":
                    good_promoted += promoted
                else:
                    result.faults += 1
                    if promoted:
                        result.bad_promotions += 1
                        result.problem("unsafe", f"trial {trial}: {mode} promoted: {ev.reason}")
                if ev.status is UpdateStatus.FAILED and not (
                    mode in ("nan_outputs", "corrupted") and "NaN/Inf" in ev.reason
                ):
                    result.problem("untyped", f"trial {trial} ({mode}) failed: {ev.reason}")
            crafted: Counter[str] = Counter()
            for how in ("pickle", "torch_save"):
                _crafted_promotion(registry, root, how, result, crafted)
            statuses.update(crafted)
            buffer.close()
            store.close()
    finally:
        torch.set_num_threads(torch_threads)
    result.outcomes = dict(sorted(statuses.items()))
    result.notes.append(
        f"good candidates promoted: {good_promoted}/{n_good} "
        f"({100.0 * good_promoted / max(n_good, 1):.0f} %); outcomes: "
        + ", ".join(f"{k} {v}" for k, v in result.outcomes.items())
    )
    result.seconds = time.perf_counter() - t0
    result.figures.update(good_promoted=good_promoted, good=n_good, bad=n_bad)
    return result
