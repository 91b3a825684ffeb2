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
ROUNDS = 2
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


def _batch(workers: int, config, tmp: str, tag: str) -> dict:
    """One timed batch of ``RUNS`` identical runs on a fresh local Ray of ``workers``."""
    from nesytamp.experiments.batch import RunSpec, run_batch, start_ray

    t0 = time.perf_counter()
    start_ray(workers, None)
    import ray  # after start_ray: it sets Ray's environment (loopback, no statistics)

    try:
        remote = ray.remote(num_cpus=1)(_warm)
        ray.get([remote.remote() for _ in range(4 * workers)])  # workers started, imports done
        startup = time.perf_counter() - t0
        specs = [
            RunSpec(f"bench/{i}", config, f"{tmp}/{tag}/r{i}", "coarse", None, 0)
            for i in range(RUNS)
        ]
        load = os.getloadavg()[0]
        t1 = time.perf_counter()
        outcomes = run_batch(specs, workers=workers)
        wall = time.perf_counter() - t1
    finally:
        ray.shutdown()
    failed = [o for o in outcomes if o.status != "done"]
    if failed:
        raise RuntimeError(f"benchmark runs failed: {[o.error for o in failed]}")
    return {
        "workers": workers,
        "wall": wall,
        "rate": RUNS * 3600.0 / wall,
        "tasks": sum(o.tasks for o in outcomes),
        "cpu": sum(o.cpu_s for o in outcomes),
        "startup": startup,
        "load": load,
        "records": [_records(s.out) for s in specs],
    }


def run() -> str:
    os.environ.setdefault("MUJOCO_GL", "egl")
    from nesytamp.experiments.closed_loop import RunConfig

    with tempfile.TemporaryDirectory(prefix="bench-ray-") as tmp:
        pretrained = ROOT / "runs" / "pretrain"
        source = "runs/pretrain"
        if not (pretrained / "models").is_dir():
            from nesytamp.pretraining.config import PretrainConfig
            from nesytamp.pretraining.pretrain import pretrain

            pretrained = Path(tmp) / "pretrain"
            pretrain(pretrained, PretrainConfig(workers=1).scaled(0.05), seed=0, overwrite=True)
            source = "a tiny pretraining (5 %)"
        config = RunConfig(
            seed=0, scenario="coarse", max_tasks=3, n_th=3, pretrained=str(pretrained)
        )
        rounds = []
        for r in range(ROUNDS):  # interleaved, so both counts see the same machine
            control = control_ratio()
            one = _batch(1, config, tmp, f"r{r}w1")
            two = _batch(2, config, tmp, f"r{r}w2")
            rounds.append((control, one, two))
    records = [b["records"] for _, one, two in rounds for b in (one, two)]
    same = all(rec == records[0] for rec in records) and all(r == records[0][0] for r in records[0])
    speedups = [two["rate"] / one["rate"] for _, one, two in rounds]
    best = max(two["rate"] for *_, two in rounds) / max(one["rate"] for _, one, _ in rounds)
    cores2 = max(two["cpu"] / two["wall"] for *_, two in rounds)
    lines = [
        "## Parallel runs on Ray: runs per hour",
        "",
        f"{RUNS} identical small runs (seed 0, coarse-pose noise, 3 tasks each, n_th = 3; models "
        f"from {source}) per batch, on a fresh local Ray (loopback, no dashboard) whose workers "
        f"are warmed before timing; {ROUNDS} rounds, each a control measurement then a batch "
        "with 1 worker then with 2. `python -m benchmarks.run ray`.",
        "",
        "| round | workers | wall (s) | runs / hour | CPU s per run | cores obtained (CPU s / "
        "wall s) | Ray start + warm-up (s) | load avg | control: 2-process throughput |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r, (control, one, two) in enumerate(rounds):
        for b in (one, two):
            lines.append(
                f"| {r} | {b['workers']} | {b['wall']:.1f} | {b['rate']:.0f} "
                f"| {b['cpu'] / RUNS:.2f} | {b['cpu'] / b['wall']:.2f} | {b['startup']:.1f} "
                f"| {b['load']:.1f} | {control[2]:.2f}× |"
            )
    lines += [
        "",
        f"Speed-up with 2 workers: **{best:.2f}×** (best 2-worker rate over best 1-worker "
        f"rate; per round {', '.join(f'{x:.2f}×' for x in speedups)}; goal ≥ 1.8×). The "
        f"2-worker batches never obtained more than {cores2:.2f} cores of CPU time. Records "
        f"identical across worker counts, rounds and runs: {'yes' if same else 'NO'}.",
        "",
        "The control is the machine's parallel capacity at the time: a pure-Python loop in 1 "
        "process, then in 2 at once, as a throughput ratio (~2× on an idle 2-core machine). On "
        "this machine, shared with other jobs, it bounds what a second worker can add; "
        '"cores obtained" is the CPU time our runs actually got per second of wall time.',
    ]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(run())
