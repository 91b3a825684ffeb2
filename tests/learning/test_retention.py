"""The sensor store's retention policy: a referenced record survives, an unreferenced old one
goes, a dropped one gives an error naming the policy, nothing recent or copied in is touched;
the training samples of a served version and its K nearest ancestors stay, older ancestors'
go; and in closed-loop runs every record a component still reads stays readable."""

from __future__ import annotations

import numpy as np
import pytest

from nesytamp.learning.buffer import SampleBuffer, UpdateRecord
from nesytamp.learning.retention import RetentionPolicy, TrainingData
from nesytamp.learning.samples import Sample, model_kinds
from nesytamp.perception.store import RecordDroppedError, SensorStore


def _put(store: SensorStore, task_id: str, k: int = 0) -> str:
    arrays = {"depth": np.full((4, 4), k, dtype=np.float32)}
    return store.put("rgbd", arrays, {"task_id": task_id, "k": k})


class _Holder:
    def __init__(self, refs: set[str]) -> None:
        self.refs = refs

    def input_refs(self) -> set[str]:
        return self.refs


def test_a_sweep_drops_only_old_unreferenced_loop_records(tmp_path) -> None:
    store = SensorStore(tmp_path / "s.sqlite")
    refs = [_put(store, f"task{t:05d}", t) for t in range(10)]
    copied = _put(store, "vision-001/12", 99)  # a pretraining input copied in for replay
    policy = RetentionPolicy(keep_tasks=5, every_tasks=5)
    assert policy.due(10) and not policy.due(7)
    n = policy.sweep(store, [_Holder({refs[1]})], tasks_done=10)
    assert n == 4  # tasks 0, 2, 3, 4
    assert store.dropped() == 4 and len(store) == 7
    assert refs[1] in store and copied in store and all(r in store for r in refs[5:])
    for t in (0, 2, 3, 4):
        with pytest.raises(RecordDroppedError, match="retention policy: keep the last 5 tasks"):
            store.get(refs[t])
        with pytest.raises(KeyError, match=f"task {t}"):  # still a KeyError for callers
            store.get(refs[t])
    with pytest.raises(KeyError, match="is not in the store") as info:
        store.get("rgbd:" + "0" * 24)
    assert not isinstance(info.value, RecordDroppedError)
    # The same input sensed again is stored again and readable.
    assert _put(store, "task00000", 0) == refs[0] and store.get(refs[0]).meta["k"] == 0
    store.close()


def test_the_policy_is_checked_and_zero_keeps_everything(tmp_path) -> None:
    assert RetentionPolicy().every_tasks == 25 and RetentionPolicy(keep_tasks=4).every_tasks == 1
    with pytest.raises(ValueError, match="keep_tasks"):
        RetentionPolicy(keep_tasks=-1)
    with pytest.raises(ValueError, match="every_tasks"):
        RetentionPolicy(every_tasks=0)
    store = SensorStore(tmp_path / "s.sqlite")
    _put(store, "task00000")
    off = RetentionPolicy(keep_tasks=0)
    assert not off.due(100) and off.sweep(store, [], 100) == 0 and len(store) == 1
    store.close()


def test_buffer_replay_and_anchor_refs_are_kept(tmp_path) -> None:
    from nesytamp.domain import load_domain

    store = SensorStore(tmp_path / "s.sqlite")
    buf = SampleBuffer(tmp_path / "b.sqlite", model_kinds(load_domain().neural()))
    old = [_put(store, "task00000", k) for k in range(3)]
    buf.append(Sample("target_aim", old[0], (1.0,), "test", "task00000"))
    assert buf.input_refs() == {old[0]}
    RetentionPolicy(keep_tasks=1).sweep(store, [buf, _Holder({old[2]})], tasks_done=5)
    assert old[0] in store and old[2] in store and old[1] not in store
    buf.close()
    store.close()


def _lineage_buffer(tmp_path, store: SensorStore) -> tuple[SampleBuffer, dict[str, list[str]]]:
    """A target_aim buffer whose updates are v1 <- v2 <- v3 promoted, then r4 rejected (parent
    v3), with one pending sample and one socketed sample of a model never promoted: refs by
    the version that consumed them ("pending" for none)."""
    from nesytamp.domain import load_domain

    buf = SampleBuffer(tmp_path / "b.sqlite", model_kinds(load_domain().neural()))
    refs: dict[str, list[str]] = {}
    parents = {"v1": None, "v2": "v1", "v3": "v2", "r4": "v3"}
    for k, (version, parent) in enumerate(parents.items()):
        rs = [_put(store, f"task{k:05d}", 10 * k + j) for j in range(2)]
        ids = buf.append_many([Sample("target_aim", r, (1.0,), "test", "t") for r in rs])
        status = "rejected" if version.startswith("r") else "promoted"
        buf.record_update(
            UpdateRecord(version, "target_aim", parent, status, "", tuple(ids), (), tuple(ids),
                         {}, {}, 1.0, 2.0)
        )  # fmt: skip
        refs[version] = rs
    refs["pending"] = [_put(store, "task00004", 40)]
    buf.append(Sample("target_aim", refs["pending"][0], (0.0,), "test", "t"))
    refs["socketed"] = [_put(store, "task00004", 41)]
    sid = buf.append(Sample("socketed", refs["socketed"][0], (0.0,), "test", "t"))
    buf.record_update(
        UpdateRecord("s1", "socketed", None, "rejected", "", (sid,), (), (sid,), {}, {}, 1, 2)
    )
    return buf, refs


def test_the_served_version_and_its_k_ancestors_keep_their_training_inputs(tmp_path) -> None:
    store = SensorStore(tmp_path / "s.sqlite")
    buf, refs = _lineage_buffer(tmp_path, store)
    # Always kept: pending, the served v3, the rejected r4 after it, and a model none of whose
    # updates was promoted (nothing to tell its training data from the rest).
    always = {*refs["v3"], *refs["r4"], *refs["pending"], *refs["socketed"]}
    assert buf.training_refs(0) == always
    assert buf.training_refs(1) == always | set(refs["v2"])
    assert buf.training_refs(2) == buf.training_refs(9) == always | set(refs["v2"] + refs["v1"])
    # Hold-outs (buffer ids multiple of 3: ids 3 and 6 here, v2's first and r4's second) stay.
    assert buf.training_refs(0, holdout_every=3) == always | {refs["v2"][0]}
    with pytest.raises(ValueError, match="ancestors"):
        buf.training_refs(-1)
    # Through the policy: v1's records go (older than keep_tasks, v3's grandparent), named.
    policy = RetentionPolicy(keep_tasks=1, keep_ancestors=1)
    assert policy.sweep(store, [TrainingData(buf, 1, None)], tasks_done=5) == 2
    for r in refs["v1"]:
        with pytest.raises(RecordDroppedError, match="its 1 nearest ancestors"):
            store.get(r)
    assert all(r in store for r in always | set(refs["v2"]))
    buf.close()
    store.close()


@pytest.mark.slow
def test_in_a_closed_loop_run_every_sample_keeps_its_record(tmp_path) -> None:
    import json

    from nesytamp.experiments.closed_loop import ClosedLoopRun, RunConfig
    from nesytamp.perception.shipped import install_shipped

    pre = tmp_path / "pre"
    install_shipped(pre)
    config = RunConfig(
        seed=3, scenario="camera", max_tasks=4, threshold=1000, retention_tasks=1,
        pretrained=str(pre), sync_updates=True,
    )  # fmt: skip
    run = ClosedLoopRun(config, tmp_path / "run")
    run.run()
    store = SensorStore(tmp_path / "run" / "sensors.sqlite")
    for s in (s for m in run.buffer.models for s in run.buffer.all(m)):
        store.get(s.sample.input_ref)  # raises if a sample's record was dropped
    traces = [json.loads(x) for x in (tmp_path / "run/traces.jsonl").read_text().splitlines()]
    refs = {
        pv["input_ref"]
        for t in traces
        for step in t["steps"]
        for pv in (step.get("preconditions") or {}).values()
        if pv.get("input_ref")
    }
    last = {
        pv["input_ref"]
        for step in traces[-1]["steps"]
        for pv in (step.get("preconditions") or {}).values()
        if pv.get("input_ref")
    }
    assert store.dropped() > 0
    assert all(r in store for r in last)  # the last task's records are all there
    assert len([r for r in refs if r not in store]) > 0  # and older unreferenced ones are gone
    store.close()
    run.buffer.close()
