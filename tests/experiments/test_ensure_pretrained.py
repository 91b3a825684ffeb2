"""Where a run's pretrained models come from: a registry in place, else the shipped set (for its
seed), and which runs also need the pretraining data."""

from __future__ import annotations

import io
from pathlib import Path

from rich.console import Console

from nesytamp.experiments.closed_loop import RunConfig
from nesytamp.experiments.commands import ensure_pretrained, needs_pretraining_data
from nesytamp.perception.registry import ModelRegistry
from nesytamp.perception.shipped import verify_shipped


def _console() -> tuple[Console, io.StringIO]:
    buf = io.StringIO()
    return Console(file=buf, width=200), buf


def test_the_shipped_set_is_installed_once_then_used_as_it_is(tmp_path: Path) -> None:
    console, out = _console()
    ensure_pretrained(tmp_path / "pre", 0, console)
    assert "installed the shipped set" in out.getvalue()
    registry = ModelRegistry(tmp_path / "pre/models")
    assert {n: registry.current_version(n) for n in verify_shipped()} == verify_shipped()
    assert not (tmp_path / "pre/data").exists()  # a paper-mode run needs no data
    console, out = _console()
    ensure_pretrained(tmp_path / "pre", 0, console)
    assert out.getvalue().startswith("pretrained models: ")


def test_replay_the_anchor_and_the_return_to_nominal_read_the_data() -> None:
    assert not needs_pretraining_data(RunConfig(mode="paper"))
    assert needs_pretraining_data(RunConfig(mode="improved"))
    # Frozen models never replay nor anchor; the return to nominal still tests on the data.
    assert not needs_pretraining_data(RunConfig(mode="improved", learning=False))
    assert needs_pretraining_data(RunConfig(mode="paper", return_nominal=5))
