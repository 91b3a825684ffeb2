"""Calibration of a scenario's iteration 0: frozen models over development seeds, the scenario's
magnitudes scaled (is there a cliff?) and its knock turned to other directions (is the chosen
one a lucky one?).

    nesytamp calibrate --scenario all --seeds 0-9 --max-tasks 100 --workers 2

A *variant* is the scenario with its event magnitudes (camera shift and rotation, tool-wear
rate and cap) multiplied by a scale, per-task noise unchanged; or with the camera knock along
another (shift direction, rotation axis) pair. Every variant runs frozen (no model update) on
the same seeds and the same number of tasks, so its SUS and n̄ are those of iteration 0. Runs
land in ``OUT/<variant>/base/seed<k>`` (``nesytamp.experiments.batch``; finished runs whose
config and code match are kept); ``calibration.json`` and ``calibration.md`` hold the table.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from nesytamp.atomic import write_text_atomic
from nesytamp.experiments.scenarios import Scenario
from nesytamp.sim.disturbances import DisturbanceConfig

# Knock directions tried besides the scenario's own, as (shift direction in the camera mount's
# frame, rotation axis in the camera's frame): four pairs drawn uniformly on the sphere (they
# are the per-seed draws of seeds 1, 2, 3 and 5 when the knock's direction was drawn per run).
OTHER_KNOCKS: tuple[tuple[tuple[float, float, float], tuple[float, float, float]], ...] = (
    ((-0.833, 0.439, 0.337), (0.267, -0.848, 0.457)),
    ((-0.408, -0.653, 0.638), (0.701, -0.690, 0.179)),
    ((-0.017, -0.993, -0.118), (0.370, -0.786, -0.494)),
    ((0.266, -0.255, -0.930), (0.114, 0.659, 0.743)),
)
DEFAULT_SCALES = (0.8, 1.0, 1.2)


def scaled(config: DisturbanceConfig, scale: float) -> DisturbanceConfig:
    """``config`` with its events' magnitudes times ``scale`` (camera shift and rotation, tool
    wear's rate and cap); per-task noise (coarse pose, lighting jitter, sensors) unchanged."""
    if not scale > 0:
        raise ValueError(f"scale must be > 0, got {scale!r}")
    return dataclasses.replace(
        config,
        camera_shift_mm=config.camera_shift_mm * scale,
        camera_rotation_deg=config.camera_rotation_deg * scale,
        tool_wear_mm_per_task=config.tool_wear_mm_per_task * scale,
        tool_wear_max_mm=config.tool_wear_max_mm * scale,
    )


@dataclass(frozen=True)
class Variant:
    """One row of the calibration: ``scenario`` to run, and what it varies."""

    scenario: Scenario
    scale: float
    knock: int  # 0 = the scenario's own direction, k = OTHER_KNOCKS[k - 1]


def variants(
    base: Scenario, scales: Sequence[float] = DEFAULT_SCALES, knocks: bool = True
) -> list[Variant]:
    """The scale variants, then (``knocks``) the other knock directions at scale 1."""
    out = []
    for s in scales:
        name = base.name if s == 1.0 else f"{base.name}_x{s:g}"
        cfg = scaled(base.disturbance, s)
        out.append(Variant(Scenario(name, cfg, source=f"calibration:{base.name}"), s, 0))
    if knocks:
        for k, (shift, axis) in enumerate(OTHER_KNOCKS, start=1):
            cfg = dataclasses.replace(
                base.disturbance, camera_shift_direction=shift, camera_rotation_axis=axis
            )
            name = f"{base.name}_knock{k}"
            out.append(Variant(Scenario(name, cfg, source=f"calibration:{base.name}"), 1.0, k))
    return out


@dataclass(frozen=True)
class CalibrationRow:
    """A variant's frozen figures over its seeds: means with 95 % bootstrap intervals."""

    name: str
    scale: float
    knock: int
    seeds: list[int]
    sus: list[float]  # per seed, in [0, 1]
    nbar: list[float]
    sus_mean: tuple[float, float, float]  # mean, lo, hi
    nbar_mean: tuple[float, float, float]


def row_from_runs(variant: Variant, run_dirs: Sequence[Path]) -> CalibrationRow:
    """The variant's row from its finished frozen runs (one iteration each: iteration 0)."""
    from nesytamp.experiments.summary import bootstrap_interval

    seeds, sus, nbar = [], [], []
    for d in run_dirs:
        metrics = json.loads((d / "metrics.json").read_text())
        config = json.loads((d / "config.json").read_text())
        rows = metrics["iterations"]
        if [r["iteration"] for r in rows] != [0]:
            raise ValueError(f"{d}: a calibration run is frozen (iteration 0 only), got {rows}")
        try:  # config.json as ClosedLoopRun writes it: {"config": RunConfig fields, ...}
            seeds.append(int(config["config"]["seed"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise ValueError(f"{d / 'config.json'}: no run seed in it ({exc!r})") from None
        sus.append(float(rows[0]["sus"]))
        nbar.append(float(rows[0]["mean_replans"]))
    return CalibrationRow(
        variant.scenario.name,
        variant.scale,
        variant.knock,
        seeds,
        sus,
        nbar,
        bootstrap_interval(sus),
        bootstrap_interval(nbar),
    )


def format_rows(rows: Sequence[CalibrationRow], tasks: int) -> str:
    """The calibration table (Markdown)."""
    lines = [
        "| variant | scale | knock | seeds | mean SUS [95 % CI] | SUS per seed: min – max "
        "| mean n̄ [95 % CI] |",
        "|---|---:|---|---|---|---|---|",
    ]
    for r in rows:
        m, lo, hi = r.sus_mean
        n, nlo, nhi = r.nbar_mean
        knock = "own" if r.knock == 0 else f"other {r.knock}"
        seeds = f"{min(r.seeds)}–{max(r.seeds)}" if r.seeds else "–"
        lines.append(
            f"| {r.name} | {r.scale:g} | {knock} | {seeds} | {100 * m:.1f} % "
            f"[{100 * lo:.1f}, {100 * hi:.1f}] | {100 * min(r.sus):.1f} – {100 * max(r.sus):.1f} % "
            f"| {n:.2f} [{nlo:.2f}, {nhi:.2f}] |"
        )
    return (
        "\n".join(lines)
        + f"\n\nFrozen models, {tasks} tasks per run; 95 % intervals: "
        + ("percentile bootstrap of the mean over seeds.")
    )


def write_calibration(rows: Sequence[CalibrationRow], out: Path, tasks: int) -> str:
    """``calibration.json`` and ``calibration.md`` in ``out``; returns the Markdown."""
    text = format_rows(rows, tasks)
    write_text_atomic(
        out / "calibration.json",
        json.dumps({"tasks": tasks, "rows": [dataclasses.asdict(r) for r in rows]}, indent=2),
    )
    write_text_atomic(out / "calibration.md", text + "\n")
    return text


__all__ = [
    "DEFAULT_SCALES",
    "OTHER_KNOCKS",
    "CalibrationRow",
    "Variant",
    "format_rows",
    "row_from_runs",
    "scaled",
    "variants",
    "write_calibration",
]
