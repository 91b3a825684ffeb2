"""Training: loss goes down on tiny data, seeds reproduce, fine-tuning makes a Candidate."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nesytamp.learning.samples import Sample
from nesytamp.perception import features as fx
from nesytamp.perception.registry import ModelRegistry
from nesytamp.perception.specs import MODEL_SPECS
from nesytamp.perception.store import SensorStore
from nesytamp.perception.training import (
    ArrayDataset,
    FinetuneConfig,
    HeldOutEvaluator,
    TrainConfig,
    TrainingError,
    candidate_from_training,
    dataset_from_samples,
    finetune,
    train,
)
from tests.perception import synth


def _socketed_data(n: int, seed: int) -> ArrayDataset:
    rng = np.random.default_rng(seed)
    labels = rng.integers(0, 2, n)
    spec = MODEL_SPECS["socketed"]
    x = np.stack([spec.featurise(*synth.insert_record(rng, bool(y)).to_arrays()) for y in labels])
    return ArrayDataset(x, labels.astype(np.int64))


def _vision_data(n: int, seed: int) -> ArrayDataset:
    rng = np.random.default_rng(seed)
    spec = MODEL_SPECS["vision_pose"]
    xs, ys = [], []
    for _ in range(n):
        rec = synth.vision_capture(rng)
        arrays, meta = rec.to_arrays()
        xs.append(spec.featurise(arrays, meta))
        ys.append(rng.normal(0, 1, 5).astype(np.float32))
    return ArrayDataset(np.stack(xs), np.stack(ys))


def test_short_training_lowers_the_loss():
    data = _socketed_data(48, seed=0)
    _, metrics = train("socketed", data, TrainConfig(epochs=15, batch_size=16), seed=0)
    assert metrics["loss_final"] < 0.5 * metrics["loss_initial"]
    assert metrics["train_accuracy"] == 1.0
    vdata = _vision_data(12, seed=1)
    _, vm = train("vision_pose", vdata, TrainConfig(epochs=8, batch_size=4), seed=0)
    assert vm["loss_final"] < vm["loss_initial"]


def test_training_is_deterministic_for_a_seed():
    data = _socketed_data(24, seed=2)
    cfg = TrainConfig(epochs=3, batch_size=8)
    a, ma = train("socketed", data, cfg, seed=7)
    b, mb = train("socketed", data, cfg, seed=7)
    c, _ = train("socketed", data, cfg, seed=8)
    for k, v in a.state_dict().items():
        assert torch.equal(v, b.state_dict()[k])
    assert ma["loss_final"] == mb["loss_final"]
    assert any(not torch.equal(v, c.state_dict()[k]) for k, v in a.state_dict().items())


def test_dataset_checks_shapes_and_labels():
    data = _socketed_data(4, seed=0)
    with pytest.raises(TrainingError, match="inputs are"):
        train("socketed", ArrayDataset(data.x[:, :10], data.y), TrainConfig(epochs=1), seed=0)
    with pytest.raises(TrainingError, match="0/1 class indices"):
        train("socketed", ArrayDataset(data.x, data.y + 2), TrainConfig(epochs=1), seed=0)
    with pytest.raises(TrainingError, match="4 inputs but 3 targets"):
        ArrayDataset(data.x, data.y[:3])
    with pytest.raises(ValueError, match="epochs"):
        TrainConfig(epochs=0)


@pytest.fixture
def served(tmp_path):
    """A registry serving a socketed model pretrained on synthetic data, and a store."""
    reg = ModelRegistry(tmp_path / "models")
    data = _socketed_data(32, seed=3)
    cfg = TrainConfig(epochs=5, batch_size=16)
    module, metrics = train("socketed", data, cfg, seed=0)
    v = reg.register(candidate_from_training("socketed", module, data, metrics, cfg, 0))
    reg.promote("socketed", v)
    return reg, SensorStore(tmp_path / "sensors.sqlite")


def _flipped_samples(store: SensorStore, n: int, seed: int) -> list[Sample]:
    """Engaged-looking inputs labelled *not* socketed: what a flip correction would add when
    the condition changed; the fine-tune must move the model towards them."""
    rng = np.random.default_rng(seed)
    return [
        Sample(
            "socketed", store.put_record(synth.insert_record(rng, True)), (0.0,), "test", f"t{i}"
        )
        for i in range(n)
    ]


def test_finetune_returns_an_unpromoted_candidate_of_the_served_version(served):
    reg, store = served
    samples = _flipped_samples(store, 20, seed=4)
    x = dataset_from_samples(MODEL_SPECS["socketed"], samples, store).x
    before = reg.current("socketed").proba(x)
    cfg = FinetuneConfig(epochs=10, batch_size=8)
    cand = finetune(reg, "socketed", samples, store, cfg, seed=0)
    assert cand.parent_version == "v0001" and cand.model == "socketed"
    assert cand.metrics["loss_after"] < cand.metrics["loss_before"]
    assert cand.metrics["n_new"] == 20
    # The served model is untouched: same version, same outputs.
    assert reg.current("socketed").version == "v0001"
    np.testing.assert_array_equal(reg.current("socketed").proba(x), before)
    again = finetune(reg, "socketed", samples, store, cfg, seed=0)
    assert all(torch.equal(v, again.state[k]) for k, v in cand.state.items())
    v2 = reg.register(cand)
    assert reg.history("socketed", v2)[1].version == "v0001"


def test_finetune_with_replay_and_wrong_samples(served):
    reg, store = served
    samples = _flipped_samples(store, 6, seed=5)
    rng = np.random.default_rng(6)
    replay = [
        Sample("socketed", store.put_record(synth.insert_record(rng, False)), (0.0,), "r", "r")
        for _ in range(4)
    ]
    cand = finetune(reg, "socketed", samples, store, FinetuneConfig(epochs=2), 0, replay=replay)
    assert cand.metrics["n_replay"] == 4
    wrong = [Sample("disassembled", samples[0].input_ref, (1.0,), "x", "t")]
    with pytest.raises(TrainingError, match="given to 'socketed'"):
        finetune(reg, "socketed", wrong, store, FinetuneConfig(epochs=1), 0)
    unscrew_ref = store.put_record(synth.unscrew_record(rng))
    with pytest.raises(TrainingError, match="is a 'unscrew' record"):
        finetune(
            reg, "socketed", [Sample("socketed", unscrew_ref, (1.0,), "x", "t")], store,
            FinetuneConfig(epochs=1), 0,
        )  # fmt: skip


def test_pose_samples_are_turned_into_relative_targets(tmp_path):
    store = SensorStore(tmp_path / "s.sqlite")
    rec = synth.vision_capture(np.random.default_rng(0))
    ref = store.put_record(rec)
    label = (rec.tcp.x + 0.001, rec.tcp.y - 0.002, rec.tcp.z - 0.03, rec.tcp.yaw + 0.1)
    data = dataset_from_samples(
        MODEL_SPECS["vision_pose"], [Sample("vision_pose", ref, label, "x", "t")], store
    )
    np.testing.assert_allclose(data.y[0], fx.vision_pose_target(label, store.get(ref).meta))
    assert data.y[0][2] == pytest.approx(-30.0, abs=1e-3)


def test_held_out_evaluator_and_lineage(served):
    reg, store = served
    samples = _flipped_samples(store, 12, seed=7)
    cand = finetune(reg, "socketed", samples[:8], store, FinetuneConfig(epochs=15), seed=0)
    ev = HeldOutEvaluator(reg, store)
    # Held-out samples of the same shifted condition: the candidate must be better on them.
    assert ev.candidate_loss(cand, samples[8:]) < ev.served_loss("socketed", samples[8:])
    lineage = {"train_sample_ids": [1, 2], "metrics": {"holdout": float("nan")}}
    v = reg.register(cand, lineage)
    card = reg.card("socketed", v)
    assert card.lineage == {"train_sample_ids": [1, 2], "metrics": {"holdout": None}}


def test_a_classifier_with_nan_outputs_scores_zero_not_class_zero():
    """argmax over NaNs names class 0; a broken candidate must not score on the 0 labels."""
    import warnings

    from nesytamp.perception.training import evaluate

    data = _socketed_data(20, seed=5)
    data = ArrayDataset(data.x, np.zeros(len(data.y), dtype=np.int64))  # every label class 0
    module, _ = train("socketed", data, TrainConfig(epochs=1, batch_size=8), seed=0)
    with torch.no_grad():
        for p in module.parameters():
            p.fill_(float("nan"))
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no "invalid value encountered in cast"
        m = evaluate(MODEL_SPECS["socketed"], module, data)
    assert m["accuracy"] == 0.0
    assert m["ece"] == 0.0  # no finite row falls in a bin
