"""Fuzzing sensor data: records, featurisers, and the values built from model outputs.

Templates are valid records of every store kind (``tests.perception.synth``: ``rgbd``,
``force_probe``, ``insert``, ``unscrew``). A case damages one to three parts of a template:
NaN / ±Inf entries, huge or negative values, a wrong shape (extra or missing axis, empty,
transposed), a wrong dtype (str, complex, object, bool, small ints, float16), a non-array
(None, a string, a ragged list, a dict), or a missing array / meta field.

Entry points and their documented errors:

- the record types of ``nesytamp.execution.records`` (a field replaced, through
  ``dataclasses.replace``, which runs the record's own validation) → ``ValueError``; an accepted
  record holds finite arrays only;
- the featurisers, through ``ModelSpec.featurise(arrays, meta)`` on the stored form of a record
  → ``FeatureError``; an accepted input is a finite float32 array of the model's input shape;
- ``PredicateValue``, ``PoseEstimate`` and ``Sample`` from arbitrary numbers and containers →
  ``ValueError``; and a pose model's output (NaN / Inf included) through ``ModelSpec.decode``
  into ``PoseEstimate``, as ``NeuralPerception`` does → ``ValueError`` (or ``FeatureError``)
  or a finite pose.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np
from hypothesis import strategies as st

from nesytamp.learning.samples import Sample
from nesytamp.perception.features import FeatureError
from nesytamp.perception.specs import MODEL_SPECS, TaskType
from nesytamp.values import Modality, PoseEstimate, PredicateValue
from tests.perception import synth
from tests.reliability.common import FUZZ_CASES, FamilyResult, call_typed, fuzz, short_repr

KINDS = ("rgbd", "force_probe", "insert", "unscrew")
# One model per store kind (models of one kind share their featuriser).
FEATURISER_OF = {
    kind: next(s for s in MODEL_SPECS.values() if s.record_kind == kind) for kind in KINDS
}
POSE_SPECS = tuple(s for s in MODEL_SPECS.values() if s.task is TaskType.POSE)

ARRAY_OPS = (
    "nan",
    "inf",
    "huge",
    "negative",
    "add_axis",
    "drop_axis",
    "empty",
    "transpose",
    "dtype",
    "scalar",
    "python",
    "delete",
)
SCALAR_OPS = ("nan", "inf", "huge", "negative", "none", "string", "array", "list", "zero")
_BAD_DTYPES = ("U8", "complex128", "object", "bool", "int8", "float16", "uint8", "int64")
_PYTHON_VALUES = (None, "abc", [[1.0, 2.0], [3.0]], {"a": 1}, b"\x00\x01", 3 + 4j)


def _templates(seed: int) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    return {kind: synth.RECORDS[kind](rng) for kind in KINDS}


def mutate_array(value: Any, op: str, pick: int, big: float) -> Any:
    """``value`` damaged by ``op``; ``pick`` chooses an element / dtype / replacement."""
    try:
        arr = np.array(value, copy=True)
    except ValueError:  # a ragged list left by an earlier mutation
        arr = np.array(value, dtype=object)
    if op in ("nan", "inf", "huge", "negative"):
        if arr.dtype.kind not in "fc":
            try:
                arr = arr.astype(float)
            except (TypeError, ValueError):  # strings or objects from an earlier mutation
                arr = np.zeros(arr.shape or (3,))
        if arr.size == 0:
            return np.full((3,), np.nan)
        flat = arr.reshape(-1)
        i = pick % flat.size
        if op == "nan":
            flat[i] = np.nan
        elif op == "inf":
            flat[i] = np.inf if pick % 2 else -np.inf
        elif op == "huge":
            flat[:] = flat * big + big  # every element, to overflow sums and float32 casts
        else:
            flat[i] = -abs(flat[i]) - big
        return arr
    if op == "add_axis":
        return np.stack([arr, arr]) if pick % 2 else arr[None]
    if op == "drop_axis":
        if arr.ndim == 1:
            return arr[0] if arr.size else arr.reshape(-1)
        return arr.reshape(-1)
    if op == "empty":
        return arr.reshape(-1)[:0] if pick % 2 or arr.ndim == 0 else arr[:0]
    if op == "transpose":
        return arr.T if arr.ndim > 1 else arr.reshape(-1)[::-1].reshape(-1, 1)
    if op == "dtype":
        dt = _BAD_DTYPES[pick % len(_BAD_DTYPES)]
        if dt == "object":
            out = np.empty(arr.shape, dtype=object)
            out.reshape(-1)[:] = [None] * arr.size
            return out
        try:
            return arr.astype(dt)
        except (TypeError, ValueError):  # e.g. status strings to a number type
            return np.zeros(arr.shape, dtype=dt)
    if op == "scalar":
        return np.float64(1.0)
    if op == "python":
        return _PYTHON_VALUES[pick % len(_PYTHON_VALUES)]
    raise ValueError(op)


def mutate_scalar(value: Any, op: str, pick: int, big: float) -> Any:
    if op == "nan":
        return float("nan") if pick % 2 else np.float32("nan")
    if op == "inf":
        return math.inf if pick % 2 else -math.inf
    if op == "huge":
        return big
    if op == "negative":
        return -big
    if op == "none":
        return None
    if op == "string":
        return "1.0" if pick % 2 else "x"
    if op == "array":
        return np.array([1.0, 2.0]) if pick % 2 else np.array(0.5)
    if op == "list":
        return [1.0] * (pick % 6)
    return 0


_bigs = st.sampled_from([1e3, 1e30, 3.4e38, 1e300, 1e308])
_mutation = st.tuples(
    st.integers(0, 10**6),  # which field
    st.sampled_from(ARRAY_OPS),
    st.integers(0, 10**6),  # pick
    _bigs,
)
_meta_muts = st.lists(
    st.tuples(
        st.integers(0, 10**6),
        st.sampled_from(["delete", "value", "value", "value"]),
        st.integers(0, 10**6),
        st.sampled_from([1e3, 1e30, 1e300]),
    ),
    max_size=2,
)


# ---------------------------------------------------------------------------------------------
# featurisers on the stored form


def _stored(record: Any) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    arrays, meta = record.to_arrays()
    return {k: np.array(v, copy=True) for k, v in arrays.items()}, _copy_meta(meta)


def _copy_meta(meta: Any) -> Any:
    if isinstance(meta, Mapping):
        return {k: _copy_meta(v) for k, v in meta.items()}
    if isinstance(meta, list | tuple):
        return [_copy_meta(v) for v in meta]
    return meta


def _damage_stored(arrays: dict, meta: dict, muts: list, ops_meta: list) -> bool:
    """Apply mutations in place; True if anything changed."""
    changed = False
    for which, op, pick, big in muts:
        keys = sorted(arrays)
        if not keys:
            break
        key = keys[which % len(keys)]
        if op == "delete":
            del arrays[key]
        else:
            arrays[key] = mutate_array(arrays[key], op, pick, big)
        changed = True
    for which, op, pick, big in ops_meta:
        keys = sorted(meta)
        if not keys:
            break
        key = keys[which % len(keys)]
        value = meta[key]
        if op == "delete":
            del meta[key]
        elif isinstance(value, Mapping) and value:  # e.g. insert's push meta: one level down
            sub = sorted(value)[pick % len(value)]
            value[sub] = mutate_scalar(value[sub], SCALAR_OPS[pick % len(SCALAR_OPS)], pick, big)
        elif isinstance(value, list) and value and op not in ("none", "string"):
            i = pick % len(value)
            value[i] = mutate_scalar(value[i], SCALAR_OPS[pick % len(SCALAR_OPS)], pick, big)
        else:
            meta[key] = mutate_scalar(value, SCALAR_OPS[pick % len(SCALAR_OPS)], pick, big)
        changed = True
    return changed


def _feature_case(kind: str, op: str) -> st.SearchStrategy[tuple]:
    first = st.tuples(st.integers(0, 10**6), st.just(op), st.integers(0, 10**6), _bigs)
    arrays = st.tuples(first).map(list) | st.lists(_mutation, max_size=3)
    return st.tuples(st.just(kind), arrays, _meta_muts).filter(lambda c: c[1] or c[2])


# Every (record kind, first array damage) pair gets its share of the cases.
FEATURE_CASES = [_feature_case(kind, op) for kind in KINDS for op in ARRAY_OPS]


def fuzz_featurisers(n: int = FUZZ_CASES, seed: int = 0) -> FamilyResult:
    result = FamilyResult("sensor arrays → featurisers (ModelSpec.featurise)")
    templates = _templates(seed)

    def check(case: tuple) -> None:
        kind, muts, meta_muts = case
        spec = FEATURISER_OF[kind]
        arrays, meta = _stored(templates[kind])
        result.faults += _damage_stored(arrays, meta, muts, meta_muts)
        ok, x = call_typed(result, lambda: spec.featurise(arrays, meta), (FeatureError,), case)
        if not ok:
            return
        result.count("accepted")
        if x.shape != spec.input_shape or x.dtype != np.float32 or not np.isfinite(x).all():
            result.problem(
                "unsafe",
                f"{spec.name}: featurised to {x.shape} {x.dtype}, finite={np.isfinite(x).all()}"
                f" [case: {short_repr(case)}]",
            )

    return fuzz(result, FEATURE_CASES, check, n, seed)


# ---------------------------------------------------------------------------------------------
# record constructors


def _leaf_fields(obj: Any, prefix: tuple[str, ...] = ()) -> list[tuple[str, ...]]:
    """Paths to the array / number / tuple fields of a record, through nested dataclasses."""
    out = []
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            out += _leaf_fields(v, (*prefix, f.name))
        elif isinstance(v, np.ndarray | tuple | float | int) and not isinstance(v, bool):
            out.append((*prefix, f.name))
    return out


def _replace(obj: Any, path: tuple[str, ...], value: Any) -> Any:
    if len(path) == 1:
        return dataclasses.replace(obj, **{path[0]: value})
    return dataclasses.replace(obj, **{path[0]: _replace(getattr(obj, path[0]), path[1:], value)})


def _arrays_finite(obj: Any) -> bool:
    """Every float (array, scalar, tuple entry) of a record, nested records included, is finite."""
    for f in dataclasses.fields(obj):
        v = getattr(obj, f.name)
        if dataclasses.is_dataclass(v):
            ok = _arrays_finite(v)
        elif isinstance(v, np.ndarray):
            ok = v.dtype.kind not in "fc" or bool(np.isfinite(v).all())
        elif isinstance(v, float | tuple):
            ok = all(not isinstance(x, float) or math.isfinite(x) for x in np.atleast_1d(v))
        else:
            ok = True
        if not ok:
            return False
    return True


RECORD_OPS = ARRAY_OPS[:-1] + SCALAR_OPS  # "delete" is not a field value


def _record_case(kind: str, op: str) -> st.SearchStrategy[tuple]:
    step = st.tuples(
        st.integers(0, 10**6), st.sampled_from(RECORD_OPS), st.integers(0, 10**6), _bigs
    )
    first = st.tuples(st.integers(0, 10**6), st.just(op), st.integers(0, 10**6), _bigs)
    steps = st.tuples(first, st.lists(step, max_size=2)).map(lambda t: [t[0], *t[1]])
    return st.tuples(st.just(kind), steps)


# Every (record kind, first damage) pair gets its share of the cases.
RECORD_CASES = [_record_case(kind, op) for kind in KINDS for op in RECORD_OPS]


def fuzz_records(n: int = FUZZ_CASES, seed: int = 0) -> FamilyResult:
    result = FamilyResult("sensor arrays → records (execution.records)")
    templates = _templates(seed)

    def check(case: tuple) -> None:
        kind, muts = case
        record = templates[kind]
        result.faults += 1
        for which, op, pick, big in muts:
            paths = _leaf_fields(record)
            path = paths[which % len(paths)]
            value = record
            for name in path:
                value = getattr(value, name)
            if op in ARRAY_OPS and isinstance(value, np.ndarray | tuple):
                new = mutate_array(value, op, pick, big)
                if isinstance(value, tuple) and isinstance(new, np.ndarray):
                    new = tuple(new.tolist()) if new.ndim == 1 else new
            else:
                new = mutate_scalar(value, op if op in SCALAR_OPS else "nan", pick, big)
            ok, record = call_typed(
                result, lambda r=record, p=path, v=new: _replace(r, p, v), (ValueError,), case
            )
            if not ok:
                return
        result.count("accepted")
        if not _arrays_finite(record):
            result.problem("unsafe", f"{kind}: accepted non-finite values [case: {case}]")

    return fuzz(result, RECORD_CASES, check, n, seed)


# ---------------------------------------------------------------------------------------------
# values: PredicateValue, PoseEstimate, Sample, and decoded pose outputs

_numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(0.0, 1.0),
    st.integers(-3, 3),
    st.sampled_from([np.float32(0.7), np.float64("nan"), np.int64(1), np.float16(0.5)]),
)
_anything = st.one_of(
    _numbers,
    st.none(),
    st.text(max_size=4),
    st.booleans(),
    st.sampled_from([np.array([0.5, 0.6]), np.array(0.5), [0.5], 1 + 2j, {"p": 0.5}, b"1"]),
)
_sequences = st.one_of(
    st.lists(_numbers, max_size=6),
    st.lists(_anything, max_size=6).map(tuple),
    st.lists(_numbers, max_size=6).map(np.array),
    _anything,
    st.sampled_from([np.zeros((2, 2)), np.array([np.nan] * 4), "1234", None]),
)


VALUE_KINDS = (
    st.tuples(st.just("predicate"), st.tuples(_anything, _anything)),
    st.tuples(st.just("pose"), _sequences),
    st.tuples(st.just("sample"), _sequences),
    st.tuples(
        st.just("decode"),
        # A model's output has its fixed width; what can go wrong is its values.
        st.sampled_from([s.name for s in POSE_SPECS]).flatmap(
            lambda name: st.tuples(
                st.just(name),
                st.lists(
                    st.floats(allow_nan=True, allow_infinity=True),
                    min_size=MODEL_SPECS[name].output_dim,
                    max_size=MODEL_SPECS[name].output_dim,
                ),
            )
        ),
    ),
)


def fuzz_values(n: int = FUZZ_CASES, seed: int = 0) -> FamilyResult:
    result = FamilyResult("values (PredicateValue, PoseEstimate, Sample, decoded poses)")
    meta_of = {s.name: _stored(_templates(seed)[s.record_kind])[1] for s in POSE_SPECS}

    def check(case: tuple) -> None:
        what, args = case
        if what == "predicate":
            value, p_true = args
            result.faults += not (
                isinstance(p_true, float | int | np.floating | np.integer)
                and not isinstance(p_true, bool)
                and isinstance(value, bool)
                and 0.0 <= float(p_true) <= 1.0
                and value == (float(p_true) >= 0.5)
            )
            ok, pv = call_typed(
                result,
                lambda: PredicateValue("socketed", value, p_true, Modality.FORCE),
                (ValueError,),
                case,
            )
            if ok and not (0.0 <= float(pv.p_true) <= 1.0 and 0.5 <= pv.confidence <= 1.0):
                result.problem("unsafe", f"accepted {pv}")
        elif what == "pose":
            result.faults += 1
            ok, pe = call_typed(
                result, lambda: PoseEstimate(args, Modality.VISION), (ValueError,), case
            )
            if ok and not (len(pe.pose) == 4 and all(math.isfinite(v) for v in pe.pose)):
                result.problem("unsafe", f"accepted pose {pe.pose}")
        elif what == "sample":
            result.faults += 1
            ok, s = call_typed(
                result, lambda: Sample("socketed", "insert:x", args, "rule", "t0"), (ValueError,),
                case,
            )  # fmt: skip
            if ok and not (s.label and all(math.isfinite(v) for v in s.label)):
                result.problem("unsafe", f"accepted label {s.label}")
        else:
            name, out = args
            spec = MODEL_SPECS[name]
            result.faults += not all(math.isfinite(v) for v in out) or len(out) != spec.output_dim
            ok, pe = call_typed(
                result,
                lambda: PoseEstimate(spec.decode(np.array(out), meta_of[name]), spec.modality),
                (ValueError,),
                case,
            )
            if ok and not all(math.isfinite(v) for v in pe.pose):
                result.problem("unsafe", f"decoded to {pe.pose}")
        result.count(what)

    return fuzz(result, VALUE_KINDS, check, n, seed)
