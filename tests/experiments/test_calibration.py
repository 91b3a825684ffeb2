"""Calibration variants: magnitudes scaled, knocks turned, noise untouched; rows from runs."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from nesytamp.experiments.calibration import (
    OTHER_KNOCKS,
    Variant,
    format_rows,
    row_from_runs,
    scaled,
    variants,
)
from nesytamp.experiments.scenarios import load_scenario


def test_a_scale_multiplies_the_events_and_leaves_the_noise():
    base = load_scenario("all").disturbance
    s = scaled(base, 1.2)
    assert s.camera_shift_mm == pytest.approx(1.2 * base.camera_shift_mm)
    assert s.camera_rotation_deg == pytest.approx(1.2 * base.camera_rotation_deg)
    assert s.tool_wear_mm_per_task == pytest.approx(1.2 * base.tool_wear_mm_per_task)
    assert s.tool_wear_max_mm == pytest.approx(1.2 * base.tool_wear_max_mm)
    for name in ("coarse_sigma_mm", "coarse_sigma_z_mm", "light_intensity_jitter"):
        assert getattr(s, name) == getattr(base, name)
    assert s.camera_shift_direction == base.camera_shift_direction
    with pytest.raises(ValueError, match="scale"):
        scaled(base, 0.0)


def test_variants_are_the_scales_then_the_other_knocks():
    vs = variants(load_scenario("all"))
    assert [v.scenario.name for v in vs] == [
        "all_x0.8",
        "all",
        "all_x1.2",
        *(f"all_knock{k}" for k in range(1, len(OTHER_KNOCKS) + 1)),
    ]
    own = vs[1].scenario.disturbance
    for v in vs[3:]:
        d = v.scenario.disturbance
        assert d.camera_shift_direction != own.camera_shift_direction
        assert d.camera_shift_mm == own.camera_shift_mm
        # Not a preset: the run takes the variant's own disturbance.
        assert v.scenario.run_disturbance == d


def _run(root: Path, seed: int, sus: float, nbar: float) -> Path:
    d = root / f"seed{seed}"
    d.mkdir(parents=True)
    row = {"iteration": 0, "tasks": 100, "sus": sus, "mean_replans": nbar, "faulted": 0}
    (d / "metrics.json").write_text(json.dumps({"tasks": 100, "iterations": [row]}))
    (d / "config.json").write_text(json.dumps({"config": {"seed": seed}, "code_version": "x"}))
    return d


def test_a_row_holds_every_seed_and_the_mean_with_its_interval(tmp_path: Path):
    v = variants(load_scenario("all"), (1.0,), knocks=False)[0]
    dirs = [_run(tmp_path, s, sus, n) for s, sus, n in ((0, 0.8, 3.0), (1, 0.9, 2.0))]
    row = row_from_runs(v, dirs)
    assert row.seeds == [0, 1] and row.sus == [0.8, 0.9]
    mean, lo, hi = row.sus_mean
    assert mean == pytest.approx(0.85) and 0.8 <= lo <= mean <= hi <= 0.9
    text = format_rows([row], 100)
    assert "| all | 1 | own | 0–1 | 85.0 %" in text and "80.0 – 90.0 %" in text


def test_a_run_that_learnt_is_no_calibration_run(tmp_path: Path):
    d = _run(tmp_path, 0, 0.8, 3.0)
    m = json.loads((d / "metrics.json").read_text())
    m["iterations"].append(dict(m["iterations"][0], iteration=1))
    (d / "metrics.json").write_text(json.dumps(m))
    v = Variant(load_scenario("all"), 1.0, 0)
    with pytest.raises(ValueError, match="frozen"):
        row_from_runs(v, [d])


def test_a_row_reads_the_seed_of_a_real_frozen_run(tiny_pretrained: Path, tmp_path: Path):
    """The row reads what ClosedLoopRun writes (not a hand-made stand-in of its files)."""
    from nesytamp.experiments.closed_loop import ClosedLoopRun, RunConfig

    base = load_scenario("coarse")
    for seed in (4, 7):
        config = RunConfig(
            seed=seed,
            scenario="coarse",
            learning=False,
            max_tasks=1,
            n_th=2,
            pretrained=str(tiny_pretrained),
        )
        ClosedLoopRun(config, tmp_path / f"seed{seed}").run()
    row = row_from_runs(Variant(base, 1.0, 0), [tmp_path / "seed4", tmp_path / "seed7"])
    assert row.seeds == [4, 7] and len(row.sus) == 2
