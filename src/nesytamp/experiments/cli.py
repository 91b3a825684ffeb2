"""What ``nesytamp experiment`` (several runs), ``nesytamp ablations`` and ``nesytamp report``
do, kept out of ``nesytamp/cli.py``: parse the run options into planned runs, run them (here or
on Ray), print the outcome table and, for several seeds, the summary over seeds (written to
``OUT/summary.json``), write reports."""

from __future__ import annotations

import dataclasses
from collections.abc import Collection, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from nesytamp.experiments.ablations import ABLATIONS, ALIASES, parse_ablations

if TYPE_CHECKING:  # the run machinery (MuJoCo, torch) is imported when a command runs
    from rich.console import Console

    from nesytamp.experiments.batch import RunOutcome, RunSpec

# CLI parameter -> the RunConfig field it sets (for "set explicitly, keep over a scenario's
# [run] table").
CLI_FIELDS = {
    "seed": "seed",
    "seeds": "seed",
    "threshold": "threshold",
    "iterations": "iterations",
    "max_tasks": "max_tasks",
    "tasks_last_iteration": "tasks_last_iteration",
    "mode": "mode",
    "frozen": "learning",
    "pretrained": "pretrained",
    "sensing": "sensing",
    "sync_updates": "sync_updates",
    "return_nominal": "return_nominal",
    "finetune": "finetune",
}


# A batch of at most this many runs prints each run's Table IV beside the paper's.
_TABLES_PER_RUN_MAX = 4


def fail(message: str) -> typer.Exit:
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(code=2)


def parse_seeds(spec: str) -> list[int]:
    """``"0,1,5"`` or ``"0-3"`` (inclusive) or a mix → the seeds; ValueError naming the part."""
    seeds: list[int] = []
    for part in (p.strip() for p in spec.split(",")):
        if not part:
            continue
        try:
            if "-" in part:
                lo, hi = (int(x) for x in part.split("-", 1))
                if hi < lo:
                    raise ValueError
                seeds += range(lo, hi + 1)
            else:
                seeds.append(int(part))
        except ValueError:
            raise ValueError(f"bad seed {part!r} in {spec!r}: give 0,1,2 or 0-3") from None
    if not seeds or min(seeds) < 0:
        raise ValueError(f"seeds must be ints >= 0, got {spec!r}")
    return list(dict.fromkeys(seeds))


def explicit_fields(ctx: typer.Context) -> set[str]:
    """The RunConfig fields the user set on the command line (not left at their default)."""
    out = set()
    for param, fld in CLI_FIELDS.items():
        source = ctx.get_parameter_source(param) if param in ctx.params else None
        # By name: typer vendors its own click, whose ParameterSource is not click's.
        if source is not None and source.name == "COMMANDLINE":
            out.add(fld)
    return out


def plan_from_cli(
    base: object,
    scenario: str,
    seeds: Sequence[int],
    ablations: str | None,
    out: Path,
    explicit: Collection[str],
) -> list[RunSpec]:
    """The runs a command line asks for; typer.Exit(2) with the cause for a bad name/file."""
    from nesytamp.experiments.batch import BatchError, plan_runs
    from nesytamp.experiments.scenarios import ScenarioError, load_scenario

    try:
        scenarios = [load_scenario(s.strip()) for s in scenario.split(",") if s.strip()]
        abl = parse_ablations(ablations) if ablations else None
        return plan_runs(base, scenarios, seeds, abl, out, keep=explicit)
    except ScenarioError as exc:
        raise fail(str(exc)) from exc
    except KeyError as exc:
        raise fail(str(exc.args[0])) from exc
    except (BatchError, ValueError) as exc:
        raise fail(str(exc)) from exc


def run_specs(
    specs: Sequence[RunSpec],
    workers: int | None,
    ray_address: str | None,
    max_retries: int,
    rerun: bool,
    console: Console,
) -> list[RunOutcome]:
    """Pretrain if needed, run ``specs``, print the outcome table; Exit(1) if any failed."""
    from nesytamp.experiments.batch import BatchError, format_outcomes, run_batch
    from nesytamp.experiments.commands import ensure_pretrained, needs_pretraining_data

    if workers is not None and workers < 1:
        raise fail(f"--workers must be >= 1, got {workers}")
    for pre in sorted({s.config.pretrained for s in specs}):
        data = any(needs_pretraining_data(s.config) for s in specs if s.config.pretrained == pre)
        ensure_pretrained(Path(pre), specs[0].config.seed, console, data)
    where = (
        f"on the Ray cluster at {ray_address}"
        if ray_address
        else (f"on a local Ray with {workers} workers" if workers else "in this process")
    )
    console.print(f"{len(specs)} run(s) {where}:")
    for s in specs:
        console.print(f"  {s.key} → {s.out}", markup=False, highlight=False)

    def progress(o: RunOutcome) -> None:
        extra = f": {o.error}" if o.error else ""
        extra += f" (finished run found, run again: {o.replaced})" if o.replaced else ""
        console.print(f"  {o.status:<8} {o.key}{extra}", markup=False, highlight=False)

    try:
        outcomes = run_batch(specs, workers, ray_address, max_retries, rerun, progress)
    except BatchError as exc:
        raise fail(str(exc)) from exc
    # Tables go out through typer.echo, never wrapped: a Markdown table printed to a pipe or a
    # file must stay one row per line.
    typer.echo(format_outcomes(outcomes))
    if len(specs) <= _TABLES_PER_RUN_MAX:
        from nesytamp.experiments.metrics import IterationRow, format_table, table_footnote

        by_key = {s.key: s for s in specs}
        for o in outcomes:
            if o.status != "failed" and o.iterations:
                rows = [IterationRow(**r) for r in o.iterations]
                note = table_footnote(by_key[o.key].config, o.tasks, rows)
                typer.echo(f"\n{o.key} ({o.tasks} tasks):\n{format_table(rows)}\n\n{note}")
    return outcomes


def summarise_batch(outcomes: Sequence[RunOutcome], out: Path) -> Path | None:
    """When some (scenario, mode) of the finished runs has two seeds or more: write
    ``OUT/summary.json`` and print ``format_summary`` (``nesytamp.experiments.summary_tables``);
    its path, or None (nothing written) for single-seed batches."""
    from nesytamp.experiments.results import ResultsError, RunResults
    from nesytamp.experiments.summary import SummaryError, has_seed_groups, save_summary, summarise
    from nesytamp.experiments.summary_tables import format_summary

    try:
        runs = [RunResults.load(o.out) for o in outcomes if o.status != "failed"]
        if not has_seed_groups(runs):
            return None
        summary = summarise(runs)
    except (ResultsError, SummaryError) as exc:
        raise fail(f"cannot summarise the runs over seeds: {exc}") from exc
    path = save_summary(summary, out / "summary.json")
    # typer.echo, not rich: the tables must not wrap when piped.
    typer.echo(f"\nAcross seeds:\n\n{format_summary(summary)}")
    typer.echo(f"summary over seeds: {path}")
    return path


def ablations_command(
    ctx: typer.Context,
    ablations: Annotated[
        str,
        typer.Option(
            help=f"Comma-separated ablations or 'all': {', '.join(ABLATIONS)} "
            f"(aliases: {', '.join(f'{k}={v}' for k, v in ALIASES.items())})."
        ),
    ] = "all",
    scenario: Annotated[
        str,
        typer.Option(help="Scenario name(s), comma-separated, or a .toml scenario file."),
    ] = "all",
    seeds: Annotated[str, typer.Option(help="Seeds: 0,1,2 or 0-3.")] = "0",
    iterations: Annotated[int, typer.Option(help="Iterations per run (paper: 4).")] = 4,
    tasks_last_iteration: Annotated[int, typer.Option(help="Tasks of the last iteration.")] = 40,
    max_tasks: Annotated[int, typer.Option(help="Upper bound on the tasks of a run.")] = 600,
    threshold: Annotated[int, typer.Option(help="Samples that trigger an update.")] = 75,
    sync_updates: Annotated[
        bool, typer.Option(help="Wait for a started update before the next task (reproducible).")
    ] = False,
    return_nominal: Annotated[
        int, typer.Option(help="Nominal tasks per model set after each run: forgetting (0: off).")
    ] = 0,
    workers: Annotated[
        int | None, typer.Option(help="Run on a local Ray with this many worker processes.")
    ] = None,
    ray_address: Annotated[
        str | None, typer.Option(help="Run on the existing Ray cluster at this address.")
    ] = None,
    max_retries: Annotated[int, typer.Option(help="Ray: retries of a run whose worker died.")] = 2,
    rerun: Annotated[bool, typer.Option(help="Rerun runs already finished on disk.")] = False,
    report: Annotated[
        bool, typer.Option(help="Write a comparison report of the runs into --out.")
    ] = True,
    pretrained: Annotated[
        Path, typer.Option(help="Pretraining output; pretrained if missing.")
    ] = Path("runs/pretrain"),
    out: Annotated[Path, typer.Option(help="Root of the run directories.")] = Path(
        "runs/ablations"
    ),
) -> None:
    """Every ablation on the same seed(s) and scenario(s), then one comparison report.

    Runs go to `OUT/<scenario>/<ablation>/seed<k>`; finished ones are not run again. With two
    seeds or more, the figures over seeds are printed and written to `OUT/summary.json`.
    """
    from nesytamp.console import make_console
    from nesytamp.experiments.closed_loop import RunConfig

    try:
        base = RunConfig(
            iterations=iterations,
            tasks_last_iteration=tasks_last_iteration,
            max_tasks=max_tasks,
            threshold=threshold,
            sync_updates=sync_updates,
            return_nominal=return_nominal,
            pretrained=str(pretrained),
        )
        seed_list = parse_seeds(seeds)
    except (ValueError, KeyError) as exc:
        raise fail(str(exc)) from exc
    specs = plan_from_cli(base, scenario, seed_list, ablations, out, explicit_fields(ctx))
    console = make_console()
    outcomes = run_specs(specs, workers, ray_address, max_retries, rerun, console)
    summarise_batch(outcomes, out)
    ok = [o for o in outcomes if o.status != "failed"]
    if report and ok:
        files = report_runs([Path(o.out) for o in ok], out, episode=True, refilm=False)
        console.print(f"report: {files.markdown} and {files.html}")
    if len(ok) < len(outcomes):
        raise typer.Exit(code=1)


def expand_run_dirs(paths: Sequence[Path]) -> list[Path]:
    """Each path as a run directory (it holds ``config.json``), or, for a directory of runs
    (a batch's ``--out``), every finished run below it in sorted order
    (``summary.find_run_dirs``); a path that is neither is a clean CLI error."""
    from nesytamp.experiments.summary import SummaryError, find_run_dirs

    try:
        return find_run_dirs(paths)
    except SummaryError as exc:
        raise fail(str(exc)) from exc


def report_runs(
    run_dirs: Sequence[Path],
    out: Path | None,
    episode: bool,
    refilm: bool,
    recordings: Sequence[int | str] = (),
):
    from nesytamp.experiments.report import write_report
    from nesytamp.experiments.results import ResultsError
    from nesytamp.viewer.rerun_log import RerunUnavailable

    try:
        return write_report(run_dirs, out, episode=episode, refilm=refilm, recordings=recordings)
    except (ResultsError, RerunUnavailable) as exc:
        raise fail(str(exc)) from exc


def report_command(
    run_dirs: Annotated[
        list[Path], typer.Argument(help="Run directories (or a directory of runs).")
    ],
    out: Annotated[
        Path | None,
        typer.Option(
            help="Where report.md / report.html go (default: the run, or the runs' "
            "common directory)."
        ),
    ] = None,
    episode: Annotated[
        bool, typer.Option(help="Film a task with a replan (re-simulated from the run).")
    ] = True,
    refilm: Annotated[bool, typer.Option(help="Film again even if a film is there.")] = False,
    rerun: Annotated[
        bool,
        typer.Option(
            "--rerun",
            help="Write the episode's task (the one the report films) as a Rerun recording.",
        ),
    ] = False,
    rerun_task: Annotated[
        list[int] | None,
        typer.Option("--rerun-task", help="Also write this task as a Rerun recording (repeat)."),
    ] = None,
) -> None:
    """Write report.md and a self-contained report.html from finished runs (nothing is rerun;
    the episode film re-simulates one task from the run's seed and models). With `--rerun` /
    `--rerun-task N`, the first run's episode task / task N are also written as Rerun
    recordings (`report_assets/*.rrd`, from the run's stored records), linked from the
    report."""
    dirs = expand_run_dirs(run_dirs)
    if out is None and len(run_dirs) == 1 and dirs != [run_dirs[0]]:
        out = run_dirs[0]  # a directory of runs: its report goes there
    recordings: list[int | str] = (["episode"] if rerun else []) + list(rerun_task or [])
    files = report_runs(dirs, out, episode, refilm, recordings)
    typer.echo(f"report of {len(dirs)} run(s): {files.markdown} and {files.html}")


def decompose_command(
    runs: Annotated[
        Path | None, typer.Argument(help="A batch directory (e.g. runs/reproduce).")
    ] = None,
    out: Annotated[
        Path | None,
        typer.Option(help="Where decomposition.md and figures.json go (default: RUNS)."),
    ] = None,
    scenario: Annotated[str, typer.Option(help="The scenario whose runs to take.")] = "all",
    previous: Annotated[
        Path | None,
        typer.Option(
            help="A figures.json an earlier decompose wrote: its runs are taken too (a run "
            "directory of the same configuration and seed replaces its entry)."
        ),
    ] = None,
) -> None:
    """Take the improved mode's gain apart: paper, improved and the decomposition ablations
    on the seeds they all finished (``nesytamp.experiments.decomposition``)."""
    from nesytamp.atomic import write_text_atomic
    from nesytamp.experiments.decomposition import (
        DecompositionError,
        decompose,
        figures_json,
        load_figures,
        other_scenarios,
    )

    target = out if out is not None else runs
    if target is None or (runs is None and previous is None):
        raise fail("cannot decompose: give a batch directory, or --previous and --out")
    try:
        earlier = load_figures(previous, scenario) if previous is not None else None
        others = other_scenarios(previous, scenario) if previous is not None else []
        text, used = decompose(runs, scenario, earlier)
        write_text_atomic(target / "figures.json", figures_json(used, scenario, others))
        write_text_atomic(target / "decomposition.md", text)
    except (DecompositionError, OSError, KeyError, ValueError) as exc:
        raise fail(f"cannot decompose: {exc}") from exc
    typer.echo(text)


def summarize_command(
    run_dirs: Annotated[
        list[Path], typer.Argument(help="Run directories (or directories of runs).")
    ],
    out: Annotated[
        Path | None,
        typer.Option(help="Where summary.json and summary.md go (default: the first path)."),
    ] = None,
    headline: Annotated[
        Path | None,
        typer.Option(
            help="Also paste the table into this file between its headline markers "
            "(README.md for make reproduce)."
        ),
    ] = None,
    command: Annotated[
        str, typer.Option(help="The command that made the runs, for the table's caption.")
    ] = "nesytamp experiment",
) -> None:
    """Summarise finished runs over seeds (nothing is rerun): summary.json, and summary.md with
    the table under a caption of command, date and code version."""
    import datetime as dt

    from nesytamp.atomic import write_text_atomic
    from nesytamp.experiments.results import ResultsError, RunResults
    from nesytamp.experiments.summary import SummaryError, find_run_dirs, save_summary, summarise
    from nesytamp.experiments.summary_tables import headline_markdown, paste_headline

    target = out if out is not None else run_dirs[0]
    try:
        runs = [RunResults.load(d) for d in find_run_dirs(run_dirs)]
        summary = summarise(runs)
        date = dt.datetime.now(dt.UTC).date().isoformat()
        block = headline_markdown(summary, (r.code_version for r in runs), command, date)
        save_summary(summary, target / "summary.json")
        write_text_atomic(target / "summary.md", block)
        if headline is not None:
            paste_headline(headline, block)
    except (ResultsError, SummaryError, OSError) as exc:
        raise fail(f"cannot summarise: {exc}") from exc
    typer.echo(block)
    typer.echo(f"summary of {len(runs)} runs: {target / 'summary.json'}, {target / 'summary.md'}")
    if headline is not None:
        typer.echo(f"headline table written into {headline}")


def calibrate_command(
    scenario: Annotated[
        str, typer.Option(help="The scenario to calibrate (a name or a .toml file).")
    ] = "all",
    seeds: Annotated[str, typer.Option(help="Seeds of the scale variants (development).")] = "0-9",
    knock_seeds: Annotated[
        str, typer.Option(help="Seeds of the other knock directions (development).")
    ] = "0-4",
    scales: Annotated[
        str, typer.Option(help="Scales of the events' magnitudes, comma-separated.")
    ] = "0.8,1,1.2",
    knocks: Annotated[
        bool, typer.Option(help="Also run the four other knock directions at scale 1.")
    ] = True,
    max_tasks: Annotated[int, typer.Option(help="Tasks per run (frozen: iteration 0).")] = 100,
    workers: Annotated[
        int | None, typer.Option(help="Run on a local Ray with this many worker processes.")
    ] = None,
    pretrained: Annotated[
        Path, typer.Option(help="Pretraining output; the shipped models if missing.")
    ] = Path("runs/pretrain"),
    out: Annotated[Path, typer.Option(help="Root of the run directories.")] = Path(
        "runs/calibration"
    ),
) -> None:
    """Calibrate a scenario's iteration 0 on frozen models: its magnitudes scaled and its
    camera knock turned to other directions, each over development seeds; prints the table
    (mean SUS and n̄ with 95 % intervals) and writes OUT/calibration.md."""
    from nesytamp.console import make_console
    from nesytamp.errors import NesytampError
    from nesytamp.experiments.batch import plan_runs
    from nesytamp.experiments.calibration import row_from_runs, variants, write_calibration
    from nesytamp.experiments.closed_loop import RunConfig
    from nesytamp.experiments.scenarios import load_scenario

    try:
        base_scenario = load_scenario(scenario)
        scale_list = [float(x) for x in scales.split(",") if x.strip()]
        all_variants = variants(base_scenario, scale_list, knocks)
        config = RunConfig(learning=False, max_tasks=max_tasks, pretrained=str(pretrained))
        seed_lists = {0: parse_seeds(seeds), 1: parse_seeds(knock_seeds)}
        plans = []
        for v in all_variants:
            run_seeds = seed_lists[0 if v.knock == 0 else 1]
            specs = plan_runs(config, [v.scenario], run_seeds, None, out / "_")
            # plan_runs puts a single run in ``out`` itself: place every run by its variant.
            specs = [
                dataclasses.replace(s, out=str(out / v.scenario.name / "base" / f"seed{s.seed}"))
                for s in specs
            ]
            plans.append((v, specs))
    except (NesytampError, ValueError) as exc:
        raise fail(str(exc)) from exc
    console = make_console()
    outcomes = run_specs([s for _, specs in plans for s in specs], workers, None, 2, False, console)
    if any(o.status == "failed" for o in outcomes):
        raise typer.Exit(code=1)
    rows = [row_from_runs(v, [Path(s.out) for s in specs]) for v, specs in plans]
    typer.echo(write_calibration(rows, out, max_tasks))


__all__ = [
    "ablations_command",
    "calibrate_command",
    "expand_run_dirs",
    "explicit_fields",
    "parse_seeds",
    "plan_from_cli",
    "report_command",
    "run_specs",
    "summarise_batch",
]
