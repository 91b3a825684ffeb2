"""The experiment commands' argument handling (real CLI, no task is run on bad input)."""

from __future__ import annotations

from pathlib import Path

from typer.testing import CliRunner

from nesytamp.cli import app
from nesytamp.experiments.cli import parse_seeds

runner = CliRunner()


def test_bad_scenario_file_exits_2_naming_file_and_key(tmp_path: Path):
    f = tmp_path / "bad.toml"
    f.write_text("[disturbance]\ncamera_shift_mm = true\n")
    r = runner.invoke(app, ["experiment", "--scenario", str(f), "--out", str(tmp_path / "o")])
    assert r.exit_code == 2
    assert f"{f}: disturbance.camera_shift_mm: must be a number" in r.output
    assert not (tmp_path / "o").exists()


def test_unknown_ablation_and_scenario_exit_2_listing_the_names(tmp_path: Path):
    r = runner.invoke(app, ["ablations", "--ablations", "paper,nope", "--out", str(tmp_path)])
    assert r.exit_code == 2 and "unknown ablation 'nope'" in r.output and "vision_only" in r.output
    r = runner.invoke(app, ["experiment", "--scenario", "fog", "--out", str(tmp_path)])
    assert r.exit_code == 2 and "unknown scenario 'fog'" in r.output and "tool_wear" in r.output
    r = runner.invoke(app, ["experiment", "--seeds", "3-1", "--out", str(tmp_path)])
    assert r.exit_code == 2 and "bad seed '3-1'" in r.output


def test_seeds_parse_lists_and_ranges():
    assert parse_seeds("0-2,7, 1") == [0, 1, 2, 7]


def test_report_command_writes_both_files(tiny_run: Path, tmp_path: Path):
    r = runner.invoke(app, ["report", str(tiny_run), "--out", str(tmp_path), "--no-episode"])
    assert r.exit_code == 0, r.output
    assert (tmp_path / "report.md").exists() and (tmp_path / "report.html").exists()
    r = runner.invoke(app, ["report", str(tmp_path / "nothing-here")])
    assert r.exit_code == 2 and "neither a run directory" in r.output
