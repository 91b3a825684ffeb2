"""Rule set "improved": geometry where it decides, probabilistic blame elsewhere, explained pose
corrections, abstention when the verified pose is not trusted."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import pytest

from nesytamp.domain import load_domain
from nesytamp.learning.backward import BackwardFlow, Verdict
from nesytamp.learning.rules.geometric import PREDICATE_RULE
from nesytamp.learning.rules.improved import POSE_RULE, TRUST_RULE
from nesytamp.learning.rules.probabilistic import BLAME_RULE
from nesytamp.perception.store import SensorStore

from . import geo_cases
from .geo_cases import TOL, worked_case

DOMAIN = load_domain()


@pytest.fixture
def store(tmp_path: Path):
    s = SensorStore(tmp_path / "sensors.sqlite")
    yield s
    s.close()


def flow(store, **kw) -> BackwardFlow:
    return BackwardFlow(DOMAIN, "improved", capture_tolerance_m=TOL, store=store, **kw)


def rules_of(c, rule):
    return [d for d in c.decisions if d.rule == rule]


def test_worked_case_geometry_then_blame_then_explained_pose(store) -> None:
    trace, refs = worked_case(DOMAIN, store, aim_p=0.9, above_p=0.55)
    c = flow(store).process(trace)
    (trust,) = rules_of(c, TRUST_RULE)
    assert trust.details["trusted"] is True
    got = {(s.source_rule, s.model, s.input_ref): s.label for s in c.samples}
    assert got == {
        (PREDICATE_RULE, "target_aim", refs["insert1_aim"]): (0.0,),
        (PREDICATE_RULE, "above_screw", refs["insert1_above"]): (1.0,),
        (POSE_RULE, "vision_pose", refs["vision"]): (0.1, 0.2, geo_cases.HEAD_Z, 0.1),
    }
    # Blame is asked only about what geometry left: the contradicting socketed observation.
    # Geometry showed target_aim was wrong, so the failure is explained: P(socketed wrong) = 0.
    (b,) = rules_of(c, BLAME_RULE)
    assert b.details["predicate"] == "socketed" and b.details["role"] == "effect"
    assert b.details["posterior"] == 0.0 and b.verdict is Verdict.WITHHELD
    (pose,) = rules_of(c, POSE_RULE)
    assert pose.verdict is Verdict.LABELLED and "explained by the offset" in pose.reason


def test_unexplained_failure_withholds_the_pose_and_asks_blame(store) -> None:
    # Vision 0.4 mm off (within tolerance) yet its Insert failed; geometry: both right.
    trace, _ = worked_case(DOMAIN, store, vision_xy=(0.1004, 0.2000))
    c = flow(store).process(trace)
    (pose,) = rules_of(c, POSE_RULE)
    assert pose.verdict is Verdict.WITHHELD and "not explained" in pose.reason
    assert pose.details["offset_mm"] == pytest.approx(0.4, abs=1e-3)
    assert not [s for s in c.samples if s.source_rule == POSE_RULE]
    # Known-right preconditions (π = 0): P(T) = f = 0.1; socketed (p 0.1, c 0.9) errs with
    # ε = 0.075. P(O) = 0.1·0.925 + 0.9·0.075 = 0.16; P(E|O) = 0.0675 / 0.16 = 0.421875.
    (b,) = rules_of(c, BLAME_RULE)
    assert b.details["posterior"] == pytest.approx(0.421875)
    assert b.details["own_failure_posterior"] == pytest.approx(0.0925 / 0.16)
    assert b.verdict is Verdict.WITHHELD


def test_geometric_truths_are_hard_evidence_for_the_model(store) -> None:
    trace, _ = worked_case(DOMAIN, store, aim_p=0.9, above_p=0.55)
    f = flow(store)
    f.process(trace)
    m = f.rule_set.model
    assert m.reliability["target_aim"][m.bin_of(0.9)] == [1.0, 0.0]  # wrong at the failure
    assert m.reliability["target_aim"][m.bin_of(0.95)] == [0.0, 1.0]  # right at the success
    assert m.reliability["above_screw"][m.bin_of(0.55)] == [0.0, 1.0]  # right, surely
    # target_aim explains the failure, so the Insert's own failure keeps its prior: P(F|O) = f.
    assert m.primitives["Insert"] == pytest.approx([0.1, 0.9 + 1.0])


def test_untrusted_verified_pose_abstains_but_the_model_still_learns(store) -> None:
    trace, _ = worked_case(DOMAIN, store)
    steps = list(trace.steps)
    odd = replace(trace.final_pose, pose=(0.1027, 0.2001, geo_cases.HEAD_Z, 0.1), input_ref="f2")
    steps.insert(3, replace(steps[3], outcome=replace(steps[3].outcome, pose_estimate=odd)))
    trace = replace(trace, steps=tuple(replace(s, index=i) for i, s in enumerate(steps)))
    f = flow(store)
    c = f.process(trace)
    assert c.samples == ()
    assert {d.verdict for d in c.decisions} == {Verdict.WITHHELD}
    (t,) = rules_of(c, TRUST_RULE)
    assert "force estimates inconsistent" in t.reason
    assert f.rule_set.model.traces_seen == 1
    # Without the trust check the same trace labels.
    assert flow(store, trust=False).process(trace).samples


def test_blame_labels_force_values_geometry_cannot_decide(store) -> None:
    # A failed Disassemble (disassembled observed false) after the engaged Insert: socketed
    # and disassembled are force values, outside geometry; with socketed known unreliable at
    # that confidence the posterior passes the threshold.
    trace, refs = worked_case(DOMAIN, store)
    dis = trace.steps[-1]
    from nesytamp.trace import EffectCheck

    from .traces import pv

    bad = replace(
        dis,
        effect_check=EffectCheck(
            {"disassembled": True}, {"disassembled": pv("disassembled", 0.2, "ft/dis/x")}, False
        ),
    )
    steps = (*trace.steps[:-1], bad, replace(dis, index=len(trace.steps)))
    trace = replace(trace, steps=steps, replans=2)
    f = flow(store)
    for _ in range(60):
        f.rule_set.model.observe("socketed", 0.97, 1.0)
    c = f.process(trace)
    labelled = {(s.model, s.input_ref) for s in c.samples if s.source_rule == BLAME_RULE}
    assert ("socketed", refs["engaged"]) in labelled
    assert all(d.details["predicate"] in ("socketed", "disassembled") for d in rules_of(
        c, BLAME_RULE))  # fmt: skip


def test_options_are_checked(store) -> None:
    with pytest.raises(TypeError, match="capture_tolerance_m"):
        BackwardFlow(DOMAIN, "improved")
    with pytest.raises(TypeError, match="unknown options"):
        flow(store, gate=True)
    assert flow(store, trust=False).rule_set.trust is None
    assert flow(store, trust={"spread_tol_m": 0.003}).rule_set.trust.spread_tol_m == 0.003


def test_same_traces_give_the_same_corrections(store) -> None:
    traces = [
        worked_case(DOMAIN, store, task_id="a")[0],
        worked_case(DOMAIN, store, vision_xy=(0.1004, 0.2000), task_id="b")[0],
        worked_case(DOMAIN, store, aim_p=0.6, above_p=0.9, task_id="c")[0],
    ]
    one, two = flow(store), flow(store)
    first = [one.process(t) for t in traces]
    assert [two.process(t) for t in traces] == first
    assert one.rule_set.model.to_dict() == two.rule_set.model.to_dict()


def test_an_estimate_sensed_before_an_unconfirmed_turn_of_the_screw_is_withheld(store) -> None:
    """A Disassemble after the first Insert whose effect was not confirmed may have moved the
    screw: the vision estimate sensed before it is not labelled by the later verified axis."""
    from nesytamp.execution.primitive import OutcomeStatus, PrimitiveOutcome
    from nesytamp.trace import EffectCheck, StepKind, StepRecord

    trace, refs = worked_case(DOMAIN, store)
    c = flow(store).process(trace)
    assert refs["vision"] in {s.input_ref for s in c.samples if s.source_rule == POSE_RULE}
    first_insert = trace.steps[2]
    check = EffectCheck(
        DOMAIN.verified_expectations("Disassemble"),
        {"disassembled": geo_cases.pv("disassembled", 0.2, "uns/0")},
        False,
    )
    turn = StepRecord(
        index=3,
        primitive="Disassemble",
        kind=StepKind.EXECUTED,
        state_before=first_insert.state_before,
        preconditions={},
        plan=first_insert.plan,
        plan_index=3,
        replans_before=0,
        outcome=PrimitiveOutcome(OutcomeStatus.DONE),
        effect_check=check,
    )
    steps = (*trace.steps[:3], turn, *trace.steps[3:])
    turned = replace(trace, steps=tuple(replace(s, index=i) for i, s in enumerate(steps)))
    c = flow(store).process(turned)
    assert refs["vision"] not in {s.input_ref for s in c.samples if s.source_rule == POSE_RULE}
    (withheld,) = [d for d in c.decisions if d.rule == POSE_RULE and d.verdict is Verdict.WITHHELD]
    assert "Disassemble #3 turned the screw" in withheld.reason


def _refined(trace, look0):
    """``trace`` with its Mate_vision made a refined one: ``look0`` first, then its estimate."""
    steps = list(trace.steps)
    (k,) = [i for i, s in enumerate(steps) if s.primitive == "Mate_vision"]
    last = steps[k].outcome.pose_estimate
    outcome = replace(
        steps[k].outcome, estimates=(look0, last), input_refs=("vis/look0", "vis/est")
    )
    steps[k] = replace(steps[k], outcome=outcome)
    return replace(trace, steps=tuple(steps))


def test_every_look_of_a_refined_mate_vision_is_labelled_with_the_verified_pose(store) -> None:
    from nesytamp.trace import trace_from_dict, trace_to_dict
    from nesytamp.values import Modality, PoseEstimate

    plain, refs = worked_case(DOMAIN, store)
    look0 = PoseEstimate((0.106, 0.204, geo_cases.HEAD_Z, 0.1), Modality.VISION, "v@0", "vis/look0")
    trace = _refined(plain, look0)
    assert trace_from_dict(trace_to_dict(trace)) == trace  # the looks survive the trace file
    c = flow(store).process(trace)
    poses = {s.input_ref: s.label for s in c.samples if s.source_rule == POSE_RULE}
    label = (0.1, 0.2, geo_cases.HEAD_Z, 0.1)
    assert poses == {"vis/look0": label, refs["vision"]: label}
    # The looks are steps of one measurement, not repeats: the trust check sees one estimate.
    (trust,) = rules_of(c, TRUST_RULE)
    assert trust.details["trusted"] is True
    assert list(flow(store).process(plain).samples) == [
        s for s in c.samples if s.input_ref != "vis/look0"
    ]
