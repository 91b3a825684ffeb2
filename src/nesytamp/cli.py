"""The one command-line entry point: ``nesytamp …``.

Each command is one small function that parses its options and calls into the library; add a
command with another ``@app.command()`` function, or a group with ``app.add_typer(sub, name=…)``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from nesytamp.allocator import fix_mmap_threshold
from nesytamp.domain import DomainError, load_domain
from nesytamp.domain.literals import parse_literals
from nesytamp.planning.planner import ENGINES, make_planner
from nesytamp.pretraining.cli import eval_command, pretrain_command
from nesytamp.sim.cli import app as sim_app

app = typer.Typer(no_args_is_help=True, add_completion=False, rich_markup_mode="markdown")
app.add_typer(sim_app, name="sim")
app.command("pretrain")(pretrain_command)
app.command("eval-perception")(eval_command)


@app.callback()
def main() -> None:
    """**nesytamp**: neuro-symbolic task-and-motion planning for robotic screw disassembly.

    A PDDL planner sequences five primitives (Move, Mate_vision, Mate_force, Insert,
    Disassemble) from a symbolic state. Neural predicates are perceived by vision and force
    models; after Insert the force modality checks what vision claimed, and any failure makes
    the robot replan from the state it perceives. A MuJoCo digital twin stands in for the cell.

    Start with `nesytamp plan` (the plan for the paper's initial state S0), then run
    `nesytamp COMMAND --help` for the options of any command below.
    """
    # Every command's process starts here: fix the allocator before any model is trained
    # (``nesytamp.allocator``).
    fix_mmap_threshold()


def _fail(message: str) -> typer.Exit:
    typer.echo(f"error: {message}", err=True)
    return typer.Exit(code=2)


PAPER_S0 = "have_coarse_pose,!pattern,!near_screw"


@app.command()
def plan(
    state: Annotated[
        str,
        typer.Option(
            "--state",
            "-s",
            help="True atoms, comma-separated; `!x`, `not x` or `¬x` for false. "
            "Atoms not mentioned are false. Default: the paper's S0.",
        ),
    ] = PAPER_S0,
    goal: Annotated[
        str | None,
        typer.Option("--goal", "-g", help="Goal literals, same syntax (default: the domain goal)."),
    ] = None,
    engine: Annotated[
        str, typer.Option("--engine", "-e", help=f"Planning engine: {' or '.join(ENGINES)}.")
    ] = "pyperplan",
    domain_file: Annotated[
        Path | None,
        typer.Option("--domain", help="A PDDL domain file, with its `<stem>.json` beside it."),
    ] = None,
) -> None:
    """Plan from a symbolic state to the goal and print the primitives.

    Exit code 0 when a plan exists; 1 when the state has none (or the engine failed); 2 for a
    bad argument such as an unknown predicate.
    """
    if engine not in ENGINES:
        raise _fail(f"unknown engine {engine!r}; choose one of {', '.join(ENGINES)}")
    try:
        domain = load_domain(domain_file)
        s0 = domain.state(parse_literals(state))
        goal_map = domain.literals(parse_literals(goal)) if goal is not None else dict(domain.goal)
        result = make_planner(domain, engine, cache=False).plan(s0, goal_map)
    except DomainError as exc:
        raise _fail(str(exc)) from exc
    typer.echo(f"state:  {s0.describe()}")
    typer.echo(f"goal:   {' ∧ '.join(n if v else f'¬{n}' for n, v in goal_map.items())}")
    if result.solved:
        typer.echo(f"plan ({len(result.steps)} steps):")
        for i, step in enumerate(result.steps, start=1):
            typer.echo(f"  {i}. {step}")
    else:
        detail = f" ({result.message})" if result.message else ""
        typer.echo(f"no plan: {result.status.value}{detail}")
    typer.echo(f"engine: {result.engine}, {result.seconds * 1e3:.2f} ms")
    if not result.solved:
        raise typer.Exit(code=1)


def _run_config(seed: int, scenario: str, pretrained: Path, **kw):
    from nesytamp.experiments.closed_loop import RunConfig

    try:
        return RunConfig(seed=seed, scenario=scenario, pretrained=str(pretrained), **kw)
    except (ValueError, KeyError) as exc:
        raise _fail(str(exc)) from exc


@app.command()
def task(
    index: Annotated[
        int, typer.Option("--index", "-i", help="Task index (sets screw and disturbances).")
    ] = 0,
    scenario: Annotated[
        str, typer.Option(help="Disturbance scenario (preset, packaged name or TOML file).")
    ] = "camera_up",
    seed: Annotated[int, typer.Option(help="Seed of the twin and the task.")] = 0,
    pretrained: Annotated[
        Path | None,
        typer.Option(
            help="Pretraining output (from `nesytamp pretrain`). Default: runs/pretrain, where "
            "the shipped models are installed if none are there."
        ),
    ] = None,
    out: Annotated[Path, typer.Option(help="Where the task's records go.")] = Path("runs/task"),
    rerun: Annotated[
        Path | None,
        typer.Option(
            "--rerun",
            help="Also write the task as a Rerun recording here (a .rrd file; open it with "
            "`rerun FILE.rrd`).",
        ),
    ] = None,
) -> None:
    """Run one screw removal on the twin through the forward flow and print the step trace.

    The default is the paper's worked case (§IV-A): task 0 of scenario `camera_up` (the wrist
    camera knocked 3 mm up the tool axis) with the models of `nesytamp pretrain` (seed 0).
    Vision's pose estimate is 5-10 mm low (5.2 mm, 2 mm laterally off force's, with the models
    pretrained on an AVX2-only EPYC), target_aim sees the socket over the head and lets Insert
    go, force perception says not socketed (the cross-validation), the flow replans with
    Mate_force (the paper's S0') and the screw comes out: n = 1 (where the floating-point
    path differs, task 0 can need no replan; task 1 then replans the same way, `--index 1`,
    the task tests/viewer records). With a lateral bias instead
    (e.g. task 34 of `all`), vision's target_aim sees the socket off the head and refuses
    Insert before it runs; the replan is the same.

    With `--rerun FILE.rrd`, the task is also written as a Rerun recording: wrist images,
    F/T wrench, TCP and pose estimates, predicate values, plans and replans on one timeline
    of robot time (`nesytamp.viewer.rerun_log`).
    """
    from nesytamp.console import make_console
    from nesytamp.experiments.closed_loop import RunError
    from nesytamp.experiments.commands import default_pretrained, run_task
    from nesytamp.experiments.scenarios import ScenarioError, load_scenario

    try:
        sc = load_scenario(scenario)
    except ScenarioError as exc:
        raise _fail(str(exc)) from exc
    except KeyError as exc:
        raise _fail(str(exc.args[0])) from exc
    console = make_console()
    if pretrained is None:
        pretrained = default_pretrained(seed, console)
    config = _run_config(
        seed, sc.name, pretrained, disturbance=sc.run_disturbance, learning=False, max_tasks=1
    )
    try:
        run_task(config, out, index, console)
    except RunError as exc:
        raise _fail(str(exc)) from exc
    if rerun is not None:
        from nesytamp.viewer.rerun_log import RerunUnavailable, write_task_recording
        from nesytamp.viewer.task_view import load_task_view

        try:
            summary = write_task_recording(load_task_view(out, index), rerun)
        except RerunUnavailable as exc:
            raise _fail(str(exc)) from exc
        console.print(
            f"rerun recording: {summary.path} ({sum(summary.rows.values())} rows, "
            f"{len(summary.rows)} entities); open it with `rerun {summary.path}`",
            markup=False,
            highlight=False,
        )


@app.command()
def experiment(
    ctx: typer.Context,
    scenario: Annotated[
        str,
        typer.Option(
            help="Scenario: a preset (nominal, coarse, lighting, camera, tool_wear, all, both), "
            "a packaged scenario, or a .toml scenario file (docs/scenarios.md); "
            "comma-separated for several."
        ),
    ] = "all",
    seed: Annotated[int, typer.Option(help="Seed of the run.")] = 0,
    threshold: Annotated[
        int, typer.Option(help="Buffer size that triggers a model update (paper: 75).")
    ] = 75,
    iterations: Annotated[int, typer.Option(help="Iterations to run (paper: 4, i.e. 0-3).")] = 4,
    max_tasks: Annotated[int, typer.Option(help="Upper bound on the number of tasks.")] = 600,
    mode: Annotated[
        str, typer.Option(help="Learning mode: paper, geometric, probabilistic or improved.")
    ] = "paper",
    frozen: Annotated[bool, typer.Option(help="No continual learning (models frozen).")] = False,
    pretrained: Annotated[
        Path, typer.Option(help="Pretraining output; pretrained if missing.")
    ] = Path("runs/pretrain"),
    out: Annotated[Path, typer.Option(help="Run directory (results on disk).")] = Path(
        "runs/experiment"
    ),
    tasks_last_iteration: Annotated[int, typer.Option(help="Tasks the last iteration runs.")] = 40,
    sensing: Annotated[
        str, typer.Option(help="Sensing: both, vision_only or force_only (ablations).")
    ] = "both",
    sync_updates: Annotated[
        bool, typer.Option(help="Wait for a started update before the next task (reproducible).")
    ] = False,
    return_nominal: Annotated[
        int,
        typer.Option(
            help="After the run: this many nominal tasks with the pretrained, then the final "
            "models, frozen: forgetting (0 = off)."
        ),
    ] = 0,
    seeds: Annotated[
        str | None, typer.Option(help="Several seeds (0,1,2 or 0-3): one run each.")
    ] = None,
    ablations: Annotated[
        str | None,
        typer.Option(
            help="Ablations by name, comma-separated, or 'all' (see `nesytamp ablations`)."
        ),
    ] = None,
    workers: Annotated[
        int | None, typer.Option(help="Fan the runs out on a local Ray with N worker processes.")
    ] = None,
    ray_address: Annotated[
        str | None, typer.Option(help="Fan the runs out on the existing Ray cluster here.")
    ] = None,
    max_retries: Annotated[int, typer.Option(help="Ray: retries of a run whose worker died.")] = 2,
    rerun: Annotated[
        bool, typer.Option(help="Several runs: rerun those already finished on disk.")
    ] = False,
    finetune: Annotated[
        str,
        typer.Option(help="Update training policy: default, epochs_5, epochs_1 or lr_x0.1."),
    ] = "default",
) -> None:
    """The paper's experiment (Table IV) on the twin: pretrain if needed, run tasks under the
    scenario with continual learning for the given iterations, print the table beside the
    paper's.

    Several seeds, scenarios or ablations make several runs, under `OUT/<scenario>/<ablation>/
    seed<k>`, one after the other here or on Ray with `--workers` / `--ray-address`, and one
    comparison report over them in OUT (`make compare`: paper vs improved mode). With two
    seeds or more, the figures over seeds (mean and 95 % bootstrap interval per iteration,
    the seeds that collapse) are printed and written to `OUT/summary.json`.
    """
    from nesytamp.console import make_console
    from nesytamp.experiments.closed_loop import RunError
    from nesytamp.experiments.commands import run_experiment

    config = _run_config(
        seed,
        scenario,
        pretrained,
        threshold=threshold,
        iterations=iterations,
        max_tasks=max_tasks,
        mode=mode,
        learning=not frozen,
        tasks_last_iteration=tasks_last_iteration,
        sensing=sensing,
        sync_updates=sync_updates,
        return_nominal=return_nominal,
        finetune=finetune,
    )
    from nesytamp.experiments.cli import explicit_fields, parse_seeds, plan_from_cli, run_specs

    try:
        seed_list = parse_seeds(seeds) if seeds is not None else [seed]
    except ValueError as exc:
        raise _fail(str(exc)) from exc
    specs = plan_from_cli(config, scenario, seed_list, ablations, out, explicit_fields(ctx))
    if len(specs) > 1 or workers is not None or ray_address is not None:
        from nesytamp.experiments.cli import report_runs, summarise_batch

        console = make_console()
        outcomes = run_specs(specs, workers, ray_address, max_retries, rerun, console)
        summarise_batch(outcomes, out)  # several seeds: OUT/summary.json, printed
        ok = [Path(o.out) for o in outcomes if o.status != "failed"]
        if len(ok) > 1:  # several runs: one comparison report over them, into --out
            files = report_runs(ok, out, episode=True, refilm=False)
            console.print(f"report: {files.markdown} and {files.html}")
        if len(ok) < len(outcomes):
            raise typer.Exit(code=1)
        return
    try:
        run_experiment(specs[0].config, Path(specs[0].out), make_console())
    except RunError as exc:
        raise _fail(str(exc)) from exc


@app.command("check-backend")
def check_backend(
    factory: Annotated[
        str,
        typer.Argument(
            metavar="MODULE:CALLABLE",
            help="A callable with no arguments returning a RobotBackend, e.g. "
            "`nesytamp.sim.conformance:twin_backend` (the twin).",
        ),
    ],
    backend_arg: Annotated[
        list[str] | None,
        typer.Option("--backend-arg", help="KEY=VALUE, passed to the callable as a string."),
    ] = None,
    allow_motion: Annotated[
        bool,
        typer.Option(
            "--allow-motion/--dry-run",
            help="Run the checks that move the robot (slowly, inside --workspace). "
            "Default: dry run, nothing moves.",
        ),
    ] = False,
    workspace: Annotated[
        str | None,
        typer.Option(
            help="xmin,xmax,ymin,ymax,zmin,zmax (m, world frame): every checker motion stays "
            "inside; required with --allow-motion."
        ),
    ] = None,
    fixture: Annotated[
        str | None,
        typer.Option(
            help="x,y,z (m, world frame): a point of a rigid surface a guarded move may press "
            "down on; without it the contact check is skipped."
        ),
    ] = None,
    speed: Annotated[
        float, typer.Option(help="Speed of the checker's free moves (m/s, at most 0.1).")
    ] = 0.02,
) -> None:
    """Check a robot backend against the RobotBackend contract (docs/backends.md), in the
    manner of Gymnasium's `check_env`: frames and units, outcomes, refusals, sensor faults,
    guarded contact, determinism. Each check prints passed, FAILED with the reason or skipped
    with why.

    Exit code 0 when no check failed; 1 when one did; 2 for bad arguments (a module that does
    not import, a callable that gives no RobotBackend, a malformed option).
    """
    import os
    import sys

    from nesytamp.conformance import (
        BackendLoadError,
        CheckOptions,
        ConformanceOptionError,
        Workspace,
        load_factory,
        parse_fixture,
        run_checks,
    )

    if os.getcwd() not in sys.path:  # a cell's own module beside where the command runs
        sys.path.insert(0, os.getcwd())
    try:
        options = CheckOptions(
            allow_motion=allow_motion,
            workspace=Workspace.parse(workspace) if workspace is not None else None,
            fixture=parse_fixture(fixture) if fixture is not None else None,
            speed_m_s=speed,
        )
        report = run_checks(load_factory(factory, backend_arg or ()), options)
    except (BackendLoadError, ConformanceOptionError) as exc:
        raise _fail(str(exc)) from exc
    for result in report.results:
        typer.echo(result.line())
    typer.echo(report.summary())
    if not report.ok:
        raise typer.Exit(code=1)


def _register_experiment_commands() -> None:
    from nesytamp.experiments.cli import (
        ablations_command,
        calibrate_command,
        decompose_command,
        report_command,
        summarize_command,
    )

    app.command("ablations")(ablations_command)
    app.command("calibrate")(calibrate_command)
    app.command("summarize")(summarize_command)
    app.command("decompose")(decompose_command)
    app.command("report")(report_command)


_register_experiment_commands()
