"""The five primitives as motion programs on the MuJoCo twin.

Perception here is the twin's oracle (a test-only stand-in, allowed because it checks the
motion programs, not perception): the vision "estimate" is the true pose plus a chosen bias.
"""

from __future__ import annotations

import numpy as np
import pytest

from nesytamp.execution.primitive import OutcomeStatus, TaskContext
from nesytamp.execution.primitives import PrimitiveConfig, make_primitives
from nesytamp.execution.probes import InsertRecord, UnscrewRecord
from nesytamp.values import Modality, PoseEstimate


class OracleVision:
    def __init__(self, oracle, bias_m=(0.0, 0.0)):
        self.oracle, self.bias = oracle, bias_m

    def evaluate(self, predicate, ctx):
        return None

    def estimate_pose_vision(self, frame, ctx):
        assert frame.rgb.shape[2] == 3 and frame.depth.shape == frame.rgb.shape[:2]
        x, y, z, t = self.oracle.screw_pose(ctx.task.screw_id)
        return PoseEstimate((x + self.bias[0], y + self.bias[1], z, t), Modality.VISION)

    def estimate_pose_force(self, probe, ctx):  # pragma: no cover - not used here
        raise AssertionError("not used")


@pytest.fixture(scope="module")
def twin():
    from nesytamp.sim.disturbances import preset
    from nesytamp.sim.twin import Twin

    t = Twin.create(seed=3, disturbance=preset("coarse"))
    yield t
    t.close()


def _ctx(twin, task_index, bias=(0.0, 0.0)):
    task = twin.new_task(task_index)
    return TaskContext(
        task, twin.backend, OracleVision(twin.oracle, bias), np.random.default_rng(task_index)
    )


def test_registry_has_every_pddl_action():
    from nesytamp.domain import load_domain

    assert set(make_primitives()) == set(load_domain().actions)


def test_move_mate_insert_disassemble_removes_the_screw(twin):
    prims = make_primitives()
    ctx = _ctx(twin, 0)
    sid = ctx.task.screw_id
    move = prims["Move"].execute(ctx)
    assert move.status is OutcomeStatus.DONE
    assert ctx.pose_estimate.modality is Modality.SYMBOLIC
    # The pack sits off its drawing (coarse-pose noise): Move only gets near the screw.
    assert np.hypot(*twin.oracle.socket_offset(sid)[:2]) > 0.0005
    mate = prims["Mate_vision"].execute(ctx)
    assert mate.status is OutcomeStatus.DONE and mate.pose_estimate.modality is Modality.VISION
    assert np.hypot(*twin.oracle.socket_offset(sid)[:2]) < 0.0003
    assert prims["Insert"].execute(ctx).status is OutcomeStatus.DONE
    assert isinstance(ctx.logs["Insert"], InsertRecord)
    assert prims["Disassemble"].execute(ctx).status is OutcomeStatus.DONE
    assert isinstance(ctx.logs["Disassemble"], UnscrewRecord)
    assert twin.oracle.is_removed(sid)


def test_biased_vision_insert_does_not_engage_and_unscrew_removes_nothing(twin):
    prims = make_primitives(PrimitiveConfig(unscrew_turns=1.0))
    # 4 mm: beyond the socket's capture tolerance (1 mm) plus the tool's lateral give (1 mm)
    # and the Insert program's angle search, so nothing can guide it onto the head.
    ctx = _ctx(twin, 1, bias=(0.004, 0.0))
    sid = ctx.task.screw_id
    for name in ("Move", "Mate_vision", "Insert"):
        assert prims[name].execute(ctx).status is OutcomeStatus.DONE
    assert not twin.oracle.is_engaged(sid)
    record = ctx.logs["Insert"]
    assert np.abs(record.wrench_log[:, 2]).max() > 3.0  # it landed on something: contact force
    prims["Disassemble"].execute(ctx)
    assert not twin.oracle.is_removed(sid)
    assert twin.oracle.unscrew_travel(sid) < 1e-4
