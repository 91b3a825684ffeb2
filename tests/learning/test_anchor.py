"""The nominal anchor: its slice is seeded and apart from replay's; a candidate that forgot the
pretraining condition is rejected, one that kept it is not; the updater applies it after the gate.
Real fine-tuning on the tiny synthetic Insert task of test_replay (condition A: engaged iff the
push resistance > 8 N; condition B, after a change: > 14 N)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from nesytamp.learning.buffer import SampleBuffer
from nesytamp.learning.samples import Sample
from nesytamp.learning.training.anchor import (
    ANCHOR_RULE,
    AnchorError,
    NominalAnchor,
    anchor_slice,
    make_anchor,
)
from nesytamp.learning.training.replay import pretrain_slice
from nesytamp.learning.training.updater import UpdateStatus, perception_updater
from nesytamp.perception.registry import ModelRegistry
from nesytamp.perception.store import SensorStore
from nesytamp.perception.training import (
    FinetuneConfig,
    TrainConfig,
    candidate_from_training,
    finetune,
    train,
)

from .test_replay import MODELS, _dataset, _pretrain_run, _task


def test_anchor_slice_is_seeded_train_only_and_apart_from_replay(tmp_path: Path) -> None:
    refs = _pretrain_run(tmp_path / "pre", n=40)
    replay = pretrain_slice(tmp_path / "pre", ["socketed"], per_model=10, seed=0)["socketed"]
    exclude = {s.input_ref for s in replay}
    sl = anchor_slice(tmp_path / "pre", ["socketed"], 12, seed=0, exclude=exclude)["socketed"]
    assert len(sl) == 12 and all(s.source_rule == ANCHOR_RULE for s in sl)
    picked = {s.input_ref for s in sl}
    assert not picked & exclude  # never a sample an update trains on
    assert refs[0] not in picked  # the test split (forgetting is measured there) is never used
    assert anchor_slice(tmp_path / "pre", ["socketed"], 12, 0, exclude) == {"socketed": sl}
    assert anchor_slice(tmp_path / "pre", ["socketed"], 12, 1, exclude) != {"socketed": sl}
    # Fewer rows than asked: all that remain (39 train rows less the 10 replayed).
    assert len(anchor_slice(tmp_path / "pre", ["socketed"], 99, 0, exclude)["socketed"]) == 29
    with pytest.raises(AnchorError, match="per_model must be an int >= 1"):
        anchor_slice(tmp_path / "pre", ["socketed"], 0, 0)
    with pytest.raises(AnchorError, match="no 'train' rows labelling 'target_aim'"):
        anchor_slice(tmp_path / "pre", ["target_aim"], 5, 0)
    with pytest.raises(AnchorError, match="no pretraining labels"):
        anchor_slice(tmp_path / "nowhere", ["socketed"], 5, 0)


def _pretrained_on_a(tmp_path: Path):
    """A registry serving a socketed model trained on condition A; the store, A's anchor
    samples (their own draws, not trained on) and B's new samples."""
    rng = np.random.default_rng(0)
    a_train, a_anchor = _task(rng, 300, False, 8.0), _task(rng, 200, False, 8.0)
    b_new = _task(rng, 75, True, 14.0)
    store = SensorStore(tmp_path / "s.sqlite")
    registry = ModelRegistry(tmp_path / "models")
    cfg = TrainConfig(epochs=60, batch_size=32)
    module, metrics = train("socketed", _dataset(a_train), cfg, seed=0)
    cand = candidate_from_training("socketed", module, _dataset(a_train), metrics, cfg, 0)
    registry.promote("socketed", registry.register(cand))
    anchor_refs = store.put_many([(r.KIND, *r.to_arrays()) for r, _ in a_anchor])
    anchor = [
        Sample("socketed", ref, (y,), ANCHOR_RULE, f"a{i}")
        for i, (ref, (_, y)) in enumerate(zip(anchor_refs, a_anchor, strict=True))
    ]
    b_refs = store.put_many([(r.KIND, *r.to_arrays()) for r, _ in b_new])
    new = [
        Sample("socketed", ref, (y,), "rule", f"t{i}")
        for i, (ref, (_, y)) in enumerate(zip(b_refs, b_new, strict=True))
    ]
    return registry, store, anchor, new


def test_anchor_rejects_a_candidate_that_forgot_and_keeps_one_that_did_not(
    tmp_path: Path,
) -> None:
    registry, store, anchor_samples, new = _pretrained_on_a(tmp_path)
    try:
        anchor = NominalAnchor(registry, store, {"socketed": anchor_samples}, 1.0)
        ref = anchor.reference_metrics("socketed")
        assert ref["accuracy"] > 0.95
        # Fine-tuned on B alone: moves A's boundary (test_replay measured 9.5 points).
        forgot = finetune(registry, "socketed", new, store, FinetuneConfig(), 1, None)
        verdict = anchor.check("socketed", forgot)
        assert not verdict.accepted, verdict
        assert "forgets" in verdict.reason and "tolerance 1" in verdict.reason
        drop = (
            verdict.metrics["anchor_accuracy_reference"]
            - verdict.metrics["anchor_accuracy_candidate"]
        )
        assert drop > 1.0
        # A candidate that learnt nothing new (a vanishing rate) keeps the reference's accuracy.
        still = FinetuneConfig(epochs=1, lr=1e-12)
        kept = finetune(registry, "socketed", new, store, still, 1, None)
        verdict = anchor.check("socketed", kept)
        assert verdict.accepted, verdict
        assert verdict.metrics["anchor_accuracy_candidate"] == pytest.approx(100 * ref["accuracy"])
        # A generous tolerance lets the forgetful one through: the rule is the tolerance.
        assert (
            NominalAnchor(registry, store, {"socketed": anchor_samples}, 100.0)
            .check("socketed", forgot)
            .accepted
        )
        # A model without anchor samples is not checked.
        assert anchor.check("target_aim", kept).accepted
        with pytest.raises(AnchorError, match="tolerance_points must be >= 0"):
            NominalAnchor(registry, store, {"socketed": anchor_samples}, float("nan"))
    finally:
        store.close()


def test_the_updater_rejects_a_gate_passing_candidate_that_forgets(tmp_path: Path) -> None:
    """With the gate on, the B samples' held-out part says the candidate is better (it learnt
    B); the anchor says it forgot A: rejected, registered with both verdicts in its lineage."""
    registry, store, anchor_samples, new = _pretrained_on_a(tmp_path)
    buf = SampleBuffer(tmp_path / "b.sqlite", MODELS)
    try:
        served = registry.current_version("socketed")
        anchor = NominalAnchor(registry, store, {"socketed": anchor_samples}, 1.0)
        up = perception_updater(
            buf, registry, store, threshold=75, gate=True, cfg=FinetuneConfig(), seed=1,
            anchor=anchor,
        )  # fmt: skip
        up.submit(new)
        up.on_task_end()
        assert up.wait_idle(120)
        (event,) = up.events()
        assert event.status is UpdateStatus.REJECTED, event.reason
        assert "gate: held-out loss" in event.reason and "<=" in event.reason  # gate: better
        assert "anchor: nominal accuracy" in event.reason and "forgets" in event.reason
        assert registry.current_version("socketed") == served  # nothing promoted
        card = registry.card("socketed", event.version)
        gate = json.loads(json.dumps(card.lineage))["gate"]
        assert gate["anchor"] is True and gate["accepted"] is False
        assert (
            event.metrics["anchor_accuracy_candidate"] < event.metrics["anchor_accuracy_reference"]
        )
        up.close(60)
    finally:
        buf.close()
        store.close()


def test_make_anchor_copies_its_inputs_into_the_run_store(tmp_path: Path) -> None:
    _pretrain_run(tmp_path / "pre", n=20)
    registry = ModelRegistry(tmp_path / "models")
    with SensorStore(tmp_path / "run.sqlite") as store:
        anchor = make_anchor(registry, store, tmp_path / "pre", ["socketed"], 8, seed=2)
        (samples,) = anchor.samples.values()
        assert len(samples) == 8 and all(s.input_ref in store for s in samples)
        assert anchor.reference == {"socketed": None}  # nothing served yet
        with pytest.raises(AnchorError, match="no reference version"):
            anchor.reference_metrics("socketed")
