"""The Ray-faults killer, without Ray: it SIGKILLs the worker an attempt names once the attempt
reached its kill point, and never one whose run has finished. (The family itself, on a real
local Ray, runs in `make reliability`; `tests/experiments/test_batch.py` kills Ray workers in
`make test`.)"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

from tests.procfs import descendants, listening
from tests.reliability.ray_faults import _Monitor, _Planned


def _worker(run_dir: Path, attempt: int) -> subprocess.Popen:
    run_dir.mkdir(parents=True, exist_ok=True)
    child = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    (run_dir / "worker.json").write_text(json.dumps({"pid": child.pid, "attempt": attempt}))
    return child


def test_the_monitor_kills_at_the_planned_point_and_spares_finished_runs(tmp_path: Path):
    live, later, finished = (_worker(tmp_path / n, 1) for n in ("live", "later", "finished"))
    (tmp_path / "finished" / "complete.json").write_text("{}")
    assert {live.pid, later.pid, finished.pid} <= descendants(os.getpid())
    plans = {
        "live": _Planned(tmp_path / "live", {1: (0, 0.2)}),
        "later": _Planned(tmp_path / "later", {1: (1, 0.0)}),  # after one task recorded
        "finished": _Planned(tmp_path / "finished", {1: (0, 0.0)}),
    }
    monitor = _Monitor(plans)
    monitor.start()
    try:
        assert live.wait(timeout=20) == -9
        time.sleep(0.5)
        assert later.poll() is None  # no task recorded yet
        (tmp_path / "later" / "tasks.jsonl").write_text('{"index": 0}\n')
        assert later.wait(timeout=20) == -9
        assert finished.poll() is None
    finally:
        monitor.stop.set()
        monitor.join()
        for p in (live, later, finished):
            p.kill()
            p.wait()
    assert plans["live"].made == [1] and plans["later"].made == [1]
    assert plans["finished"].made == []
    assert monitor.samples >= 1


def test_listening_sockets_of_a_process_are_found_with_their_address() -> None:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        assert ("0100007F", port) in listening({os.getpid()})
    assert ("0100007F", port) not in listening({os.getpid()})
