"""Ray faults: workers SIGKILLed at seeded random points of a batch of runs on a real local Ray
— every run retried to its end or reported failed, none counted twice, none lost; the local Ray
listens on loopback only and serves no dashboard.

The batch: ``runs`` short closed-loop runs (1-2 tasks each, seeded; a tiny real pretraining
made here, scenario ``coarse``) through ``nesytamp.experiments.batch.run_batch`` with
``workers=2`` (the local Ray it starts itself) and ``max_retries=2``. The seed plans which
attempts of which runs are killed and when: after the attempt has recorded ``k`` tasks (k below
the run's task count, 0 = as soon as it is running) plus a random delay of 0 to ``PACE_SPAN``
times the *pace* (the wall time of one 1-task run of the batch's kind, timed here first), so
kills land in a run's set-up, mid-task and between tasks on a fast machine as on a slow one (a
fixed 0-3 s window outlasted most runs on a machine where a task takes 0.6 s); half the runs
are killed once (a third of those twice), and one run in ten (the last one, in a batch of fewer
than ten) at every attempt: its retries spent, it must be reported failed. A monitor thread
makes the kills — SIGKILL to the Ray worker named by the attempt's ``worker.json`` — and makes
none whose moment comes after the run finished.

Counted, per run, from the outcomes, the progress callbacks and the run directories:

- *counted twice*: a run reported by more than one outcome or progress callback, or whose
  ``tasks.jsonl`` holds a task index twice (a retry that appended to its killed attempt);
- *lost*: a run with no outcome, or whose outcome is neither ``done`` / ``existing`` (with its
  ``complete.json``) nor ``failed`` (without one, an error given);
- *wrong end*: a run killed at most ``max_retries`` times that ended failed (it had retries
  left), one killed more often that ended done, or a finished run whose attempt number is not
  its kills + 1 (an attempt Ray ran that nobody accounted for);
- *retried runs that differ*: every run that finished after a kill is run again, unkilled, in
  this process (``execute_run``), and the two ``tasks.jsonl`` must match but for wall times;
- *not loopback*: TCP sockets in LISTEN state held by this process's descendants (the Ray
  processes), sampled every 0.5 s through ``/proc``, on an address other than 127.0.0.1 / ::1;
- *dashboard*: a dashboard web UI started — a ``dashboard.py`` head without
  ``--disable-frontend``, or anything accepting connections on the head's ``--port``. (With
  ``include_dashboard=False`` Ray still runs ``dashboard.py`` with ``--modules-to-load=
  UsageStatsHead --disable-frontend`` and a ``DashboardAgent``: no web UI; the note says what
  ran.)

Each of those is an unsafe outcome (an untyped one if ``run_batch`` itself raises).
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import tempfile
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from tests.procfs import LOOPBACK, descendants, listening
from tests.reliability.common import FULL, FamilyResult, describe_exception

FAMILY = "Ray faults (workers SIGKILLed mid-run)"
RUNS = 20 if FULL else 4
WORKERS = 2
MAX_RETRIES = 2
DOOMED_EVERY = 10  # one run in this many is killed at every attempt
PACE_SPAN = 1.0  # kill delays are drawn from 0..PACE_SPAN × the pace (module docstring)
WALL_FIELDS = ("wall_s", "wall_perception_s")


def _cmdline(pid: int) -> list[str]:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().decode(errors="replace").split("\0")
    except OSError:
        return []


@dataclass
class _Planned:
    """The kills planned for one run: attempt → (tasks recorded first, then delay in s)."""

    run_dir: Path
    kills: dict[int, tuple[int, float]]
    armed: dict[int, float] = field(default_factory=dict)  # attempt → when its kill is due
    made: list[int] = field(default_factory=list)  # attempts killed
    after_finish: int = 0  # kills that turned out to come after complete.json was written


class _Monitor(threading.Thread):
    """Makes the planned kills and samples what the Ray processes listen on and run."""

    def __init__(self, plans: dict[str, _Planned]) -> None:
        super().__init__(daemon=True, name="ray-faults-monitor")
        self.plans = plans
        self.stop = threading.Event()
        self.sockets: set[tuple[str, int]] = set()
        self.dashboards: dict[int, list[str]] = {}  # pid → cmdline of dashboard processes
        self.serving: set[int] = set()  # dashboard pids seen serving a web UI
        self.agents = 0
        self.samples = 0

    def run(self) -> None:
        next_scan = 0.0
        while not self.stop.is_set():
            if time.monotonic() >= next_scan:
                self._scan()
                next_scan = time.monotonic() + 0.5
            for plan in self.plans.values():
                self._maybe_kill(plan)
            time.sleep(0.05)
        self._scan()

    def _scan(self) -> None:
        pids = descendants(os.getpid())
        self.sockets |= listening(pids)
        self.samples += 1
        for pid in pids:
            cmd = _cmdline(pid)
            text = " ".join(cmd)
            if any(c.endswith("dashboard/dashboard.py") for c in cmd):
                self.dashboards[pid] = cmd
                if _dashboard_serving(cmd):
                    self.serving.add(pid)
            elif "DashboardAgent" in text:
                self.agents = max(self.agents, 1)

    def _maybe_kill(self, plan: _Planned) -> None:
        d = plan.run_dir
        try:
            info = json.loads((d / "worker.json").read_text())
        except (OSError, ValueError):
            return
        attempt = int(info["attempt"])
        if attempt not in plan.kills or attempt in plan.made:
            return
        if (d / "complete.json").exists():
            return
        after, delay = plan.kills[attempt]
        if attempt not in plan.armed:
            try:
                recorded = (d / "tasks.jsonl").read_text().count("\n") if after else 0
            except OSError:
                recorded = 0
            if recorded < after:
                return
            plan.armed[attempt] = time.monotonic() + delay
        if time.monotonic() < plan.armed[attempt]:
            return
        if (d / "complete.json").exists():  # finished meanwhile: no kill
            return
        try:
            os.kill(int(info["pid"]), signal.SIGKILL)
        except ProcessLookupError:
            return
        plan.made.append(attempt)
        if (d / "complete.json").exists():  # the run had just finished: Ray retries it anyway
            plan.after_finish += 1


def records(run_dir: Path) -> list[dict[str, Any]]:
    """``tasks.jsonl`` without its wall-time fields (the only ones allowed to differ)."""
    lines = (Path(run_dir) / "tasks.jsonl").read_text().splitlines()
    return [{k: v for k, v in json.loads(s).items() if k not in WALL_FIELDS} for s in lines]


def _dashboard_serving(cmd: list[str]) -> bool:
    """Does the dashboard head with command line ``cmd`` serve a web UI on its port (a head
    without ``--disable-frontend`` counts as serving one)?"""
    if "--disable-frontend" not in cmd:
        return True
    port = next((int(c.split("=", 1)[1]) for c in cmd if c.startswith("--port=")), 8265)
    with socket.socket() as s:
        s.settimeout(0.5)
        return s.connect_ex(("127.0.0.1", port)) == 0


def ray_fault_family(
    runs: int = RUNS, seed: int = 0, pretrained: Path | None = None
) -> FamilyResult:
    """Run the batch with its kills (module docstring) and count what happened."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    os.environ["RAY_USAGE_STATS_ENABLED"] = "0"
    from nesytamp.experiments.batch import execute_run, plan_runs, run_batch
    from nesytamp.experiments.closed_loop import RunConfig
    from nesytamp.experiments.scenarios import load_scenario

    result = FamilyResult(FAMILY)
    t0 = time.perf_counter()
    tmp = Path(tempfile.mkdtemp(prefix="nesytamp-ray-faults-"))
    try:
        if pretrained is None:
            from nesytamp.pretraining.config import PretrainConfig
            from nesytamp.pretraining.pretrain import pretrain

            pretrained = tmp / "pretrain"
            pretrain(pretrained, PretrainConfig(workers=1).scaled(0.05), seed=0, overwrite=True)
        rng = np.random.default_rng([seed, 6])
        scenario = load_scenario("coarse")
        pace_cfg = RunConfig(max_tasks=1, n_th=2, pretrained=str(pretrained))
        (pace_spec,) = plan_runs(pace_cfg, [scenario], [seed * 1000 + 999], None, tmp / "pace")
        t_pace = time.perf_counter()
        execute_run(pace_spec)
        pace = time.perf_counter() - t_pace
        result.notes.append(f"pace (one 1-task run, timed here): {pace:.1f} s")
        specs, plans = [], {}
        for i in range(runs):
            n_tasks = int(rng.integers(1, 3))
            base = RunConfig(max_tasks=n_tasks, n_th=2, pretrained=str(pretrained))
            (spec,) = plan_runs(base, [scenario], [seed * 1000 + i], None, tmp / "batch" / f"r{i}")
            specs.append(spec)
            if i % DOOMED_EVERY == DOOMED_EVERY - 1 or (runs < DOOMED_EVERY and i == runs - 1):
                attempts = list(range(1, MAX_RETRIES + 2))  # every attempt: retries spent
            elif rng.random() < 0.5:
                attempts = [1, 2] if rng.random() < 0.3 else [1]
            else:
                attempts = []
            kills = {
                a: (int(rng.integers(0, n_tasks)), float(rng.uniform(0.0, PACE_SPAN)) * pace)
                for a in attempts
            }
            plans[spec.key] = _Planned(Path(spec.out), kills)

        reported: dict[str, int] = {}

        def progress(outcome: Any) -> None:
            reported[outcome.key] = reported.get(outcome.key, 0) + 1

        monitor = _Monitor(plans)
        monitor.start()
        try:
            outcomes = run_batch(specs, workers=WORKERS, max_retries=MAX_RETRIES, progress=progress)
        except Exception as exc:
            result.problem("untyped", f"run_batch raised: {describe_exception(exc)}")
            outcomes = []
        finally:
            monitor.stop.set()
            monitor.join()

        _judge(result, specs, outcomes, plans, reported, execute_run, tmp)
        _judge_ray(result, monitor)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    result.seconds = time.perf_counter() - t0
    return result


def _judge(
    result: FamilyResult,
    specs: list[Any],
    outcomes: list[Any],
    plans: dict[str, _Planned],
    reported: dict[str, int],
    execute_run: Any,
    tmp: Path,
) -> None:
    by_key: dict[str, list[Any]] = {}
    for o in outcomes:
        by_key.setdefault(o.key, []).append(o)
    twice = lost = wrong = differ = compared = 0
    for spec in specs:
        result.cases += 1
        plan = plans[spec.key]
        kills = len(plan.made)
        result.faults += kills
        got = by_key.get(spec.key, [])
        run_dir = Path(spec.out)
        if len(got) > 1 or reported.get(spec.key, 0) > 1:
            twice += 1
            result.problem(
                "unsafe",
                f"{spec.key}: counted twice ({len(got)} outcomes, {reported.get(spec.key, 0)} "
                "progress reports)",
            )
        if not got:
            lost += 1
            result.problem("unsafe", f"{spec.key}: lost (no outcome)")
            continue
        o = got[0]
        complete = (run_dir / "complete.json").exists()
        result.count(f"{o.status} after {kills} kill{'s' * (kills != 1)}")
        if o.status in ("done", "existing"):
            if not complete:
                lost += 1
                result.problem("unsafe", f"{spec.key}: reported {o.status} without complete.json")
                continue
            indices = [r["index"] for r in records(run_dir)]
            if len(indices) != len(set(indices)) or len(indices) != o.tasks:
                twice += 1
                result.problem(
                    "unsafe", f"{spec.key}: task indices {indices} for {o.tasks} tasks reported"
                )
            if kills > MAX_RETRIES + plan.after_finish:
                wrong += 1
                result.problem("unsafe", f"{spec.key}: done after {kills} kills (retries spent)")
            elif o.status == "done" and o.attempt != kills + 1 - plan.after_finish:
                wrong += 1
                result.problem(
                    "unsafe", f"{spec.key}: finished at attempt {o.attempt} after {kills} kills"
                )
            if kills:
                compared += 1
                ref = replace(spec, out=str(tmp / "reference" / run_dir.name))
                execute_run(ref)
                if records(run_dir) != records(Path(ref.out)):
                    differ += 1
                    result.problem("unsafe", f"{spec.key}: retried run's records differ")
        elif o.status == "failed":
            if complete:
                wrong += 1
                result.problem("unsafe", f"{spec.key}: reported failed with a complete.json")
            if not o.error:
                wrong += 1
                result.problem("unsafe", f"{spec.key}: failed without an error")
            if kills <= MAX_RETRIES:
                wrong += 1
                result.problem(
                    "unsafe", f"{spec.key}: failed after {kills} kills (retries left): {o.error}"
                )
        else:
            lost += 1
            result.problem("unsafe", f"{spec.key}: unknown status {o.status!r}")
    planned = sum(len(p.kills) for p in plans.values())
    late = sum(p.after_finish for p in plans.values())
    errors = sorted({o.error.splitlines()[0][:120] for o in outcomes if o.status == "failed"})
    result.figures.update(
        {
            "runs": len(specs),
            "kills": result.faults,
            "kills_planned": planned,
            "kills_after_finish": late,
            "counted_twice": twice,
            "lost": lost,
            "wrong_end": wrong,
            "retried_compared": compared,
            "retried_differ": differ,
        }
    )
    result.notes.append(
        f"{len(specs)} runs (1-2 tasks each, scenario coarse, tiny real pretraining) on a local "
        f"Ray with {WORKERS} workers, max_retries {MAX_RETRIES}; {result.faults} workers "
        f"SIGKILLed of {planned} kills planned (the others' moment came after their run had "
        f"finished, or their attempt never came), {late} of them just after the run finished; "
        f"outcomes: " + ", ".join(f"{k} {v}" for k, v in sorted(result.outcomes.items()))
    )
    result.notes.append(
        f"counted twice {twice}, lost {lost}, wrong end {wrong}; {compared} retried runs re-run "
        f"unkilled, records differing {differ}"
        + (f"; failed runs said: {'; '.join(errors)}" if errors else "")
    )


def _judge_ray(result: FamilyResult, monitor: _Monitor) -> None:
    outside = sorted(a for a in monitor.sockets if a[0] not in LOOPBACK)
    for addr, port in outside:
        result.problem("unsafe", f"a Ray process listens on {addr}:{port}, not loopback")
    serving = sorted(monitor.serving)
    for pid in serving:
        result.problem("unsafe", f"dashboard with a web UI: {' '.join(monitor.dashboards[pid])}")
    if not monitor.sockets:
        result.problem("unsafe", "no listening socket of the Ray processes was seen at all")
    flags = sorted(
        {
            c
            for cmd in monitor.dashboards.values()
            for c in cmd
            if c.startswith("--modules") or c == "--disable-frontend"
        }
    )
    result.figures.update(
        {
            "listening_sockets": len(monitor.sockets),
            "not_loopback": len(outside),
            "dashboard_ui": len(serving),
        }
    )
    result.notes.append(
        f"{len(monitor.sockets)} distinct TCP listening sockets of the Ray processes seen in "
        f"{monitor.samples} scans, {len(outside)} not on loopback; dashboard web UI started: "
        f"{len(serving)} (Ray's dashboard.py head ran {len(monitor.dashboards)} time(s) with "
        f"{' '.join(flags) or 'neither a module list nor --disable-frontend'}; DashboardAgent "
        f"seen: "
        f"{'yes' if monitor.agents else 'no'})"
    )
