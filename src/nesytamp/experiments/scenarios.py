"""Scenarios by name or from a TOML file: which disturbances a run meets, and optionally how
long it runs.

A scenario is named by one of

- a preset of ``nesytamp.sim.disturbances.PRESETS`` (``nominal``, ``coarse``, ``lighting``,
  ``camera``, ``tool_wear``, ``all``, ``both``);
- the stem of a TOML file shipped in ``nesytamp/experiments/scenarios/`` (see
  ``packaged_scenarios()``);
- the path of a TOML file (anything ending in ``.toml``).

The file format (documented with examples in ``docs/scenarios.md``)::

    name = "camera_early"          # optional; default: the file's stem
    description = "..."            # optional
    base = "coarse"                # optional: a preset to start from (default: nominal)

    [disturbance]                  # optional: DisturbanceConfig fields overriding the base
    camera_shift_mm = 4.0
    camera_onset_task = 20
    light_switch_intensity = [0.5, 1.5]

    [run]                          # optional: RunConfig fields (not scenario / disturbance)
    iterations = 3
    max_tasks = 300

Every problem is a ``ScenarioError`` (a ``DisturbanceConfigError``) naming the file, the key
and what is wrong: a TOML syntax error (with its line), an unknown key (the known ones are
listed), a value of the wrong type, or a value out of range (the check of
``DisturbanceConfig`` / ``RunConfig`` itself).
"""

from __future__ import annotations

import dataclasses
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from importlib import resources
from pathlib import Path
from types import MappingProxyType
from typing import Any

from nesytamp.errors import UnknownNameError
from nesytamp.sim.disturbances import PRESETS, DisturbanceConfig, DisturbanceConfigError

_TOP_KEYS = ("name", "description", "base", "disturbance", "run")
# RunConfig fields a file may not set: the file *is* the scenario.
_RUN_EXCLUDED = ("scenario", "disturbance")


class ScenarioError(DisturbanceConfigError):
    """A scenario cannot be resolved or a scenario file is invalid. ``file`` is the file (or
    ``None`` for a bad name), ``key`` the offending key (dotted: ``disturbance.camera_shift_mm``;
    ``None`` when the whole file is at fault)."""

    def __init__(self, file: Path | str | None, key: str | None, problem: str) -> None:
        self.file = None if file is None else str(file)
        self.key = key
        self.problem = problem
        where = "" if self.file is None else f"{self.file}: "
        where += "" if key is None else f"{key}: "
        super().__init__(where + problem)


@dataclass(frozen=True)
class Scenario:
    """A resolved scenario. ``run``: RunConfig overrides from the file's ``[run]`` table
    (empty for a preset); ``source``: ``preset:<name>`` or the file's path."""

    name: str
    disturbance: DisturbanceConfig
    run: Mapping[str, Any] = field(default_factory=lambda: MappingProxyType({}))
    description: str = ""
    source: str = ""

    @property
    def run_disturbance(self) -> DisturbanceConfig | None:
        """What ``RunConfig.disturbance`` takes: None for a preset (``RunConfig`` then builds
        it from the scenario's name), else the file's own disturbance."""
        return None if self.source.startswith("preset:") else self.disturbance


def _packaged_dir() -> Path:
    return Path(str(resources.files("nesytamp.experiments") / "scenarios"))


def packaged_scenarios() -> dict[str, Path]:
    """Stem -> path of the TOML scenarios shipped with the package."""
    d = _packaged_dir()
    return {p.stem: p for p in sorted(d.glob("*.toml"))} if d.is_dir() else {}


def scenario_names() -> list[str]:
    """Every scenario name: the presets, then the packaged files."""
    return sorted(PRESETS) + sorted(set(packaged_scenarios()) - set(PRESETS))


def load_scenario(spec: str | Path) -> Scenario:
    """Resolve a preset name, a packaged scenario's name or a ``.toml`` path (module doc)."""
    text = str(spec)
    if text in PRESETS and not text.endswith(".toml"):
        return Scenario(text, PRESETS[text], source=f"preset:{text}")
    packaged = packaged_scenarios()
    if text in packaged:
        return load_scenario_file(packaged[text])
    if text.endswith(".toml"):
        return load_scenario_file(Path(text))
    raise UnknownNameError(
        "scenario", text, scenario_names(), "not a preset, a packaged scenario or a .toml file"
    )


def _type_name(v: Any) -> str:
    return {bool: "boolean", int: "integer", float: "float", str: "string"}.get(
        type(v), type(v).__name__
    )


def _check_value(file: Path, key: str, value: Any, default: Any) -> Any:
    """``value`` checked against the type of the field's ``default``; converted where TOML
    spells it differently (an array for a pair, an integer for a float)."""

    def wrong(expected: str) -> ScenarioError:
        return ScenarioError(file, key, f"must be {expected}, got {_type_name(value)} {value!r}")

    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise wrong("a boolean (true / false)")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise wrong("an integer")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise wrong("a number")
        return float(value)
    if isinstance(default, str):
        if not isinstance(value, str):
            raise wrong("a string")
        return value
    if isinstance(default, tuple) and key.endswith("_tasks"):  # a list of task indices
        if not isinstance(value, list) or any(
            isinstance(x, bool) or not isinstance(x, int) for x in value
        ):
            raise wrong("an array of integers (task indices)")
        return tuple(value)
    if isinstance(default, tuple):
        if not isinstance(value, list) or len(value) != len(default):
            raise wrong(f"an array of {len(default)} numbers")
        for x in value:
            if isinstance(x, bool) or not isinstance(x, int | float):
                raise wrong(f"an array of {len(default)} numbers")
        return tuple(float(x) for x in value)
    raise ScenarioError(file, key, f"cannot be set from a file (type {type(default).__name__})")


def _table(file: Path, data: Mapping[str, Any], name: str) -> dict[str, Any]:
    raw = data.get(name, {})
    if not isinstance(raw, dict):
        raise ScenarioError(file, name, f"must be a table ([{name}]), got {_type_name(raw)}")
    return raw


def _field_defaults(cls: type) -> dict[str, Any]:
    out = {}
    for f in fields(cls):
        if f.default is not dataclasses.MISSING:
            out[f.name] = f.default
        elif f.default_factory is not dataclasses.MISSING:
            out[f.name] = f.default_factory()
    return out


def _disturbance(file: Path, base: DisturbanceConfig, table: Mapping[str, Any]):
    defaults = _field_defaults(DisturbanceConfig)
    values = {}
    for key, value in table.items():
        if key not in defaults:
            raise ScenarioError(
                file, f"disturbance.{key}", f"unknown key; known: {sorted(defaults)}"
            )
        values[key] = _check_value(file, f"disturbance.{key}", value, defaults[key])
    try:
        return dataclasses.replace(base, **values)
    except DisturbanceConfigError as exc:
        msg = str(exc)
        # The config's own message names the field first; the longest match wins so that
        # e.g. light_switch_intensity is not reported as light_switch_... prefix of another.
        named = [k for k in defaults if k in msg]
        key = max(named, key=len) if named else None
        raise ScenarioError(
            file, None if key is None else f"disturbance.{key}", f"out of range: {msg}"
        ) from None


def _run(file: Path, table: Mapping[str, Any], disturbance: DisturbanceConfig) -> dict[str, Any]:
    from nesytamp.experiments.closed_loop import RunConfig

    defaults = {k: v for k, v in _field_defaults(RunConfig).items() if k not in _RUN_EXCLUDED}
    values = {}
    for key, value in table.items():
        if key in _RUN_EXCLUDED:
            raise ScenarioError(
                file, f"run.{key}", "is set by the scenario file itself, not in [run]"
            )
        if key not in defaults:
            raise ScenarioError(file, f"run.{key}", f"unknown key; known: {sorted(defaults)}")
        values[key] = _check_value(file, f"run.{key}", value, defaults[key])
    try:
        RunConfig(disturbance=disturbance, **values)
    except (ValueError, KeyError) as exc:
        msg = exc.args[0] if isinstance(exc, KeyError) else str(exc)
        named = [k for k in values if f"RunConfig.{k} " in msg or f"RunConfig.{k}:" in msg]
        if not named:  # the lookups of mode / sensing name neither; find the value instead
            named = [k for k, v in values.items() if isinstance(v, str) and repr(v) in msg]
        key = f"run.{named[0]}" if named else "run"
        raise ScenarioError(file, key, f"invalid: {msg}") from None
    return values


def load_scenario_file(path: Path | str) -> Scenario:
    """Read and validate one scenario file (module doc); ScenarioError on any problem."""
    file = Path(path)
    try:
        text = file.read_text()
    except FileNotFoundError:
        raise ScenarioError(file, None, "no such scenario file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ScenarioError(file, None, f"cannot read: {exc}") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(file, None, f"invalid TOML: {exc}") from None
    unknown = sorted(set(data) - set(_TOP_KEYS))
    if unknown:
        raise ScenarioError(file, unknown[0], f"unknown key; known: {list(_TOP_KEYS)}")
    for key in ("name", "description", "base"):
        if key in data and not isinstance(data[key], str):
            raise ScenarioError(
                file, key, f"must be a string, got {_type_name(data[key])} {data[key]!r}"
            )
    name = data.get("name", file.stem)
    if not name.strip():
        raise ScenarioError(file, "name", "must not be empty")
    base_name = data.get("base", "nominal")
    if base_name not in PRESETS:
        raise ScenarioError(file, "base", f"unknown preset {base_name!r}; known: {sorted(PRESETS)}")
    disturbance = _disturbance(file, PRESETS[base_name], _table(file, data, "disturbance"))
    run = _run(file, _table(file, data, "run"), disturbance)
    return Scenario(
        name=name,
        disturbance=disturbance,
        run=MappingProxyType(run),
        description=data.get("description", ""),
        source=str(file),
    )


__all__ = [
    "Scenario",
    "ScenarioError",
    "load_scenario",
    "load_scenario_file",
    "packaged_scenarios",
    "scenario_names",
]
