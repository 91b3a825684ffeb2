"""Labels from failed tasks by force consensus (``learning.rules.provisional``), alone and inside
the improved rule set."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from nesytamp.domain import load_domain
from nesytamp.learning.backward import BackwardFlow, Verdict
from nesytamp.learning.rules.provisional import (
    PROVISIONAL_POSE_RULE,
    PROVISIONAL_PREDICATE_RULE,
    ProvisionalConfig,
    provisional_axis,
)
from nesytamp.perception.store import SensorStore
from nesytamp.trace import TaskStatus
from nesytamp.values import Modality, PoseEstimate

from . import geo_cases
from .geo_cases import HEAD_Z, TOL, hover
from .traces import TraceBuilder, pv

DOMAIN = load_domain()


@pytest.fixture
def store(tmp_path: Path):
    s = SensorStore(tmp_path / "s.sqlite")
    yield s
    s.close()


def deadlock(store, force_xy=((0.1001, 0.2000), (0.0999, 0.2002))):
    """A displaced camera: above_screw reads false at every hover, Insert never runs, the task
    fails at n_th. Mate_force keeps re-estimating the screw at ``force_xy``."""
    b = TraceBuilder(DOMAIN, "dead")
    refs = []
    for k, (fx, fy) in enumerate(force_xy):
        vision = PoseEstimate((0.1030, 0.2010, HEAD_Z, 0.1), Modality.VISION, "v@0", f"vis/{k}")
        force = PoseEstimate((fx, fy, HEAD_Z, 0.1), Modality.FORCE, "f@0", f"ft/{k}")
        for est, mate in ((vision, "Mate_vision"), (force, "Mate_force")):
            b.plan(mate, "Insert", "Disassemble")
            b.step(mate, {}, pose=est)
            ref = geo_cases.rgbd(store, hover(est.pose))
            refs.append(ref)
            pre = {
                "above_screw": pv("above_screw", 0.02, ref),
                "target_aim": pv("target_aim", 0.4, ref),
            }
            b.step("Insert", pre, pose=est, precondition_failed=("above_screw",))
    return replace(b.build(TaskStatus.FAILED, None), replans=10), refs


def test_consensus_axis_needs_agreeing_force_estimates(store) -> None:
    trace, _ = deadlock(store)
    axis, figures = provisional_axis(trace, ProvisionalConfig())
    assert axis is not None and axis.source == "force_consensus"
    assert (axis.x, axis.y) == pytest.approx((0.1000, 0.2001))
    assert figures["force_spread_mm"] == pytest.approx(0.2828, abs=1e-3)
    spread, _ = deadlock(store, ((0.1000, 0.2000), (0.1008, 0.2000)))
    assert provisional_axis(spread, ProvisionalConfig())[0] is None  # 0.8 mm apart
    assert provisional_axis(spread, ProvisionalConfig(spread_tol_m=0.001))[0] is not None
    with pytest.raises(ValueError, match="min_estimates"):
        ProvisionalConfig(min_estimates=1)


def test_an_outlier_probe_is_outvoted_but_two_camps_are_no_consensus(store) -> None:
    # A first probe made at a wrong height lands 3 mm off; the next two agree.
    trace, _ = deadlock(store, ((0.1030, 0.2000), (0.1001, 0.2000), (0.0999, 0.2002)))
    axis, figures = provisional_axis(trace, ProvisionalConfig())
    assert axis is not None and figures["consensus"] == 2
    assert (axis.x, axis.y) == pytest.approx((0.1000, 0.2001))
    camps = ((0.1000, 0.2000), (0.1001, 0.2000), (0.1030, 0.2000), (0.1031, 0.2000))
    trace, _ = deadlock(store, camps)
    axis, figures = provisional_axis(trace, ProvisionalConfig())
    assert axis is None and figures == {"n_force": 4, "consensus": 2, "force_spread_mm": 0.1}


def test_improved_labels_a_deadlocked_failed_task(store) -> None:
    trace, refs = deadlock(store)
    assert BackwardFlow(DOMAIN, "paper").process(trace).samples == ()  # the paper: nothing
    f = BackwardFlow(DOMAIN, "improved", capture_tolerance_m=TOL, store=store)
    c = f.process(trace)
    preds = {(s.model, s.input_ref): s.label for s in c.samples
             if s.source_rule == PROVISIONAL_PREDICATE_RULE}  # fmt: skip
    # Hovering 30 mm over the force estimates: above_screw was true (the classifier said no).
    for ref in refs[1::2]:
        assert preds[("above_screw", ref)] == (1.0,)
    # Over the biased vision estimates (3.2 mm off): above_screw true, target_aim false (> 2 mm).
    for ref in refs[0::2]:
        assert preds[("above_screw", ref)] == (1.0,) and preds[("target_aim", ref)] == (0.0,)
    # target_aim over the force estimates (~0.1 mm off) is not provable with 1 mm uncertainty.
    assert all(("target_aim", r) not in preds for r in refs[1::2])
    poses = [s for s in c.samples if s.source_rule == PROVISIONAL_POSE_RULE]
    assert [s.input_ref for s in poses] == ["vis/0", "vis/1"]
    assert poses[0].label == pytest.approx((0.1000, 0.2001, HEAD_Z, 0.1))
    # The geometric truths are hard evidence for the blame model.
    m = f.rule_set.model
    assert m.reliability["above_screw"][m.bin_of(0.98)] == [4.0, 0.0]


def test_inconsistent_force_withholds_and_success_is_not_provisional(store) -> None:
    trace, _ = deadlock(store, ((0.1000, 0.2000), (0.1020, 0.2000)))
    f = BackwardFlow(DOMAIN, "improved", capture_tolerance_m=TOL, store=store)
    c = f.process(trace)
    assert c.samples == ()
    prov = [d for d in c.decisions if d.rule.startswith("geometric.provisional")]
    assert prov and all(d.verdict is Verdict.WITHHELD for d in prov)
    assert "no force consensus" in prov[0].reason
    ok, _ = geo_cases.worked_case(DOMAIN, store)
    c = f.process(ok)
    assert not [s for s in c.samples if s.source_rule.startswith("geometric.provisional")]
    off = BackwardFlow(DOMAIN, "improved", capture_tolerance_m=TOL, store=store, provisional=False)
    assert off.process(deadlock(store)[0]).samples == ()


def test_nothing_sensed_before_a_turn_of_the_screw_is_labelled_by_what_came_after(store) -> None:
    """A Disassemble whose effect was not confirmed may still have loosened the screw 6 mm up
    its thread: a force consensus found after it (head 6 mm higher) must not label the vision
    pose sensed before it (the twin's improved-mode run had 3 such labels, 6 mm off in z)."""
    from nesytamp.learning.evidence import since_last_turn, turned_after

    b = TraceBuilder(DOMAIN, "moved")
    before = PoseEstimate((0.1001, 0.2000, HEAD_Z, 0.1), Modality.VISION, "v@0", "vis/0")
    b.plan("Mate_vision", "Insert", "Disassemble")
    b.step("Mate_vision", {}, pose=before)
    b.step("Insert", {}, pose=before, effect={"socketed": pv("socketed", 0.9, "ins/0")})
    b.step("Disassemble", {}, effect={"disassembled": pv("disassembled", 0.2, "uns/0")})
    risen = HEAD_Z + 0.006
    for k in range(2):  # two force estimates after the turn agree: a consensus, 6 mm higher
        force = PoseEstimate((0.1000, 0.2001, risen, 0.1), Modality.FORCE, "f@0", f"ft/{k}")
        b.plan("Mate_force", "Insert", "Disassemble")
        b.step("Mate_force", {}, pose=force)
        ref = geo_cases.rgbd(store, hover(force.pose))
        pre = {
            "above_screw": pv("above_screw", 0.02, ref),
            "target_aim": pv("target_aim", 0.4, ref),
        }
        b.step("Insert", pre, pose=force, precondition_failed=("above_screw",))
    trace = replace(b.build(TaskStatus.FAILED, None), replans=10)
    assert turned_after(trace, 0) == 2 and turned_after(trace, 2) is None
    assert turned_after(trace, 0, until=2) is None
    assert [s.index for s in since_last_turn(trace).steps] == [3, 4, 5, 6]
    c = BackwardFlow(DOMAIN, "improved", capture_tolerance_m=TOL, store=store).process(trace)
    poses = [s for s in c.samples if s.source_rule == PROVISIONAL_POSE_RULE]
    assert poses == []  # vis/0 was sensed before the turn; nothing after it is a vision pose
    preds = [s for s in c.samples if s.source_rule == PROVISIONAL_PREDICATE_RULE]
    assert preds and all(s.input_ref != "vis/0" for s in preds)
    # Without the turn the same consensus labels vis/0 with the risen head: the error fixed.
    steps = tuple(s for s in trace.steps if s.primitive != "Disassemble")
    unturned = replace(trace, steps=tuple(replace(s, index=i) for i, s in enumerate(steps)))
    c = BackwardFlow(DOMAIN, "improved", capture_tolerance_m=TOL, store=store).process(unturned)
    (pose,) = [s for s in c.samples if s.source_rule == PROVISIONAL_POSE_RULE]
    assert pose.input_ref == "vis/0" and pose.label[2] == pytest.approx(risen)
