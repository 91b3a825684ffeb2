"""Closed loop on the twin: wall time per task, where it goes, and what background updates cost.

A real ``ClosedLoopRun`` (``nesytamp.experiments.closed_loop``): the calibrated default scenario
``all``, seed 0, the pretrained models of ``runs/pretrain``, paper mode, continual learning on
with a small update threshold (``THRESHOLD``) so that background updates happen while the
measured tasks run. Nothing is replaced: the run's own planner, perception, twin backend,
hooks and updater do the work. The benchmark only wraps them, in this process, with timing
proxies that call the real object and add ``time.perf_counter`` deltas to a ``PartMeter``:

- *planning*: ``ForwardFlow.planner.plan`` (the first plan and every replan, including the
  abnormal-state handler's candidate S0' plans);
- *perception*: the flow's ``Perception`` (``evaluate``, ``estimate_pose_vision``,
  ``estimate_pose_force``: featurisation, model inference, and the sensor store writes, which
  are shown apart by wrapping ``SensorStore.put``), minus the backend calls made inside it
  (a vision predicate captures a frame: that capture is simulation);
- *simulation*: every ``RobotBackend`` call of the task (``Twin.task_backend``), split into
  MuJoCo physics (``Scene.step``), wrist rendering (``CameraRenderer.rgbd``) and the rest of
  the backend (controller, IK, F/T model, camera noise), plus ``Twin.new_task`` (reset and
  disturbances of the task);
- *learning*: the ``LearningHook`` in the task thread (backward flow, acknowledged buffer
  appends, the update trigger);
- *grading*: the ``GradingHook`` (oracle truth for the report; harness instrumentation, not
  part of the framework);
- *rest*: the flow's own logic (``ForwardFlow.run`` minus the above), the primitives' motion
  programs between backend calls, the task telemetry (``execution.telemetry``: the wrapper's
  own work around each backend call and its step marks), and the harness around the flow
  (``run_task``: trace and record writing, the oracle's removal check).

Time is *exclusive*: a region's time excludes the regions it calls, so the parts add up to the
task's wall time (``run_task``, measured around it). Only the task thread is metered; calls
the background update thread makes (registry, store reads, buffer) are not counted in any task.

Background updates are timed inside their thread (the updater's ``_run``, wrapped on the
instance): wall (the updater's own ``duration_s``), the update thread's CPU time
(``time.thread_time``) and the CPU of threads that appeared while it ran (torch's OpenMP team
of that thread), read from ``/proc/self/task``. Their effect on the concurrent tasks: every
timed call of the task thread is also filed by whether an update was running when it returned,
so units of work that cost the same whenever they run (a physics step, the controller per step,
a rendered frame, a store write) can be compared between the two states; and the task thread's
CPU time over its wall time in each (below 1: it waited for a core or the GIL).

The update for the paper's threshold of 75 samples is timed after the loop, on an idle loop:
75 real samples of each model, the run's own self-labelled samples from its buffer first,
topped up with other inputs the run sensed (from its sensor store) labelled by the truth the
grading hook recorded (the oracles label here: this is a benchmark of the update's cost, not
the loop), through the full ``ContinualUpdater`` path as in ``bench_learning``.

The machine is shared (other engineers' long experiments run beside it): the 1-min load
average is given at the start and end, and wall-clock figures scale with it.
"""

from __future__ import annotations

import os
import shutil
import statistics
import subprocess
import tempfile
import threading
import time
from collections import defaultdict
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

import nesytamp
from nesytamp.execution.telemetry import StepClock
from nesytamp.experiments.closed_loop import ClosedLoopRun, RunConfig, TaskRecord
from nesytamp.learning.buffer import SampleBuffer
from nesytamp.learning.samples import Sample
from nesytamp.learning.training.updater import UpdateStatus, perception_updater
from nesytamp.perception.checkpoint import code_version
from nesytamp.perception.registry import INFERENCE_THREADS, ModelRegistry
from nesytamp.perception.store import SensorStore
from nesytamp.perception.training import FinetuneConfig, FinetunePolicy
from nesytamp.sim.backend import BackendView

ROOT = Path(__file__).resolve().parent.parent
PRETRAINED = ROOT / "runs" / "pretrain"
N_TASKS = 40
THRESHOLD = 12  # small, so background updates run during the measured tasks (75: none would)
N_UPDATE = 75  # the paper's threshold
BUDGET_S = 10.0  # issue 5 / DESIGN.md §9: background update on 75 samples
SEED = 0
SCENARIO = "all"
MODELS = ("vision_pose", "above_screw", "target_aim", "force_pose", "socketed", "disassembled")
POSE_KIND = {"vision_pose": "rgbd", "force_pose": "force_probe"}

# Display order of the parts and their sub-parts.
PARTS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("planning", ("planner calls",)),
    ("perception", ("featurise + inference", "sensor store writes")),
    (
        "simulation",
        ("physics (Scene.step)", "wrist rendering", "controller, IK, F/T, noise", "task set-up"),
    ),
    ("learning", ("backward flow", "buffer appends", "update trigger", "hook")),
    ("grading", ("oracle truth",)),
    (
        "rest",
        (
            "flow logic",
            "primitive programs",
            "telemetry step marks",
            "harness",
            "sensor store writes",
        ),
    ),
)


class PartMeter:
    """Exclusive wall time per (part, sub-part), metered on one thread (the task loop's).

    ``timed(fn, part, sub)`` returns a function calling ``fn``; the time spent in it, minus the
    time of timed calls nested inside, is added to ``seconds[(part, sub)]``. ``part=None``
    inherits the part of the innermost enclosing timed call (a store write inside perception
    is perception's). Calls from other threads run untimed. ``busy`` counts the background
    updates running; ``by_state[(part, sub, busy > 0)]`` splits the time (and ``calls_by_state``
    the calls) by whether one was running when the call returned.
    """

    def __init__(self) -> None:
        self.thread = threading.get_ident()
        self.seconds: dict[tuple[str, str], float] = defaultdict(float)
        self.calls: dict[tuple[str, str], int] = defaultdict(int)
        self.steps = 0  # physics steps taken in the metered thread
        self.steps_by_state: dict[bool, int] = defaultdict(int)
        self.by_state: dict[tuple[str, str, bool], float] = defaultdict(float)
        self.calls_by_state: dict[tuple[str, str, bool], int] = defaultdict(int)
        self.busy = 0
        self.busy_lock = threading.Lock()
        self._stack: list[list[Any]] = []  # [part, nested seconds]

    def timed(self, fn: Callable[..., Any], part: str | None, sub: str) -> Callable[..., Any]:
        clock, stack, meter = time.perf_counter, self._stack, self

        def call(*args: Any, **kwargs: Any) -> Any:
            if threading.get_ident() != meter.thread:
                return fn(*args, **kwargs)
            owner = part if part is not None else (stack[-1][0] if stack else "rest")
            frame = [owner, 0.0]
            stack.append(frame)
            t0 = clock()
            try:
                return fn(*args, **kwargs)
            finally:
                dt = clock() - t0
                stack.pop()
                key, own = (owner, sub), dt - frame[1]
                meter.seconds[key] += own
                meter.calls[key] += 1
                state = (owner, sub, meter.busy > 0)
                meter.by_state[state] += own
                meter.calls_by_state[state] += 1
                if stack:
                    stack[-1][1] += dt

        return call

    def snapshot(self) -> dict[tuple[str, str], float]:
        return dict(self.seconds)


class _Timed:
    """A proxy timing the named methods of ``inner`` and passing everything else through."""

    def __init__(self, inner: Any, meter: PartMeter, part: str, sub: str, methods: Iterable[str]):
        object.__setattr__(self, "_inner", inner)
        for name in methods:
            object.__setattr__(self, name, meter.timed(getattr(inner, name), part, sub))

    def __getattr__(self, name: str) -> Any:
        return getattr(object.__getattribute__(self, "_inner"), name)


# The RobotBackend methods the task loop is handed (the twin's BackendView exposes exactly these).
BACKEND_METHODS = BackendView.__slots__


def _thread_cpu() -> dict[int, float]:
    """CPU seconds (user + system) of every live thread of this process, by kernel tid."""
    tick = os.sysconf("SC_CLK_TCK")
    out = {}
    for tid in os.listdir("/proc/self/task"):
        try:
            stat = Path(f"/proc/self/task/{tid}/stat").read_text()
        except (FileNotFoundError, ProcessLookupError):
            continue  # the thread ended meanwhile
        fields = stat[stat.rindex(")") + 2 :].split()  # fields from "state" (stat field 3) on
        out[int(tid)] = (int(fields[11]) + int(fields[12])) / tick  # utime, stime
    return out


@dataclass
class UpdateTiming:
    """One background update as measured in its thread (wall from the updater's event)."""

    model: str
    status: str
    samples: int
    wall_s: float
    finetune_s: float
    thread_cpu_s: float
    workers_cpu_s: float  # threads born while it ran: its torch/OpenMP team
    task_thread_cpu_s: float  # the task loop thread's CPU time meanwhile
    end: float  # perf_counter at the end; it trained over [end - wall_s, end]


@dataclass
class TaskTiming:
    record: TaskRecord
    wall_s: float  # run_task, around it
    cpu_s: float  # the task thread's CPU time
    parts: dict[tuple[str, str], float]
    steps: int
    start: float
    end: float
    overlap_s: float = 0.0


@dataclass
class Instrumented:
    """The run with its meter, and what the wrappers recorded."""

    run: ClosedLoopRun
    meter: PartMeter
    tasks: list[TaskTiming] = field(default_factory=list)
    updates: list[UpdateTiming] = field(default_factory=list)


def instrument(run: ClosedLoopRun) -> Instrumented:
    """Wrap the run's parts (module docstring) with timing proxies; returns the handle."""
    meter = PartMeter()
    inst = Instrumented(run, meter)
    twin, flow = run.twin, run.flow

    # Planning.
    flow.planner = _Timed(flow.planner, meter, "planning", "planner calls", ["plan"])
    # Perception: the object handed to the flow in every TaskContext.
    run.flow_perception = _Timed(
        run.flow_perception,
        meter,
        "perception",
        "featurise + inference",
        ["evaluate", "estimate_pose_vision", "estimate_pose_force"],
    )
    run.store.put = meter.timed(run.store.put, None, "sensor store writes")
    # Simulation: the backend view of every task, and inside it physics and rendering.
    # The flow calls the twin through the run's telemetry wrapper, which holds the backend view
    # it was built on: the timed proxy replaces that view in both places.
    backend = _Timed(
        twin.task_backend, meter, "simulation", "controller, IK, F/T, noise", BACKEND_METHODS
    )
    twin.task_backend = run.telemetry.backend = backend
    # Physics: the controller steps through Scene.step_checked (its per-physics-step safety
    # check runs inside, so it is counted as physics) and, without it, Scene.step. Steps are
    # the scene's own count, taken by the outermost call only (step_checked may call step).
    scene, depth = twin.scene, [0]

    def counted(fn: Callable[..., Any]) -> Callable[..., Any]:
        def stepping(*args: Any) -> Any:
            s0 = scene.steps_taken
            depth[0] += 1
            try:
                return fn(*args)
            finally:
                depth[0] -= 1
                if depth[0] == 0 and threading.get_ident() == meter.thread:
                    meter.steps += scene.steps_taken - s0
                    meter.steps_by_state[meter.busy > 0] += scene.steps_taken - s0

        return stepping

    scene.step = meter.timed(counted(scene.step), None, "physics (Scene.step)")
    scene.step_checked = meter.timed(counted(scene.step_checked), None, "physics (Scene.step)")
    camera = twin.backend.camera
    camera.rgbd = meter.timed(camera.rgbd, None, "wrist rendering")
    twin.new_task = meter.timed(twin.new_task, "simulation", "task set-up")
    # Learning (task thread) and grading.
    hooks = []
    for hook in flow.hooks:
        names = ["after_preconditions", "after_step", "after_task"]
        if hook is run.learning_hook:
            hooks.append(_Timed(hook, meter, "learning", "hook", names))
        elif hook is run.grading:
            hooks.append(_Timed(hook, meter, "grading", "oracle truth", names))
        elif isinstance(hook, StepClock):
            hooks.append(_Timed(hook, meter, "rest", "telemetry step marks", names))
        else:
            raise RuntimeError(f"bench_loop: unexpected flow hook {hook!r}; meter it too")
    flow.hooks = tuple(hooks)
    run.backward.process = meter.timed(run.backward.process, None, "backward flow")
    run.buffer.append_many = meter.timed(run.buffer.append_many, None, "buffer appends")
    # Rest: the flow's own logic, the primitives' programs, the harness around the flow.
    flow.run = meter.timed(flow.run, "rest", "flow logic")
    flow.primitives = {
        name: _Timed(p, meter, "rest", "primitive programs", ["execute"])
        for name, p in flow.primitives.items()
    }
    updater = run.updater
    if updater is None:
        raise RuntimeError("bench_loop: the run must have continual learning on")
    updater.on_task_end = meter.timed(updater.on_task_end, None, "update trigger")
    background = updater._run  # the updater's thread target (looked up on the instance)

    task_clock = time.pthread_getcpuclockid(meter.thread)

    def timed_update(job: Any) -> None:
        with meter.busy_lock:
            meter.busy += 1
        before = _thread_cpu()
        c0, m0 = time.thread_time(), time.clock_gettime(task_clock)
        try:
            background(job)
        finally:
            with meter.busy_lock:
                meter.busy -= 1
            thread_cpu = time.thread_time() - c0
            task_cpu = time.clock_gettime(task_clock) - m0
            after = _thread_cpu()
            mine = threading.get_native_id()
            born = sum(c for tid, c in after.items() if tid not in before and tid != mine)
            ev = [e for e in updater.events() if e.model == job.model][-1]
            inst.updates.append(
                UpdateTiming(
                    model=job.model,
                    status=str(ev.status),
                    samples=ev.n_samples,
                    wall_s=ev.duration_s,
                    finetune_s=float(ev.metrics.get("seconds", float("nan"))),
                    thread_cpu_s=thread_cpu,
                    workers_cpu_s=born,
                    task_thread_cpu_s=task_cpu,
                    end=time.perf_counter(),
                )
            )

    updater._run = timed_update
    # The task: everything run_task does, around it.
    run_task = run.run_task

    def timed_task(index: int) -> TaskRecord:
        p0, s0, c0 = meter.snapshot(), meter.steps, time.thread_time()
        t0 = time.perf_counter()
        record = meter.timed(run_task, "rest", "harness")(index)
        t1 = time.perf_counter()
        p1 = meter.snapshot()
        parts = {k: v - p0.get(k, 0.0) for k, v in p1.items()}
        inst.tasks.append(
            TaskTiming(record, t1 - t0, time.thread_time() - c0, parts, meter.steps - s0, t0, t1)
        )
        return record

    run.run_task = timed_task
    return inst


def _wrapper_cost_s() -> float:
    """What one timed call adds (the meter's own overhead), measured on a no-op; the least of
    5 rounds (the machine is shared)."""
    meter = PartMeter()
    f = meter.timed(lambda: None, "rest", "x")
    g = lambda: None  # noqa: E731
    n, best = 20000, float("inf")
    for _ in range(5):
        t0 = time.perf_counter()
        for _ in range(n):
            f()
        t1 = time.perf_counter()
        for _ in range(n):
            g()
        t2 = time.perf_counter()
        best = min(best, ((t1 - t0) - (t2 - t1)) / n)
    return max(0.0, best)


def _overlaps(inst: Instrumented) -> None:
    spans = [(u.end - u.wall_s, u.end) for u in inst.updates]
    for t in inst.tasks:
        t.overlap_s = sum(max(0.0, min(t.end, b) - max(t.start, a)) for a, b in spans)


def _samples75(run: ClosedLoopRun, model: str) -> tuple[list[Sample], int, int]:
    """75 real samples of ``model`` from the run: its self-labelled buffer samples first, then
    sensed inputs labelled by the recorded truth; when the run sensed fewer than 75 labelled
    inputs of the model, they are used again in turn up to 75 (an update's cost depends on the
    number of samples, not on their content). (samples, distinct inputs, self-labelled)."""
    own = [s.sample for s in run.buffer.all(model)][:N_UPDATE]
    used = {s.input_ref for s in own}
    truth = run.grading.truth
    if model in POSE_KIND:
        prefix = POSE_KIND[model] + ":"
        graded = [(r, tuple(p)) for r, p in truth.poses.items() if r.startswith(prefix)]
    else:
        graded = [(r, (float(v),)) for (r, n), v in truth.predicates.items() if n == model]
    distinct = list(own)
    for ref, label in graded:
        if len(distinct) >= N_UPDATE:
            break
        if ref not in used:
            used.add(ref)
            distinct.append(Sample(model, ref, label, "bench.truth", "bench"))
    if not distinct:
        return [], 0, 0
    out = [distinct[i % len(distinct)] for i in range(N_UPDATE)]
    return out, len(distinct), len(own)


def _updates75(run: ClosedLoopRun, tmp: Path) -> list[tuple[str, int, int, float, float]]:
    """(model, distinct inputs, self-labelled, update s, fine-tune s) per model."""
    models = tmp / "models75"
    shutil.copytree(run.out / "models", models)
    registry = ModelRegistry(models)
    store = SensorStore(run.out / "sensors.sqlite")
    buffer = SampleBuffer(tmp / "buffer75.sqlite", dict(run.buffer.models))
    rows = []
    try:
        up = perception_updater(buffer, registry, store, threshold=N_UPDATE, seed=SEED)
        for model in MODELS:
            samples, distinct, own = _samples75(run, model)
            if not samples:
                raise RuntimeError(f"bench_loop: the run sensed no labelled input of {model}")
            buffer.append_many(samples)
            up.on_task_end()
            up.wait_idle(600.0)
            ev = up.events()[-1]
            if ev.status is not UpdateStatus.PROMOTED:
                raise RuntimeError(f"bench_loop: 75-sample update of {model}: {ev.reason}")
            rows.append((model, distinct, own, ev.duration_s, ev.metrics["seconds"]))
        up.close(60.0)
    finally:
        store.close()
        buffer.close()
    return rows


def _code_note() -> str:
    """Which code was measured: ``code_version()``, and whether it is this work tree's
    ``src/`` with uncommitted changes (others may be editing it while a benchmark runs)."""
    src = Path(nesytamp.__file__).resolve().parents[1]
    note = f"code `{code_version()}`"
    if src != ROOT / "src":
        return f"{note}, imported from {src} (not this work tree's src/)"
    try:
        dirty = subprocess.run(
            ["git", "-C", str(ROOT), "status", "--porcelain", "--", "src"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError) as exc:
        return f"{note} (git status failed: {exc})"
    return f"{note}{' with uncommitted changes in src/' if dirty else ''}"


def _ms(x: float) -> str:
    return f"{1e3 * x:.1f}"


def run() -> str:
    title = "## Closed loop on the twin: time per task, by part; background updates"
    if not (PRETRAINED / "models").is_dir():
        return (
            f"{title}\n\nNot measured: no pretrained models at {PRETRAINED / 'models'} "
            "(run `nesytamp pretrain` first).\n"
        )
    load0 = os.getloadavg()[0]
    code = _code_note()
    cost = _wrapper_cost_s()
    with tempfile.TemporaryDirectory(prefix="nesytamp-bench-loop-") as tmp_s:
        tmp = Path(tmp_s)
        config = RunConfig(
            seed=SEED,
            scenario=SCENARIO,
            iterations=10_000,  # stop on max_tasks, whatever the number of updates
            tasks_last_iteration=N_TASKS,
            max_tasks=N_TASKS,
            threshold=THRESHOLD,
            pretrained=str(PRETRAINED),
        )
        t0 = time.perf_counter()
        run_ = ClosedLoopRun(config, tmp / "run")
        setup_s = time.perf_counter() - t0
        inst = instrument(run_)
        cpu0, t0 = time.process_time(), time.perf_counter()
        run_.run()  # closes the twin and waits for a running update (updater.close)
        loop_s, loop_cpu = time.perf_counter() - t0, time.process_time() - cpu0
        load1 = os.getloadavg()[0]
        rows75 = _updates75(run_, tmp)
        run_.store.close()
        run_.buffer.close()
    load2 = os.getloadavg()[0]
    _overlaps(inst)
    loads = (load0, load1, load2)
    return _section(title, inst, setup_s, loop_s, loop_cpu, rows75, cost, loads, code)


def _section(
    title: str,
    inst: Instrumented,
    setup_s: float,
    loop_s: float,
    loop_cpu: float,
    rows75: list[tuple[str, int, int, float, float]],
    cost: float,
    loads: tuple[float, float, float],
    code: str,
) -> str:
    tasks = inst.tasks
    n = len(tasks)
    walls = [t.wall_s for t in tasks]
    total = sum(walls)
    statuses: dict[str, int] = defaultdict(int)
    for t in tasks:
        statuses[t.record.status] += 1
    replans = statistics.mean(t.record.replans for t in tasks)
    robot_s = sum(t.record.sim_s for t in tasks)
    calls = sum(inst.meter.calls.values())
    lines = [
        title,
        "",
        f"One `ClosedLoopRun` on the twin (`python -m benchmarks.run loop`): scenario "
        f"`{SCENARIO}` (the calibrated default), seed {SEED}, paper mode, pretrained models of "
        f"`runs/pretrain`, continual learning on with update threshold {THRESHOLD} (so updates "
        f"run in the background during the measured tasks), {n} tasks "
        f"({', '.join(f'{v} {k}' for k, v in sorted(statuses.items()))}; mean replans "
        f"{replans:.2f}), {code}, torch threads: {torch.get_num_threads()} for the process, "
        f"{INFERENCE_THREADS} for the task loop's inference and {FinetuneConfig().threads} for "
        "an update. The run's "
        "own planner, "
        "perception, backend, hooks and updater do the work; timing proxies around them "
        "(`time.perf_counter`, exclusive: a part's time excludes the parts it calls, so the "
        "parts add up to the task) attribute each task's wall time (`run_task`, measured "
        "around it). The machine is shared with other engineers' long experiments: 1-min load "
        f"average {loads[0]:.1f} at the start, {loads[1]:.1f} after the loop, {loads[2]:.1f} at "
        "the end, on 2 cores; wall-clock figures scale with it.",
        "",
        f"Per task: median {statistics.median(walls):.2f} s, mean {statistics.mean(walls):.2f} "
        f"s, max {max(walls):.2f} s of wall time for a mean {robot_s / n:.1f} s of robot time "
        f"({robot_s / total:.1f}x real time); **{60.0 * n / total:.1f} tasks per minute** "
        f"(by the tasks' wall time; {60.0 * n / loop_s:.1f} by the loop's {loop_s:.1f} s "
        f"including the final wait for an update; process CPU over the loop {loop_cpu:.1f} s, "
        f"i.e. {loop_cpu / loop_s:.2f} cores; the task thread's own CPU time is "
        f"{100 * sum(t.cpu_s for t in tasks) / total:.0f} % of the tasks' wall time). Set-up "
        f"of the run (copy the models, build the twin, load every model, planner): "
        f"{setup_s:.2f} s, not counted.",
        "",
        "| part | what | per task median (ms) | per task mean (ms) | share of wall (%) |",
        "|---|---|---:|---:|---:|",
    ]
    for part, subs in PARTS:
        per_task = [sum(v for (p, _), v in t.parts.items() if p == part) for t in tasks]
        lines.append(
            f"| **{part}** | | **{_ms(statistics.median(per_task))}** | "
            f"**{_ms(statistics.mean(per_task))}** | **{100 * sum(per_task) / total:.1f}** |"
        )
        for sub in subs:
            vals = [t.parts.get((part, sub), 0.0) for t in tasks]
            if not any(vals):
                continue
            lines.append(
                f"| | {sub} | {_ms(statistics.median(vals))} | {_ms(statistics.mean(vals))} "
                f"| {100 * sum(vals) / total:.1f} |"
            )
    known = {(p, s) for p, subs in PARTS for s in subs}
    other = {k for t in tasks for k in t.parts} - known
    if other:
        raise RuntimeError(f"bench_loop: unlisted parts {sorted(other)}")
    attributed = sum(sum(t.parts.values()) for t in tasks)
    perc = sum(t.record.wall_perception_s for t in tasks)
    steps = sum(t.steps for t in tasks)
    physics = sum(t.parts.get(("simulation", "physics (Scene.step)"), 0.0) for t in tasks)
    lines += [
        "",
        f"The parts add up to {100 * attributed / total:.2f} % of the measured wall time. "
        f"Physics: {steps / n:,.0f} steps of 1 ms per task, {1e6 * physics / steps:.1f} µs "
        f"each. The harness's own perception clock (`TaskRecord.wall_perception_s`, around "
        f"the perception calls, frame captures included) reads {perc / n:.3f} s per task. "
        f"Instrumentation: {calls / n:,.0f} timed calls per task at ~{1e6 * cost:.2f} µs each, "
        f"i.e. ~{1e3 * cost * calls / n:.1f} ms per task "
        f"({100 * cost * calls / total:.2f} % of the wall time), inside the parts it times "
        "(mostly around physics steps).",
    ]
    lines += _updates_section(inst, rows75)
    return "\n".join(lines) + "\n"


def _state_row(label: str, vals: list[float], units: str, digits: int = 1) -> str:
    idle, busy = vals
    ratio = f"x{busy / idle:.2f}" if idle == idle and busy == busy and idle > 0 else "—"
    cells = [f"{v:.{digits}f}" if v == v else "—" for v in vals]
    return f"| {label} | {cells[0]} | {cells[1]} | {ratio} | {units} |"


def _updates_section(
    inst: Instrumented, rows75: list[tuple[str, int, int, float, float]]
) -> list[str]:
    ups = inst.updates
    pol = FinetunePolicy()
    lines = [
        "",
        f"Background updates during the loop ({len(ups)}, threshold {THRESHOLD}; default "
        f"`FinetunePolicy`: pose models {pol.pose.epochs} epochs at lr {pol.pose.lr:g}, "
        f"classifiers {pol.classifier.epochs} at {pol.classifier.lr:g}, batch "
        f"{pol.pose.batch_size}). "
        "*update* = the updater's whole update (snapshot, featurise, fine-tune, register, "
        "promote, lineage), wall; *CPU* = the update thread's CPU time plus that of the threads "
        "born while it ran (its torch/OpenMP team, from /proc; 10 ms resolution); *tasks "
        "overlapped* = task wall time that ran while it trained.",
        "",
        "| model | samples | status | update (s) | fine-tune (s) | CPU: thread + team (s) "
        "| task time overlapped (s) |",
        "|---|---:|---|---:|---:|---:|---:|",
    ]
    for u in ups:
        a, b = u.end - u.wall_s, u.end
        ov = sum(max(0.0, min(t.end, b) - max(t.start, a)) for t in inst.tasks)
        lines.append(
            f"| {u.model} | {u.samples} | {u.status} | {u.wall_s:.2f} | {u.finetune_s:.2f} | "
            f"{u.thread_cpu_s:.2f} + {u.workers_cpu_s:.2f} | {ov:.2f} |"
        )
    if not ups:
        lines.append("| (none started) | | | | | | |")
    m = inst.meter
    lines += [
        "",
        "Effect on the concurrent tasks: the same units of work in the task thread, timed while "
        "no update ran and while one trained (each timed call is put on the side of the state "
        "when it returned). Physics and the controller do the same work per step wherever "
        "they run, and so does the rendering per frame, so their ratios are the slowdown by "
        "contention (perception calls are left out: their mix of models differs between the "
        "two sides); the task thread's CPU time "
        "over wall time below 1 is time it waited for a core (or the GIL).",
        "",
        "| unit of work | no update running | an update training | ratio | units while training |",
        "|---|---:|---:|---:|---:|",
    ]
    per_step = (
        ("physics, µs per step", ("simulation", "physics (Scene.step)")),
        ("controller, IK, F/T, noise, µs per step", ("simulation", "controller, IK, F/T, noise")),
    )
    for label, key in per_step:
        vals = []
        for state in (False, True):
            k = m.steps_by_state[state]
            vals.append(1e6 * m.by_state[(*key, state)] / k if k else float("nan"))
        lines.append(_state_row(label, vals, f"{m.steps_by_state[True]:,} steps"))
    per_call = (
        ("wrist frame rendering, ms per frame", ("simulation", "wrist rendering")),
        ("sensor store write, ms each", ("perception", "sensor store writes")),
    )
    for label, key in per_call:
        vals = []
        for state in (False, True):
            k = m.calls_by_state[(*key, state)]
            vals.append(1e3 * m.by_state[(*key, state)] / k if k else float("nan"))
        lines.append(_state_row(label, vals, f"{m.calls_by_state[(*key, True)]:,} calls"))
    wall_busy = sum(t.overlap_s for t in inst.tasks)
    cpu_busy = sum(u.task_thread_cpu_s for u in ups)
    wall_all = sum(t.wall_s for t in inst.tasks)
    cpu_all = sum(t.cpu_s for t in inst.tasks)
    idle_share = (cpu_all - cpu_busy) / max(wall_all - wall_busy, 1e-9)
    busy_share = cpu_busy / wall_busy if wall_busy > 0 else float("nan")
    lines.append(
        _state_row("task thread CPU / wall", [idle_share, busy_share], f"{wall_busy:.1f} s", 2)
    )
    lines += [
        "",
        "Only a few seconds of the loop run while an update trains, and the load from outside "
        "this benchmark varies over the run too: the ratios are indicative.",
    ]
    lines += [
        "",
        f"Update at the paper's threshold ({N_UPDATE} samples), after the loop, no task "
        f"running, full `ContinualUpdater` path: {N_UPDATE} real samples of each model from "
        "this run — its self-labelled buffer samples first, topped up with other inputs it "
        "sensed (frames, probes, insert and unscrew records from its sensor store) labelled "
        "by the grading hook's recorded truth; a model with fewer labelled inputs in the run "
        f"uses them again in turn up to {N_UPDATE} (the cost depends on the number of samples, "
        f"not on their content). Budget ≤ {BUDGET_S:g} s.",
        "",
        "| model | samples | distinct inputs | of them self-labelled | update (s) | fine-tune (s) "
        "| within budget |",
        "|---|---:|---:|---:|---:|---:|---|",
    ]
    for model, k, own, dur, fit in rows75:
        ok = "yes" if dur <= BUDGET_S else "**no**"
        lines.append(f"| {model} | {N_UPDATE} | {k} | {own} | {dur:.2f} | {fit:.2f} | {ok} |")
    return lines


if __name__ == "__main__":
    print(run())
