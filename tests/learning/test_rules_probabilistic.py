"""Rule set "probabilistic": the Bayesian blame model against hand computations, thresholds,
evidence counting, persistence across tasks and as JSON."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import pytest

from nesytamp.domain import load_domain
from nesytamp.learning.backward import BackwardFlow, Verdict
from nesytamp.learning.rules.paper import CROSS_MODAL
from nesytamp.learning.rules.probabilistic import (
    BLAME_RULE,
    BlameConfig,
    BlameModel,
    BlameStateError,
    failure_posteriors,
)
from nesytamp.trace import TaskStatus

from .traces import FORCE_POSE, TraceBuilder, pv, sym, worked_case

DOMAIN = load_domain()


def flow(**kw) -> BackwardFlow:
    return BackwardFlow(DOMAIN, "probabilistic", **kw)


def blamed(c):
    return [d for d in c.decisions if d.rule == BLAME_RULE]


def test_failure_posteriors_match_a_hand_computation() -> None:
    # π = (0.2, 0.05), f = 0.1, ε = 0.1: P(T) = 1 - 0.9·0.8·0.95 = 0.316,
    # P(O) = 0.316·0.9 + 0.684·0.1 = 0.3528.
    p_o, post_w, post_e, post_f = failure_posteriors([0.2, 0.05], 0.1, 0.1)
    assert p_o == pytest.approx(0.3528)
    assert post_w == pytest.approx([0.18 / 0.3528, 0.045 / 0.3528])  # 0.5102, 0.1276
    assert post_e == pytest.approx(0.0684 / 0.3528)  # 0.1939: nothing failed, force misread
    assert post_f == pytest.approx(0.09 / 0.3528)  # 0.2551: Insert failed on its own
    # A failure seen without observation error (a motion that could not complete): ε = 0.
    p_o, post_w, post_e, _ = failure_posteriors([0.5], 0.0, 0.0)
    assert (p_o, post_w, post_e) == (0.5, [1.0], 0.0)  # the only possible cause


def test_priors_come_from_confidence_and_evidence() -> None:
    m = BlameModel(DOMAIN)
    # No evidence: the bin's mean error (bin [0.6, 0.7): 1 - 0.65).
    assert m.error_prior("target_aim", 0.62) == pytest.approx(0.35)
    assert m.error_prior("target_aim", 1.0) == pytest.approx(0.005)  # last bin [0.99, 1]
    for wrong in (1.0, 1.0, 1.0, 0.0):
        m.observe("target_aim", 0.65, wrong)
    assert m.error_prior("target_aim", 0.62) == pytest.approx((10 * 0.35 + 3) / 14)
    assert m.error_prior("target_aim", 0.75) == pytest.approx(0.25)  # other bins untouched
    assert m.error_prior("above_screw", 0.62) == pytest.approx(0.35)  # other predicates too
    assert m.own_failure("Insert") == pytest.approx(0.1)  # Beta(1, 9)
    for f in (1.0, 1.0, 0.0, 0.0, 0.0):
        m.observe_primitive("Insert", f)
    assert m.own_failure("Insert") == pytest.approx(3 / 15)


def test_worked_case_posteriors_and_withheld_labels() -> None:
    c = flow().process(worked_case(DOMAIN, target_aim_p=0.62, above_screw_p=0.81))
    # Hand computation: π_aim = 0.35 (c 0.62), π_above = 0.15 (c 0.81), f = 0.1, and the
    # socketed observation (p 0.1, c 0.9) errs with ε = 0.075:
    # P(O) = (1 - 0.9·0.65·0.85)·0.925 + 0.9·0.65·0.85·0.075 = 0.5023375.
    d = {x.details["predicate"]: x for x in blamed(c)}
    assert set(d) == {"target_aim", "above_screw", "socketed"}
    assert d["target_aim"].details["p_observed_failure"] == pytest.approx(0.5023375)
    assert d["target_aim"].details["posterior"] == pytest.approx(0.6444870, abs=1e-6)
    assert d["above_screw"].details["posterior"] == pytest.approx(0.2762087, abs=1e-6)
    assert d["socketed"].details["posterior"] == pytest.approx(0.0742404, abs=1e-6)
    assert d["socketed"].details["role"] == "effect"
    assert d["target_aim"].details["own_failure_posterior"] == pytest.approx(0.1841391, abs=1e-6)
    # None passes 0.9: all withheld, with the posterior in the details; no flip at all.
    assert all(x.verdict is Verdict.WITHHELD for x in blamed(c))
    assert c.count(Verdict.WITHHELD, BLAME_RULE) == 3
    assert [s.source_rule for s in c.samples] == [CROSS_MODAL]  # the paper's pose rule stays
    # A lower threshold labels the most probable culprit only.
    c = flow(threshold=0.6).process(worked_case(DOMAIN, target_aim_p=0.62, above_screw_p=0.81))
    (s,) = [s for s in c.samples if s.source_rule == BLAME_RULE]
    assert (s.model, s.input_ref, s.label) == ("target_aim", "rgbd/2", (0.0,))
    assert s.meta["posterior"] == pytest.approx(0.6444870, abs=1e-6)


def _insert_fails(task_id: str = "t1", aim_p: float = 0.92):
    """Insert (target_aim c 0.92, above_screw c 0.97) fails by force (socketed c 0.97), then
    force → success."""
    b = TraceBuilder(DOMAIN, task_id).plan("Insert", "Disassemble")
    b.step(
        "Insert",
        {
            "target_aim": pv("target_aim", aim_p, "r/aim"),
            "above_screw": pv("above_screw", 0.97, "r/above"),
        },
        effect={"socketed": pv("socketed", 0.03, "f/ins")},
    )
    b.plan("Mate_force", "Insert", "Disassemble")
    b.step("Mate_force", {"pattern": sym("pattern", True)}, pose=FORCE_POSE)
    b.step("Insert", {}, pose=FORCE_POSE, effect={"socketed": pv("socketed", 0.99, "f/ok")})
    return b.build(TaskStatus.SUCCESS, FORCE_POSE)


def test_a_posterior_above_the_threshold_is_labelled() -> None:
    rules = flow().rule_set
    for _ in range(50):  # target_aim has been wrong 50 times at this confidence
        rules.model.observe("target_aim", 0.92, 1.0)
    c = BackwardFlow(DOMAIN, "probabilistic").rule_set  # a fresh instance knows nothing of it
    assert c.model.error_prior("target_aim", 0.92) == pytest.approx(0.075)
    # π_aim = (0.75 + 50) / 60 = 0.84583, π_above = 0.03, f = 0.1, ε = 0.03 (hand computed).
    result = rules.process(_insert_fails())
    d = {x.details["predicate"]: x for x in blamed(result)}
    assert d["target_aim"].details["prior"] == pytest.approx(0.8458333, abs=1e-6)
    assert d["target_aim"].details["posterior"] == pytest.approx(0.9726974, abs=1e-6)
    assert d["above_screw"].details["posterior"] == pytest.approx(0.0344996, abs=1e-6)
    assert d["socketed"].details["posterior"] == pytest.approx(0.0047868, abs=1e-6)
    assert d["target_aim"].verdict is Verdict.LABELLED
    assert d["above_screw"].verdict is Verdict.WITHHELD
    (s,) = [s for s in result.samples if s.source_rule == BLAME_RULE]
    assert (s.model, s.input_ref, s.label) == ("target_aim", "r/aim", (0.0,))


def test_a_precondition_failure_posterior_is_the_prior() -> None:
    b = TraceBuilder(DOMAIN).plan("Insert", "Disassemble")
    b.step(
        "Insert",
        {"target_aim": pv("target_aim", 0.3, "r/a"), "above_screw": pv("above_screw", 0.85, "r/b")},
        precondition_failed=("target_aim",),
    )
    b.plan("Mate_force", "Insert")
    b.step("Mate_force", {}, pose=FORCE_POSE)
    b.step("Insert", {}, pose=FORCE_POSE, effect={"socketed": pv("socketed", 0.9, "f/1")})
    c = flow().process(b.build(TaskStatus.SUCCESS, FORCE_POSE))
    d = {x.details["predicate"]: x.details for x in blamed(c)}
    assert d["target_aim"]["posterior"] == d["target_aim"]["prior"] == pytest.approx(0.25)
    assert d["above_screw"]["posterior"] == pytest.approx(0.15)
    assert d["target_aim"]["p_observed_failure"] is None


def test_evidence_counts_after_one_trace() -> None:
    rules = flow().rule_set
    m = rules.model
    rules.process(worked_case(DOMAIN, target_aim_p=0.62, above_screw_p=0.81))
    post_f, post_aim, post_above, post_e = 0.1841391, 0.6444870, 0.2762087, 0.0742404
    # Insert: one failure (own share P(F|O)) and one confirmed success.
    assert m.primitives["Insert"] == pytest.approx([post_f, 1 - post_f + 1], abs=1e-6)
    assert m.primitives["Mate_force"] == [0.0, 1.0] and m.primitives["Disassemble"] == [0.0, 1.0]
    b = m.bin_of
    assert m.reliability["target_aim"][b(0.62)] == pytest.approx([post_aim, 1 - post_aim], abs=1e-6)
    assert m.reliability["above_screw"][b(0.81)] == pytest.approx(
        [post_above, 1 - post_above], abs=1e-6
    )
    # The confirmed Insert's preconditions (c 0.9 and 0.95) were right.
    assert m.reliability["target_aim"][b(0.9)] == [0.0, 1.0]
    assert m.reliability["above_screw"][b(0.95)] == [0.0, 1.0]
    # socketed: the contradicting observation (c 0.9) by P(E|O); the confirmed one (c 0.97,
    # after the last failure, reused as Disassemble's precondition) counted once, right.
    assert m.reliability["socketed"][b(0.9)] == pytest.approx([post_e, 1 - post_e], abs=1e-6)
    assert m.reliability["socketed"][b(0.97)] == [0.0, 1.0]
    assert m.reliability["disassembled"][b(0.99)] == [0.0, 1.0]
    # Mate_force's and Mate_vision's perceived preconditions: no verified effect, no evidence.
    assert m.reliability["target_aim"][b(0.92)] == [0.0, 1.0]  # = the c 0.9 bin above
    assert m.traces_seen == 1


def test_state_persists_across_tasks_and_faults_teach_nothing() -> None:
    rules = flow().rule_set
    first = {x.details["predicate"]: x.details["posterior"] for x in blamed(rules.process(
        worked_case(DOMAIN, task_id="a")))}  # fmt: skip
    second = {x.details["predicate"]: x.details["posterior"] for x in blamed(rules.process(
        worked_case(DOMAIN, task_id="b")))}  # fmt: skip
    assert first["target_aim"] != pytest.approx(second["target_aim"])
    assert rules.model.traces_seen == 2
    before = json.dumps(rules.model.to_dict(), sort_keys=True)
    faulted = replace(worked_case(DOMAIN, task_id="c"), status=TaskStatus.FAULTED)
    c = rules.process(faulted)
    assert c.samples == () and json.dumps(rules.model.to_dict(), sort_keys=True) == before


def test_failed_tasks_update_the_model_but_label_only_when_asked() -> None:
    failed = replace(_insert_fails(), status=TaskStatus.FAILED, replans=10, final_pose=None)
    rules = flow(threshold=0.5).rule_set
    for _ in range(50):
        rules.model.observe("target_aim", 0.92, 1.0)
    c = rules.process(failed)
    assert c.samples == () and blamed(c)[0].verdict is Verdict.NOT_APPLICABLE
    assert rules.model.traces_seen == 1 and rules.model.primitives["Insert"][0] > 0
    c = flow(threshold=0.5, label_failed_tasks=True).rule_set
    for _ in range(50):
        c.model.observe("target_aim", 0.92, 1.0)
    labels = [s.model for s in c.process(failed).samples]
    assert labels == ["target_aim"]


def test_state_saves_and_loads_as_json(tmp_path: Path) -> None:
    rules = flow().rule_set
    for i in range(3):
        rules.process(worked_case(DOMAIN, task_id=f"t{i}"))
    path = tmp_path / "blame.json"
    rules.model.save(path)
    doc = json.loads(path.read_text())
    assert doc["format"] == "nesytamp.blame/1" and doc["traces_seen"] == 3
    assert doc["primitives"]["Insert"]["rate"] == pytest.approx(rules.model.own_failure("Insert"))
    loaded = BlameModel.load(DOMAIN, path)
    assert loaded.to_dict() == rules.model.to_dict()
    resumed = flow(state=str(path)).rule_set
    trace = worked_case(DOMAIN, task_id="next")
    assert [d.details for d in blamed(resumed.process(trace))] == [
        d.details for d in blamed(rules.process(trace))
    ]
    with pytest.raises(BlameStateError, match="differ"):
        flow(state=str(path), prior_strength=3.0)
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"format": "nesytamp.blame/1", "priors": {}}))
    with pytest.raises(BlameStateError, match="malformed"):
        BlameModel.load(DOMAIN, bad)
    with pytest.raises(FileNotFoundError):
        flow(state=str(tmp_path / "none.json"))


def test_options_are_checked() -> None:
    with pytest.raises(ValueError, match="threshold"):
        BlameConfig(threshold=1.0)
    with pytest.raises(ValueError, match="bins"):
        BlameConfig(bins=(0.5, 0.9, 0.8, 1.0))
    with pytest.raises(ValueError, match="primitive_prior"):
        BlameConfig(primitive_prior=(0.0, 9.0))
    with pytest.raises(TypeError, match="unknown options"):
        flow(thresh=0.5)
