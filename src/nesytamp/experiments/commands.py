"""What ``nesytamp task`` and ``nesytamp experiment`` do, kept out of ``cli.py``."""

from __future__ import annotations

import json
import time
from pathlib import Path

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

from nesytamp.experiments.closed_loop import ClosedLoopRun, RunConfig, TaskRecord
from nesytamp.experiments.forgetting import FORGETTING_FILE
from nesytamp.experiments.metrics import IterationRow, format_table, table_footnote
from nesytamp.experiments.protocol import run_protocol
from nesytamp.trace import StepKind, Trace, trace_from_dict


def needs_pretraining_data(config: RunConfig) -> bool:
    """Whether a run reads the pretraining *data* as well as its models: replay and the nominal
    anchor draw from it, the return-to-nominal measurement tests on its held-out split."""
    from nesytamp.experiments.modes import learning_mode

    mode = learning_mode(config.mode)
    learning = config.learning and (mode.replay or mode.anchor_per_model > 0)
    return learning or config.return_nominal > 0


def ensure_pretrained(path: Path, seed: int, console: Console, needs_data: bool = False) -> None:
    """Make ``path`` a pretraining directory with models (and data, if ``needs_data``).

    In order: a registry already at ``path/models`` is used as it is; else the models shipped
    with the package are installed (``perception.shipped``: what ``nesytamp pretrain`` makes with
    the shipped seed, in seconds instead of minutes) and, if the run needs the data, it is
    regenerated beside them with that seed. Every run uses them whatever its own ``seed``: a
    run's seed draws the task noise, never the models it starts from. Only a package without
    shipped models pretrains, with ``seed``."""
    from nesytamp.perception.shipped import (
        SHIPPED_DIR,
        install_shipped,
        shipped_available,
        shipped_seed,
    )
    from nesytamp.pretraining.config import PretrainConfig
    from nesytamp.pretraining.pretrain import pretrain, regenerate_data

    has_models = (path / "models").is_dir()
    has_data = (path / "data" / "labels.jsonl").is_file()
    if has_models and (has_data or not needs_data):
        console.print(f"pretrained models: {path / 'models'}")
        return
    if not has_models and shipped_available():
        seed = shipped_seed()
        install_shipped(path)
        console.print(
            f"pretrained models: installed the shipped set (pretraining seed {seed}, "
            f"{SHIPPED_DIR}) into {path / 'models'}; `nesytamp pretrain` re-makes them"
        )
        has_models = True
    elif has_models:
        seed = _models_seed(path, shipped_seed() if shipped_available() else seed)
    if has_models and needs_data and not has_data:
        console.print(f"no pretraining data at {path / 'data'}: regenerating it (seed {seed}) ...")
        t0 = time.perf_counter()
        match = regenerate_data(path, PretrainConfig(), seed)
        differ = sorted(n for n, ok in match.items() if not ok)
        console.print(
            f"pretraining data regenerated in {time.perf_counter() - t0:.0f} s; "
            + (
                "every model's train split hashes to its card"
                if not differ
                else f"the train split of {differ} differs from what they were trained on "
                "(a different renderer or physics build): a fresh draw of the same data"
            )
        )
        return
    if has_models:
        return
    console.print(f"no pretrained models at {path}: pretraining (seed {seed}) ...")
    t0 = time.perf_counter()
    result = pretrain(path, PretrainConfig(), seed=seed, overwrite=True)
    console.print(f"pretrained {len(result.versions)} models in {time.perf_counter() - t0:.0f} s")


def default_pretrained(seed: int, console: Console) -> Path:
    """``DEFAULT_PRETRAINED`` (``runs/pretrain``), made ready by ``ensure_pretrained``: for a
    command whose ``--pretrained`` was left at its default, the shipped models are installed
    there when none are (and the console says so). A path given explicitly is the caller's:
    it is used as it is, and its absence is an error."""
    from nesytamp.experiments.closed_loop import DEFAULT_PRETRAINED

    ensure_pretrained(DEFAULT_PRETRAINED, seed, console)
    return DEFAULT_PRETRAINED


def _models_seed(path: Path, default: int) -> int:
    """The pretraining seed of the models at ``path`` (its data manifest, if any), else
    ``default``: regenerated data must be the models' own."""
    try:
        return int(json.loads((path / "data" / "manifest.json").read_text())["seed"])
    except (OSError, ValueError, KeyError, TypeError):
        return default


def describe_trace(trace: Trace) -> list[str]:
    """The step trace of one task, one line per step (what ``nesytamp task`` prints)."""
    lines = []
    for s in trace.steps:
        pre = ", ".join(
            f"{n}={'T' if v.value else 'F'}"
            + (f"({v.modality}:{v.confidence:.2f})" if v.input_ref else "")
            for n, v in s.preconditions.items()
        )
        if s.kind is StepKind.PRECONDITION_FAILED:
            what = f"NOT RUN: preconditions {list(s.failed_preconditions)} do not hold"
        elif s.outcome is not None and s.outcome.status != "done":
            what = f"{s.outcome.status}: {s.outcome.message}"
        else:
            what = "done"
            if s.effect_check is not None and s.effect_check.observed:
                obs = ", ".join(
                    f"{n}={'T' if v.value else 'F'}({v.modality}:{v.confidence:.2f})"
                    for n, v in s.effect_check.observed.items()
                )
                what += f"; verified {obs}" + ("" if s.effect_check.ok else " → MISMATCH")
        pose = ""
        if s.outcome is not None and s.outcome.pose_estimate is not None:
            p = s.outcome.pose_estimate
            pose = f" pose[{p.modality}]=({p.pose[0]:.4f}, {p.pose[1]:.4f}, {p.pose[2]:.4f})"
        lines.append(f"  n={s.replans_before} {s.primitive:<12} [{pre}] {what}{pose}")
    return lines


def run_task(config: RunConfig, out: Path, task_index: int, console: Console) -> TaskRecord:
    """One task with frozen models; prints the plan changes and the step trace."""
    run = ClosedLoopRun(config, out, overwrite=True)
    try:
        record = run.run_task(task_index)
    finally:
        run.twin.close()
    run.write_summary()
    trace = trace_from_dict(json.loads((out / "traces.jsonl").read_text().splitlines()[-1]))
    console.print(f"task {record.task_id} (screw {record.screw_id}), scenario {config.scenario}")
    for i, p in enumerate(trace.plans):
        console.print(f"  plan {i}: {' → '.join(p)}")
    for line in describe_trace(trace):
        console.print(line, markup=False, highlight=False)
    console.print(
        f"result: {record.status} with n={record.replans} replans; oracle: screw "
        f"{'removed' if record.removed else 'NOT removed'}; {record.sim_s:.1f} s robot time, "
        f"{record.wall_s:.2f} s wall"
    )
    return record


def run_experiment(config: RunConfig, out: Path, console: Console) -> list[IterationRow]:
    """The paper's protocol: tasks with continual learning until ``config.iterations``
    iterations, a rich progress bar, and Table IV beside the paper's."""
    ensure_pretrained(Path(config.pretrained), config.seed, console, needs_pretraining_data(config))
    run = ClosedLoopRun(config, out, overwrite=True)
    t0 = time.perf_counter()
    with Progress(
        TextColumn("[bold]tasks"),
        BarColumn(),
        TextColumn("{task.completed}/{task.total}"),
        TextColumn("{task.fields[status]}"),
        TimeElapsedColumn(),
        console=console,
        transient=False,
    ) as bar:
        job = bar.add_task("tasks", total=config.max_tasks, status="")
        ok = [0]

        def progress(r: TaskRecord) -> None:
            ok[0] += r.status == "success"
            n = len(run.records)
            bar.update(
                job,
                completed=n,
                status=f"iteration {run.iteration} · SUS {100 * ok[0] / n:.1f}% · "
                f"last n={r.replans} · updates {run.iteration}",
            )

        summary = run_protocol(run, progress)
    rows = [IterationRow(**r) for r in summary["iterations"]]
    console.print(format_table(rows), markup=False, highlight=False, soft_wrap=True)
    console.print(table_footnote(config, summary["tasks"], rows), markup=False, highlight=False)
    console.print(
        f"{summary['tasks']} tasks, {summary['sim_s']:.0f} s robot time in "
        f"{time.perf_counter() - t0:.0f} s wall; results in {out}"
    )
    if config.return_nominal > 0:
        f = json.loads((out / FORGETTING_FILE).read_text())
        b, a, loss = f["before"]["loop"], f["after"]["loop"], f["forgetting"]
        console.print(
            f"return to nominal ({f['tasks']} tasks each): SUS {100 * b['sus']:.1f}% "
            f"pretrained → {100 * a['sus']:.1f}% final (forgetting {loss['sus_points']:+.1f} "
            f"points); n̄ {b['mean_replans']:.3f} → {a['mean_replans']:.3f}",
            markup=False,
            highlight=False,
        )
    return rows
