"""The durable sample buffer: round trips, typed errors, consumption, threads, SIGKILL."""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from nesytamp.domain import load_domain
from nesytamp.learning.buffer import (
    BufferSchemaError,
    ConsumeError,
    InvalidSampleError,
    SampleBuffer,
    UnknownModelError,
    UpdateRecord,
)
from nesytamp.learning.samples import Sample, model_kinds

MODELS = model_kinds(load_domain().neural())
# Kill-mid-append repetitions; a reliability run raises it (e.g. NESYTAMP_BUFFER_KILL_RUNS=500).
KILL_RUNS = int(os.environ.get("NESYTAMP_BUFFER_KILL_RUNS", "20"))


def pose_sample(i: int, model: str = "vision_pose") -> Sample:
    return Sample(
        model=model,
        input_ref=f"rgbd/{i}",
        label=(0.1 + i * 1e-4, 0.2, 0.05, 0.3),
        source_rule="paper.cross_modal",
        task_id=f"t{i}",
        model_version="vision_pose@0",
        meta={"step_index": 1, "estimate": [0.1, 0.2, 0.05, 0.0]},
    )


def flip_sample(i: int, model: str = "target_aim") -> Sample:
    return Sample(model, f"rgbd/{i}", (float(i % 2),), "paper.flip_lowest_confidence", f"t{i}")


def test_round_trip_pending_and_consumption(tmp_path: Path) -> None:
    with SampleBuffer(tmp_path / "b.sqlite", MODELS) as buf:
        assert buf.durability() == {"journal_mode": "wal", "synchronous": "2"}
        ids = [buf.append(pose_sample(i)) for i in range(5)]
        ids += buf.append_many([flip_sample(i) for i in range(3)])
        assert ids == sorted(ids) and len(set(ids)) == 8
        assert buf.count_pending("vision_pose") == 5
        assert buf.count_pending("target_aim") == 3
        assert buf.count_pending("socketed") == 0
        got = buf.pending("vision_pose")
        assert [g.sample for g in got] == [pose_sample(i) for i in range(5)]
        assert all(g.pending and g.created > 0 for g in got)

        buf.mark_consumed(ids[:2], "vision_pose@1")
        assert [g.id for g in buf.pending("vision_pose")] == ids[2:5]
        assert [g.consumed_by_version for g in buf.all("vision_pose")] == ["vision_pose@1"] * 2 + [
            None
        ] * 3
        with pytest.raises(ConsumeError, match="1 of 2 ids"):
            buf.mark_consumed([ids[1], ids[2]], "vision_pose@2")  # ids[1] already consumed
        assert buf.count_pending("vision_pose") == 3  # all or nothing: ids[2] still pending
        with pytest.raises(ConsumeError):
            buf.mark_consumed([10_000], "vision_pose@2")
        assert buf.integrity_check() == "ok"

    with SampleBuffer(tmp_path / "b.sqlite", MODELS) as again:  # reopen: all still there
        assert again.count() == 8
        assert again.count_pending("vision_pose") == 3


def test_bad_input_is_typed_and_writes_nothing(tmp_path: Path) -> None:
    with SampleBuffer(tmp_path / "b.sqlite", MODELS) as buf:
        with pytest.raises(UnknownModelError, match="unknown model 'gripper'"):
            buf.append(pose_sample(0, model="gripper"))
        nan = pose_sample(1)
        object.__setattr__(nan, "label", (math.nan, 0.0, 0.0, 0.0))  # bypass Sample's own check
        with pytest.raises(InvalidSampleError, match="non-finite"):
            buf.append(nan)
        with pytest.raises(InvalidSampleError, match=r"pose label is \[x, y, z, θ\]"):
            buf.append(Sample("force_pose", "ft/1", (0.1, 0.2), "r", "t"))
        with pytest.raises(InvalidSampleError, match=r"\(0.0,\) or \(1.0,\)"):
            buf.append(Sample("socketed", "ft/1", (0.5,), "r", "t"))
        with pytest.raises(InvalidSampleError, match="meta is not plain JSON"):
            buf.append(Sample("socketed", "ft/1", (1.0,), "r", "t", meta={"x": object()}))
        # One bad sample in a batch: nothing of the batch is written.
        with pytest.raises(UnknownModelError):
            buf.append_many([pose_sample(2), pose_sample(3, model="gripper")])
        with pytest.raises(UnknownModelError):
            buf.pending("gripper")
        assert buf.count() == 0
        with pytest.raises(ValueError, match="finite"):
            Sample("vision_pose", "r", (math.inf, 0, 0, 0), "r", "t")


def test_update_lineage_is_keyed_by_model_and_version(tmp_path: Path) -> None:
    def rec(model: str, ids: list[int]) -> UpdateRecord:
        return UpdateRecord(
            "v0002", model, "v0001", "promoted", "gate off", tuple(ids), (), tuple(ids),
            {"paper.flip_lowest_confidence": len(ids)}, {"loss_after": 0.1}, 1.0, 2.0,
        )  # fmt: skip

    with SampleBuffer(tmp_path / "b.sqlite", MODELS) as buf:
        a = buf.append_many([flip_sample(0), flip_sample(1)])
        b = buf.append_many([flip_sample(2, "socketed")])
        buf.record_update(rec("target_aim", a))
        buf.record_update(rec("socketed", b))  # same version name, other model: fine
        with pytest.raises(ConsumeError, match="already recorded"):
            c = buf.append(flip_sample(3))
            buf.record_update(rec("target_aim", [c]))
        assert buf.count_pending("target_aim") == 1  # the failed record consumed nothing
        assert [(r.model, r.consumed_ids) for r in buf.updates()] == [
            ("target_aim", tuple(a)),
            ("socketed", tuple(b)),
        ]
        assert buf.updates("socketed")[0].rule_mix == {"paper.flip_lowest_confidence": 1}
        assert {s.consumed_by_version for s in buf.all("target_aim")[:2]} == {"v0002"}


def test_reopening_with_other_models_is_refused(tmp_path: Path) -> None:
    SampleBuffer(tmp_path / "b.sqlite", MODELS).close()
    with pytest.raises(BufferSchemaError, match="refusing to mix"):
        SampleBuffer(tmp_path / "b.sqlite", {"vision_pose": MODELS["vision_pose"]})


def test_appends_and_reads_from_two_threads(tmp_path: Path) -> None:
    errors: list[BaseException] = []
    seen: list[int] = []
    with SampleBuffer(tmp_path / "b.sqlite", MODELS) as buf:
        done = threading.Event()

        def reader() -> None:
            try:
                while not done.is_set():
                    n = buf.count_pending("vision_pose")
                    rows = buf.pending("vision_pose")
                    assert len(rows) >= n  # appends only grow the pending set here
                    seen.append(len(rows))
            except BaseException as e:
                errors.append(e)

        t = threading.Thread(target=reader)
        t.start()
        ids = [buf.append(pose_sample(i)) for i in range(200)]
        done.set()
        t.join()
        assert not errors
        assert seen == sorted(seen) and seen  # monotone: never a half-applied view
        assert buf.count_pending("vision_pose") == 200
        assert buf.ids() == set(ids)


def _append_forever(path: str, conn: object, batch: bool) -> None:
    """Child: append samples and report every acknowledged id through the pipe."""
    buf = SampleBuffer(path, MODELS)
    i = 0
    while True:
        if batch:
            ids = buf.append_many([pose_sample(i), flip_sample(i), flip_sample(i, "socketed")])
        else:
            ids = [buf.append(pose_sample(i))]
        for k in ids:
            conn.send(k)  # type: ignore[attr-defined]
        i += 1


def test_sigkill_mid_append_loses_no_acknowledged_sample(tmp_path: Path) -> None:
    rng = np.random.default_rng(20240)
    ctx = mp.get_context("fork")  # the child needs no re-import; it opens its own connection
    path = tmp_path / "kill.sqlite"
    acknowledged: set[int] = set()
    for run in range(KILL_RUNS):
        parent, child = ctx.Pipe(duplex=False)
        proc = ctx.Process(target=_append_forever, args=(str(path), child, bool(run % 2)))
        proc.start()
        child.close()
        assert parent.poll(10.0), "child never acknowledged a sample"
        deadline = time.monotonic() + float(rng.uniform(0.0, 0.15))
        while time.monotonic() < deadline:
            if parent.poll(0.001):
                acknowledged.add(parent.recv())
        os.kill(proc.pid, signal.SIGKILL)
        proc.join()
        assert proc.exitcode == -signal.SIGKILL
        while True:  # ids already in the pipe were acknowledged before the kill
            try:
                acknowledged.add(parent.recv())
            except EOFError:
                break
        parent.close()
        with SampleBuffer(path, MODELS) as buf:
            assert buf.integrity_check() == "ok"
            missing = acknowledged - buf.ids()
            assert not missing, f"run {run}: acknowledged ids lost: {sorted(missing)[:10]}"
    assert len(acknowledged) > 100  # the children really appended under the kills
