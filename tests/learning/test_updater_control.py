"""Control logic of the continual updater: trigger, background run, gate, failures.

The registry and trainer here are scripted stand-ins (a dict of versions, a trainer that returns
a labelled candidate and can block or raise): these tests exercise only the updater's own
threshold / trigger / swap / surfacing logic. The real ModelRegistry and finetune are exercised
in test_updater_real.py.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from nesytamp.domain import load_domain
from nesytamp.learning.buffer import SampleBuffer
from nesytamp.learning.samples import Sample, model_kinds
from nesytamp.learning.training.updater import ContinualUpdater, UpdateFailedError, UpdateStatus

MODELS = model_kinds(load_domain().neural())


@dataclass
class ScriptedRegistry:
    served: dict[str, str] = field(default_factory=lambda: {m: f"{m}@0" for m in MODELS})
    registered: dict[str, tuple[Any, Mapping[str, Any]]] = field(default_factory=dict)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def current_version(self, name: str) -> str:
        with self.lock:
            return self.served[name]

    def register(self, candidate: Any, lineage: Mapping[str, Any]) -> str:
        with self.lock:
            n = sum(1 for v in self.registered if v.startswith(candidate["model"] + "@"))
            version = f"{candidate['model']}@{n + 1}"
            self.registered[version] = (candidate, dict(lineage))
            return version

    def promote(self, name: str, version: str) -> None:
        with self.lock:
            assert version in self.registered
            self.served[name] = version


@dataclass
class ScriptedTrainer:
    release: threading.Event = field(default_factory=threading.Event)
    calls: list[tuple[str, int, int]] = field(default_factory=list)
    fail_with: BaseException | None = None
    loss: float = 0.1

    def __call__(
        self,
        registry: Any,
        model_name: str,
        samples: Sequence[Sample],
        store: Any,
        cfg: Any,
        seed: int,
        replay: Any = None,
    ) -> dict[str, Any]:
        self.calls.append((model_name, len(samples), seed))
        if not self.release.wait(10.0):
            raise TimeoutError("test never released the trainer")
        if self.fail_with is not None:
            raise self.fail_with
        return {"model": model_name, "n": len(samples), "loss": self.loss, "metrics": {}}


class ScriptedEvaluator:
    """Served loss 0.2; the candidate's loss is what the trainer put in it."""

    def served_loss(self, model_name: str, samples: Sequence[Sample]) -> float:
        assert samples
        return 0.2

    def candidate_loss(self, candidate: Any, samples: Sequence[Sample]) -> float:
        return candidate["loss"]


def flip(i: int, model: str = "target_aim", rule: str = "paper.flip_lowest_confidence") -> Sample:
    return Sample(model, f"r/{i}", (float(i % 2),), rule, f"t{i}")


def make(tmp_path: Path, **kw: Any) -> tuple[ContinualUpdater, ScriptedRegistry, ScriptedTrainer]:
    buf = SampleBuffer(tmp_path / "buf.sqlite", MODELS)
    reg, tr = ScriptedRegistry(), ScriptedTrainer()
    kw.setdefault("store", None)
    up = ContinualUpdater(buf, reg, tr, **kw)
    return up, reg, tr


def test_threshold_triggers_exactly_at_the_threshold(tmp_path: Path) -> None:
    for threshold in (75, 3):
        up, reg, tr = make(tmp_path / str(threshold), threshold=threshold)
        tr.release.set()
        for i in range(threshold - 1):
            assert up.submit([flip(i)]) and up.running() == ()
        assert up.iteration == 0 and tr.calls == []
        up.submit([flip(threshold - 1)])
        assert up.wait_idle(10.0)
        assert [(m, n) for m, n, _ in tr.calls] == [("target_aim", threshold)]
        (ev,) = up.events()
        assert ev.status is UpdateStatus.PROMOTED and ev.n_samples == threshold
        assert up.iteration == 1
        assert reg.current_version("target_aim") == "target_aim@1"
        assert up.buffer.count_pending("target_aim") == 0
        up.buffer.close()


def test_hold_starts_no_update_but_keeps_the_samples(tmp_path: Path) -> None:
    up, _reg, tr = make(tmp_path, threshold=3)
    tr.release.set()
    up.hold()
    for i in range(7):
        assert up.submit([flip(i)]) and up.running() == ()
    assert up.held and tr.calls == [] and up.iteration == 0
    assert up.buffer.count_pending("target_aim") == 7  # acknowledged, left for later
    up.buffer.close()


def test_loop_keeps_running_on_the_served_version_while_an_update_runs(tmp_path: Path) -> None:
    up, reg, tr = make(tmp_path, threshold=5)
    up.submit([flip(i) for i in range(5)])
    assert up.running() == ("target_aim",)
    # While the trainer is blocked: tasks go on, samples accumulate, the old version is served
    # and no second update of the same model starts.
    for i in range(5, 15):
        up.submit([flip(i)])
        assert reg.current_version("target_aim") == "target_aim@0"
    assert len(tr.calls) == 1
    tr.release.set()
    assert up.wait_idle(10.0)
    assert reg.current_version("target_aim") == "target_aim@1"
    # The 10 samples that arrived during the update are still pending, and trigger the next.
    assert up.buffer.count_pending("target_aim") == 10
    up.on_task_end()
    assert up.wait_idle(10.0)
    assert [n for _, n, _ in tr.calls] == [5, 10]
    assert reg.current_version("target_aim") == "target_aim@2"
    assert up.iteration == 2


def test_lineage_is_registered_and_written_with_consumption(tmp_path: Path) -> None:
    up, reg, tr = make(tmp_path, threshold=4)
    tr.release.set()
    ids = up.submit([flip(0), flip(1), flip(2, rule="x.other"), flip(3)])
    assert up.wait_idle(10.0)
    _, lineage = reg.registered["target_aim@1"]
    assert lineage["parent_version"] == "target_aim@0"
    assert lineage["train_sample_ids"] == ids
    assert lineage["rule_mix"] == {"paper.flip_lowest_confidence": 3, "x.other": 1}
    assert lineage["gate"] == {
        "enabled": False,
        "anchor": False,
        "accepted": True,
        "reason": lineage["gate"]["reason"],
    }
    (rec,) = up.buffer.updates("target_aim")
    assert (rec.version, rec.parent_version, rec.status) == (
        "target_aim@1",
        "target_aim@0",
        "promoted",
    )
    assert rec.consumed_ids == tuple(ids)
    assert {s.consumed_by_version for s in up.buffer.all("target_aim")} == {"target_aim@1"}


def test_gate_rejects_a_worse_candidate_and_keeps_it(tmp_path: Path) -> None:
    up, reg, tr = make(tmp_path, threshold=10, gate=True, evaluator=ScriptedEvaluator())
    tr.release.set()
    tr.loss = 0.5  # worse than the served 0.2
    ids = up.submit([flip(i) for i in range(10)])
    assert up.wait_idle(10.0)
    (ev,) = up.events()
    assert ev.status is UpdateStatus.REJECTED and "worse" in ev.reason
    assert reg.current_version("target_aim") == "target_aim@0"  # not promoted
    assert "target_aim@1" in reg.registered  # but kept, with its gate decision
    assert reg.registered["target_aim@1"][1]["gate"]["accepted"] is False
    assert up.iteration == 0
    # 20 % held out deterministically (ids that are multiples of 5), not trained on.
    assert ev.holdout_ids == tuple(i for i in ids if i % 5 == 0) and len(ev.holdout_ids) == 2
    assert set(ev.train_ids) == set(ids) - set(ev.holdout_ids)
    assert ev.metrics["holdout_loss_candidate"] == 0.5
    assert tr.calls[0][1] == 8

    tr.loss = 0.2  # not worse (equal): promoted
    up.submit([flip(i) for i in range(10, 20)])
    assert up.wait_idle(10.0)
    ev2 = up.events()[-1]
    assert ev2.status is UpdateStatus.PROMOTED
    assert len(ev2.holdout_ids) == 4  # validated on this batch's and the earlier held-out ones
    assert reg.current_version("target_aim") == "target_aim@2"
    assert up.iteration == 1


def test_background_exception_is_recorded_and_surfaced(tmp_path: Path) -> None:
    up, reg, tr = make(tmp_path, threshold=3)
    tr.fail_with = FloatingPointError("loss is NaN")
    tr.release.set()
    up.submit([flip(i) for i in range(3)])
    with pytest.raises(UpdateFailedError, match="FloatingPointError: loss is NaN") as info:
        up.wait_idle(10.0)
    assert isinstance(info.value.__cause__, FloatingPointError)
    ev = info.value.event
    assert ev.status is UpdateStatus.FAILED and ev.failure is not None
    assert "FloatingPointError" in ev.failure.traceback
    assert up.iteration == 0 and reg.current_version("target_aim") == "target_aim@0"
    assert up.buffer.count_pending("target_aim") == 3  # nothing consumed
    assert up.wait_idle(1.0)  # surfaced once
    tr.fail_with = None
    up.on_task_end()  # the samples retrigger; this time it works
    assert up.wait_idle(10.0)
    assert [e.status for e in up.events()] == [UpdateStatus.FAILED, UpdateStatus.PROMOTED]


def test_failure_surfaces_at_the_next_task_end(tmp_path: Path) -> None:
    up, _, tr = make(tmp_path, threshold=2)
    tr.fail_with = RuntimeError("disk full")
    tr.release.set()
    up.submit([flip(0), flip(1)])
    deadline = time.monotonic() + 10
    while up.running() and time.monotonic() < deadline:
        time.sleep(0.01)
    with pytest.raises(UpdateFailedError, match="disk full"):
        up.on_task_end()


def test_seeds_are_deterministic_and_config_is_validated(tmp_path: Path) -> None:
    seeds = []
    for run in range(2):
        up, _, tr = make(tmp_path / str(run), threshold=2, seed=7)
        tr.release.set()
        for i in range(4):
            up.submit([flip(i)])
            up.wait_idle(10.0)
        seeds.append([s for _, _, s in tr.calls])
    assert seeds[0] == seeds[1] and len(set(seeds[0])) == 2
    buf = SampleBuffer(tmp_path / "v.sqlite", MODELS)
    with pytest.raises(ValueError, match="gate=True needs an evaluator"):
        ContinualUpdater(buf, ScriptedRegistry(), ScriptedTrainer(), None, gate=True)
    with pytest.raises(ValueError, match="threshold"):
        ContinualUpdater(buf, ScriptedRegistry(), ScriptedTrainer(), None, threshold=0)
    with pytest.raises(ValueError, match="no buffer"):
        ContinualUpdater(buf, ScriptedRegistry(), ScriptedTrainer(), None, models=["x"])


def test_lineage_write_failure_after_promotion_is_surfaced_not_hidden(tmp_path: Path) -> None:
    up, reg, tr = make(tmp_path, threshold=3)
    ids = up.submit([flip(i) for i in range(3)])
    up.buffer.mark_consumed([ids[0]], "someone-else")  # while the trainer is still blocked
    tr.release.set()
    with pytest.raises(UpdateFailedError, match="promoted, then raised: ConsumeError"):
        up.wait_idle(10.0)
    (ev,) = up.events()
    # The model *was* promoted: the event and the iteration say so, with the failure attached.
    assert ev.status is UpdateStatus.PROMOTED and ev.failure is not None
    assert reg.current_version("target_aim") == "target_aim@1" and up.iteration == 1
    assert "NOT recorded" in ev.reason
    assert up.buffer.count_pending("target_aim") == 2  # all-or-nothing: left pending
    assert up.buffer.updates("target_aim") == []
