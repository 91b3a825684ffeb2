"""Rule set "geometric" on hand-made traces and sensor-store entries."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from nesytamp.domain import load_domain
from nesytamp.domain.predicates import get_predicate
from nesytamp.learning.backward import BackwardFlow, Verdict
from nesytamp.learning.rules.geometric import (
    FALLBACK_RULE,
    POSE_RULE,
    PREDICATE_RULE,
    TRUST_RULE,
    GeometryConfig,
    VerifiedAxis,
    judge,
)
from nesytamp.learning.rules.paper import FLIP_LOWEST
from nesytamp.perception.store import SensorStore
from nesytamp.trace import TaskStatus

from . import geo_cases
from .geo_cases import TOL, worked_case
from .traces import TraceBuilder, pv

DOMAIN = load_domain()


@pytest.fixture
def store(tmp_path: Path):
    s = SensorStore(tmp_path / "sensors.sqlite")
    yield s
    s.close()


def flow(store=None, **kw) -> BackwardFlow:
    return BackwardFlow(DOMAIN, "geometric", capture_tolerance_m=TOL, store=store, **kw)


def by_rule(c, rule):
    return [s for s in c.samples if s.source_rule == rule]


# --- the truth functions at their edges ------------------------------------------------------

ABOVE = get_predicate("above_screw").region
assert ABOVE is not None and ABOVE.height_m is not None and ABOVE.radius_m is not None
ABOVE_RADIUS_M = ABOVE.radius_m
ABOVE_MIN_M, ABOVE_MAX_M = ABOVE.height_m


def decide_target_aim(offset_m: float, tol_m: float, unc_m: float) -> bool | None:
    region = get_predicate("target_aim").region
    assert region is not None
    return region.decide(offset_m, 0.0, tol_m, unc_m, 0.0)


def decide_above_screw(offset_m: float, height_m: float, unc_m: float, h_unc_m: float):
    return ABOVE.decide(offset_m, height_m, TOL, unc_m, h_unc_m)


def test_target_aim_truth_at_the_tolerance_boundary() -> None:
    u = 0.00015
    assert decide_target_aim(0.0, TOL, u) is True
    assert decide_target_aim(TOL - u, TOL, u) is True  # clearly inside, boundary included
    assert decide_target_aim(TOL - u + 1e-7, TOL, u) is None
    assert decide_target_aim(TOL, TOL, u) is None
    assert decide_target_aim(TOL + u, TOL, u) is None
    assert decide_target_aim(TOL + u + 1e-7, TOL, u) is False
    # A wider uncertainty (axis known only from the final pose) decides less.
    assert decide_target_aim(0.0005, TOL, TOL) is None
    assert decide_target_aim(0.0021, TOL, TOL) is False


def test_above_screw_truth_uses_the_pretraining_band() -> None:
    u, h = 0.00015, 0.001
    mid = 0.5 * (ABOVE_MIN_M + ABOVE_MAX_M)
    assert decide_above_screw(0.0, mid, u, h) is True
    assert decide_above_screw(ABOVE_RADIUS_M - u, mid, u, h) is True
    assert decide_above_screw(ABOVE_RADIUS_M, mid, u, h) is None
    assert decide_above_screw(ABOVE_RADIUS_M + u + 1e-7, mid, u, h) is False
    assert decide_above_screw(0.0, ABOVE_MIN_M + h, u, h) is True
    assert decide_above_screw(0.0, ABOVE_MIN_M, u, h) is None
    assert decide_above_screw(0.0, ABOVE_MIN_M - h - 1e-7, u, h) is False  # resting on the head
    assert decide_above_screw(0.0, ABOVE_MAX_M - h, u, h) is True
    assert decide_above_screw(0.0, ABOVE_MAX_M + h + 1e-7, u, h) is False
    # Outside laterally decides False whatever the height.
    assert decide_above_screw(0.02, ABOVE_MIN_M, u, h) is False


# --- the worked case ------------------------------------------------------------------------


def test_geometry_labels_both_vision_preconditions_where_the_paper_flips_the_wrong_one(
    store,
) -> None:
    # Vision 3.2 mm off; at the failed Insert target_aim said yes (c = 0.9, wrong) and
    # above_screw said yes (c = 0.55, right). The paper flips above_screw, the least confident.
    trace, refs = worked_case(DOMAIN, store, aim_p=0.9, above_p=0.55)
    paper = BackwardFlow(DOMAIN, "paper").process(trace)
    (flip,) = by_rule(paper, FLIP_LOWEST)
    assert (flip.model, flip.label) == ("above_screw", (0.0,))  # a wrong label

    c = flow(store).process(trace)
    labels = {(s.model, s.input_ref): s.label for s in by_rule(c, PREDICATE_RULE)}
    assert labels == {
        ("target_aim", refs["insert1_aim"]): (0.0,),  # 3.16 mm > 1 mm: misjudged
        ("above_screw", refs["insert1_above"]): (1.0,),  # 30 mm over, 3.16 mm off: confirmed
    }
    (aim,) = [s for s in by_rule(c, PREDICATE_RULE) if s.model == "target_aim"]
    assert aim.meta["offset_mm"] == pytest.approx(math.hypot(3.0, 1.0), abs=1e-3)
    assert aim.meta["axis_source"] == "engaged_tcp" and aim.meta["tcp_source"] == "store"
    assert aim.model_version == "target_aim@0" and aim.task_id == "g0"
    # Geometry found the misjudged precondition: no flip.
    (fb,) = [d for d in c.decisions if d.rule == FALLBACK_RULE]
    assert fb.verdict is Verdict.NOT_APPLICABLE and "target_aim" in fb.reason
    assert by_rule(c, FALLBACK_RULE) == []


def test_pose_labels_use_the_engaged_axis(store) -> None:
    trace, refs = worked_case(DOMAIN, store)
    c = flow(store).process(trace)
    (pose,) = by_rule(c, POSE_RULE)
    assert (pose.model, pose.input_ref) == ("vision_pose", refs["vision"])
    # x, y of the engaged socket (the screw axis), not of the force estimate it was aimed at.
    assert pose.label == pytest.approx((0.1000, 0.2000, geo_cases.HEAD_Z, 0.1))
    assert pose.meta["axis_source"] == "engaged_tcp"


@pytest.mark.parametrize(
    ("touch_off_mm", "contacted", "low_mm", "z_source"),
    [
        (2.0, True, 0.8, "top_touch"),
        (9.0, True, 1.5, "top_touch"),
        (0.3, True, 0.8, "unmeasured"),
        (11.0, True, 0.8, "final_pose"),
        (2.0, False, 0.8, "final_pose"),
        (2.0, False, 1.5, "unmeasured"),
    ],
)
def test_the_label_height_is_where_a_probe_touched_the_flat_head_top(
    store, touch_off_mm: float, contacted: bool, low_mm: float, z_source: str
) -> None:
    # The force model's estimate sits ``low_mm`` under the head top its probe touched: the
    # label takes the touch, a direct measurement, when the rim landed on the flat top (farther
    # off the axis than the capture tolerance, 1 mm, plus the axis uncertainty, and within 10
    # mm). A touch within the capture tolerance may have sunk into the socket's lead-in, and
    # the final pose with it: no pose label. Beyond 10 mm the rim may miss the head, and a
    # touch that found nothing measured nothing: the final pose's z stays, if it agrees with
    # the pack layout's head top (HEAD_Z) within the 1 mm height uncertainty.
    low = geo_cases.HEAD_Z - low_mm * 1e-3
    centre = (geo_cases.AXIS[0] + touch_off_mm * 1e-3, geo_cases.AXIS[1], low, 0.1)
    ref = geo_cases.top_touch_probe(store, centre, geo_cases.HEAD_Z, contacted)
    trace, _ = worked_case(DOMAIN, store, force_z=low, force_ref=ref)
    c = flow(store).process(trace)
    (decision,) = [d for d in c.decisions if d.rule == POSE_RULE]
    if z_source == "unmeasured":
        assert decision.verdict is Verdict.WITHHELD and "not measured" in decision.reason
        assert by_rule(c, POSE_RULE) == []
        return
    (pose,) = by_rule(c, POSE_RULE)
    want_z = geo_cases.HEAD_Z if z_source == "top_touch" else low
    assert pose.label == pytest.approx((0.1000, 0.2000, want_z, 0.1))
    assert pose.meta["z_source"] == z_source


def test_without_an_insert_record_the_axis_is_the_final_pose_and_less_certain(store) -> None:
    trace, _ = worked_case(DOMAIN, store, engaged_tcp=None)
    c = flow(store).process(trace)
    (pose,) = by_rule(c, POSE_RULE)
    assert pose.label == pytest.approx((0.1002, 0.2001, geo_cases.HEAD_Z, 0.1))
    # The offset (~2.9 mm from the force pose) is still past tol + the 1 mm axis uncertainty.
    (aim,) = [s for s in by_rule(c, PREDICATE_RULE) if s.model == "target_aim"]
    assert aim.label == (0.0,) and aim.meta["axis_source"] == "final_pose"
    assert aim.meta["lateral_uncertainty_mm"] == pytest.approx(1.0)


def test_tcp_from_the_trace_when_there_is_no_store() -> None:
    trace, refs = worked_case(DOMAIN, None)
    c = flow(None).process(trace)
    got = {(s.model, s.input_ref): (s.label, s.meta["tcp_source"]) for s in c.samples
           if s.source_rule == PREDICATE_RULE}  # fmt: skip
    assert got[("target_aim", refs["insert1_aim"])] == ((0.0,), "trace")
    assert got[("above_screw", refs["insert1_above"])] == ((1.0,), "trace")


def test_missing_tcp_falls_back_to_the_flip_among_what_geometry_left(store) -> None:
    trace, refs = worked_case(DOMAIN, store, store_captures=False, aim_p=0.9, above_p=0.55)
    # No capture in the store and no tcp_after in the trace: geometry cannot decide anything.
    steps = [replace(s, outcome=replace(s.outcome, tcp_after=None)) if s.outcome else s
             for s in trace.steps]  # fmt: skip
    trace = replace(trace, steps=tuple(steps))
    c = flow(store).process(trace)
    assert by_rule(c, PREDICATE_RULE) == []
    withheld = [d for d in c.decisions if d.rule == PREDICATE_RULE]
    assert withheld and all(d.verdict is Verdict.WITHHELD for d in withheld)
    assert all("TCP at capture is unknown" in d.reason for d in withheld)
    (flip,) = by_rule(c, FALLBACK_RULE)
    assert (flip.model, flip.input_ref, flip.label) == (
        "above_screw",
        refs["insert1_above"],
        (0.0,),
    )
    (fb,) = [d for d in c.decisions if d.rule == FALLBACK_RULE]
    assert fb.verdict is Verdict.LABELLED and "could not decide" in fb.reason
    assert set(fb.details["undecided"]) == {"target_aim", "above_screw"}


def test_boundary_offset_is_withheld_and_flipped_only_among_the_undecided(store) -> None:
    # Vision 1.05 mm off along x: target_aim is within the 0.15 mm axis uncertainty of the
    # 1 mm tolerance (undecided); above_screw is decided (right). Only target_aim may be flipped.
    trace, refs = worked_case(DOMAIN, store, vision_xy=(0.10105, 0.2000), aim_p=0.95, above_p=0.6)
    c = flow(store).process(trace)
    labels = {(s.model, s.input_ref): s.label for s in by_rule(c, PREDICATE_RULE)}
    assert labels == {("above_screw", refs["insert1_above"]): (1.0,)}
    (w,) = [d for d in c.decisions if d.rule == PREDICATE_RULE and d.verdict is Verdict.WITHHELD]
    assert "undecided" in w.reason and w.details["predicate"] == "target_aim"
    (flip,) = by_rule(c, FALLBACK_RULE)
    assert (flip.model, flip.label) == ("target_aim", (0.0,))  # despite its higher confidence


def test_all_preconditions_right_means_no_flip(store) -> None:
    # Vision only 0.4 mm off (inside the tolerance) yet the Insert failed: target_aim and
    # above_screw were both right, so the failure is not a misjudged precondition.
    trace, _ = worked_case(DOMAIN, store, vision_xy=(0.1004, 0.2000), aim_p=0.9, above_p=0.55)
    c = flow(store).process(trace)
    assert {s.label for s in by_rule(c, PREDICATE_RULE)} == {(1.0,)}
    (fb,) = [d for d in c.decisions if d.rule == FALLBACK_RULE]
    assert fb.verdict is Verdict.WITHHELD and "was right" in fb.reason
    assert by_rule(c, FALLBACK_RULE) == []


def test_steps_all_also_labels_steps_that_did_not_fail(store) -> None:
    trace, refs = worked_case(DOMAIN, store)
    failed_only = {s.input_ref for s in by_rule(flow(store).process(trace), PREDICATE_RULE)}
    every = {s.input_ref for s in by_rule(flow(store, steps="all").process(trace), PREDICATE_RULE)}
    assert failed_only == {refs["insert1_aim"], refs["insert1_above"]}
    # Mate_force's (tool resting on the head: both false) and the final Insert's captures too.
    assert {refs["mf_aim"], refs["mf_above"], refs["insert2_aim"]} <= every


def test_failed_and_zero_replan_tasks_add_nothing(store) -> None:
    trace, _ = worked_case(DOMAIN, store)
    failed = replace(trace, status=TaskStatus.FAILED, replans=10, final_pose=None)
    c = flow(store).process(failed)
    assert c.samples == () and all(d.verdict is Verdict.NOT_APPLICABLE for d in c.decisions)


def test_trust_option_abstains_when_the_verified_pose_is_not_trusted(store) -> None:
    trace, _ = worked_case(DOMAIN, store)
    # A second force estimate 2.5 mm from the first: force contradicts itself.
    steps = list(trace.steps)
    odd = replace(trace.final_pose, pose=(0.1027, 0.2001, geo_cases.HEAD_Z, 0.1), input_ref="ft/2")
    steps.insert(3, replace(steps[3], outcome=replace(steps[3].outcome, pose_estimate=odd)))
    steps = [replace(s, index=i) for i, s in enumerate(steps)]
    untrusted = replace(trace, steps=tuple(steps))
    assert flow(store).process(untrusted).samples  # without the check: labels
    c = flow(store, trust=True).process(untrusted)
    assert c.samples == ()
    assert all(d.verdict is Verdict.WITHHELD for d in c.decisions)
    (t,) = [d for d in c.decisions if d.rule == TRUST_RULE]
    assert "force estimates inconsistent" in t.reason
    assert t.details["force_spread_mm"] == pytest.approx(2.5, abs=1e-3)


def test_options_are_checked() -> None:
    with pytest.raises(TypeError, match="capture_tolerance_m"):
        BackwardFlow(DOMAIN, "geometric")
    with pytest.raises(TypeError, match="unknown options"):
        BackwardFlow(DOMAIN, "geometric", capture_tolerance_m=TOL, tolerance=1)
    with pytest.raises(ValueError, match="capture_tolerance_m"):
        BackwardFlow(DOMAIN, "geometric", capture_tolerance_m=-1.0)
    with pytest.raises(ValueError, match="steps"):
        BackwardFlow(DOMAIN, "geometric", capture_tolerance_m=TOL, steps="some")
    with pytest.raises(ValueError, match="touch_offset_max_m must be above"):
        BackwardFlow(DOMAIN, "geometric", capture_tolerance_m=TOL, touch_offset_max_m=0.0005)


# --- tool wear: the believed-TCP frame -------------------------------------------------------


def _rot(yaw: float, v: np.ndarray) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


def test_tool_wear_offsets_cancel_in_the_believed_tcp_frame(store) -> None:
    """A worn socket sits R(yaw)·d off the believed TCP. The engaged Insert's believed TCP is
    axis - R(yaw_i)·d, so at a capture with the same yaw the computed offset is the true one;
    with another yaw it is off by at most 2|d|·|sin(Δyaw/2)|, which ``wear_bound_m`` covers."""
    rng = np.random.default_rng(7)
    axis = np.array(geo_cases.AXIS)
    d = np.array([0.0012, -0.0005])  # 1.3 mm of wear, in the tool frame
    cfg = GeometryConfig(TOL, engaged_uncertainty_m=1e-6)
    cfg_bounded = GeometryConfig(TOL, engaged_uncertainty_m=1e-6, wear_bound_m=0.0014)
    naive_wrong = decided = 0
    for _ in range(200):
        yaw_i = rng.uniform(-0.6, 0.6)
        believed_axis = axis - _rot(yaw_i, d)
        va = VerifiedAxis(*believed_axis, geo_cases.HEAD_Z, yaw_i, 1e-6, "engaged_tcp")
        same_yaw = rng.uniform() < 0.5
        yaw_c = yaw_i if same_yaw else yaw_i + rng.uniform(-0.6, 0.6)
        true_off = rng.uniform(0.0, 2.5e-3) * _rot(rng.uniform(0, 2 * math.pi), np.array([1, 0]))
        tip = axis + true_off
        tcp = tip - _rot(yaw_c, d)  # the believed TCP when the true socket tip is at ``tip``
        truth = bool(np.linalg.norm(true_off) <= TOL)
        ref = geo_cases.rgbd(store, (*tcp, geo_cases.HEAD_Z + 0.03, yaw_c))
        b = TraceBuilder(DOMAIN).plan("Insert")
        b.step(
            "Insert",
            {"target_aim": pv("target_aim", 0.5, ref)},
            precondition_failed=("target_aim",),
        )
        step = b.build().steps[0]
        trace = b.build()
        # Ignoring wear (the true axis with the believed TCP) is often wrong: the test can fail.
        naive = bool(np.linalg.norm(tcp - axis) <= TOL)
        naive_wrong += naive != truth
        j = judge(step.preconditions["target_aim"], step, trace, va, store, cfg)
        if same_yaw and abs(np.linalg.norm(true_off) - TOL) > 1e-5:
            assert j.truth is truth  # exact in the believed frame
        jb = judge(step.preconditions["target_aim"], step, trace, va, store, cfg_bounded)
        if jb.truth is not None:
            decided += 1
            assert jb.truth is truth  # with the bound, never wrong
        err = abs(j.offset_m - np.linalg.norm(true_off))
        assert err <= 2 * np.linalg.norm(d) * abs(math.sin((yaw_c - yaw_i) / 2)) + 1e-9
    assert naive_wrong > 20 and decided > 100
