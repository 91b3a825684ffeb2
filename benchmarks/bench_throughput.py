"""Tasks per wall-minute on one fixed workload, this code against a baseline commit, in one run
on one machine, and where each version's time goes.

The workload: a ``ClosedLoopRun`` of seed 0, scenario ``all``, paper mode, threshold 75, updates
waited for (``sync_updates``), its first ``TASKS`` tasks (past the camera knock at task 50),
each version with its own shipped pretrained models. Each version runs in a process of its own
whose import path is that version's ``src``, on the libraries its own ``pyproject.toml`` pins:
the baseline is checked out with ``git worktree add --detach`` into a temporary directory, its
own ``make venv`` makes its environment there (from the registry's and the local disk's
wheels, as the project's install does), and both are removed after; the current code runs on
this venv. A version's speed includes its libraries' (MuJoCo above all): measured on one
environment, the baseline would be credited with the current pins. Each run says which MuJoCo
and torch it imported.

The two versions run **side by side**: each round starts both processes at once, one per core
of the 2-core machine, so both see the same machine at the same time. Runs one after the other
do not: on a shared virtual machine the speed of a core drifts by 10-20 % over minutes, more
than the difference to be measured. ``ROUNDS`` rounds; per version the wall time of
``ClosedLoopRun.run`` (the loop, updates included; not the process start or the model install),
its process CPU time, the robot time (``sim_s``, the twin's clock) per task, tasks per
wall-minute and the real-time factor (robot seconds per wall second). The ratio of tasks per
wall-minute is the throughput figure; robot time per task says whether the two did the same
work (a version whose tasks are shorter in robot time is not faster for it).

Where the time goes: one more round, each process under ``py-spy record`` (a sampling profiler
in its own process: it reads the stacks from outside at ``PROFILE_HZ`` and adds no code to the
loop; its raw stacks are kept in ``runs/bench_throughput/``). Each sample of the loop (under
``ClosedLoopRun.run``) is filed under an area: the update's when the update path is on its
stack (``UPDATE_PATH``), else that of its innermost frame in the package, by the frame's file
(``AREAS``). An area's time is its samples over the rate, per robot second, so that two
versions whose tasks differ in robot time compare like with like. The profiled round is not
timed.

Physics: the goal allows no speed bought by other physics, so the bench also runs the scripted
removal of every screw in each version's environment and judges the current version's contact
peaks against the baseline's as ``bench_timestep`` judges a longer step (the same outcome for
every screw; median ratio within 5 %, 95th percentile of |ratio - 1| within 10 %).
"""

from __future__ import annotations

import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
from collections import Counter
from collections.abc import Iterable
from pathlib import Path

from benchmarks.bench_timestep import MEDIAN_TOL, P95_TOL, contact_ratios, judge

ROOT = Path(__file__).resolve().parent.parent
BASELINE = "b559ae0"  # the commit the throughput goal is measured against
TASKS = 80
ROUNDS = 2
PROFILE_HZ = 100
PROFILES = ROOT / "runs" / "bench_throughput"  # py-spy's raw stacks of the profiled round, kept
VERSIONS = ("baseline", "current")

_CHILD = r"""
import json, sys, time
from pathlib import Path
import mujoco, torch
import nesytamp
from nesytamp.experiments.closed_loop import ClosedLoopRun, RunConfig
from nesytamp.perception.shipped import install_shipped
root, n = Path(sys.argv[1]), int(sys.argv[2])
install_shipped(root / "pretrain")
config = RunConfig(seed=0, scenario="all", max_tasks=n, threshold=75,
                   pretrained=str(root / "pretrain"), sync_updates=True)
run = ClosedLoopRun(config, root / "run")
t0, c0 = time.perf_counter(), time.process_time()
run.run()
wall, cpu = time.perf_counter() - t0, time.process_time() - c0
rows = [json.loads(x) for x in (root / "run" / "tasks.jsonl").read_text().splitlines() if x]
print(json.dumps({"package": nesytamp.__file__, "mujoco": mujoco.__version__,
                  "torch": torch.__version__, "tasks": len(rows), "wall_s": wall,
                  "cpu_s": cpu,
                  "sim_s": sum(r["sim_s"] for r in rows),
                  "replans": sum(r["replans"] for r in rows),
                  "success": sum(r["status"] == "success" for r in rows)}))
"""

# The physics check, in each version's environment: the scripted removal of every screw
# (``bench_timestep.remove_every_screw``, importable beside either version's package: it uses
# the twin's API both share); argv: the repository root.
_PHYSICS_CHILD = r"""
import json, sys
sys.path.append(sys.argv[1])
from benchmarks.bench_timestep import remove_every_screw
from nesytamp.sim.twin import Twin, TwinConfig
twin = Twin(TwinConfig(), 0)
print(json.dumps(remove_every_screw(twin)))
twin.close()
"""

# Areas of the package, by the file of a sample's innermost package frame (path under
# ``nesytamp/``); the first prefix that matches decides, so the narrower come first.
AREAS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("physics (Scene.step, pack mechanics)", ("sim/scene.py", "sim/mechanics.py")),
    (
        "controller, IK, F/T model",
        (
            "sim/controller.py",
            "sim/kinematics.py",
            "sim/sensors.py",
            "sim/joint_checks.py",
            "sim/motion_path.py",
        ),
    ),
    ("wrist rendering", ("sim/rendering.py",)),
    ("rest of the twin (backend, disturbances, oracles)", ("sim/",)),
    (
        "perception: features, inference",
        ("perception/models.py", "perception/features.py", "perception/neural.py"),
    ),
    ("sensor store, encoding", ("perception/store.py", "perception/array_codec.py")),
    ("learning: backward flow, buffer, registry", ("learning/", "perception/")),
    ("planning", ("planning/",)),
    ("task telemetry", ("execution/telemetry.py",)),
    ("flow, primitives, checks", ("execution/", "forward_flow.py", "verification/", "domain/")),
    ("harness, grading", ("experiments/",)),
)
# The background update path, which calls the models' forward passes and the store like the
# loop does: a sample with one of its frames anywhere on the stack is the update's, whatever its
# innermost frame (with sync_updates the loop waits for it, so it is the loop's time).
UPDATE_AREA = "model updates (fine-tune, register)"
UPDATE_PATH = ("learning/updater.py", "learning/training/", "perception/training.py")
OTHER = "elsewhere in the package"
_LOOP_FRAME = "ClosedLoopRun.run ("  # py-spy names a method's frame "Class.method (file:line)"
_FRAME = re.compile(r"^(?P<fn>.*) \((?P<file>.*):\d+\)$")


class ThroughputError(RuntimeError):
    """The baseline cannot be checked out, the profiler is missing, or a version's run failed
    (the message says why)."""


def _env(src: Path) -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(src), "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}


def _py_spy() -> str:
    exe = shutil.which("py-spy") or str(Path(sys.executable).with_name("py-spy"))
    if not Path(exe).exists():
        raise ThroughputError(
            "py-spy (the sampling profiler of the dev extra) is not installed: make venv"
        )
    return exe


def run_side_by_side(
    srcs: dict[str, Path],
    tasks: int,
    profiles: dict[str, Path] | None = None,
    pythons: dict[str, Path] | None = None,
) -> dict[str, dict]:
    """Run the workload once per version, all versions at the same time, each in its own
    process with the package under ``srcs[name]``, run by the interpreter ``pythons[name]``
    (default: this one); with ``profiles``, each under py-spy writing its raw stacks to
    ``profiles[name]``. Per version the child's figures."""
    for name, src in srcs.items():
        # A path without the package would not fail: the venv's own install would be imported.
        if not (src / "nesytamp" / "__init__.py").is_file():
            raise ThroughputError(f"{name}: no package nesytamp under {src}")
    with tempfile.TemporaryDirectory(prefix="nesytamp-throughput-") as tmp:
        procs = {}
        for name, src in srcs.items():
            python = str((pythons or {}).get(name, sys.executable))
            cmd = [python, "-c", _CHILD, str(Path(tmp) / name), str(tasks)]
            if profiles is not None:
                cmd = [
                    _py_spy(),
                    "record",
                    "--rate",
                    str(PROFILE_HZ),
                    "--format",
                    "raw",
                    "--output",
                    str(profiles[name]),
                    "--",
                    *cmd,
                ]
            procs[name] = subprocess.Popen(
                cmd, env=_env(src), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
            )
        out = {}
        try:
            for name, proc in procs.items():
                stdout, stderr = proc.communicate()
                if proc.returncode != 0:
                    raise ThroughputError(f"the run of {srcs[name]} failed:\n{stderr[-2000:]}")
                lines = [x for x in stdout.splitlines() if x.startswith("{")]
                if not lines:
                    raise ThroughputError(f"the run of {srcs[name]} printed no figures:\n{stdout}")
                out[name] = figures = json.loads(lines[-1])
                if not Path(figures.pop("package")).resolve().is_relative_to(srcs[name].resolve()):
                    raise ThroughputError(f"{name} imported nesytamp from outside {srcs[name]}")
        finally:
            _stop(procs.values())
        return out


def physics(srcs: dict[str, Path], pythons: dict[str, Path]) -> dict[str, list[dict]]:
    """Per version, the scripted removal of every screw (``_PHYSICS_CHILD``), both versions at
    the same time in their own environments."""
    procs = {
        name: subprocess.Popen(
            [str(pythons[name]), "-c", _PHYSICS_CHILD, str(ROOT)],
            env=_env(src),
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for name, src in srcs.items()
    }
    out = {}
    try:
        for name, proc in procs.items():
            stdout, stderr = proc.communicate()
            if proc.returncode != 0:
                raise ThroughputError(f"the removals of {srcs[name]} failed:\n{stderr[-2000:]}")
            out[name] = json.loads(stdout.splitlines()[-1])
    finally:
        _stop(procs.values())
    return out


def _stop(procs: Iterable[subprocess.Popen]) -> None:
    """Kill whichever of ``procs`` still runs: once one version failed, the other's figures
    are of no use."""
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def area_of(path: str) -> str:
    """The area (``AREAS``) of a file given by its path under ``nesytamp/``."""
    for area, prefixes in AREAS:
        if path.startswith(prefixes):
            return area
    return OTHER


def profile_areas(raw: str) -> tuple[Counter, int]:
    """Samples per area of py-spy's raw output (one line per distinct stack, root first,
    frames joined by ``;``, then the count), counting the loop's stacks (under
    ``ClosedLoopRun.run``) and the update thread's (under the update path, ``UPDATE_PATH``: the
    loop waits for it); and those samples in all. A sample under the update path is the
    update's; any other, its innermost package frame's (``area_of``)."""
    areas: Counter = Counter()
    total = 0
    for line in raw.splitlines():
        stack, _, count = line.rpartition(" ")
        if not stack:
            continue
        files = []  # the package's frames, root first, as paths under nesytamp/
        for frame in stack.split(";"):
            m = _FRAME.match(frame)
            if m and "nesytamp/" in m["file"]:
                files.append(m["file"].rsplit("nesytamp/", 1)[1])
        if any(f.startswith(UPDATE_PATH) for f in files):
            area = UPDATE_AREA
        elif _LOOP_FRAME in stack:
            area = area_of(files[-1]) if files else OTHER
        else:
            continue  # the process's set-up: imports, the model install
        n = int(count)
        total += n
        areas[area] += n
    return areas, total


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


def _environment(tree: Path) -> Path:
    """The interpreter of the environment the checkout at ``tree`` pins, made by its own
    ``make venv`` (into ``tree/.venv``)."""
    proc = subprocess.run(
        ["make", "-C", str(tree), "venv", f"PY={sys._base_executable}"],
        capture_output=True,
        text=True,
        check=False,
    )
    python = tree / ".venv" / "bin" / "python"
    if proc.returncode != 0 or not python.exists():
        raise ThroughputError(
            f"cannot make the environment of {tree} (make venv):\n{proc.stderr[-2000:]}"
        )
    return python


def _code_name(rev: str) -> str:
    """``git.<12 hex>`` of ``rev`` (the project's way to name a code version)."""
    full = subprocess.run(
        ["git", "-C", str(ROOT), "rev-parse", rev], capture_output=True, text=True, check=True
    ).stdout.strip()
    return f"git.{full[:12]}"


def compare(baseline: str = BASELINE, tasks: int = TASKS, rounds: int = ROUNDS) -> dict:
    """Per version, the list of its timed rounds' figures and (``profile``) its samples per
    area with the profiled round's figures; ``load``, the 1-min load average before and
    after."""
    out: dict = {name: [] for name in VERSIONS}
    out["load"] = [os.getloadavg()[0]]
    _py_spy()  # fail before the long runs, not after
    tmp = Path(tempfile.mkdtemp(prefix="nesytamp-baseline-"))
    tree = tmp / "tree"
    try:
        srcs = {"baseline": _checkout(baseline, tree), "current": ROOT / "src"}
        pythons = {"baseline": _environment(tree), "current": Path(sys.executable)}
        for _ in range(rounds):
            for name, figures in run_side_by_side(srcs, tasks, pythons=pythons).items():
                out[name].append(figures)
        out["physics"] = physics(srcs, pythons)
        PROFILES.mkdir(parents=True, exist_ok=True)
        files = {name: PROFILES / f"{name}.txt" for name in VERSIONS}
        profiled = run_side_by_side(srcs, tasks, files, pythons)
        out["profile"] = {}
        for name in VERSIONS:
            areas, total = profile_areas(files[name].read_text())
            out["profile"][name] = {"areas": dict(areas), "samples": total, **profiled[name]}
    finally:
        subprocess.run(
            ["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)],
            capture_output=True,
            check=False,
        )
        shutil.rmtree(tmp, ignore_errors=True)
    out["load"].append(os.getloadavg()[0])
    return out


def _figures(runs: list[dict]) -> dict:
    wall = statistics.mean(r["wall_s"] for r in runs)
    cpu = statistics.mean(r["cpu_s"] for r in runs)
    tasks = runs[0]["tasks"]
    sim = runs[0]["sim_s"]
    return {
        "tasks": tasks,
        "libraries": f"MuJoCo {runs[0]['mujoco']}, torch {runs[0]['torch']}",
        "wall_s": wall,
        "walls": [r["wall_s"] for r in runs],
        "cpu_per_task": cpu / tasks,
        "sim_per_task": sim / tasks,
        "per_min": 60 * tasks / wall,
        "rtf": sim / wall,
        "sus": runs[0]["success"] / tasks,
        "nbar": runs[0]["replans"] / tasks,
        "same": all(r["sim_s"] == sim and r["tasks"] == tasks for r in runs),
    }


def _area_rows(profile: dict) -> list[str]:
    """The table of where the time goes: per area, ms per robot second of each version."""
    per_rs = {}
    for name in VERSIONS:
        p = profile[name]
        per_rs[name] = {a: 1000 * n / PROFILE_HZ / p["sim_s"] for a, n in p["areas"].items()}
    names = [a for a, _ in AREAS] + [UPDATE_AREA, OTHER]
    lines = [
        "| area | baseline, ms per robot s | current, ms per robot s | current − baseline |",
        "|---|---:|---:|---:|",
    ]
    for area in names:
        b, c = per_rs["baseline"].get(area, 0.0), per_rs["current"].get(area, 0.0)
        if b or c:
            lines.append(f"| {area} | {b:.2f} | {c:.2f} | {c - b:+.2f} |")
    tb, tc = (sum(per_rs[n].values()) for n in VERSIONS)
    lines.append(f"| **the loop** | **{tb:.2f}** | **{tc:.2f}** | **{tc - tb:+.2f}** |")
    return lines


def _physics_paragraph(r1: list[dict], r2: list[dict]) -> str:
    """Whether the current version keeps the baseline's physics, as the goal bounds it."""
    med, p95, ok_med, ok_p95 = judge(contact_ratios(r1, r2))
    same = all(a["removed"] == b["removed"] for a, b in zip(r1, r2, strict=True))
    yes = {True: "yes", False: "no"}
    return (
        "Physics against the baseline (`bench_timestep.remove_every_screw`: the scripted "
        "removal of every screw of the default pack from the oracle pose, in each version's "
        f"environment): removed {sum(r['removed'] for r in r1)}/{len(r1)} and "
        f"{sum(r['removed'] for r in r2)}/{len(r2)}, the same outcome for every screw: "
        f"{yes[same]}; each contact step's peak (force, N; torque for the turns), current / "
        f"baseline: median ratio {med:.4f} (within {MEDIAN_TOL:.0%}: {yes[ok_med]}), 95th "
        f"percentile of |ratio - 1| {p95:.4f} (within {P95_TOL:.0%}: {yes[ok_p95]})."
    )


def format_section(result: dict, baseline: str = BASELINE) -> str:
    b, c = _figures(result["baseline"]), _figures(result["current"])
    ratio = c["per_min"] / b["per_min"]
    rounds = [
        (60 * cr["tasks"] / cr["wall_s"]) / (60 * br["tasks"] / br["wall_s"])
        for br, cr in zip(result["baseline"], result["current"], strict=True)
    ]
    robot = c["sim_per_task"] / b["sim_per_task"] - 1
    lines = [
        "## Throughput against the baseline",
        "",
        f"`benchmarks/bench_throughput.py`: the first {int(b['tasks'])} tasks of seed 0, "
        "scenario `all`, paper mode, threshold 75, `sync_updates`, each version with its own "
        "shipped models, in its own process, on the libraries it pins (the baseline's "
        "environment made by its own `make venv`); the two versions side by side (both processes "
        f"started at once, one per core), {len(rounds)} round{'s' * (len(rounds) != 1)}; wall "
        "time of the loop (mean over the rounds). 1-min load average "
        f"{result['load'][0]:.2f} before, {result['load'][1]:.2f} after (the two runs keep both "
        "cores busy, and their torch and render threads count too: the load says little here; "
        "what ran beside, both versions shared).",
        "",
        "| code | libraries | tasks | wall s (each round) | CPU s per task | robot s per task "
        "| tasks per wall-minute | real-time factor | SUS | n̄ (replans per task) |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    from nesytamp.perception.checkpoint import code_version

    current = code_version()  # this process runs the current checkout's package
    rows = ((f"baseline `{_code_name(baseline)}`", b), (f"current `{current}`", c))
    for label, f in rows:
        walls = ", ".join(f"{w:.1f}" for w in f["walls"])
        lines.append(
            f"| {label} | {f['libraries']} | {int(f['tasks'])} | {f['wall_s']:.1f} ({walls}) | "
            f"{f['cpu_per_task']:.2f} | {f['sim_per_task']:.2f} | {f['per_min']:.1f} | "
            f"{f['rtf']:.1f}x | {100 * f['sus']:.1f} % | {f['nbar']:.2f} |"
        )
    each = ", ".join(f"{r:.2f}x" for r in rounds)
    lines += [
        "",
        f"Tasks per wall-minute, current / baseline: **{ratio:.2f}x** (rounds: {each}; goal "
        f"1.4x); robot time per task {100 * robot:+.1f} % (bound ±5 %); real-time factor "
        f"{c['rtf'] / b['rtf']:.2f}x; CPU per task {c['cpu_per_task'] / b['cpu_per_task']:.2f}x. "
        + (
            "Every round of a version ran the same tasks to the same robot time."
            if b["same"] and c["same"]
            else "The rounds of a version did not all reach the same robot time (not "
            "deterministic?)."
        ),
    ]
    rows = result.get("physics")
    if rows:
        lines += ["", _physics_paragraph(rows["baseline"], rows["current"])]
    profile = result.get("profile")
    if profile:
        pb, pc = profile["baseline"], profile["current"]
        lines += [
            "",
            f"Where the time goes (one more round side by side, each process under `py-spy "
            f"record --rate {PROFILE_HZ}`; a sample is the model update's when the update's code "
            "is on its stack, else it is filed under the area of its innermost frame in the "
            "package, so a MuJoCo or torch call counts where the package called it; the loop's "
            "samples and its update thread's (Python threads: torch's own worker "
            "threads are not sampled); milliseconds of the loop per second of robot time; "
            f"profiled round: baseline {pb['wall_s']:.1f} s, current {pc['wall_s']:.1f} s of "
            f"wall, {pb['samples']:,} and {pc['samples']:,} samples):",
            "",
            *_area_rows(profile),
        ]
    return "\n".join(lines) + "\n"


def run() -> str:
    return format_section(compare())
