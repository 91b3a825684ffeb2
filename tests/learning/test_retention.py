"""The sensor store's retention policy: a referenced record survives, an unreferenced old one
goes, a dropped one gives an error naming the policy, nothing recent or copied in is touched;
and in a closed-loop run every buffer sample's record stays readable."""

from __future__ import annotations

import numpy as np
import pytest

from nesytamp.learning.buffer import SampleBuffer
from nesytamp.learning.retention import RetentionPolicy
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
