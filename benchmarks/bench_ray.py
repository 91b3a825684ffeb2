"""Parallel runs on Ray: runs per hour with 1 and 2 local workers on small identical runs.

Each run is a real closed-loop run on the twin (``ClosedLoopRun`` through
``experiments.batch.run_batch``, one Ray task of one CPU): the same ``RunConfig`` (seed 0,
coarse-pose noise, 3 tasks, n_th = 3) into its own directory, ``RUNS`` of them per worker count.
Models: ``runs/pretrain`` when it exists (what ``make run`` trains), else a tiny pretraining
(5 % of the data) made first and not timed. The local Ray is started (loopback, no dashboard)
and its workers warmed (started, the harness imported) before the clock starts, so the figure
is the steady-state rate a long batch sees; Ray's start-up is reported beside it. The records of
the 1- and 2-worker batches are compared (tasks.jsonl without wall-time fields).

The control: the same machine's parallel capacity at the time, measured with a pure-Python
CPU-bound loop run in 1 process, then in 2 processes at once (throughput ratio). On a machine
shared with other jobs, that ratio — not the core count — bounds what 2 workers can gain, so
it is reported beside the Ray speed-up, with the CPU time our runs actually got.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
RUNS = 4
WALL_FIELDS = ("wall_s", "wall_perception_s")


def _warm() -> int:
    os.environ.setdefault("MUJOCO_GL", "egl")
    import nesytamp.experiments.closed_loop  # noqa: F401  (the import is the warm-up)

    return os.getpid()


def _spin(n: int = 20_000_000) -> float:
    t0 = time.perf_counter()
    x = 0
    for i in range(n):
        x += i
    return time.perf_counter() - t0


def control_ratio() -> tuple[float, float, float]:
    """(1-process time, 2-process time, throughput ratio) of the CPU-bound control loop."""
    one = _spin()
    ctx = mp.get_context("spawn")
    with ctx.Pool(2) as pool:
        pool.map(_spin, [1000, 1000])  # start both processes first
        t0 = time.perf_counter()
        pool.map(_spin, [20_000_000, 20_000_000])
        two = time.perf_counter() - t0
    return one, two, 2.0 * one / two


def _records(run_dir: str) -> list[dict]:
    rows = [json.loads(x) for x in (Path(run_dir) / "tasks.jsonl").read_text().splitlines()]
    return [{k: v for k, v in r.items() if k not in WALL_FIELDS} for r in rows]


def run() -> str:
    os.environ.setdefault("MUJOCO_GL", "egl")
    from nesytamp.experiments.batch import RunSpec, run_batch, start_ray
    from nesytamp.experiments.closed_loop import RunConfig

    with tempfile.TemporaryDirectory(prefix="bench-ray-") as tmp:
        pretrained = ROOT / "runs" / "pretrain"
        source = "runs/pretrain"
        if not (pretrained / "models").is_dir():
            from nesytamp.perception.pretrain import PretrainConfig, pretrain

            pretrained = Path(tmp) / "pretrain"
            pretrain(pretrained, PretrainConfig(workers=1).scaled(0.05), seed=0, overwrite=True)
            source = "a tiny pretraining (5 %)"
        config = RunConfig(
            seed=0, scenario="coarse", max_tasks=3, n_th=3, pretrained=str(pretrained)
        )
        rows, records = {}, {}
        c_before = control_ratio()
        for workers in (1, 2):
            t0 = time.perf_counter()
            start_ray(workers, None)
            import ray  # after start_ray: it sets Ray's environment (loopback, no statistics)

            try:
                remote = ray.remote(num_cpus=1)(_warm)
                ray.get([remote.remote() for _ in range(4 * workers)])  # start and import
                startup = time.perf_counter() - t0
                specs = [
                    RunSpec(f"bench/{i}", config, f"{tmp}/w{workers}/r{i}", "coarse", None, 0)
                    for i in range(RUNS)
                ]
                load0 = os.getloadavg()[0]
                t1 = time.perf_counter()
                outcomes = run_batch(specs, workers=workers)
                wall = time.perf_counter() - t1
                load1 = os.getloadavg()[0]
            finally:
                ray.shutdown()
            failed = [o for o in outcomes if o.status != "done"]
            if failed:
                raise RuntimeError(f"benchmark runs failed: {[o.error for o in failed]}")
            tasks = sum(o.tasks for o in outcomes)
            cpu = sum(o.cpu_s for o in outcomes)
            rows[workers] = (wall, RUNS * 3600.0 / wall, tasks, startup, cpu, load0, load1)
            records[workers] = [_records(s.out) for s in specs]
        c_after = control_ratio()
    same = records[1] == records[2] and all(r == records[1][0] for r in records[1])
    speedup = rows[2][1] / rows[1][1]
    lines = [
        "## Parallel runs on Ray: runs per hour",
        "",
        f"{RUNS} identical small runs (seed 0, coarse-pose noise, 3 tasks each, n_th = 3; models "
        f"from {source}) per worker count, on a local Ray (loopback, no dashboard), workers "
        "warmed before timing. `python -m benchmarks.run ray`.",
        "",
        "| workers | wall (s) | runs / hour | tasks | CPU s per run | cores obtained "
        "(CPU s / wall s) | Ray start + warm-up (s) | load avg before → after |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for w, (wall, rate, tasks, startup, cpu, l0, l1) in rows.items():
        lines.append(
            f"| {w} | {wall:.1f} | {rate:.0f} | {tasks} | {cpu / RUNS:.2f} | {cpu / wall:.2f} "
            f"| {startup:.1f} | {l0:.1f} → {l1:.1f} |"
        )
    lines += [
        "",
        f"Speed-up with 2 workers: **{speedup:.2f}×** (goal ≥ 1.8×). Records identical across "
        f"worker counts and runs: {'yes' if same else 'NO'}.",
        "",
        "Control (the machine's parallel capacity at the time; a pure-Python loop in 1 process, "
        f"then 2 at once): throughput ratio {c_before[2]:.2f}× before the batches "
        f"({c_before[0]:.2f} s → {c_before[1]:.2f} s), {c_after[2]:.2f}× after "
        f"({c_after[0]:.2f} s → {c_after[1]:.2f} s). On an idle 2-core machine it is ~2×; "
        "below that, other jobs hold the cores and the Ray speed-up cannot exceed it.",
    ]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(run())
