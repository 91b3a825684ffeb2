"""`make reproduce`: how long its batch took, and a killed batch picking up where it was.

The time is read from the batch's own records (each run's ``complete.json``: when it finished,
its wall and CPU time, the source digest it ran on) under ``runs/reproduce``, the directory
``make reproduce`` writes: the figure of the last real run on this machine, not re-run here
(it takes about an hour and a half). The resume is measured: a two-run frozen batch is killed
(SIGKILL to its process group) as soon as its first run has finished, then started again with
the same command; the finished run must come back ``existing`` (kept, not rerun) and the other
``done`` (run again from the start).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BATCH = ROOT / "runs" / "reproduce"
MODES = ("paper", "improved")


def batch_time(root: Path | None = None) -> str:
    root = BATCH if root is None else root
    runs = []
    for mode in MODES:
        for f in sorted(root.glob(f"*/{mode}/seed*/complete.json")):
            c = json.loads(f.read_text())
            runs.append((c["finished"] - c["wall_s"], c["finished"], c["wall_s"], c["source"]))
    if not runs:
        return (
            f"No finished `make reproduce` runs under `{root.relative_to(ROOT)}` on this machine."
        )
    span_min = (max(r[1] for r in runs) - min(r[0] for r in runs)) / 60
    walls = sum(r[2] for r in runs) / 60
    sources = ", ".join(sorted({r[3] for r in runs}))
    day = time.strftime("%Y-%m-%d", time.gmtime(max(r[1] for r in runs)))
    return (
        f"The last `make reproduce` here ({day}; source digest {sources}): {len(runs)} runs "
        f"of 400 tasks on a local Ray with two workers, **{span_min:.1f} min** from the first "
        f"run's start to the last run's end ({walls:.1f} min of run wall time over the two "
        "workers); the budget is 2 h."
    )


def _batch(out: Path) -> list[str]:
    return [
        str(Path(sys.executable).with_name("nesytamp")),  # the venv's console script
        "experiment",
        "--ablations",
        "no_learning",
        "--seeds",
        "0,1",
        "--max-tasks",
        "3",
        "--out",
        str(out),
    ]


def resume() -> str:
    with tempfile.TemporaryDirectory(prefix="nesytamp-bench-resume-") as tmp:
        out = Path(tmp) / "batch"
        env = {**os.environ, "MUJOCO_GL": "egl", "RAY_USAGE_STATS_ENABLED": "0"}
        t0 = time.perf_counter()
        proc = subprocess.Popen(
            _batch(out), env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
            start_new_session=True,
        )  # fmt: skip
        while not list(out.glob("*/*/seed*/complete.json")):
            if proc.poll() is not None:
                return "The resume could not be measured: the batch ended before it was killed."
            time.sleep(0.2)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        killed_s = time.perf_counter() - t0
        t1 = time.perf_counter()
        again = subprocess.run(_batch(out), env=env, capture_output=True, text=True, check=True)
        rerun_s = time.perf_counter() - t1
        # The batch's table: | run | status | ...
        statuses = [
            f"{cells[1].strip()} {cells[2].strip()}"
            for cells in (line.split("|") for line in again.stdout.splitlines())
            if len(cells) > 3 and cells[1].strip().startswith("all/")
        ]
    return (
        f"Resume, measured: a two-run frozen batch (`nesytamp experiment --ablations no_learning "
        f"--seeds 0,1 --max-tasks 3`) SIGKILLed {killed_s:.1f} s in, once its first run had "
        f"finished, then started again: {', '.join(statuses)} (`existing`: "
        f"kept from disk, `done`: run again), in {rerun_s:.1f} s."
    )


def run() -> str:
    return "\n".join(["## `make reproduce`: time and resume", "", batch_time(), "", resume(), ""])
