"""Tasks per wall-minute on one fixed workload, this code against a baseline commit, in one run
on one machine (machines differ in speed from day to day, so only a ratio measured side by side
means anything).

The workload: a ``ClosedLoopRun`` of seed 0, scenario ``all``, paper mode, threshold 75, updates
waited for (``sync_updates``), its first ``TASKS`` tasks (past the camera knock at task 50),
each version with its own shipped pretrained models. Each version runs in a process of its own
whose import path is that version's ``src`` (the baseline is checked out with ``git worktree
add --detach`` into a temporary directory and removed after), in the order A B A B, so that a
drift of the machine's speed falls on both. Per version: the tasks, the wall time of
``ClosedLoopRun.run`` (the loop, updates included; not the process start or the model
install), the robot time (``sim_s``, the twin's clock) per task, tasks per wall-minute and the
real-time factor (robot seconds per wall second). The ratio of tasks per wall-minute is the
throughput figure; robot time per task says whether the two did the same work (a version whose
tasks are shorter in robot time is not faster for it).
"""

from __future__ import annotations

import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
BASELINE = "b559ae0"  # the commit the throughput goal is measured against
TASKS = 80
ROUNDS = 2

_CHILD = r"""
import json, sys, time
from pathlib import Path
from nesytamp.experiments.closed_loop import ClosedLoopRun, RunConfig
from nesytamp.perception.shipped import install_shipped
root, n = Path(sys.argv[1]), int(sys.argv[2])
install_shipped(root / "pretrain")
config = RunConfig(seed=0, scenario="all", max_tasks=n, threshold=75,
                   pretrained=str(root / "pretrain"), sync_updates=True)
run = ClosedLoopRun(config, root / "run")
t0 = time.perf_counter()
run.run()
wall = time.perf_counter() - t0
rows = [json.loads(x) for x in (root / "run" / "tasks.jsonl").read_text().splitlines() if x]
print(json.dumps({"tasks": len(rows), "wall_s": wall, "sim_s": sum(r["sim_s"] for r in rows),
                  "replans": sum(r["replans"] for r in rows),
                  "success": sum(r["status"] == "success" for r in rows)}))
"""


class ThroughputError(RuntimeError):
    """The baseline cannot be checked out, or a version's run failed (the message says why)."""


def measure_version(src: Path, tasks: int = TASKS) -> dict[str, float]:
    """One run of the workload with the package under ``src`` (a checkout's ``src``)."""
    with tempfile.TemporaryDirectory(prefix="nesytamp-throughput-") as tmp:
        env = {
            **os.environ,
            "PYTHONPATH": str(src),
            "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl"),
        }
        proc = subprocess.run(
            [sys.executable, "-c", _CHILD, tmp, str(tasks)],
            env=env,
            capture_output=True,
            text=True,
            check=False,
        )
        if proc.returncode != 0:
            raise ThroughputError(f"the run of {src} failed:\n{proc.stderr[-2000:]}")
        return json.loads(proc.stdout.strip().splitlines()[-1])


def _checkout(rev: str, where: Path) -> Path:
    proc = subprocess.run(
        ["git", "-C", str(ROOT), "worktree", "add", "--detach", str(where), rev],
        capture_output=True,
        text=True,
        check=False,
    )
    if proc.returncode != 0:
        raise ThroughputError(f"cannot check out the baseline {rev}: {proc.stderr.strip()}")
    return where / "src"


def _code_name(rev: str) -> str:
    """``git.<12 hex>`` of ``rev`` (the project's way to name a code version)."""
    full = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", rev], capture_output=True, text=True, check=True
    ).stdout.strip()
    return f"git.{full[:12]}"


def compare(baseline: str = BASELINE, tasks: int = TASKS, rounds: int = ROUNDS) -> dict:
    """Per version (``baseline``, ``current``), the list of its rounds' figures; ``load``, the
    1-min load average before and after."""
    out: dict = {"baseline": [], "current": [], "load": [os.getloadavg()[0]]}
    tmp = Path(tempfile.mkdtemp(prefix="nesytamp-baseline-"))
    tree = tmp / "tree"
    try:
        src = {"baseline": _checkout(baseline, tree), "current": ROOT / "src"}
        for _ in range(rounds):
            for name in ("baseline", "current"):
                out[name].append(measure_version(src[name], tasks))
    finally:
        subprocess.run(
            ["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)],
            capture_output=True,
            check=False,
        )
        shutil.rmtree(tmp, ignore_errors=True)
    out["load"].append(os.getloadavg()[0])
    return out


def _figures(runs: list[dict[str, float]]) -> dict[str, float]:
    wall = statistics.mean(r["wall_s"] for r in runs)
    tasks = runs[0]["tasks"]
    sim = runs[0]["sim_s"]
    return {
        "tasks": tasks,
        "wall_s": wall,
        "walls": [r["wall_s"] for r in runs],
        "sim_per_task": sim / tasks,
        "per_min": 60 * tasks / wall,
        "rtf": sim / wall,
        "sus": runs[0]["success"] / tasks,
        "nbar": runs[0]["replans"] / tasks,
        "same": all(r["sim_s"] == sim and r["tasks"] == tasks for r in runs),
    }


def format_section(result: dict, baseline: str = BASELINE) -> str:
    b, c = _figures(result["baseline"]), _figures(result["current"])
    ratio = c["per_min"] / b["per_min"]
    robot = c["sim_per_task"] / b["sim_per_task"] - 1
    lines = [
        "## Throughput against the baseline",
        "",
        f"`benchmarks/bench_throughput.py`: the first {int(b['tasks'])} tasks of seed 0, "
        "scenario `all`, paper mode, threshold 75, `sync_updates`, each version with its own "
        f"shipped models, in its own process, in the order baseline, current, repeated "
        f"{len(result['baseline'])} times; wall time of the loop (mean over the repeats). "
        f"1-min load average {result['load'][0]:.2f} before, {result['load'][1]:.2f} after "
        "(the benchmark keeps one core busy; above 1, something else ran beside, and both "
        "versions shared it).",
        "",
        "| code | tasks | wall s (each repeat) | robot s per task | tasks per wall-minute "
        "| real-time factor | SUS | n̄ (replans per task) |",
        "|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    from nesytamp.perception.checkpoint import code_version

    current = code_version()  # this process runs the current checkout's package
    rows = ((f"baseline `{_code_name(baseline)}`", b), (f"current `{current}`", c))
    for label, f in rows:
        walls = ", ".join(f"{w:.1f}" for w in f["walls"])
        lines.append(
            f"| {label} | {int(f['tasks'])} | {f['wall_s']:.1f} ({walls}) | "
            f"{f['sim_per_task']:.2f} | {f['per_min']:.1f} | {f['rtf']:.1f}x | "
            f"{100 * f['sus']:.1f} % | {f['nbar']:.2f} |"
        )
    lines += [
        "",
        f"Tasks per wall-minute, current / baseline: **{ratio:.2f}x** (goal 1.4x); robot time "
        f"per task {100 * robot:+.1f} % (bound ±5 %); real-time factor "
        f"{c['rtf'] / b['rtf']:.2f}x. "
        + (
            "Every repeat of a version ran the same tasks to the same robot time."
            if b["same"] and c["same"]
            else "The repeats of a version did not all reach the same robot time (not "
            "deterministic?)."
        ),
    ]
    return "\n".join(lines) + "\n"


def run() -> str:
    return format_section(compare())
