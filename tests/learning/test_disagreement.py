"""The modality-disagreement detector and the trust decision on the verified pose."""

from __future__ import annotations

import pytest

from nesytamp.domain import load_domain
from nesytamp.learning.evidence import TrustConfig, assess, mate_estimates
from nesytamp.trace import TaskStatus
from nesytamp.values import Modality, PoseEstimate

from .traces import TraceBuilder, pv, worked_case

DOMAIN = load_domain()
Z = 0.05


def est(x_mm: float, y_mm: float, modality: Modality, ref: str) -> PoseEstimate:
    return PoseEstimate((0.1 + x_mm * 1e-3, 0.2 + y_mm * 1e-3, Z, 0.0), modality, "m@0", ref)


def trace_of(estimates: list[PoseEstimate], final: PoseEstimate | None):
    """A Mate step per estimate (each followed by a failed Insert), then a verified Insert at
    ``final`` (after the Mate that produced it, unless it is the coarse pose)."""
    b = TraceBuilder(DOMAIN)
    for e in estimates:
        b.plan("Mate_vision" if e.modality is Modality.VISION else "Mate_force", "Insert")
        b.step(b.plans[-1][0], {}, pose=e)
        b.step("Insert", {}, pose=e, effect={"socketed": pv("socketed", 0.1, f"ins/{e.input_ref}")})
    if final is not None:
        b.plan("Insert")
        if final.modality is not Modality.SYMBOLIC:
            b.step("Mate_vision" if final.modality is Modality.VISION else "Mate_force", {},
                   pose=final)  # fmt: skip
        b.step("Insert", {}, pose=final, effect={"socketed": pv("socketed", 0.9, "ins/final")})
    return b.build(TaskStatus.SUCCESS if final is not None else TaskStatus.FAILED, final)


def test_the_worked_case_is_trusted() -> None:
    a = assess(worked_case(DOMAIN))
    assert a.trusted and a.reasons == ()
    assert (a.n_vision, a.n_force, a.final_modality) == (1, 1, "force")
    # Vision 3 mm / 1 mm off the force estimate: one modality disagreeing is the normal case.
    assert a.cross_min_m == pytest.approx(((2.8e-3) ** 2 + (0.9e-3) ** 2) ** 0.5)
    assert a.details()["cross_min_mm"] == pytest.approx(2.9411, abs=1e-3)


def test_inconsistent_force_repeats_are_not_trusted() -> None:
    f1, f2 = est(2.0, 0.0, Modality.FORCE, "f1"), est(0.1, 0.0, Modality.FORCE, "f2")
    a = assess(trace_of([f1], f2))
    assert not a.trusted and a.force_spread_m == pytest.approx(1.9e-3)
    assert "force estimates inconsistent" in a.reasons[0]
    # Within the tolerance: trusted.
    assert assess(trace_of([est(1.0, 0.0, Modality.FORCE, "f1")], f2)).trusted
    # A looser tolerance accepts the 1.9 mm spread.
    assert assess(trace_of([f1], f2), TrustConfig(spread_tol_m=0.002)).trusted


def test_a_vision_final_pose_contradicted_by_vision_is_not_trusted() -> None:
    v1, v2 = est(-2.0, 0.0, Modality.VISION, "v1"), est(0.0, 0.0, Modality.VISION, "v2")
    a = assess(trace_of([v1], v2))
    assert not a.trusted and "vision (the final pose's modality)" in a.reasons[0]
    # The same spread in vision does not matter when force verified the final pose.
    f = est(0.0, 0.2, Modality.FORCE, "f")
    assert assess(trace_of([v1, v2], f)).trusted


def test_both_modalities_disagreeing_with_each_other_and_the_final_pose() -> None:
    v, f = est(3.0, 0.0, Modality.VISION, "v"), est(-3.0, 0.0, Modality.FORCE, "f")
    coarse = PoseEstimate((0.1, 0.2, Z, 0.0), Modality.SYMBOLIC)  # Insert at the coarse pose
    a = assess(trace_of([v, f], coarse))
    assert not a.trusted and len(a.reasons) == 1
    assert "both modalities disagree" in a.reasons[0]
    assert a.cross_min_m == pytest.approx(6e-3)
    assert a.final_to_vision_m == pytest.approx((3e-3,)) and a.final_to_force_m == pytest.approx(
        (3e-3,)
    )
    # If the final pose agrees with one of them, it is corroborated: trusted.
    near_f = PoseEstimate((0.1 - 2.9e-3, 0.2, Z, 0.0), Modality.SYMBOLIC)
    assert assess(trace_of([v, f], near_f)).trusted


def test_no_verified_pose_is_not_trusted_and_estimates_are_listed_once() -> None:
    v = est(1.0, 0.0, Modality.VISION, "v")
    t = trace_of([v], None)
    a = assess(t)
    assert not a.trusted and "no verified pose" in a.reasons[0]
    # The Insert step records the same estimate: only the Mate's output counts.
    assert [e.input_ref for _, e in mate_estimates(t)] == ["v"]


def test_trust_config_is_checked() -> None:
    with pytest.raises(ValueError, match="spread_tol_m"):
        TrustConfig(spread_tol_m=0.0)
    with pytest.raises(ValueError, match="disagree_tol_m"):
        TrustConfig(disagree_tol_m=float("inf"))


def test_a_false_success_is_caught_by_the_layout_height_and_the_engagement_depth(
    tmp_path,
) -> None:
    from dataclasses import replace

    from nesytamp.perception.store import SensorStore

    from . import geo_cases

    with SensorStore(tmp_path / "s.sqlite") as store:
        # The real thing: the socket ended 4 mm below the head top.
        trace, _ = geo_cases.worked_case(DOMAIN, store)
        a = assess(trace, store=store)
        assert a.trusted and a.engaged_depth_m == pytest.approx(0.004)
        assert a.final_height_error_m == pytest.approx(0.0)
        # ``socketed`` said yes, but the Insert ended in the air above the head.
        high = (0.1000, 0.2000, geo_cases.HEAD_Z + 0.005, 0.2)
        trace, _ = geo_cases.worked_case(DOMAIN, store, engaged_tcp=high, task_id="air")
        a = assess(trace, store=store)
        assert not a.trusted and "never verifiably reached the head" in a.reasons[0]
        assert a.engaged_depth_m == pytest.approx(-0.005)
        assert assess(trace).trusted  # without the store the record cannot be read
        assert assess(trace, TrustConfig(engage_depth_m=None), store).trusted
        # A final pose 7 mm above the layout's head top: implausible (beyond the 2 mm height
        # tolerance plus the 4.5 mm the layout itself may be off).
        trace, _ = geo_cases.worked_case(DOMAIN, store, task_id="z")
        lifted = replace(trace.final_pose, pose=(*trace.final_pose.pose[:2], 0.057, 0.1))
        a = assess(replace(trace, final_pose=lifted))
        assert not a.trusted and "final pose implausible" in a.reasons[0]
        assert a.final_height_error_m == pytest.approx(0.007)
        assert assess(replace(trace, final_pose=lifted), TrustConfig(height_tol_m=None)).trusted


def test_mate_estimates_lists_every_look_of_a_refined_mate_and_its_last_on_request() -> None:
    from dataclasses import replace

    trace = worked_case(DOMAIN)
    k = next(i for i, s in enumerate(trace.steps) if s.primitive == "Mate_vision")
    last = trace.steps[k].outcome.pose_estimate
    look0 = PoseEstimate((0.11, 0.21, 0.05, 0.1), Modality.VISION, "vision_pose@0", "rgbd/look0")
    outcome = replace(trace.steps[k].outcome, estimates=(look0, last))
    steps = list(trace.steps)
    steps[k] = replace(steps[k], outcome=outcome)
    refined = replace(trace, steps=tuple(steps))
    every = [e for _, e in mate_estimates(refined)]
    assert every[:2] == [look0, last] and len(every) == len(mate_estimates(trace)) + 1
    assert [e for _, e in mate_estimates(refined, intermediate=False)] == [
        e for _, e in mate_estimates(trace)
    ]
