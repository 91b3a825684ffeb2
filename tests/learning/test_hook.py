"""The backward flow on traces the real ForwardFlow records (robot and perception scripted, as
in tests/flow), through LearningHook into a real buffer."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from nesytamp.domain import load_domain
from nesytamp.forward_flow import FlowConfig, ForwardFlow
from nesytamp.learning.backward import BackwardFlow
from nesytamp.learning.buffer import SampleBuffer
from nesytamp.learning.hook import LearningHook
from nesytamp.learning.rules.paper import CROSS_MODAL, FLIP_LOWEST
from nesytamp.learning.samples import Sample, model_kinds
from nesytamp.planning.planner import UPPlanner
from nesytamp.trace import TaskStatus
from nesytamp.values import Modality
from tests.flow.scripted import ScriptedPerception, context, primitives

DOMAIN = load_domain()


def run_task(perception: ScriptedPerception, hook: LearningHook, n_th: int = 10):
    flow = ForwardFlow(DOMAIN, UPPlanner(DOMAIN), primitives(), FlowConfig(n_th=n_th), [hook])
    return flow.run(context(perception))


def test_worked_case_recorded_by_the_forward_flow(tmp_path: Path) -> None:
    hook = LearningHook(BackwardFlow(DOMAIN), None)
    # Insert's preconditions: target_aim at 0.62 (the least sure), above_screw at 0.9; the
    # first Insert is not socketed (force says 0.2), the second is. Mate_force's check takes
    # the retracted target_aim as it stands (nothing re-aligned the tool): vision is asked
    # only before Mate_vision, the first Insert and the second.
    aim = iter([0.1, 0.62, 0.9])
    perception = ScriptedPerception(
        {
            "target_aim": lambda k, ctx: next(aim),
            "socketed": lambda k, ctx: 0.9 if k >= 1 else 0.2,
        }
    )
    trace = run_task(perception, hook)
    assert trace.status is TaskStatus.SUCCESS and trace.replans == 1
    assert [s.primitive for s in trace.steps] == [
        "Move", "Mate_vision", "Insert", "Mate_force", "Insert", "Disassemble"
    ]  # fmt: skip
    held = trace.steps[3].preconditions["target_aim"]
    assert held.value is False and held.modality is Modality.SYMBOLIC
    (c,) = hook.corrections
    pose, flip = c.samples
    assert (pose.model, pose.source_rule) == ("vision_pose", CROSS_MODAL)
    assert pose.input_ref == "ref:Mate_vision:1" and pose.label == trace.final_pose.pose
    assert trace.final_pose.input_ref == "ref:Mate_force:1"
    assert (flip.model, flip.source_rule, flip.label) == ("target_aim", FLIP_LOWEST, (0.0,))
    assert flip.input_ref == "ref:target_aim:1"  # the value Insert was judged on


def test_hook_submits_only_what_the_rules_produce(tmp_path: Path) -> None:
    with SampleBuffer(tmp_path / "b.sqlite", model_kinds(DOMAIN.neural())) as buf:

        class Collect:  # the updater's submit, minus training: what reached the buffer
            def submit(self, samples: Sequence[Sample]) -> list[int]:
                return buf.append_many(list(samples))

        hook = LearningHook(BackwardFlow(DOMAIN), Collect())
        run_task(ScriptedPerception(), hook)  # clean task: n = 0
        run_task(ScriptedPerception({"socketed": lambda k, ctx: 0.2}), hook, n_th=3)  # fails
        assert [c.samples for c in hook.corrections] == [(), ()]
        assert buf.count() == 0
        run_task(ScriptedPerception({"socketed": lambda k, ctx: 0.9 if k >= 1 else 0.2}), hook)
        assert buf.count() == 2
        assert buf.count_pending("vision_pose") == 1
