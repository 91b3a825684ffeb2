"""A finished run read back from its directory (``ClosedLoopRun``'s files), for reports and
re-simulation: nothing here runs anything.

``RunResults.load(run_dir)`` reads ``config.json``, ``tasks.jsonl``, ``metrics.json`` and
``updates.json`` (``traces.jsonl`` on demand); ``run_config(results.config)`` rebuilds the
``RunConfig`` the run used, with its resolved disturbances.
"""

from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from nesytamp.errors import NesytampError
from nesytamp.sim.disturbances import DisturbanceConfig


class ResultsError(NesytampError, ValueError):
    """A run directory is missing a file or holds one that cannot be read; names the file."""


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise ResultsError(f"{path}: missing (is {path.parent} a finished run?)") from None
    except (OSError, ValueError) as exc:
        raise ResultsError(f"{path}: unreadable: {exc}") from None


def _read_jsonl(path: Path) -> list[dict[str, Any]]:
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ResultsError(f"{path}: missing (is {path.parent} a finished run?)") from None
    out = []
    for n, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        try:
            out.append(json.loads(line))
        except ValueError as exc:
            raise ResultsError(f"{path}: line {n}: {exc}") from None
    return out


def disturbance_from_dict(d: dict[str, Any]) -> DisturbanceConfig:
    """A ``DisturbanceConfig`` from its JSON form (pairs come back as lists)."""
    known = {f.name for f in dataclasses.fields(DisturbanceConfig)}
    unknown = sorted(set(d) - known)
    if unknown:
        raise ResultsError(f"disturbance: unknown field(s) {unknown}")
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
    return DisturbanceConfig(**values)


def run_config(config: dict[str, Any]) -> Any:
    """The ``RunConfig`` of ``config.json``'s ``config`` entry. The disturbance is always the
    resolved one (a preset's values at the time of the run, not the preset's name now)."""
    from nesytamp.experiments.closed_loop import RunConfig

    known = {f.name for f in dataclasses.fields(RunConfig)}
    unknown = sorted(set(config) - known)
    if unknown:
        raise ResultsError(f"config.json: unknown RunConfig field(s) {unknown}")
    values = dict(config)
    if values.get("disturbance") is not None:
        values["disturbance"] = disturbance_from_dict(values["disturbance"])
    return RunConfig(**values)


@dataclass
class RunResults:
    """The files of one finished run. ``config``: the run's config as JSON data;
    ``tasks``: one dict per task (``TaskRecord``); ``metrics``: ``metrics.json``;
    ``updates``: ``updates.json``'s events; ``complete``: ``complete.json`` when the run was
    part of a batch (None otherwise); ``forgetting``: ``forgetting.json`` when the run measured
    the return to nominal (``nesytamp.experiments.forgetting``; None otherwise)."""

    path: Path
    config: dict[str, Any]
    code_version: Any
    tasks: list[dict[str, Any]]
    metrics: dict[str, Any]
    updates: list[dict[str, Any]]
    complete: dict[str, Any] | None = None
    forgetting: dict[str, Any] | None = None
    _traces: list[dict[str, Any]] | None = field(default=None, repr=False)

    @classmethod
    def load(cls, run_dir: Path | str) -> RunResults:
        d = Path(run_dir)
        if not d.is_dir():
            raise ResultsError(f"{d}: no such run directory")
        cfg = _read_json(d / "config.json")
        if not isinstance(cfg, dict) or "config" not in cfg:
            raise ResultsError(f"{d / 'config.json'}: no 'config' entry")
        updates = _read_json(d / "updates.json") if (d / "updates.json").exists() else []
        complete = _read_json(d / "complete.json") if (d / "complete.json").exists() else None
        forget = d / "forgetting.json"
        forgetting = _read_json(forget) if forget.exists() else None
        return cls(
            path=d,
            config=cfg["config"],
            code_version=cfg.get("code_version"),
            tasks=_read_jsonl(d / "tasks.jsonl"),
            metrics=_read_json(d / "metrics.json"),
            updates=updates,
            complete=complete,
            forgetting=forgetting,
        )

    @property
    def label(self) -> str:
        """A short name: the batch key when there is one, else the directory's name."""
        if self.complete is not None and self.complete.get("key"):
            return str(self.complete["key"])
        return self.path.name

    def traces(self) -> list[dict[str, Any]]:
        """``traces.jsonl`` (one full trace per task, in task order)."""
        if self._traces is None:
            self._traces = _read_jsonl(self.path / "traces.jsonl")
        return self._traces

    def run_config(self) -> Any:
        return run_config(self.config)


__all__ = ["ResultsError", "RunResults", "disturbance_from_dict", "run_config"]
