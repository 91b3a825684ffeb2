"""`nesytamp task` right after install: with `--pretrained` left at its default and nothing
there, the shipped models are installed and the command says so; a path given explicitly that
holds no models stays an error. The step trace prints whole into a pipe."""

from __future__ import annotations

from pathlib import Path

import pytest
from rich.console import Console
from typer.testing import CliRunner

from nesytamp.cli import app
from nesytamp.experiments.commands import default_pretrained
from nesytamp.perception.registry import ModelRegistry
from nesytamp.perception.shipped import verify_shipped

runner = CliRunner()


@pytest.mark.slow
def test_task_with_the_default_uses_the_shipped_models(tmp_path: Path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    result = runner.invoke(app, ["task", "--out", str(tmp_path / "task")])
    assert result.exit_code == 0, result.output
    assert "pretrained models: installed the shipped set" in result.output
    assert "into runs/pretrain/models" in result.output
    assert (tmp_path / "runs" / "pretrain" / "models").is_dir()
    # CliRunner's output is no terminal: each step of the trace is one line, however long.
    (insert,) = [s for s in result.output.splitlines() if s.startswith("  n=0 Insert ")]
    assert len(insert) > 80 and "verified socketed=" in insert
    again = runner.invoke(app, ["task", "--out", str(tmp_path / "task")])
    assert again.exit_code == 0 and "installed" not in again.output  # in place now


def test_task_with_an_explicit_path_without_models_is_an_error(tmp_path: Path):
    missing = tmp_path / "nothing"
    result = runner.invoke(app, ["task", "--pretrained", str(missing), "--out", str(tmp_path)])
    assert result.exit_code == 2
    assert f"no pretrained models at {missing / 'models'}" in result.output
    assert not missing.exists()


def test_eval_perception_with_an_explicit_path_without_models_is_an_error(tmp_path: Path):
    missing = tmp_path / "nothing" / "models"
    result = runner.invoke(app, ["eval-perception", "--models", str(missing)])
    assert result.exit_code == 2, result.output
    assert not missing.exists()


def test_the_default_pretrained_directory_gets_the_shipped_set(tmp_path: Path, monkeypatch):
    import io

    monkeypatch.chdir(tmp_path)
    buf = io.StringIO()
    path = default_pretrained(0, Console(file=buf, width=300))
    assert path == Path("runs/pretrain")
    assert "installed the shipped set" in buf.getvalue()
    registry = ModelRegistry(tmp_path / "runs/pretrain/models")
    assert {n: registry.current_version(n) for n in verify_shipped()} == verify_shipped()
