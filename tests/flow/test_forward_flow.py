"""The forward working flow with scripted robot and perception (control logic only)."""

from __future__ import annotations

import pytest

from nesytamp.domain import load_domain
from nesytamp.execution.primitive import OutcomeStatus
from nesytamp.forward_flow import FlowConfig, FlowError, ForwardFlow, initial_state
from nesytamp.planning.planner import UPPlanner
from nesytamp.trace import StepKind, TaskStatus
from nesytamp.values import Modality

from .scripted import ScriptedPerception, context, primitives

MOVE_VISION = ("Move", "Mate_vision", "Insert", "Disassemble")
FORCE_PATH = ("Mate_force", "Insert", "Disassemble")
VISION_PATH = ("Mate_vision", "Insert", "Disassemble")


@pytest.fixture(scope="module")
def domain():
    return load_domain()


@pytest.fixture(scope="module")
def planner(domain):
    return UPPlanner(domain)


def run(domain, planner, perception, n_th=10, **status):
    prims = primitives(**status)
    flow = ForwardFlow(domain, planner, prims, FlowConfig(n_th=n_th))
    ctx = context(perception)
    return flow.run(ctx), prims, ctx


def socketed_after(first_success: int):
    """Force says socketed only from the ``first_success``-th Insert on (0-based)."""
    return lambda k, ctx: 0.9 if k >= first_success else 0.2


def test_clean_task_runs_the_paper_plan_without_replans(domain, planner):
    trace, _, _ = run(domain, planner, ScriptedPerception())
    assert trace.status is TaskStatus.SUCCESS
    assert trace.replans == 0
    assert trace.plans == (MOVE_VISION,)
    assert [s.primitive for s in trace.steps] == list(MOVE_VISION)
    assert all(s.kind is StepKind.EXECUTED for s in trace.steps)


def test_paper_worked_case_end_to_end(domain, planner):
    """Vision-aimed Insert fails, force says not socketed, S0' is the paper's, Mate_force wins."""
    perception = ScriptedPerception({"socketed": socketed_after(1)})
    trace, _, ctx = run(domain, planner, perception)
    assert trace.status is TaskStatus.SUCCESS
    assert trace.replans == 1
    assert trace.plans == (MOVE_VISION, FORCE_PATH)
    failed = trace.first_failed_step()
    assert failed.primitive == "Insert" and failed.kind is StepKind.EXECUTED
    assert failed.effect_check.mismatched == ("socketed",)
    assert failed.effect_check.observed["socketed"].modality is Modality.FORCE
    # Insert's neural preconditions were perceived (with confidences and sensor refs).
    assert set(failed.preconditions) == {"target_aim", "above_screw"}
    assert all(v.input_ref for v in failed.preconditions.values())
    # The step after the mismatch starts from the paper's S0'.
    s0p = trace.steps[failed.index + 1].state_before
    assert s0p.key() == {"have_coarse_pose", "pattern", "near_screw"}
    assert trace.steps[failed.index + 1].primitive == "Mate_force"
    # The successful Insert was aligned by force: that pose is the task's final pose.
    assert trace.final_pose.modality is Modality.FORCE
    assert ctx.executed == ["Move", "Mate_vision", "Insert", *FORCE_PATH]


def test_repeated_failures_alternate_modalities_through_pattern(domain, planner):
    perception = ScriptedPerception({"socketed": socketed_after(4)})
    trace, _, _ = run(domain, planner, perception)
    assert trace.status is TaskStatus.SUCCESS
    assert trace.replans == 4
    assert trace.plans == (MOVE_VISION, FORCE_PATH, VISION_PATH, FORCE_PATH, VISION_PATH)
    mates = [s.primitive for s in trace.steps if s.primitive.startswith("Mate")]
    assert mates == ["Mate_vision", "Mate_force"] * 2 + ["Mate_vision"]


@pytest.mark.parametrize("n_th", [1, 3, 10])
def test_task_fails_exactly_at_n_th(domain, planner, n_th):
    perception = ScriptedPerception({"socketed": lambda k, ctx: 0.1})
    trace, prims, _ = run(domain, planner, perception, n_th=n_th)
    assert trace.status is TaskStatus.FAILED
    assert trace.replans == n_th
    assert prims["Insert"].runs == n_th  # every Insert attempt was a replan; the n_th-th ends it
    assert prims["Disassemble"].runs == 0
    assert len(trace.plans) == n_th


def test_success_just_below_n_th(domain, planner):
    perception = ScriptedPerception({"socketed": socketed_after(9)})
    trace, _, _ = run(domain, planner, perception, n_th=10)
    assert trace.status is TaskStatus.SUCCESS and trace.replans == 9


def test_precondition_failure_stops_before_the_primitive_runs(domain, planner):
    """Vision doubts the aim before Insert: Insert is not run, the flow replans from the
    perceived state (via the abnormal-state handler) and switches to force."""
    aim = lambda k, ctx: {0: 0.1, 1: 0.3}.get(k, 0.9)  # noqa: E731 — ¬aim before Mate, then doubt
    perception = ScriptedPerception({"target_aim": aim})
    trace, prims, _ = run(domain, planner, perception)
    assert trace.status is TaskStatus.SUCCESS
    step = trace.first_failed_step()
    assert step.primitive == "Insert"
    assert step.kind is StepKind.PRECONDITION_FAILED
    assert step.failed_preconditions == ("target_aim",)
    assert step.outcome is None
    assert prims["Insert"].runs == 1  # only the force-aimed one ran
    assert trace.plans[1] == FORCE_PATH
    assert trace.replans == 1


def test_fault_stops_the_task(domain, planner):
    trace, prims, _ = run(domain, planner, ScriptedPerception(), Insert=OutcomeStatus.FAULT)
    assert trace.status is TaskStatus.FAULTED
    assert prims["Disassemble"].runs == 0
    assert trace.final_pose is None


def test_failed_motion_is_a_mismatch(domain, planner):
    trace, _, _ = run(domain, planner, ScriptedPerception(), n_th=3, Insert=OutcomeStatus.FAILED)
    assert trace.status is TaskStatus.FAILED and trace.replans == 3


def test_disassemble_failure_realigns_with_the_other_modality(domain, planner):
    """Force says the screw is not free: socketed (what Disassemble relied on) is retracted,
    then the alignment behind it; the tool re-aligns by force and inserts again."""

    def unscrew(k, ctx):  # the first unscrew does not free the screw, the second does
        runs = ctx.executed.count("Disassemble")
        return None if runs == 0 else (0.9 if runs >= 2 else 0.2)

    perception = ScriptedPerception({"disassembled": unscrew})
    trace, _, _ = run(domain, planner, perception)
    assert trace.status is TaskStatus.SUCCESS and trace.replans == 1
    assert trace.plans[1] == FORCE_PATH


def test_non_neural_preconditions_come_from_the_belief(domain, planner):
    perception = ScriptedPerception()
    trace, _, _ = run(domain, planner, perception)
    move = trace.steps[0]
    assert move.preconditions["have_coarse_pose"].modality is Modality.SYMBOLIC
    assert move.preconditions["near_screw"].confidence == 1.0
    assert "near_screw" not in perception.log and "pattern" not in perception.log


def test_unregistered_primitive_is_an_error_listing_what_exists(domain, planner):
    prims = primitives()
    del prims["Mate_force"]
    with pytest.raises(FlowError, match="missing \\['Mate_force'\\]"):
        ForwardFlow(domain, planner, prims)


def test_initial_state_is_the_papers_s0(domain):
    ctx = context(ScriptedPerception())
    assert initial_state(domain, ctx.task).key() == {"have_coarse_pose"}


def test_flow_is_deterministic(domain, planner):
    def once():
        trace, _, _ = run(domain, planner, ScriptedPerception({"socketed": socketed_after(2)}))
        return [(s.primitive, s.kind, s.state_before.key()) for s in trace.steps]

    assert once() == once()


def test_trace_survives_a_json_round_trip(domain, planner):
    import json

    from nesytamp.trace import trace_from_dict, trace_to_dict

    trace, _, _ = run(domain, planner, ScriptedPerception({"socketed": socketed_after(2)}))
    again = trace_from_dict(json.loads(json.dumps(trace_to_dict(trace))))
    assert again == trace


def test_hooks_see_every_check_step_and_task(domain, planner):
    class Recorder:
        def __init__(self):
            self.events = []

        def after_preconditions(self, primitive, values, ctx):
            self.events.append(("check", primitive, tuple(sorted(values))))

        def after_step(self, record, ctx):
            self.events.append(("step", record.primitive))

        def after_task(self, trace, ctx):
            self.events.append(("task", str(trace.status)))

    hook = Recorder()
    flow = ForwardFlow(domain, planner, primitives(), hooks=[hook])
    flow.run(context(ScriptedPerception()))
    assert hook.events[:2] == [
        ("check", "Move", ("have_coarse_pose", "near_screw")),
        ("step", "Move"),
    ]
    assert [e for e in hook.events if e[0] == "check"][2] == (
        "check",
        "Insert",
        ("above_screw", "target_aim"),
    )
    assert hook.events[-1] == ("task", "success")


def _camera_drops(after: int):
    """A vision script whose sensor delivers no frame from its ``after``-th reading on."""
    from nesytamp.execution.backend import SensorFault

    def script(k, ctx):
        if k >= after:
            raise SensorFault("camera", "camera frame dropout: no image arrived")
        return 0.9 if ctx.executed[-1:] in (["Mate_vision"], ["Mate_force"]) else 0.1

    return script


def test_a_sensor_fault_in_a_precondition_check_faults_the_task(domain, planner):
    perception = ScriptedPerception({"target_aim": _camera_drops(1)})
    trace, prims, _ = run(domain, planner, perception)
    assert trace.status is TaskStatus.FAULTED
    assert "camera" in trace.message and "preconditions not perceived" in trace.message
    assert prims["Disassemble"].runs == 0  # nothing ran after the fault


def test_a_sensor_fault_in_an_effect_check_faults_the_task(domain, planner):
    from nesytamp.execution.backend import SensorFault

    def socketed(k, ctx):
        raise SensorFault("force_torque", "F/T sensor dropout: non-finite wrench reading")

    trace, prims, _ = run(domain, planner, ScriptedPerception({"socketed": socketed}))
    assert trace.status is TaskStatus.FAULTED and trace.replans == 0
    assert trace.message.startswith("Insert: effects not perceived") and "F/T" in trace.message
    assert trace.steps[-1].primitive == "Insert" and prims["Disassemble"].runs == 0


def test_an_aim_seen_over_the_coarse_pose_is_distrusted_rather_than_a_dead_end(domain, planner):
    """target_aim seen right after Move refuses Mate_vision; S0' then goes straight to Insert,
    whose check sees ¬above_screw. No executed step produced target_aim, so walking back
    cannot retract it, and pattern ∧ target_aim ∧ ¬above_screw admits neither Mate: the
    handler's step 4 distrusts the observation, and Mate_vision aligns after all."""
    aim = lambda k, ctx: 0.8 if k == 0 else 0.9  # noqa: E731 — "aimed" over the coarse pose
    above = lambda k, ctx: 0.1 if k == 0 else 0.9  # noqa: E731 — then not above
    perception = ScriptedPerception({"target_aim": aim, "above_screw": above})
    trace, prims, _ = run(domain, planner, perception)
    assert trace.status is TaskStatus.SUCCESS, trace.message
    assert trace.plans == (MOVE_VISION, ("Insert", "Disassemble"), VISION_PATH)
    assert trace.replans == 2
    assert prims["Mate_vision"].runs == 1 and prims["Insert"].runs == 1
    # Mate_vision's check took the retracted value: target_aim is not perceived again there.
    mv = [s for s in trace.steps if s.primitive == "Mate_vision"][-1]
    assert mv.kind is StepKind.EXECUTED
    assert mv.preconditions["target_aim"].modality is Modality.SYMBOLIC
    assert not mv.preconditions["target_aim"].value
