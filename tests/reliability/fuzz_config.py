"""Fuzzing the scenario configuration: ``DisturbanceConfig`` (the disturbance part of a run's
scenario, the only scenario configuration the project reads so far).

Entry point: ``DisturbanceConfig(**fields)`` with known field names and arbitrary values →
a config or ``DisturbanceConfigError`` naming the field. An accepted config must give a
``DisturbanceSchedule`` whose states are finite at every task, and applying them to the twin's
compiled model must leave every value it writes finite. (Unknown field names are Python's own
``TypeError`` of the dataclass constructor; a scenario-file reader, when there is one, maps them.)
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
from hypothesis import strategies as st

from nesytamp.sim.disturbances import (
    PRESETS,
    DisturbanceConfig,
    DisturbanceConfigError,
    DisturbanceSchedule,
    DisturbanceState,
    apply_disturbance,
)
from tests.reliability.common import FUZZ_CASES, FamilyResult, call_typed, fuzz, short_repr

FIELDS = tuple(f.name for f in dataclasses.fields(DisturbanceConfig))

_numbers = st.one_of(
    st.floats(0.0, 1.5),
    st.floats(-10.0, 200.0),
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-5, 300),
    st.integers(-(2**70), 2**70),
    st.sampled_from([np.float64(0.5), np.float32(0.5), np.int64(3), np.nan, -0.0, 1e-320]),
)
VALUES = st.one_of(
    _numbers,
    st.booleans(),
    st.none(),
    st.text(max_size=6),
    st.tuples(_numbers, _numbers),
    st.tuples(_numbers),
    st.tuples(_numbers, _numbers, _numbers),
    st.tuples(),
    st.lists(_numbers, max_size=3),
    st.sampled_from([np.array([0.5, 1.0]), np.array(0.5), {"lo": 0.5}]),
)


@st.composite
def config_fields(draw: st.DrawFn) -> dict[str, Any]:
    """Start from a preset; replace 1-4 fields by arbitrary values."""
    base = dataclasses.asdict(PRESETS[draw(st.sampled_from(sorted(PRESETS)))])
    for name in draw(st.lists(st.sampled_from(FIELDS), min_size=1, max_size=4, unique=True)):
        base[name] = draw(VALUES)
    return base


def _finite(obj: Any) -> bool:
    if isinstance(obj, bool) or obj is None or isinstance(obj, str):
        return True
    if isinstance(obj, int | float):
        return math.isfinite(obj)
    if isinstance(obj, tuple | list):
        return all(_finite(v) for v in obj)
    if dataclasses.is_dataclass(obj):
        return all(_finite(getattr(obj, f.name)) for f in dataclasses.fields(obj))
    return bool(np.isfinite(np.asarray(obj, dtype=float)).all())


def fuzz_disturbance_config(n: int = FUZZ_CASES, seed: int = 0, model: Any = None) -> FamilyResult:
    """``model``: a compiled twin model to apply accepted configs to (skipped when None)."""
    result = FamilyResult("scenario config (DisturbanceConfig)")
    nominal = {k: v for k, v in dataclasses.asdict(DisturbanceConfig()).items()}

    def check(fields: dict[str, Any]) -> None:
        ok, cfg = call_typed(
            result, lambda: DisturbanceConfig(**fields), (DisturbanceConfigError,), fields
        )
        if not ok:
            result.faults += 1
            return
        result.count("accepted")
        result.faults += any(
            not isinstance(v, type(nominal[k])) for k, v in fields.items()
        )  # accepted although a value was not of the field's own type (e.g. an int for a float)
        ok, schedule = call_typed(result, lambda: DisturbanceSchedule(cfg, 7), (), fields)
        if not ok:
            return
        for i in (0, 1, 59, 60, 250):
            ok, state = call_typed(result, lambda i=i: schedule.at(i), (), fields)
            if not ok:
                return
            if not _finite(state):
                result.problem("unsafe", f"non-finite state at task {i}: {short_repr(state)}")
                return
            if model is not None:
                ok, _ = call_typed(result, lambda s=state: apply_disturbance(model, s), (), fields)
                touched = np.concatenate(
                    [
                        model.light_diffuse.ravel(),
                        model.light_dir.ravel(),
                        model.cam_pos.ravel(),
                        model.cam_quat.ravel(),
                        model.body_pos.ravel(),
                        model.body_quat.ravel(),
                    ]
                )
                if not np.isfinite(touched).all():
                    result.problem("unsafe", f"non-finite model values after task {i}")
        if model is not None:
            apply_disturbance(model, DisturbanceState.nominal())

    return fuzz(result, config_fields(), check, n, seed)
