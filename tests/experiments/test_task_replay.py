"""One task of a run, replayed on its own (`nesytamp task`), senses and does exactly what it did
inside the run: the twin draws each task's sensor noise from the seed and the task index.

Only the clock differs (it runs on across a run's tasks), so a stored input, whose metadata
holds its sim time, gets another content hash, and durations differ in the last digits."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from typer.testing import CliRunner

from nesytamp.cli import app
from nesytamp.experiments.closed_loop import ClosedLoopRun, RunConfig


def _timeless(x: Any) -> Any:
    """``x`` without input refs (content hashes of inputs stamped with the sim time) and with
    durations rounded to the microsecond."""
    if isinstance(x, dict):
        return {
            k: round(v, 6) if k == "sim_seconds" else _timeless(v)
            for k, v in x.items()
            if k not in ("input_ref", "input_refs")
        }
    if isinstance(x, list):
        return [_timeless(v) for v in x]
    return x


def _traces(run: Path) -> list[dict]:
    lines = (run / "traces.jsonl").read_text().splitlines()
    return [_timeless(json.loads(line)) for line in lines]


def test_task_alone_replays_its_run_bit_for_bit(tiny_run: Path, tmp_path: Path) -> None:
    config = RunConfig(**json.loads((tiny_run / "config.json").read_text())["config"] | {
        "disturbance": None, "max_tasks": 1, "learning": False,
    })  # fmt: skip
    alone = ClosedLoopRun(config, tmp_path / "alone")
    alone.run_task(1)
    alone.twin.close()
    inside = _traces(tiny_run)[1]
    assert inside["task_id"] == "task00001" and len(inside["steps"]) >= 3
    assert _traces(tmp_path / "alone") == [inside]


def test_task_command_resolves_packaged_scenarios(tmp_path: Path) -> None:
    r = CliRunner().invoke(app, ["task", "--scenario", "no_such_scenario", "--out", str(tmp_path)])
    assert r.exit_code == 2
    assert "no_such_scenario" in r.output and "camera_up" in r.output  # the names it knows
