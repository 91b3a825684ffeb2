"""`nesytamp plan` through typer's CliRunner (the real app, the real planner)."""

from __future__ import annotations

from typer.testing import CliRunner

from nesytamp.cli import app

runner = CliRunner()


def test_help_names_the_plan_command():
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0
    text = " ".join(result.output.split())  # rich wraps lines to the terminal width
    assert "planning for robotic screw disassembly" in text
    assert "nesytamp plan" in text and "Plan from a symbolic state" in text


def test_default_is_the_paper_s0():
    result = runner.invoke(app, ["plan"])
    assert result.exit_code == 0, result.output
    assert "have_coarse_pose" in result.output and "¬near_screw" in result.output
    lines = [line.strip() for line in result.output.splitlines()]
    assert lines[lines.index("plan (4 steps):") + 1 :][:4] == [
        "1. Move",
        "2. Mate_vision",
        "3. Insert",
        "4. Disassemble",
    ]
    assert "engine: pyperplan" in result.output


def test_replan_state_with_every_negation_syntax():
    state = "pattern, near_screw, ¬above_screw, not target_aim, !socketed"
    result = runner.invoke(app, ["plan", "--state", state, "--goal", "disassembled"])
    assert result.exit_code == 0, result.output
    assert "1. Mate_force" in result.output and "3. Disassemble" in result.output


def test_partial_goal():
    result = runner.invoke(app, ["plan", "-g", "socketed,!above_screw"])
    assert result.exit_code == 0, result.output
    steps = [line.strip() for line in result.output.splitlines() if line.startswith("  ")]
    assert "plan (3 steps):" in result.output
    assert steps == ["1. Move", "2. Mate_vision", "3. Insert"]


def test_unsolvable_state_exits_1():
    result = runner.invoke(app, ["plan", "--state", ""])
    assert result.exit_code == 1
    assert "no plan: unsolvable" in result.output


def test_unknown_predicate_exits_2():
    result = runner.invoke(app, ["plan", "--state", "have_coarse_pose,nearscrew"])
    assert result.exit_code == 2
    assert "unknown predicate 'nearscrew'" in result.output
    assert "known: ['have_coarse_pose'" in result.output


def test_unknown_engine_and_bad_literal_exit_2():
    assert runner.invoke(app, ["plan", "--engine", "lama"]).exit_code == 2
    result = runner.invoke(app, ["plan", "--state", "pattern,!pattern"])
    assert result.exit_code == 2 and "both true and false" in result.output
