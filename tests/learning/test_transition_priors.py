"""Transition priors: the fusion, the per-key evidence, learning from a verified trace, and the
perception wrapper's keys."""

from __future__ import annotations

import json
import math
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from nesytamp.domain import load_domain
from nesytamp.learning.rules.geometric import GeometryConfig
from nesytamp.learning.training.priors import (
    PriorConfig,
    PriorFusion,
    PriorStateError,
    TransitionPriors,
    calibrated,
    fuse,
    prior_key,
)
from nesytamp.perception.store import SensorStore
from nesytamp.trace import TaskStatus, trace_from_dict, trace_to_dict
from nesytamp.values import Modality, PoseEstimate, PredicateValue

from .geo_cases import TOL, worked_case

DOMAIN = load_domain()
GEOMETRY = GeometryConfig(capture_tolerance_m=TOL)
VISION = PoseEstimate((0.1, 0.2, 0.05, 0.0), Modality.VISION, "v0002", "rgbd/est")
AFTER_MATE = ("target_aim", "Mate_vision", "vision", "v0002")


@pytest.fixture
def store(tmp_path: Path):
    s = SensorStore(tmp_path / "sensors.sqlite")
    yield s
    s.close()


def test_fusion_multiplies_the_odds() -> None:
    assert fuse(0.3, 0.5) == pytest.approx(0.3)  # an uninformed prior leaves the classifier
    # odds 0.3/0.7 times 19 (a 95 % prior) = 8.14 -> 0.891
    assert fuse(0.3, 0.95) == pytest.approx((3 / 7 * 19) / (1 + 3 / 7 * 19))
    assert fuse(0.9, 0.05) == pytest.approx((9 / 19) / (1 + 9 / 19))
    assert 0.0 < fuse(0.0, 0.95) < 1e-6 and 1 - 1e-6 < fuse(1.0, 0.05) < 1.0


def test_the_prior_is_a_clipped_beta_mean_over_a_window() -> None:
    priors = TransitionPriors(PriorConfig(window=20, min_evidence=5, max_prior=0.9))
    assert priors.prior(AFTER_MATE) == (0.5, 0)
    for holds in (True, True, True, False):
        priors.observe(AFTER_MATE, holds, 0.9)
    assert priors.prior(AFTER_MATE) == (pytest.approx(4 / 6), 4)
    for _ in range(30):
        priors.observe(AFTER_MATE, True, 0.9)
    pi, n = priors.prior(AFTER_MATE)
    assert n == 20 and pi == 0.9  # 21/22 clipped to max_prior; the old False fell out
    other = ("target_aim", "Mate_vision", "vision", "v0003")  # a new model version: afresh
    assert priors.prior(other) == (0.5, 0)


def test_a_fused_value_keeps_the_classifier_output_and_the_prior() -> None:
    # Without calibration: the odds product alone.
    priors = TransitionPriors(PriorConfig(min_evidence=10, calibration_strength=0))
    value = PredicateValue("target_aim", False, 0.3, Modality.VISION, "rgbd/1", "v0001")
    for _ in range(9):
        priors.observe(AFTER_MATE, True, 0.3)
    assert priors.fused(value, AFTER_MATE) is value  # 9 < min_evidence: unchanged
    priors.observe(AFTER_MATE, True, 0.3)
    out = priors.fused(value, AFTER_MATE)
    pi = 11 / 12
    assert (out.p_model, out.prior) == (0.3, pytest.approx(pi))
    assert out.p_true == pytest.approx(fuse(0.3, pi)) and out.value is True
    assert (out.input_ref, out.model_version) == ("rgbd/1", "v0001")
    # A fused value is a valid value to construct again from its fields.
    again = PredicateValue(**{**out.__dict__})
    assert again == out


def test_calibration_weighs_the_keys_record_at_the_classifiers_reading() -> None:
    priors = TransitionPriors(PriorConfig(min_evidence=10, calibration_strength=5.0))
    # A classifier confidently wrong under this key: p 0.02 on ten aims that held.
    for _ in range(10):
        priors.observe(AFTER_MATE, True, 0.02)
    pi, _ = priors.prior(AFTER_MATE)
    assert pi == pytest.approx(11 / 12)
    q = fuse(0.03, pi)  # the odds product alone says no (0.25)
    assert q < 0.5
    assert priors.record_at(AFTER_MATE, 0.03) == (10, 10)  # same bin [0, 0.05)
    assert priors.posterior(0.03, AFTER_MATE) == pytest.approx((10 + 5 * q) / 15)
    value = PredicateValue("target_aim", False, 0.03, Modality.VISION, "rgbd/2", "v0001")
    out = priors.fused(value, AFTER_MATE)
    assert out.value is True and out.p_model == 0.03 and out.prior == pytest.approx(pi)
    # No record at another reading: the odds product.
    assert priors.record_at(AFTER_MATE, 0.6) == (0, 0)
    assert priors.posterior(0.6, AFTER_MATE) == pytest.approx(fuse(0.6, pi))
    # A classifier that was right at its reading: the record confirms the "no".
    right = TransitionPriors(PriorConfig(min_evidence=10))
    for holds in [True] * 8 + [False] * 4:
        right.observe(AFTER_MATE, holds, 0.9 if holds else 0.02)
    assert right.posterior(0.03, AFTER_MATE) < fuse(0.03, right.prior(AFTER_MATE)[0]) < 0.5
    assert calibrated(0.4, 0, 0, 5.0) == 0.4


def test_fused_values_are_validated() -> None:
    with pytest.raises(ValueError, match="set together"):
        PredicateValue("target_aim", True, 0.8, Modality.VISION, "r", "v", p_model=0.3)
    with pytest.raises(ValueError, match="prior must be None or in"):
        PredicateValue("target_aim", True, 0.8, Modality.VISION, "r", "v", 0.3, 1.5)


def test_trace_json_round_trips_fused_values(store) -> None:
    trace, _ = worked_case(DOMAIN, store)
    step = trace.steps[2]
    fused = replace(step.preconditions["target_aim"], p_model=0.4, prior=0.9)
    fused = replace(fused, p_true=fuse(0.4, 0.9), value=fuse(0.4, 0.9) >= 0.5)
    step = replace(step, preconditions={**step.preconditions, "target_aim": fused})
    trace = replace(trace, steps=(*trace.steps[:2], step, *trace.steps[3:]))
    back = trace_from_dict(json.loads(json.dumps(trace_to_dict(trace))))
    assert back.steps[2].preconditions["target_aim"] == fused
    assert back.steps[1].preconditions["target_aim"].prior is None  # unfused stays unfused


def _keys(trace) -> dict[str, tuple[str, str, str, str]]:
    """The key of each perceived input, as the wrapper would have recorded it."""
    keys = {}
    last, pose = "", None
    for s in trace.steps:
        for v in s.preconditions.values():
            if v.input_ref is not None and v.modality is Modality.VISION:
                mod = "" if pose is None else str(pose.modality)
                ver = "" if pose is None or pose.model_version is None else pose.model_version
                keys[v.input_ref] = (v.name, last, mod, ver)
        if s.outcome is not None:
            last, pose = s.primitive, s.pose_estimate
    return keys


def test_learning_counts_geometry_verdicts_at_every_step_of_a_verified_task(store) -> None:
    trace, _ = worked_case(DOMAIN, store)
    priors = TransitionPriors()
    counted = priors.learn(trace, _keys(trace), DOMAIN, GEOMETRY, store, None)
    table = {(r["predicate"], r["after"], r["pose_modality"]): r for r in priors.table()}
    # Each outcome: (held by geometry's verdict, the classifier's own output then).
    # Move put the tool over the coarse pose, 5 mm off: not aimed (the classifier said 0.08).
    assert table[("target_aim", "Move", "symbolic")]["outcomes"] == [[0, 0.08]]
    # After Mate_vision (3.2 mm off): not aimed (it said 0.9), but above (0.55); after
    # Mate_force: both.
    assert table[("target_aim", "Mate_vision", "vision")]["outcomes"] == [[0, 0.9]]
    assert table[("above_screw", "Mate_vision", "vision")]["outcomes"] == [[1, 0.55]]
    assert [h for h, _ in table[("target_aim", "Mate_force", "force")]["outcomes"]] == [1]
    # After the failed Insert the tool rests on the head: neither aimed nor above.
    assert [h for h, _ in table[("above_screw", "Insert", "vision")]["outcomes"]] == [0]
    assert counted == priors.observed == sum(r["n"] for r in priors.table())


def test_failed_or_untrusted_tasks_teach_nothing(store) -> None:
    trace, _ = worked_case(DOMAIN, store)
    keys = _keys(trace)
    priors = TransitionPriors()
    failed = replace(trace, status=TaskStatus.FAILED, replans=10, final_pose=None)
    assert priors.learn(failed, keys, DOMAIN, GEOMETRY, store, None) == 0
    # A second force estimate 2.5 mm from the first: the disagreement check distrusts it.
    from nesytamp.learning.evidence import TrustConfig

    steps = list(trace.steps)
    pose = (0.1027, 0.2001, *trace.final_pose.pose[2:])
    odd = replace(trace.final_pose, pose=pose, input_ref="ft/2")
    steps.insert(3, replace(steps[3], outcome=replace(steps[3].outcome, pose_estimate=odd)))
    untrusted = replace(trace, steps=tuple(replace(s, index=i) for i, s in enumerate(steps)))
    assert priors.learn(untrusted, keys, DOMAIN, GEOMETRY, store, TrustConfig()) == 0
    assert priors.table() == []


class _Scripted:
    """A perception answering fixed classifier outputs (a unit test of the wrapper)."""

    def __init__(self, p: float) -> None:
        self.p = p
        self.calls = 0

    def evaluate(self, predicate: str, ctx) -> PredicateValue | None:
        self.calls += 1
        if predicate == "disassembled":
            return None
        mod = Modality.FORCE if predicate == "socketed" else Modality.VISION
        return PredicateValue(predicate, self.p >= 0.5, self.p, mod, f"in/{self.calls}", "c1")


def test_the_wrapper_fuses_vision_preconditions_under_the_context_key(store) -> None:
    priors = TransitionPriors(PriorConfig(min_evidence=3))
    for _ in range(3):
        priors.observe(AFTER_MATE, True, 0.9)  # another bin than the 0.3 asked below
    wrapper = PriorFusion(_Scripted(0.3), DOMAIN, GEOMETRY, store, priors)
    ctx = SimpleNamespace(executed=["Move", "Mate_vision"], pose_estimate=VISION)
    assert prior_key("target_aim", ctx) == AFTER_MATE
    out = wrapper.evaluate("target_aim", ctx)
    assert out.value is True and out.p_model == 0.3 and out.prior == pytest.approx(0.8)
    assert wrapper.fused == 1 and wrapper.turned == [("in/1", "target_aim", True)]
    # No evidence for above_screw yet: unchanged. Force predicates are never fused.
    assert wrapper.evaluate("above_screw", ctx).prior is None
    assert wrapper.evaluate("socketed", ctx).prior is None
    assert wrapper.evaluate("disassembled", ctx) is None
    # Before any motion the key has no primitive and no pose.
    idle = SimpleNamespace(executed=[], pose_estimate=None)
    assert prior_key("target_aim", idle) == ("target_aim", "", "", "")
    # The wrapper remembers the key of each vision input until the task ends.
    assert wrapper._keys == {"in/1": AFTER_MATE, "in/2": ("above_screw", *AFTER_MATE[1:])}
    trace, _ = worked_case(DOMAIN, store)
    wrapper.after_task(trace, ctx)
    assert wrapper._keys == {}


def test_state_saves_atomically_and_loads_back(tmp_path: Path) -> None:
    priors = TransitionPriors(PriorConfig(window=5, min_evidence=2))
    for holds in (True, False, True, True, True, True):
        priors.observe(AFTER_MATE, holds, 0.25 if holds else 0.75)
    path = tmp_path / "priors.json"
    priors.save(path)
    back = TransitionPriors.load(path)
    assert back.table() == priors.table() and back.observed == 6
    assert back.config == priors.config
    path.write_text(json.dumps({"format": "something else"}))
    with pytest.raises(PriorStateError, match=r"not a nesytamp\.transition_priors/2"):
        TransitionPriors.load(path)
    priors.save(path)
    bad = json.loads(path.read_text())
    bad["keys"][0]["outcomes"] = [[2, 0.5]]
    path.write_text(json.dumps(bad))
    with pytest.raises(PriorStateError, match="pairs"):
        TransitionPriors.load(path)


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("window", 0, "window"),
        ("min_evidence", 60, "cannot exceed window"),
        ("max_prior", 1.0, "max_prior"),
        ("max_prior", 0.4, "max_prior"),
        ("calibration_strength", -1.0, "calibration_strength"),
        ("bins", (0.5, 0.2), "bins"),
        ("bins", (0.0, 0.5), "bins"),
    ],
)
def test_config_is_checked(field: str, value: float, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        PriorConfig(**{field: value})


def test_an_uninformed_prior_never_changes_a_decision() -> None:
    for p in (0.01, 0.3, 0.49, 0.5, 0.51, 0.99):
        assert (fuse(p, 0.5) >= 0.5) == (p >= 0.5)
        assert math.isclose(fuse(p, 0.5), p, rel_tol=1e-9, abs_tol=1e-9)


def test_a_fused_value_is_recorded_with_the_classifiers_own_output(store) -> None:
    trace, _ = worked_case(DOMAIN, store)
    step = trace.steps[1]  # Mate_vision: its check of target_aim over the coarse pose
    raw = step.preconditions["target_aim"]
    post = fuse(raw.p_true, 0.95)
    fused = replace(raw, p_true=post, value=post >= 0.5, p_model=raw.p_true, prior=0.95)
    step = replace(step, preconditions={**step.preconditions, "target_aim": fused})
    trace = replace(trace, steps=(trace.steps[0], step, *trace.steps[2:]))
    priors = TransitionPriors()
    priors.learn(trace, _keys(trace), DOMAIN, GEOMETRY, store, None)
    (row,) = [r for r in priors.table() if (r["predicate"], r["after"]) == ("target_aim", "Move")]
    assert row["outcomes"] == [[0, raw.p_true]]  # not the posterior


_JSON = st.recursive(
    st.none() | st.booleans() | st.integers(-3, 3) | st.floats(-2, 2) | st.text(max_size=6),
    lambda inner: (
        st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=8), inner, max_size=3)
    ),
    max_leaves=10,
)


@settings(
    max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture]
)
@given(
    where=st.sampled_from(["root", "config", "keys", "row", "outcomes", "observed", "text"]),
    junk=_JSON,
)
def test_a_damaged_state_file_is_a_prior_state_error(tmp_path: Path, where: str, junk) -> None:
    """Whatever a damaged priors.json holds, loading it either gives a state that reads back
    the same or raises PriorStateError naming the file; never another exception."""
    priors = TransitionPriors(PriorConfig(min_evidence=2))
    for holds in (True, False, True):
        priors.observe(AFTER_MATE, holds, 0.4)
    path = tmp_path / "priors.json"
    priors.save(path)
    state = json.loads(path.read_text())
    if where == "root":
        state = junk
    elif where == "config":
        state["config"] = junk
    elif where == "keys":
        state["keys"] = junk
    elif where == "row":
        state["keys"][0] = junk
    elif where == "outcomes":
        state["keys"][0]["outcomes"] = junk
    elif where == "observed":
        state["observed"] = junk
    path.write_text("{not json" if where == "text" else json.dumps(state))
    try:
        back = TransitionPriors.load(path)
    except PriorStateError as exc:
        assert str(path) in str(exc)
        return
    back.save(tmp_path / "again.json")
    assert TransitionPriors.load(tmp_path / "again.json").table() == back.table()
