"""The backward learning flow on hand-made traces (paper mode and the rule-set registry)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import pytest

from nesytamp.domain import load_domain
from nesytamp.errors import UnknownNameError
from nesytamp.execution.primitive import OutcomeStatus
from nesytamp.learning.backward import (
    RULE_SETS,
    BackwardFlow,
    Corrections,
    RuleDecision,
    Verdict,
    register_rule_set,
)
from nesytamp.learning.rules.paper import CROSS_MODAL, FLIP_LOWEST
from nesytamp.learning.samples import Sample
from nesytamp.trace import TaskStatus
from nesytamp.values import Modality, PoseEstimate

from .traces import COARSE_POSE, FORCE_POSE, VISION_POSE, TraceBuilder, pv, sym, worked_case

DOMAIN = load_domain()


def flow() -> BackwardFlow:
    return BackwardFlow(DOMAIN, rules="paper")


def test_worked_case_target_aim_lowest() -> None:
    c = flow().process(worked_case(DOMAIN, target_aim_p=0.62, above_screw_p=0.81))
    assert [(s.model, s.source_rule) for s in c.samples] == [
        ("vision_pose", CROSS_MODAL),
        ("target_aim", FLIP_LOWEST),
    ]
    pose, flip = c.samples
    assert pose.input_ref == VISION_POSE.input_ref
    assert pose.label == FORCE_POSE.pose
    assert pose.model_version == "vision_pose@0"
    assert pose.task_id == "t0"
    assert flip.input_ref == "rgbd/2"  # the value Insert was judged on, not Mate_vision's
    assert flip.label == (0.0,)  # predicted true (p=0.62) → flipped to false
    assert flip.model_version == "target_aim@0"
    assert [d.verdict for d in c.decisions] == [Verdict.LABELLED, Verdict.LABELLED]
    assert c.decisions[1].step_index == 2
    assert c.decisions[1].details["confidences"] == {"target_aim": 0.62, "above_screw": 0.81}


def test_worked_case_above_screw_lowest() -> None:
    c = flow().process(worked_case(DOMAIN, target_aim_p=0.93, above_screw_p=0.58))
    flips = [s for s in c.samples if s.source_rule == FLIP_LOWEST]
    assert [(s.model, s.label) for s in flips] == [("above_screw", (0.0,))]


def test_confidence_is_max_p0_p1_not_p_true() -> None:
    # p_true = 0.1 means a confident "false" (c = 0.9): p_true = 0.55 (c = 0.55) is less sure.
    b = TraceBuilder(DOMAIN).plan("Insert", "Disassemble")
    b.step(
        "Insert",
        {"target_aim": pv("target_aim", 0.55, "r/a"), "above_screw": pv("above_screw", 0.1, "r/b")},
        effect={"socketed": pv("socketed", 0.2, "f/0")},
    )
    b.plan("Mate_force", "Insert", "Disassemble")
    b.step("Mate_force", {}, pose=FORCE_POSE)
    trace = b.build(TaskStatus.SUCCESS, FORCE_POSE)
    (flip,) = [s for s in flow().process(trace).samples if s.source_rule == FLIP_LOWEST]
    assert (flip.model, flip.input_ref, flip.label) == ("target_aim", "r/a", (0.0,))


def precondition_failure_then_failed_insert() -> TraceBuilder:
    """Insert refused (above_screw perceived false), then a force-aligned Insert that fails."""
    b = TraceBuilder(DOMAIN).plan("Move", "Mate_vision", "Insert", "Disassemble")
    b.step("Move", {"have_coarse_pose": sym("have_coarse_pose", True)}, pose=COARSE_POSE)
    b.step("Mate_vision", {"target_aim": pv("target_aim", 0.1, "r/0")}, pose=VISION_POSE)
    b.step(
        "Insert",
        {"target_aim": pv("target_aim", 0.9, "r/1"), "above_screw": pv("above_screw", 0.4, "r/1")},
        precondition_failed=("above_screw",),
    )
    b.plan("Mate_force", "Insert", "Disassemble")
    b.step("Mate_force", {}, pose=FORCE_POSE)
    return b


def test_a_refused_step_is_not_a_failed_action() -> None:
    # The paper backtracks from an action that failed to achieve its effects: the refused
    # Insert never ran, so the flip goes to the later Insert whose effect failed.
    b = precondition_failure_then_failed_insert()
    b.step(
        "Insert",
        {"target_aim": pv("target_aim", 0.7, "r/4"), "above_screw": pv("above_screw", 0.95, "r/4")},
        pose=FORCE_POSE,
        effect={"socketed": pv("socketed", 0.1, "f/4")},
    )
    b.plan("Mate_force", "Insert", "Disassemble")
    b.step("Mate_force", {}, pose=FORCE_POSE)
    b.step("Insert", {}, pose=FORCE_POSE, effect={"socketed": pv("socketed", 0.9, "f/6")})
    c = flow().process(b.build(TaskStatus.SUCCESS, FORCE_POSE))
    flip = c.samples[-1]
    assert (flip.model, flip.input_ref, flip.label) == ("target_aim", "r/4", (0.0,))
    assert c.decisions[1].step_index == 4


def test_only_refused_steps_give_no_flip() -> None:
    b = precondition_failure_then_failed_insert()
    b.step("Insert", {}, pose=FORCE_POSE, effect={"socketed": pv("socketed", 0.9, "f/5")})
    c = flow().process(b.build(TaskStatus.SUCCESS, FORCE_POSE))
    assert [s.source_rule for s in c.samples] == [CROSS_MODAL]
    assert c.decisions[1].verdict is Verdict.NOT_APPLICABLE
    assert "no executed action failed" in c.decisions[1].reason


def two_failures(
    first_p: tuple[float, float], second_p: tuple[float, float]
) -> tuple[TraceBuilder, PoseEstimate]:
    """Vision → Insert fails, force → Insert fails, vision → success (n = 2)."""
    vision2 = PoseEstimate((0.1001, 0.2002, 0.05, 0.2), Modality.VISION, "vision_pose@0", "rgbd/9")
    force = PoseEstimate((0.1041, 0.1982, 0.05, 0.2), Modality.FORCE, "force_pose@0", "ft/mate/3")
    b = TraceBuilder(DOMAIN).plan("Move", "Mate_vision", "Insert", "Disassemble")
    b.step("Move", {}, pose=COARSE_POSE)
    b.step("Mate_vision", {}, pose=VISION_POSE)
    b.step(
        "Insert",
        {
            "target_aim": pv("target_aim", first_p[0], "rgbd/2"),
            "above_screw": pv("above_screw", first_p[1], "rgbd/2"),
        },
        pose=VISION_POSE,
        effect={"socketed": pv("socketed", 0.2, "ft/2")},
    )
    b.plan("Mate_force", "Insert", "Disassemble")
    b.step("Mate_force", {}, pose=force)
    b.step(
        "Insert",
        {
            "target_aim": pv("target_aim", second_p[0], "rgbd/4"),
            "above_screw": pv("above_screw", second_p[1], "rgbd/4"),
        },
        pose=force,
        effect={"socketed": pv("socketed", 0.3, "ft/4")},
    )
    b.plan("Mate_vision", "Insert", "Disassemble")
    b.step("Mate_vision", {}, pose=vision2)
    b.step("Insert", {}, pose=vision2, effect={"socketed": pv("socketed", 0.9, "ft/6")})
    b.step("Disassemble", {}, effect={"disassembled": pv("disassembled", 0.9, "ft/7")})
    return b, vision2


def test_stop_after_one_and_first_failed_step_chosen() -> None:
    # The second failure has the globally least confident value (0.51): it must not be used.
    b, final = two_failures(first_p=(0.7, 0.9), second_p=(0.51, 0.99))
    c = flow().process(b.build(TaskStatus.SUCCESS, final))
    flips = [s for s in c.samples if s.source_rule == FLIP_LOWEST]
    assert len(flips) == 1
    assert (flips[0].model, flips[0].input_ref) == ("target_aim", "rgbd/2")
    assert c.decisions[1].step_index == 2


def test_cross_modal_labels_only_the_other_modality() -> None:
    # Final pose is vision (third alignment): the force estimate is corrected, the first
    # vision estimate (same modality as the ground truth) is not.
    b, final = two_failures(first_p=(0.7, 0.9), second_p=(0.6, 0.99))
    c = flow().process(b.build(TaskStatus.SUCCESS, final))
    poses = [s for s in c.samples if s.source_rule == CROSS_MODAL]
    assert [(s.model, s.input_ref) for s in poses] == [("force_pose", "ft/mate/3")]
    assert poses[0].label == final.pose
    assert poses[0].model_version == "force_pose@0"


def test_every_earlier_estimate_of_the_other_modality_is_labelled_once() -> None:
    v2 = PoseEstimate((0.1041, 0.1982, 0.05, 0.2), Modality.VISION, "vision_pose@0", "rgbd/7")
    b = TraceBuilder(DOMAIN).plan("Mate_vision", "Insert")
    b.step("Mate_vision", {}, pose=VISION_POSE)
    b.step("Insert", {}, pose=VISION_POSE, status=OutcomeStatus.FAILED)  # could not complete
    b.plan("Mate_vision", "Insert")
    b.step("Mate_vision", {}, pose=v2)
    b.step("Insert", {}, pose=v2, effect={"socketed": pv("socketed", 0.2, "f/3")})
    b.plan("Mate_force", "Insert")
    b.step("Mate_force", {}, pose=FORCE_POSE)
    b.step("Insert", {}, pose=FORCE_POSE, effect={"socketed": pv("socketed", 0.9, "f/5")})
    c = flow().process(b.build(TaskStatus.SUCCESS, FORCE_POSE))
    poses = [s for s in c.samples if s.source_rule == CROSS_MODAL]
    # Insert steps record the same estimates: only the Mate_vision outputs are labelled.
    assert [s.input_ref for s in poses] == ["rgbd/1", "rgbd/7"]
    # The primitive that could not complete (step 1) is the first failed step; Insert's
    # preconditions were not recorded there, so there is nothing perceived to flip.
    assert c.decisions[1].verdict is Verdict.NOT_APPLICABLE
    assert c.decisions[1].step_index == 1
    assert c.decisions[1].details["not_perceived"] == ["above_screw", "target_aim"]


def test_non_neural_preconditions_are_never_flipped_and_traceback_stops() -> None:
    # First failed action: a Move that could not complete, whose preconditions are all
    # non-neural → no flip, even though a later failed action has neural preconditions (the
    # paper stops at the first failed action).
    b = TraceBuilder(DOMAIN).plan("Move", "Mate_vision", "Insert")
    b.step(
        "Move",
        {"have_coarse_pose": sym("have_coarse_pose", True)},
        status=OutcomeStatus.FAILED,
    )
    b.plan("Mate_vision", "Insert")
    b.step("Mate_vision", {}, pose=VISION_POSE)
    b.step(
        "Insert",
        {"target_aim": pv("target_aim", 0.6, "r/2"), "above_screw": pv("above_screw", 0.7, "r/2")},
        pose=VISION_POSE,
        effect={"socketed": pv("socketed", 0.1, "f/2")},
    )
    b.plan("Mate_force", "Insert")
    b.step("Mate_force", {}, pose=FORCE_POSE)
    b.step("Insert", {}, pose=FORCE_POSE, effect={"socketed": pv("socketed", 0.9, "f/4")})
    c = flow().process(b.build(TaskStatus.SUCCESS, FORCE_POSE))
    assert [s.source_rule for s in c.samples] == [CROSS_MODAL]
    assert c.decisions[1].verdict is Verdict.NOT_APPLICABLE
    assert "Move" in c.decisions[1].reason


def test_unperceived_neural_precondition_is_not_a_candidate_and_ties_go_first() -> None:
    b = TraceBuilder(DOMAIN).plan("Disassemble")
    b.step(
        "Disassemble",
        {
            "socketed": pv("socketed", 0.5, None),  # no stored input: cannot be relabelled
            "disassembled": pv("disassembled", 0.3, "f/1"),
        },
        effect={"disassembled": pv("disassembled", 0.2, "f/1b")},
    )
    b.plan("Mate_force", "Insert", "Disassemble")
    b.step("Mate_force", {}, pose=FORCE_POSE)
    c = flow().process(b.build(TaskStatus.SUCCESS, FORCE_POSE))
    (flip,) = c.samples
    assert (flip.model, flip.label) == ("disassembled", (1.0,))
    assert c.decisions[1].details["not_perceived"] == ["socketed"]

    tie = TraceBuilder(DOMAIN).plan("Insert")
    tie.step(
        "Insert",
        {"above_screw": pv("above_screw", 0.7, "r/a"), "target_aim": pv("target_aim", 0.3, "r/t")},
        effect={"socketed": pv("socketed", 0.1, "f/1")},
    )
    tie.plan("Mate_force", "Insert")
    tie.step("Mate_force", {}, pose=FORCE_POSE)
    (flip,) = flow().process(tie.build(TaskStatus.SUCCESS, FORCE_POSE)).samples
    assert flip.model == "above_screw"  # c = 0.7 both: the first recorded wins


@pytest.mark.parametrize(
    ("status", "replans", "reason"),
    [
        (TaskStatus.FAILED, 10, "failed"),
        (TaskStatus.FAULTED, 1, "faulted"),
        (TaskStatus.SUCCESS, 0, "without replans"),
    ],
)
def test_tasks_that_add_nothing(status: TaskStatus, replans: int, reason: str) -> None:
    base = worked_case(DOMAIN)
    trace = type(base)(
        task_id=base.task_id,
        screw_id=base.screw_id,
        steps=base.steps,
        status=status,
        replans=replans,
        plans=base.plans,
        final_pose=base.final_pose,
    )
    c = flow().process(trace)
    assert c.samples == ()
    assert [d.rule for d in c.decisions] == [CROSS_MODAL, FLIP_LOWEST]
    assert all(d.verdict is Verdict.NOT_APPLICABLE and reason in d.reason for d in c.decisions)


def test_same_trace_same_corrections() -> None:
    t = worked_case(DOMAIN)
    assert flow().process(t) == flow().process(t)


def test_unknown_rule_set_lists_known_ones() -> None:
    with pytest.raises(UnknownNameError, match=r"unknown rule set 'nope'.*'paper'"):
        BackwardFlow(DOMAIN, rules="nope")
    with pytest.raises(TypeError, match=r"unknown options \[.threshold.\]; it takes \[\]"):
        BackwardFlow(DOMAIN, rules="paper", threshold=0.9)


def test_registered_rule_set_slots_in_and_its_samples_are_checked() -> None:
    class Echo:
        """Labels the final pose's own input (a nonsense rule, to test the plumbing)."""

        name = "test.echo"

        def __init__(self, domain: object, model: str) -> None:
            self.model = model

        def process(self, trace):  # type: ignore[no-untyped-def]
            s = Sample(self.model, "x/1", trace.final_pose.pose, "test.echo", trace.task_id)
            d = RuleDecision("test.echo", Verdict.LABELLED, "echo", n_samples=1)
            w = RuleDecision("test.withheld", Verdict.WITHHELD, "too unsure")
            return Corrections(trace.task_id, self.name, (s,), (d, w))

    @dataclass(frozen=True)
    class EchoOptions:  # a rule set's typed configuration, registered beside its factory
        model: str
        OPTIONS: ClassVar[tuple[str, ...]] = ("model",)

        @classmethod
        def from_options(cls, options):  # type: ignore[no-untyped-def]
            return cls(**options)

    def echo(domain, o: EchoOptions) -> Echo:  # type: ignore[no-untyped-def]
        return Echo(domain, o.model)

    register_rule_set("test.echo", EchoOptions)(echo)
    try:
        with pytest.raises(ValueError, match="already registered"):
            register_rule_set("test.echo")(echo)
        c = BackwardFlow(DOMAIN, rules="test.echo", model="force_pose").process(worked_case(DOMAIN))
        assert [s.model for s in c.samples] == ["force_pose"]
        assert c.count(Verdict.WITHHELD) == 1
        with pytest.raises(ValueError, match="unknown model 'gripper'"):
            BackwardFlow(DOMAIN, rules="test.echo", model="gripper").process(worked_case(DOMAIN))
        with pytest.raises(ValueError, match=r"predicate label is \(0.0,\) or \(1.0,\)"):
            BackwardFlow(DOMAIN, rules="test.echo", model="socketed").process(worked_case(DOMAIN))
    finally:
        del RULE_SETS["test.echo"]


def test_only_estimates_a_mate_step_produced_are_labelled() -> None:
    stale = PoseEstimate((0.11, 0.21, 0.05, 0.0), Modality.VISION, "vision_pose@0", "rgbd/stale")
    b = TraceBuilder(DOMAIN).plan("Mate_vision", "Insert")
    b.step("Mate_vision", {}, pose=VISION_POSE)
    b.step("Insert", {}, pose=VISION_POSE, effect={"socketed": pv("socketed", 0.2, "f/1")})
    b.plan("Mate_vision", "Insert")
    # Not run (preconditions failed): it records the pose the tool was aligned to, not its own.
    b.step(
        "Mate_vision",
        {"target_aim": pv("target_aim", 0.7, "r/2")},
        pose=stale,
        precondition_failed=("target_aim",),
    )
    b.plan("Mate_force", "Insert")
    b.step("Mate_force", {}, pose=FORCE_POSE)
    b.step("Insert", {}, pose=FORCE_POSE, effect={"socketed": pv("socketed", 0.9, "f/4")})
    c = flow().process(b.build(TaskStatus.SUCCESS, FORCE_POSE))
    assert [s.input_ref for s in c.samples if s.source_rule == CROSS_MODAL] == ["rgbd/1"]
