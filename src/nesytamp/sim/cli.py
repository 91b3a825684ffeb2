"""``nesytamp sim …``: commands for the digital twin."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

app = typer.Typer(no_args_is_help=True, add_completion=False, help="The MuJoCo digital twin.")


@app.command()
def demo(
    out: Annotated[Path, typer.Option("--out", "-o", help="Output directory.")] = Path("runs/demo"),
    seed: Annotated[int, typer.Option(help="Seed of the twin (sensor noise, disturbances).")] = 0,
    screw: Annotated[str, typer.Option(help="Screw id to remove (s0..s7).")] = "s1",
    fps: Annotated[float, typer.Option(help="Video frames per second of robot time.")] = 10.0,
    disturbance: Annotated[
        str, typer.Option(help="Disturbance preset: nominal, coarse, lighting, camera, ...")
    ] = "nominal",
) -> None:
    """Film a scripted screw removal (external camera) and save wrist RGB-D frames."""
    from nesytamp.sim.demo import run_demo
    from nesytamp.sim.disturbances import preset

    try:
        config = preset(disturbance)
    except KeyError as err:
        typer.echo(f"error: {err.args[0]}", err=True)
        raise typer.Exit(code=2) from None
    try:
        result = run_demo(out, seed=seed, screw_id=screw, fps=fps, disturbance=config)
    except (KeyError, ValueError) as err:
        typer.echo(f"error: {err}", err=True)
        raise typer.Exit(code=2) from None
    typer.echo(
        f"{'removed' if result.removed else 'NOT removed'} {screw} in {result.sim_seconds:.1f} s "
        f"of robot time ({result.wall_seconds:.1f} s wall, {result.frames} frames)"
    )
    typer.echo(f"video: {result.video}")
    for p in result.wrist_images:
        typer.echo(f"wrist: {p}")
    if not result.removed:
        raise typer.Exit(code=1)
