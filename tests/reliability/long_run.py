"""Long run: thousands of tasks with continual learning on one process — memory stays flat,
nothing stalls, no acknowledged sample is lost.

One ``ClosedLoopRun`` (``nesytamp.experiments.closed_loop``) with learning on, scenario ``all``
(every disturbance), the improved mode (``MODE``), background updates at the paper's threshold
(75 samples), on real pretrained models, for ``tasks`` tasks. The improved mode because it keeps
learning: in the paper's mode, seed 0, the third update (target_aim, on 75 flips that all say
"not aimed", fine-tuned without replay) made every later task fail at n_th from task 505 on,
and failed tasks add no labels, so the rest of a 2,000-task run would repeat one failure
(docs/experiments.md). ``NESYTAMP_LONG_RUN_MODE=paper`` runs the paper's mode.
``RunConfig`` ends a run after ``iterations`` promoted updates (and a last iteration of
``tasks_last_iteration`` tasks on held models); the family sets ``iterations`` above any count a
run of ``tasks`` tasks can reach, so only ``max_tasks = tasks`` ends it and learning stays on to
the last task.

Measured, in the run's own process:

- RSS (``VmRSS`` of ``/proc/self/status``; psutil is not a dependency) before the run is built,
  before the first task, after the warm-up (the first ``WARMUP_FRACTION`` of the tasks: lazy
  initialisation, the first updates) and after every ``sample_every`` tasks to the end; the
  growth after warm-up is the least-squares slope of those samples, per 1,000 tasks, and also
  ``(end - warm-up) / tasks``. Memory counts as *stable* when that slope is at most
  ``GROWTH_LIMIT_MB_PER_1000`` (judged only for runs of at least ``JUDGE_GROWTH_MIN_TASKS``
  tasks: a few tasks measure start-up, not a trend);
- per task, the flow's wall time and the gap since the previous task ended (the whole of
  ``run_task``: flow, backward flow, buffer append, records written); a *stall* is a gap above
  ``STALL_S``, reported with the process CPU time used in it (a hang uses none; a machine too
  busy to schedule the run still shows the CPU time of a task);
- every update the updater ran (promoted = applied, rejected by the gate, failed);
- samples: every id the buffer acknowledged (``SampleBuffer.append_many`` returns after the
  commit) against the ids in ``buffer.sqlite`` at the end (lost must be 0), and the buffer's
  ``PRAGMA integrity_check``;
- disk: ``sensors.sqlite`` (with its WAL), the records it holds and those the retention
  policy (``nesytamp.learning.retention``, the run's default) dropped, sampled with the RSS;
  its growth once the policy's window has filled (from ``keep_tasks + every_tasks`` tasks on,
  or the warm-up if later) is the least-squares slope of those samples, per 1,000 tasks. The
  store is *bounded* when that slope is at most ``DISK_GROWTH_LIMIT_MB_PER_1000`` (judged as
  the memory is). And the buffer, the model registry (a version per update) and the trace log,
  in MB at the end.

Counted as problems: an exception out of a task (untyped; the run then ends), a stall, memory
or disk above its growth limit, fewer tasks recorded than run, a task record missing from
``tasks.jsonl``, a lost sample or a failed integrity check (unsafe / lost).

Environment: ``NESYTAMP_LONG_RUN_TASKS`` (size override), ``NESYTAMP_LONG_RUN_PRETRAINED``
(a pretraining output directory with ``models/``; default ``runs/pretrain``, else the shipped
models with their data regenerated here), ``NESYTAMP_LONG_RUN_OUT`` (keep the run there;
default a temporary directory, removed), ``NESYTAMP_LONG_RUN_LOG`` (progress lines: tasks
done, RSS, updates), ``NESYTAMP_LONG_RUN_MODE`` (learning mode, default ``improved``).
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import nesytamp.sim  # noqa: F401  (chooses the GL platform before mujoco is imported)
from tests.reliability.common import FULL, FamilyResult, describe_exception

ROOT = Path(__file__).resolve().parents[2]
FAMILY = "long run (tasks with continual learning, one process)"

TASKS = int(os.environ.get("NESYTAMP_LONG_RUN_TASKS", "2000" if FULL else "4"))
MODE = os.environ.get("NESYTAMP_LONG_RUN_MODE", "improved")
STALL_S = 60.0  # a gap between two task ends above this is a stall
GROWTH_LIMIT_MB_PER_1000 = 25.0  # RSS slope after warm-up above this is not stable memory
# sensors.sqlite slope after the retention window filled above this is not a bounded store.
# What the policy keeps forever (the gate's hold-outs, a fifth of the samples) grows with the
# samples; a store that keeps everything grows by every task's records, ~760 MB per 1,000
# tasks (docs/benchmarks.md, "Sensor storage").
DISK_GROWTH_LIMIT_MB_PER_1000 = 25.0
JUDGE_GROWTH_MIN_TASKS = 500
WARMUP_FRACTION = 0.1


def rss_mb() -> float:
    """This process's resident set size (``VmRSS``), MB."""
    return _status_kb("VmRSS") / 1024.0


def peak_rss_mb() -> float:
    """This process's peak resident set size (``VmHWM``), MB."""
    return _status_kb("VmHWM") / 1024.0


def _status_kb(field: str) -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return float(line.split()[1])
    raise RuntimeError(f"/proc/self/status has no {field} line")


def slope_per_1000(points: list[tuple[int, float]]) -> float:
    """Least-squares slope of ``(task, MB)`` points, in MB per 1,000 tasks (0 for < 2)."""
    if len(points) < 2:
        return 0.0
    n = len(points)
    mx = sum(p[0] for p in points) / n
    my = sum(p[1] for p in points) / n
    sxx = sum((p[0] - mx) ** 2 for p in points)
    if sxx == 0:
        return 0.0
    return 1000.0 * sum((p[0] - mx) * (p[1] - my) for p in points) / sxx


class _Acknowledged:
    """Stands between the learning hook and the updater, keeping every id the buffer
    acknowledged (``submit`` returns them after the durable append)."""

    def __init__(self, updater: Any) -> None:
        self.updater = updater
        self.ids: set[int] = set()

    def submit(self, samples: Any) -> list[int]:
        ids = self.updater.submit(samples)
        self.ids.update(ids)
        return ids


def _pretrained(pretrained: Path | None, tmp: Path, note: list[str]) -> Path:
    if pretrained is None and os.environ.get("NESYTAMP_LONG_RUN_PRETRAINED"):
        pretrained = Path(os.environ["NESYTAMP_LONG_RUN_PRETRAINED"])
    if pretrained is None and (ROOT / "runs" / "pretrain" / "models").is_dir():
        pretrained = ROOT / "runs" / "pretrain"
    if pretrained is not None:
        note.append(f"pretrained models from {pretrained}")
        return pretrained
    from nesytamp.perception.shipped import install_shipped
    from nesytamp.pretraining.config import PretrainConfig
    from nesytamp.pretraining.pretrain import regenerate_data

    out = tmp / "pretrain"
    install_shipped(out)
    match = regenerate_data(out, PretrainConfig(), seed=0)  # the improved mode replays it
    note.append(
        "pretrained models: the shipped set, with its data regenerated "
        + ("(hashes match)" if all(match.values()) else f"(hash differs for {match})")
    )
    return out


def _mb(path: Path) -> float:
    if path.is_dir():
        return sum(p.stat().st_size for p in path.rglob("*") if p.is_file()) / 1e6
    return (
        sum(p.stat().st_size for p in path.parent.glob(path.name + "*") if p.is_file()) / 1e6
    )  # a SQLite file with its -wal / -shm


def long_run_family(
    tasks: int = TASKS,
    seed: int = 0,
    pretrained: Path | None = None,
    out: Path | None = None,
    log: Path | None = None,
    threshold: int = 75,
    sample_every: int | None = None,
    mode: str = MODE,
    scenario: str = "all",
) -> FamilyResult:
    """Run the long run (module docstring) and count what it measured. ``scenario``: a preset
    or packaged scenario name (``nesytamp.experiments.scenarios.load_scenario``); the fast
    subset runs ``camera_up``, whose every task replans once, so that a few tasks learn."""
    from nesytamp.allocator import fix_mmap_threshold
    from nesytamp.experiments.closed_loop import ClosedLoopRun, RunConfig
    from nesytamp.experiments.scenarios import load_scenario

    fix_mmap_threshold()  # the long run is its own process's work: fix the allocator first
    sc = load_scenario(scenario)

    result = FamilyResult(FAMILY)
    t_start = time.perf_counter()
    if out is None and os.environ.get("NESYTAMP_LONG_RUN_OUT"):
        out = Path(os.environ["NESYTAMP_LONG_RUN_OUT"])
    if log is None and os.environ.get("NESYTAMP_LONG_RUN_LOG"):
        log = Path(os.environ["NESYTAMP_LONG_RUN_LOG"])
    every = sample_every or max(1, min(10, tasks // 20))
    warmup = max(1, round(WARMUP_FRACTION * tasks))
    tmp = Path(tempfile.mkdtemp(prefix="nesytamp-long-run-"))
    run_dir = out if out is not None else tmp / "run"
    where: list[str] = []

    def say(text: str) -> None:
        if log is not None:
            with open(log, "a") as f:
                f.write(time.strftime("%H:%M:%S ") + text + "\n")

    try:
        pre = _pretrained(pretrained, tmp, where)
        rss_before = rss_mb()
        config = RunConfig(
            seed=seed,
            scenario=sc.name,
            disturbance=sc.run_disturbance,
            mode=mode,
            learning=True,
            threshold=threshold,
            # ``done()`` ends a run after ``iterations`` promoted updates; no run of ``tasks``
            # tasks promotes more than one update per model per task.
            iterations=10 * tasks + 10,
            max_tasks=tasks,
            pretrained=str(pre),
        )
        run = ClosedLoopRun(config, run_dir, overwrite=True)
        acks = _Acknowledged(run.updater)
        run.learning_hook.updater = acks
        rss_ready = rss_mb()
        say(
            f"start: {tasks} tasks, seed {seed}, scenario {sc.name}, mode {mode}, threshold "
            f"{threshold}, out {run_dir}, RSS {rss_before:.0f} MB before the run is built, "
            f"{rss_ready:.0f} MB ready"
        )
        rss: list[tuple[int, float]] = [(0, rss_ready)]
        disk: list[tuple[int, float, int, int]] = []  # (tasks, sensors MB, held, dropped)
        walls: list[float] = []
        gaps: list[tuple[float, float, int]] = []  # (wall s, process CPU s, task index)
        last = [time.monotonic(), time.process_time()]

        def progress(record: Any) -> None:
            now, cpu = time.monotonic(), time.process_time()
            gap, gap_cpu = now - last[0], cpu - last[1]
            last[0], last[1] = now, cpu
            done = len(run.records)
            walls.append(record.wall_s)
            gaps.append((gap, gap_cpu, record.index))
            result.count(f"task {record.status}")
            if gap > STALL_S:
                result.problem(
                    "unsafe",
                    f"stall: {gap:.0f} s before task {record.index} ended (process CPU "
                    f"{gap_cpu:.0f} s in it)",
                )
            if done % every == 0 or done in (tasks, warmup):
                rss.append((done, rss_mb()))
                sensors = _mb(run_dir / "sensors.sqlite")
                disk.append((done, sensors, len(run.store), run.store.dropped()))
                ev = run.updater.events()
                say(
                    f"tasks {done}/{tasks}  RSS {rss[-1][1]:.0f} MB  updates {len(ev)} "
                    f"(promoted {run.iteration})  samples {len(acks.ids)}  last task "
                    f"{record.wall_s:.1f} s  gap {gap:.1f} s  sensors.sqlite "
                    f"{sensors:.0f} MB ({disk[-1][2]} records held, {disk[-1][3]} dropped)"
                )

        try:
            run.run(progress=progress)
        except Exception as exc:  # counted; what the run did until then is still measured
            result.problem("untyped", f"the run ended early: {describe_exception(exc)}")
            say(f"the run ended early: {describe_exception(exc)}")
        try:
            _measure(result, run, acks, rss, disk, walls, gaps, tasks, warmup, rss_before, run_dir)
        finally:
            run.buffer.close()
            run.store.close()
        result.notes.insert(0, f"{where[0]}; run in {run_dir if out is not None else 'a tmp dir'}")
        say("end: " + "; ".join(result.notes))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    result.seconds = time.perf_counter() - t_start
    return result


def _measure(
    result: FamilyResult,
    run: Any,
    acks: _Acknowledged,
    rss: list[tuple[int, float]],
    disk_curve: list[tuple[int, float, int, int]],
    walls: list[float],
    gaps: list[tuple[float, float, int]],
    tasks: int,
    warmup: int,
    rss_before: float,
    run_dir: Path,
) -> None:
    from nesytamp.learning.training.updater import UpdateStatus

    done = len(run.records)
    result.cases = done
    if done < tasks:
        result.problem("unsafe", f"{done} of {tasks} tasks ran")
    records = run_dir / "tasks.jsonl"
    on_disk = len(records.read_text().splitlines()) if records.exists() else 0
    if on_disk != done:
        result.problem("unsafe", f"{on_disk} task records in tasks.jsonl for {done} tasks")

    events = run.updater.events()
    by_status = {s: sum(e.status is s for e in events) for s in UpdateStatus}
    in_buffer = run.buffer.ids()
    lost = acks.ids - in_buffer
    result.samples_lost = len(lost)
    integrity = run.buffer.integrity_check()
    if integrity != "ok":
        result.problem("unsafe", f"buffer integrity_check: {integrity}")
    pending = sum(run.buffer.count_pending(m) for m in run.buffer.models)

    rss_end = rss[-1][1]
    warm = next((mb for k, mb in rss if k >= warmup), rss_end)
    after = [p for p in rss if p[0] >= warmup]
    slope = slope_per_1000(after)
    span = max(1, rss[-1][0] - warmup)
    growth = 1000.0 * (rss_end - warm) / span
    judged = tasks >= JUDGE_GROWTH_MIN_TASKS
    if judged and slope > GROWTH_LIMIT_MB_PER_1000:
        result.problem(
            "unsafe",
            f"memory not stable: RSS grows {slope:.1f} MB per 1,000 tasks after warm-up "
            f"(limit {GROWTH_LIMIT_MB_PER_1000:.0f})",
        )
    policy = run.retention
    assert policy.every_tasks is not None
    window = max(warmup, policy.keep_tasks + policy.every_tasks) if policy.active else warmup
    filled = [(k, mb) for k, mb, _, _ in disk_curve if k >= window]
    disk_slope = slope_per_1000(filled)
    if judged and disk_slope > DISK_GROWTH_LIMIT_MB_PER_1000:
        result.problem(
            "unsafe",
            f"sensor store not bounded: sensors.sqlite grows {disk_slope:.1f} MB per 1,000 "
            f"tasks once the retention window filled (limit {DISK_GROWTH_LIMIT_MB_PER_1000:.0f})",
        )
    longest_gap = max(gaps, default=(0.0, 0.0, -1))
    disk = {
        "sensors.sqlite": _mb(run_dir / "sensors.sqlite"),
        "buffer.sqlite": _mb(run_dir / "buffer.sqlite"),
        "models/": _mb(run_dir / "models"),
        "traces.jsonl": _mb(run_dir / "traces.jsonl"),
    }
    result.figures.update(
        {
            "tasks": done,
            "updates": len(events),
            "updates_promoted": by_status[UpdateStatus.PROMOTED],
            "updates_rejected": by_status[UpdateStatus.REJECTED],
            "updates_failed": by_status[UpdateStatus.FAILED],
            "rss_before_mb": rss_before,
            "rss_start_mb": rss[0][1],
            "rss_warm_mb": warm,
            "rss_end_mb": rss_end,
            "rss_peak_mb": peak_rss_mb(),
            "rss_slope_mb_per_1000": slope,
            "rss_growth_mb_per_1000": growth,
            "task_wall_max_s": max(walls, default=0.0),
            "task_wall_mean_s": sum(walls) / max(1, len(walls)),
            "gap_max_s": longest_gap[0],
            "gap_max_cpu_s": longest_gap[1],
            "samples_acknowledged": len(acks.ids),
            "samples_in_buffer": len(in_buffer),
            "samples_pending": pending,
            "samples_lost": len(lost),
            **{f"disk_{k}_mb": v for k, v in disk.items()},
            "disk_sensors_peak_mb": max((mb for _, mb, _, _ in disk_curve), default=0.0),
            "disk_sensors_slope_mb_per_1000": disk_slope,
            "records_held": len(run.store),
            "records_dropped": run.store.dropped(),
        }
    )
    statuses = ", ".join(
        f"{k.removeprefix('task ')} {v}" for k, v in sorted(result.outcomes.items())
    )
    result.notes.append(
        f"{done} tasks (scenario {run.config.scenario}, mode {run.config.mode}, "
        f"threshold {run.config.threshold}, "
        f"seed {run.config.seed}): {statuses}; {len(events)} background updates, "
        f"{by_status[UpdateStatus.PROMOTED]} applied (promoted), "
        f"{by_status[UpdateStatus.REJECTED]} rejected, {by_status[UpdateStatus.FAILED]} failed"
    )
    result.notes.append(
        f"RSS {rss_before:.0f} MB before the run was built, {rss[0][1]:.0f} MB at the first "
        f"task, {warm:.0f} MB after the warm-up ({warmup} tasks), {rss_end:.0f} MB at the end "
        f"(peak {peak_rss_mb():.0f} MB); after warm-up {slope:+.1f} MB per 1,000 tasks "
        f"(least squares over {len(after)} samples; end minus warm-up: {growth:+.1f}), "
        + (
            f"limit {GROWTH_LIMIT_MB_PER_1000:.0f}"
            if judged
            else f"not judged below {JUDGE_GROWTH_MIN_TASKS} tasks"
        )
    )
    result.notes.append(
        f"task wall time mean {result.figures['task_wall_mean_s']:.1f} s, longest "
        f"{result.figures['task_wall_max_s']:.1f} s; longest gap between task ends "
        f"{longest_gap[0]:.1f} s (before task {longest_gap[2]}, process CPU {longest_gap[1]:.1f} "
        f"s in it), stall above {STALL_S:.0f} s: "
        f"{sum(g[0] > STALL_S for g in gaps)}"
    )
    result.notes.append(
        f"samples: {len(acks.ids)} acknowledged, {len(in_buffer)} in buffer.sqlite at the end "
        f"({pending} still pending), {len(lost)} lost; integrity_check {integrity}"
    )
    result.notes.append("disk at the end: " + ", ".join(f"{k} {v:.0f} MB" for k, v in disk.items()))
    at_window = next((mb for k, mb in filled), float("nan"))
    result.notes.append(
        f"sensor store under the retention policy ({policy.describe()}): "
        f"{len(run.store)} records held, {run.store.dropped()} dropped; sensors.sqlite "
        f"{at_window:.0f} MB when the window had filled (task {window}), "
        f"{result.figures['disk_sensors_peak_mb']:.0f} MB at most, "
        f"{disk['sensors.sqlite']:.0f} MB at the end; after the window {disk_slope:+.1f} MB per "
        "1,000 tasks (least squares over "
        f"{len(filled)} samples), "
        + (
            f"limit {DISK_GROWTH_LIMIT_MB_PER_1000:.0f}"
            if judged
            else f"not judged below {JUDGE_GROWTH_MIN_TASKS} tasks"
        )
    )
    if done:
        with open(run_dir / "long_run.json", "w") as f:
            json.dump({"figures": result.figures, "rss": rss, "disk": disk_curve, "gaps": gaps}, f)


def family(seed: int) -> Callable[[Any], FamilyResult]:
    """The ``report.families`` entry (the twin of the other families is not used: the run
    builds its own, with the scenario's disturbances)."""
    return lambda twin: long_run_family(TASKS, seed=seed)
