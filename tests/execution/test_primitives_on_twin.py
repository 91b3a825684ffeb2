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
    def __init__(self, oracle, bias_m=(0.0, 0.0), bias_z_m=0.0):
        self.oracle, self.bias, self.bias_z = oracle, bias_m, bias_z_m

    def evaluate(self, predicate, ctx):
        return None

    def estimate_pose_vision(self, frame, ctx):
        assert frame.rgb.shape[2] == 3 and frame.depth.shape == frame.rgb.shape[:2]
        x, y, z, t = self.oracle.screw_pose(ctx.task.screw_id)
        return PoseEstimate(
            (x + self.bias[0], y + self.bias[1], z + self.bias_z, t), Modality.VISION
        )

    def estimate_pose_force(self, probe, ctx):  # pragma: no cover - not used here
        raise AssertionError("not used")


@pytest.fixture(scope="module")
def twin():
    from nesytamp.sim.disturbances import preset
    from nesytamp.sim.twin import Twin

    t = Twin.create(seed=3, disturbance=preset("coarse"))
    yield t
    t.close()


def _ctx(twin, task_index, bias=(0.0, 0.0), bias_z=0.0):
    task = twin.new_task(task_index)
    vision = OracleVision(twin.oracle, bias, bias_z)
    return TaskContext(task, twin.backend, vision, np.random.default_rng(task_index))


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


def _inserted(twin, task_index):
    prims = make_primitives()
    ctx = _ctx(twin, task_index)
    for name in ("Move", "Mate_vision", "Insert"):
        assert prims[name].execute(ctx).status is OutcomeStatus.DONE
    return prims, ctx


def test_a_seized_screw_stalls_the_spindle_and_faults_disassemble(twin):
    from nesytamp.sim.faults import FaultInjector, FaultKind, FaultPlan

    prims, ctx = _inserted(twin, 4)
    sid = ctx.task.screw_id
    plan = FaultPlan(FaultKind.SEIZED_SCREW, seized_breakaway_nm=13.0)
    with FaultInjector(twin, plan, sid) as inj:
        out = prims["Disassemble"].execute(ctx)
    assert inj.fired and out.status is OutcomeStatus.FAULT
    assert out.message.startswith("screw seized") and "10.0 N·m" in out.message
    record = ctx.logs["Disassemble"]
    assert record.statuses == ("torque_limit",)
    assert record.torque[0] == pytest.approx(10.0, rel=0.02)  # stopped at the tool's limit
    assert not twin.oracle.is_removed(sid)
    assert twin.oracle.unscrew_travel(sid) < 1e-4


def test_a_socket_cam_out_faults_disassemble(twin):
    from nesytamp.sim.faults import FaultInjector, FaultKind, FaultPlan

    prims, ctx = _inserted(twin, 5)
    sid = ctx.task.screw_id
    with FaultInjector(twin, FaultPlan(FaultKind.CAM_OUT, cam_out_turns=2.5), sid) as inj:
        out = prims["Disassemble"].execute(ctx)
    assert inj.fired and out.status is OutcomeStatus.FAULT
    assert out.message.startswith("socket cam-out"), out.message
    assert not twin.oracle.is_removed(sid)


def test_unscrew_monitoring_passes_a_normal_removal_and_a_socket_that_never_gripped():
    from nesytamp.execution.primitives import unscrew_fault

    cfg = PrimitiveConfig()
    quarter = np.arange(1, 29) * (np.pi / 2)
    # Breakaway, then the thread's running torque while the tool rises 0.14 mm a quarter turn,
    # then the screw is free (what the twin records for a normal removal).
    torque = np.r_[5.2, np.full(23, 0.69), np.full(4, 1.25)]
    travel = np.r_[np.minimum(np.arange(24) * 1.4e-4, 3e-3), np.full(4, 3.2e-3)]
    normal = UnscrewRecord(quarter, torque, travel, ("reached",) * 28)
    assert unscrew_fault(normal, cfg) is None
    rubbing = UnscrewRecord(quarter, np.r_[2.4, np.full(27, 0.96)], np.zeros(28), ("reached",) * 28)
    assert unscrew_fault(rubbing, cfg) is None  # never broke a screw loose: perception decides
    slipped = UnscrewRecord(quarter, torque, np.r_[travel[:8], np.full(20, travel[7])],
                            ("reached",) * 28)  # fmt: skip
    assert unscrew_fault(slipped, cfg).startswith("socket cam-out")


def test_insert_floored_at_the_cad_height_seats_an_estimate_8_mm_too_high(twin):
    from nesytamp.perception.registry import ModelRegistry
    from nesytamp.perception.shipped import SHIPPED_DIR

    disassembled = ModelRegistry(SHIPPED_DIR / "models").current("disassembled")
    depth, p_out = {}, {}
    for k, (bias_z, floor) in enumerate([(0.0, False), (0.008, False), (0.008, True)]):
        ctx = _ctx(twin, 10 + k, bias_z=bias_z)
        prims = make_primitives(PrimitiveConfig(insert_floor_from_coarse=floor))
        for name in ("Move", "Mate_vision", "Insert", "Disassemble"):
            assert prims[name].execute(ctx).status is OutcomeStatus.DONE, name
            if name == "Insert":
                top = twin.oracle.screw_pose(ctx.task.screw_id)[2]
                depth[bias_z, floor] = top - ctx.logs["Insert"].final_tcp[2]
        assert twin.oracle.is_removed(ctx.task.screw_id)
        arrays, meta = ctx.logs["Disassemble"].to_arrays()
        x = disassembled.spec.featurise(arrays, meta)
        p_out[bias_z, floor] = float(np.asarray(disassembled.proba(x)).reshape(-1)[-1])
    # 8 mm too high, as is: the descent ends short (the socket grips the head's top only),
    # and the unscrew, although it frees the screw, is not the record the classifier learnt.
    assert depth[0.008, False] < depth[0.0, False] - 5e-3
    assert p_out[0.008, False] < p_out[0.0, False] - 0.2
    # Floored at the CAD head height: seated as deep as with an exact estimate, read as out.
    assert depth[0.008, True] == pytest.approx(depth[0.0, False], abs=5e-4)
    assert p_out[0.008, True] > 0.99


def test_the_insert_floor_option_must_be_a_bool():
    assert not PrimitiveConfig().insert_floor_from_coarse  # the paper's Insert by default
    with pytest.raises(ValueError, match="insert_floor_from_coarse"):
        PrimitiveConfig(insert_floor_from_coarse=1)
