"""The grading hook: oracle truth recorded for every estimate a Mate step made."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from nesytamp.execution.primitive import OutcomeStatus, PrimitiveOutcome
from nesytamp.experiments.grading import GradingHook
from nesytamp.trace import StepKind, StepRecord
from nesytamp.values import Modality, PoseEstimate, SymbolicState


@pytest.fixture(scope="module")
def twin():
    from nesytamp.sim.twin import Twin

    t = Twin.create(seed=0)
    yield t
    t.close()


def _mate(outcome: PrimitiveOutcome) -> StepRecord:
    return StepRecord(
        index=1,
        primitive="Mate_vision",
        kind=StepKind.EXECUTED,
        state_before=SymbolicState({}),
        preconditions={},
        plan=("Move", "Mate_vision", "Insert", "Disassemble"),
        plan_index=1,
        replans_before=0,
        outcome=outcome,
        pose_estimate=outcome.pose_estimate,
    )


def test_every_look_of_a_refined_mate_vision_is_graded(twin) -> None:
    task = twin.new_task(0)
    ctx = SimpleNamespace(task=task)
    truth = twin.oracle.screw_pose(task.screw_id)
    looks = tuple(
        PoseEstimate((truth[0] + dx, truth[1], truth[2], truth[3]), Modality.VISION, "v1", ref)
        for dx, ref in ((0.003, "rgbd:a"), (0.0005, "rgbd:b"))
    )
    hook = GradingHook(twin.oracle)
    out = PrimitiveOutcome(OutcomeStatus.DONE, pose_estimate=looks[1], estimates=looks)
    hook.after_step(_mate(out), ctx)
    assert set(hook.truth.poses) == {"rgbd:a", "rgbd:b"}
    assert hook.truth.poses["rgbd:a"] == pytest.approx(truth)
    errors = [e["error_m"] for e in hook.pose_errors]
    assert errors == pytest.approx([0.003, 0.0005])
    # An unrefined Mate: its one estimate, as before.
    hook = GradingHook(twin.oracle)
    hook.after_step(_mate(PrimitiveOutcome(OutcomeStatus.DONE, pose_estimate=looks[0])), ctx)
    assert list(hook.truth.poses) == ["rgbd:a"]
