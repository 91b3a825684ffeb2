"""Replay against forgetting: the reservoir, the pretraining slice, the updater wiring, and a
measured forgetting difference with the real fine-tuning on a tiny synthetic task."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from nesytamp.domain import load_domain
from nesytamp.execution.records import PUSH_DIRECTIONS
from nesytamp.learning.buffer import SampleBuffer
from nesytamp.learning.samples import Sample, model_kinds
from nesytamp.learning.training.replay import (
    PRETRAIN_RULE,
    ReplayError,
    ReplayReservoir,
    copy_inputs,
    pretrain_slice,
)
from nesytamp.learning.training.updater import UpdateStatus, perception_updater
from nesytamp.perception.registry import ModelRegistry
from nesytamp.perception.specs import MODEL_SPECS
from nesytamp.perception.store import SensorStore
from nesytamp.perception.training import (
    ArrayDataset,
    FinetuneConfig,
    TrainConfig,
    candidate_from_training,
    evaluate,
    finetune,
    train,
)
from tests.perception import synth

MODELS = model_kinds(load_domain().neural())
SPEC = MODEL_SPECS["socketed"]


@pytest.fixture(autouse=True)
def one_torch_thread():
    # Small nets on a shared 2-core machine: one intra-op thread avoids oversubscription.
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _samples(n: int, model: str = "socketed", start: int = 0) -> list[Sample]:
    return [
        Sample(model, f"ref/{start + i}", (float(i % 2),), "r", f"t{start + i}") for i in range(n)
    ]


def _consume_all(buffer: SampleBuffer, model: str, version: str) -> None:
    buffer.mark_consumed([s.id for s in buffer.pending(model)], version)


# --- the reservoir ---------------------------------------------------------------------------


def test_reservoir_holds_consumed_samples_only_up_to_capacity(tmp_path: Path) -> None:
    buf = SampleBuffer(tmp_path / "b.sqlite", MODELS)
    try:
        buf.append_many(_samples(30))
        res = ReplayReservoir(buf, capacity=50, seed=1)
        assert res("socketed") == []  # nothing consumed yet: nothing earlier to replay
        _consume_all(buf, "socketed", "v2")
        buf.append_many(_samples(40, start=30))  # pending: the next update's own data
        got = res("socketed")
        assert sorted(s.input_ref for s in got) == sorted(f"ref/{i}" for i in range(30))
        _consume_all(buf, "socketed", "v3")
        got = res("socketed")
        assert len(got) == 50 and len({s.input_ref for s in got}) == 50
        assert res.sizes()["socketed"] == {"reservoir": 50, "offered": 70, "pretrain": 0}
        # Same seed, same buffer: the same reservoir; another seed: another one.
        again = ReplayReservoir(buf, capacity=50, seed=1)
        assert [s.input_ref for s in again("socketed")] == [s.input_ref for s in got]
        other = ReplayReservoir(buf, capacity=50, seed=2)
        assert [s.input_ref for s in other("socketed")] != [s.input_ref for s in got]
        assert res("above_screw") == []
    finally:
        buf.close()


def test_reservoir_is_uniform_and_skips_held_out_samples(tmp_path: Path) -> None:
    buf = SampleBuffer(tmp_path / "b.sqlite", MODELS)
    try:
        ids = buf.append_many(_samples(400))
        buf.mark_consumed(ids, "v2")
        # Algorithm R: every offered sample is kept with probability capacity / offered.
        counts = np.zeros(400)
        for seed in range(60):
            for s in ReplayReservoir(buf, capacity=100, seed=seed)("socketed"):
                counts[int(s.input_ref.split("/")[1])] += 1
        quarter = counts.reshape(4, 100).mean(axis=1) / 60
        np.testing.assert_allclose(quarter, 0.25, atol=0.03)
        held = ReplayReservoir(buf, capacity=400, holdout_every=5)("socketed")
        kept_ids = {ids[int(s.input_ref.split("/")[1])] for s in held}
        assert kept_ids and all(i % 5 for i in kept_ids) and len(kept_ids) == 320
    finally:
        buf.close()


# --- the pretraining slice -------------------------------------------------------------------


def _pretrain_run(root: Path, n: int = 12) -> list[str]:
    rng = np.random.default_rng(0)
    data = root / "data"
    data.mkdir(parents=True)
    with SensorStore(data / "sensors.sqlite") as store:
        refs = [store.put_record(synth.insert_record(rng, bool(i % 2))) for i in range(n)]
    rows = [
        {"ref": r, "kind": "insert", "job": "insert-000", "split": "test" if i == 0 else "train",
         "task_index": i, "screw_id": "s0", "labels": {"socketed": [float(i % 2)]}, "truth": {}}
        for i, r in enumerate(refs)
    ]  # fmt: skip
    (data / "labels.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    return refs


def test_pretrain_slice_is_fixed_seeded_and_copied_with_its_refs(tmp_path: Path) -> None:
    refs = _pretrain_run(tmp_path / "pre")
    sl = pretrain_slice(tmp_path / "pre", ["socketed"], per_model=5, seed=3)
    (socketed,) = sl.values()
    assert len(socketed) == 5 and all(s.source_rule == PRETRAIN_RULE for s in socketed)
    assert refs[0] not in {s.input_ref for s in socketed}  # the test split is never replayed
    assert {s.label for s in socketed} <= {(0.0,), (1.0,)}
    assert pretrain_slice(tmp_path / "pre", ["socketed"], 5, seed=3) == sl
    assert len(pretrain_slice(tmp_path / "pre", ["socketed"], 50)["socketed"]) == 11
    with (
        SensorStore(tmp_path / "pre/data/sensors.sqlite") as src,
        SensorStore(tmp_path / "run.sqlite") as dst,
    ):
        assert copy_inputs(socketed, src, dst) == 5
        assert all(s.input_ref in dst for s in socketed)  # same content, same ref
        assert copy_inputs(socketed, src, dst) == 0
        np.testing.assert_array_equal(
            dst.get(socketed[0].input_ref).arrays["wrench_log"],
            src.get(socketed[0].input_ref).arrays["wrench_log"],
        )
    with pytest.raises(ReplayError, match="no 'train' rows labelling 'target_aim'"):
        pretrain_slice(tmp_path / "pre", ["target_aim"], 5)
    with pytest.raises(ReplayError, match="no pretraining labels"):
        pretrain_slice(tmp_path / "nowhere", ["socketed"], 5)


# --- forgetting, measured ---------------------------------------------------------------------


def _record(rng: np.random.Generator, resistance_n: float, shifted: bool):
    """An Insert record whose push test meets ``resistance_n`` in every direction; a
    ``shifted`` record (the new condition) carries a +0.3 N·m Tz offset through its logs."""
    base = synth.insert_record(rng, True)
    res = resistance_n + rng.normal(0, 0.3, 4)
    pw = np.zeros((4, 6))
    pw[:, :2] = -res[:, None] * PUSH_DIRECTIONS
    pw[:, 2] = 10.0
    push = replace(base.push, wrench=pw, max_force_n=np.abs(res) + 1)
    wl = np.array(base.wrench_log)
    if shifted:
        wl[:, 5] += 0.3
    return replace(base, push=push, wrench_log=wl)


def _task(rng, n: int, shifted: bool, boundary_n: float):
    """(record, label): label 1 iff the push resistance exceeds ``boundary_n``."""
    out = []
    for _ in range(n):
        r = float(rng.uniform(0.0, 20.0))
        out.append((_record(rng, r, shifted), float(r > boundary_n)))
    return out


def _dataset(pairs) -> ArrayDataset:
    x = np.stack([SPEC.featurise(*r.to_arrays()) for r, _ in pairs])
    return ArrayDataset(x, np.array([int(y) for _, y in pairs]))


def test_replay_forgets_less_than_fine_tuning_on_new_samples_only(tmp_path: Path) -> None:
    """Condition A (pretraining): engaged iff the push resistance > 8 N. Condition B (after a
    change, recognisable by a torque offset): the threshold is 14 N. Fine-tuning on 75 B
    samples alone moves the boundary for A too; replaying 75 A samples keeps it."""
    rng = np.random.default_rng(0)
    a_train, a_test = _task(rng, 300, False, 8.0), _task(rng, 300, False, 8.0)
    b_new, b_test = _task(rng, 75, True, 14.0), _task(rng, 200, True, 14.0)
    store = SensorStore(tmp_path / "s.sqlite")
    registry = ModelRegistry(tmp_path / "models")
    try:
        a_refs = store.put_many([(r.KIND, *r.to_arrays()) for r, _ in a_train])
        b_refs = store.put_many([(r.KIND, *r.to_arrays()) for r, _ in b_new])
        cfg = TrainConfig(epochs=60, batch_size=32)
        module, metrics = train("socketed", _dataset(a_train), cfg, seed=0)
        cand = candidate_from_training("socketed", module, _dataset(a_train), metrics, cfg, 0)
        registry.promote("socketed", registry.register(cand))
        acc_a0 = evaluate(SPEC, module, _dataset(a_test))["accuracy"]
        assert acc_a0 > 0.95
        b_labels = [y for _, y in b_new]
        a_labels = [y for _, y in a_train]
        new = [Sample("socketed", b_refs[i], (b_labels[i],), "rule", f"t{i}") for i in range(75)]
        pre = [
            Sample("socketed", a_refs[i], (a_labels[i],), PRETRAIN_RULE, f"p{i}") for i in range(75)
        ]
        forgetting = {}
        learnt = {}
        for name, replay in (("none", None), ("replay", pre)):
            drops, b_acc = [], []
            for seed in (1, 2):
                c = finetune(registry, "socketed", new, store, FinetuneConfig(), seed, replay)
                m = c.loaded(SPEC).module
                drops.append(acc_a0 - evaluate(SPEC, m, _dataset(a_test))["accuracy"])
                b_acc.append(evaluate(SPEC, m, _dataset(b_test))["accuracy"])
                assert c.metrics["n_replay"] == (0 if replay is None else 75)
            forgetting[name] = 100 * float(np.mean(drops))  # points of accuracy on A
            learnt[name] = float(np.mean(b_acc))
        print(f"forgetting (points): {forgetting}; accuracy on B: {learnt}")  # for -s runs
        # Measured (seed 0 data, finetune seeds 1-2): 9.5 points lost without replay, 4.7 with.
        assert forgetting["none"] >= 5.0, forgetting
        assert forgetting["none"] - forgetting["replay"] >= 3.0, forgetting
        assert learnt["replay"] >= 0.95 and learnt["none"] >= 0.95, learnt  # B learnt either way
    finally:
        store.close()


# --- the updater wiring -----------------------------------------------------------------------


def test_updater_mixes_reservoir_and_pretraining_slice(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    store = SensorStore(tmp_path / "s.sqlite")
    registry = ModelRegistry(tmp_path / "models")
    buf = SampleBuffer(tmp_path / "b.sqlite", MODELS)
    try:
        pairs = [(synth.insert_record(rng, bool(i % 2)), float(i % 2)) for i in range(60)]
        module, metrics = train("socketed", _dataset(pairs), TrainConfig(epochs=2), seed=0)
        cand = candidate_from_training(
            "socketed", module, _dataset(pairs), metrics, TrainConfig(), 0
        )
        registry.promote("socketed", registry.register(cand))
        refs = store.put_many([(r.KIND, *r.to_arrays()) for r, _ in pairs])
        pre = [
            Sample("socketed", refs[i], (pairs[i][1],), PRETRAIN_RULE, f"p{i}") for i in range(10)
        ]
        reservoir = ReplayReservoir(buf, capacity=8, pretrain={"socketed": pre}, seed=4)
        up = perception_updater(
            buf, registry, store, threshold=20, cfg=FinetuneConfig(epochs=2), seed=0,
            replay=reservoir,
        )  # fmt: skip

        def task_samples(k: int) -> list[Sample]:
            out = []
            for i in range(20):
                engaged = bool(rng.integers(0, 2))
                ref = store.put_record(synth.insert_record(rng, engaged))
                out.append(Sample("socketed", ref, (float(engaged),), "rule", f"u{k}/{i}"))
            return out

        up.submit(task_samples(0))
        assert up.wait_idle(60)
        up.submit(task_samples(1))
        assert up.wait_idle(60)
        first, second = up.events()
        assert first.status is second.status is UpdateStatus.PROMOTED
        # First update: nothing consumed before it, so only the pretraining slice (10).
        assert first.metrics["n_replay"] == 10 and first.metrics["n_new"] == 20
        # Second: the reservoir of the first update's 20 samples (capacity 8) + the slice.
        assert second.metrics["n_replay"] == 18
        assert reservoir.sizes()["socketed"] == {"reservoir": 8, "offered": 20, "pretrain": 10}
        up.close(60)
    finally:
        buf.close()
        store.close()
