"""Batches of runs: idempotent run directories in a plain process, and on a real local Ray:
the same runs give the same records whatever the worker count, a worker killed mid-run is
retried (or reported failed once its retries are spent) and no run is counted twice."""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest

from nesytamp.experiments.batch import (
    COMPLETE_FILE,
    WORKER_FILE,
    BatchError,
    RunSpec,
    plan_runs,
    run_batch,
    start_ray,
)
from nesytamp.experiments.closed_loop import RunConfig
from nesytamp.experiments.scenarios import load_scenario
from tests.procfs import LOOPBACK, descendants, listening

WALL_FIELDS = ("wall_s", "wall_perception_s")


def _records(run_dir: Path) -> list[dict]:
    """tasks.jsonl without its wall-time fields (the only ones allowed to differ)."""
    rows = [json.loads(line) for line in (Path(run_dir) / "tasks.jsonl").read_text().splitlines()]
    return [{k: v for k, v in r.items() if k not in WALL_FIELDS} for r in rows]


def _spec(pretrained: Path, out: Path, seed: int, max_tasks: int, n_th: int = 2) -> RunSpec:
    base = RunConfig(max_tasks=max_tasks, n_th=n_th, pretrained=str(pretrained))
    (spec,) = plan_runs(base, [load_scenario("coarse")], [seed], None, out)
    return spec


def test_plain_batch_runs_each_directory_once(tiny_pretrained: Path, tmp_path: Path):
    spec = _spec(tiny_pretrained, tmp_path / "r", seed=3, max_tasks=1)
    (first,) = run_batch([spec])
    assert first.status == "done" and first.attempt == 1 and first.tasks == 1
    tasks = (tmp_path / "r" / "tasks.jsonl").read_bytes()
    records = _records(tmp_path / "r")
    (again,) = run_batch([spec])  # finished on disk: not run again
    assert again.status == "existing" and again.tasks == 1
    assert (tmp_path / "r" / "tasks.jsonl").read_bytes() == tasks

    other = _spec(tiny_pretrained, tmp_path / "r", seed=3, max_tasks=1, n_th=3)
    (clash,) = run_batch([other])  # another configuration in the same directory: run again
    assert clash.status == "done" and "configuration differs" in clash.replaced
    (back,) = run_batch([spec])
    assert back.status == "done" and back.replaced
    # Another code version (here: a forged digest on disk) is run again, never reused.
    complete = json.loads((tmp_path / "r" / COMPLETE_FILE).read_text())
    (tmp_path / "r" / COMPLETE_FILE).write_text(json.dumps(complete | {"source": "0" * 16}))
    (stale,) = run_batch([spec])
    assert stale.status == "done" and "code differs" in stale.replaced

    # An interrupted run (records but no complete.json) starts afresh, counted as one more
    # attempt in its directory (every start there counts, the replacements above included).
    (tmp_path / "r" / COMPLETE_FILE).unlink()
    with open(tmp_path / "r" / "tasks.jsonl", "a") as f:
        f.write('{"index": 1, "partial": true}\n')
    (redo,) = run_batch([spec])
    assert redo.status == "done" and redo.attempt == stale.attempt + 1
    assert _records(tmp_path / "r") == records  # the same single task, recorded once

    with pytest.raises(BatchError, match="would share the directory"):
        run_batch([spec, spec])


class _Killer(threading.Thread):
    """SIGKILLs the Ray worker running a run: for each run directory, at the listed attempts,
    once the attempt has written ``after_tasks`` task records (0 = as soon as it started).
    Meanwhile it collects the addresses the Ray processes (our descendants) listen on."""

    def __init__(self, plan: dict[Path, tuple[set[int], int]]) -> None:
        super().__init__(daemon=True)
        self.plan = plan
        self.killed: list[tuple[str, int]] = []
        self.listening: set[str] = set()  # what the Ray processes listen on, seen meanwhile
        self.stop = threading.Event()

    def run(self) -> None:
        while not self.stop.is_set():
            self.listening |= {addr for addr, _ in listening(descendants(os.getpid()))}
            for d, (attempts, after) in self.plan.items():
                try:
                    info = json.loads((d / WORKER_FILE).read_text())
                    lines = (d / "tasks.jsonl").read_text().count("\n") if after else 0
                except (OSError, ValueError):
                    continue
                a = int(info["attempt"])
                if a in attempts and (d.name, a) not in self.killed and lines >= after:
                    if (d / COMPLETE_FILE).exists():
                        continue
                    os.kill(int(info["pid"]), signal.SIGKILL)
                    self.killed.append((d.name, a))
            time.sleep(0.05)


@pytest.mark.slow
def test_ray_runs_reproduce_across_worker_counts_and_survive_killed_workers(
    tiny_pretrained: Path, tmp_path: Path
):
    # 1 worker, Ray started by run_batch itself; workers killed mid-run.
    one = [_spec(tiny_pretrained, tmp_path / "w1" / f"s{s}", s, max_tasks=2) for s in (0, 1)]
    doomed = _spec(tiny_pretrained, tmp_path / "w1" / "s2", 2, max_tasks=1)
    killer = _Killer(
        {
            Path(one[0].out): ({1}, 1),  # mid-run: after its first task, once → retried
            Path(doomed.out): ({1, 2}, 0),  # every attempt → retries spent → failed
        }
    )
    killer.start()
    try:
        outcomes = run_batch([*one, doomed], workers=1, max_retries=1)
    finally:
        killer.stop.set()
        killer.join()
    assert killer.listening and killer.listening <= LOOPBACK, killer.listening  # loopback only
    by_key = {o.key: o for o in outcomes}
    assert len(by_key) == 3  # each run reported once
    retried, plain, failed = outcomes
    assert ("s0", 1) in killer.killed and retried.status == "done" and retried.attempt == 2
    assert plain.status == "done" and plain.attempt == 1
    assert failed.status == "failed" and failed.error
    assert {("s2", 1), ("s2", 2)} <= set(killer.killed)
    assert not (Path(doomed.out) / COMPLETE_FILE).exists()

    # 2 workers, in a Ray session of the caller's: run_batch uses it and leaves it running.
    two = [_spec(tiny_pretrained, tmp_path / "w2" / f"s{s}", s, max_tasks=2) for s in (0, 1)]
    start_ray(2, None)
    import ray

    try:
        outcomes = run_batch(two, workers=2)
        assert ray.is_initialized()
    finally:
        ray.shutdown()
    assert [o.status for o in outcomes] == ["done", "done"]

    # Same records whatever the worker count, the killed-and-retried run included; the retry
    # started afresh (no task recorded twice).
    for a, b in zip(two, one, strict=True):
        ra, rb = _records(Path(a.out)), _records(Path(b.out))
        assert len(ra) == len(rb) == 2
        assert ra == rb
    assert _records(Path(two[0].out)) != _records(Path(two[1].out))  # seeds do matter
