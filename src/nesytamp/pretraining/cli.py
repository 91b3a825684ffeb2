"""Perception commands: ``nesytamp pretrain`` and ``nesytamp eval-perception``."""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path
from typing import Annotated

import typer


def pretrain_command(
    out: Annotated[
        Path, typer.Option("--out", "-o", help="Run directory (data/, models/, report.json).")
    ] = Path("runs/pretrain"),
    seed: Annotated[int, typer.Option("--seed", help="Seeds the twin, the data and training.")] = 0,
    scale: Annotated[
        float, typer.Option("--scale", help="Multiply every sample count (1 = the defaults).")
    ] = 1.0,
    workers: Annotated[
        int, typer.Option("--workers", "-j", help="Worker processes (default: all cores).")
    ] = 0,
    overwrite: Annotated[
        bool, typer.Option("--overwrite", help="Replace an existing data/ directory.")
    ] = False,
) -> None:
    """Generate oracle-labelled data on the twin (nominal sensing) and pretrain every model.

    Writes the data (sensor store + labels.jsonl), registers and promotes one version of each
    perception model under OUT/models, and prints held-out test figures.
    """
    os.environ.setdefault("MUJOCO_GL", "egl")
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn
    from rich.table import Table

    from nesytamp.console import make_console
    from nesytamp.pretraining.config import PretrainConfig, PretrainError
    from nesytamp.pretraining.pretrain import pretrain

    if scale <= 0:
        raise typer.BadParameter("--scale must be > 0")
    cfg = PretrainConfig()
    cfg = replace(cfg.scaled(scale), workers=workers or min(2, os.cpu_count() or 1))
    console = make_console()
    counts = cfg.counts()
    with Progress(
        "[progress.description]{task.description}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=console,
    ) as bar:
        tasks = {k: bar.add_task(f"data: {k}", total=n) for k, n in counts.items() if n}
        tasks["train"] = bar.add_task("train models", total=6)

        def progress(what: str, n: int) -> None:
            bar.advance(tasks["train" if what.startswith("train:") else what], n)

        try:
            result = pretrain(out, cfg, seed, overwrite=overwrite, progress=progress)
        except PretrainError as exc:
            typer.echo(f"error: {exc}", err=True)
            raise typer.Exit(code=2) from exc
    table = Table(title=f"pretrained models ({out / 'models'})")
    for col in ("model", "version", "train", "test", "held-out figures"):
        table.add_column(col)
    for name, r in sorted(result.report.items()):
        figs = ", ".join(
            f"{k}={v:.3g}" for k, v in r["test"].items() if k not in ("n", "loss") and v is not None
        )
        table.add_row(name, r["version"], str(r["n_train"]), str(r["n_test"]), figs)
    console.print(table)
    s = result.seconds
    console.print(f"data {s['data']:.0f} s, training {s['train']:.0f} s, total {s['total']:.0f} s")


def eval_command(
    models: Annotated[
        Path | None,
        typer.Option(
            "--models",
            "-m",
            help="Model registry to evaluate. Default: runs/pretrain/models, where the shipped "
            "models are installed if none are there.",
        ),
    ] = None,
    work: Annotated[Path, typer.Option("--work", help="Where the evaluation data goes.")] = Path(
        "runs/eval-perception"
    ),
    seed: Annotated[int, typer.Option("--seed", help="Seeds the evaluation data.")] = 0,
    scale: Annotated[float, typer.Option("--scale", help="Multiply every sample count.")] = 1.0,
    workers: Annotated[int, typer.Option("--workers", "-j", help="Worker processes.")] = 0,
    report: Annotated[
        Path, typer.Option("--report", help="Markdown report to write (figure beside it).")
    ] = Path("docs/perception.md"),
) -> None:
    """Accuracy of the served models, nominal and under each disturbance of the twin.

    Writes the Markdown report (tables + a figure under docs/figures/) and results.json in
    the work directory.
    """
    os.environ.setdefault("MUJOCO_GL", "egl")
    from nesytamp.console import make_console
    from nesytamp.perception.registry import ModelRegistry, NoModelError
    from nesytamp.pretraining.evaluate import (
        EvalConfig,
        evaluate_perception,
        markdown_report,
        plot,
        write_results,
    )

    if scale <= 0:
        raise typer.BadParameter("--scale must be > 0")
    base = EvalConfig()
    cfg = EvalConfig(
        n_vision=max(20, round(base.n_vision * scale)),
        n_probe=max(2, round(base.n_probe * scale)),
        n_insert=max(4, round(base.n_insert * scale)),
        n_unscrew=max(2, round(base.n_unscrew * scale)),
        workers=workers or min(2, os.cpu_count() or 1),
    )
    console = make_console()
    if models is None:
        from nesytamp.experiments.commands import default_pretrained

        models = default_pretrained(0, console) / "models"
    try:
        with console.status("generating evaluation data and scoring ..."):
            results = evaluate_perception(ModelRegistry(models), work, cfg, seed)
    except NoModelError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(code=2) from exc
    work.mkdir(parents=True, exist_ok=True)
    write_results(results, work / "results.json")
    figure = report.parent / "figures" / "perception_aim_error.png"
    plot(results, figure)
    text = markdown_report(results, str(figure.relative_to(report.parent)), seed)
    report.parent.mkdir(parents=True, exist_ok=True)
    report.write_text(text)
    typer.echo(text)
