"""The five primitives as motion programs on the MuJoCo twin.

Perception here is the twin's oracle (a test-only stand-in, allowed because it checks the
motion programs, not perception): the vision "estimate" is the true pose plus a chosen bias.
"""

from __future__ import annotations

import numpy as np
import pytest

from nesytamp.execution.context import TaskContext
from nesytamp.execution.primitive import OutcomeStatus
from nesytamp.execution.primitives import PrimitiveConfig, make_primitives
from nesytamp.execution.records import InsertRecord, UnscrewRecord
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
    assert isinstance(ctx.logs.records["Insert"], InsertRecord)
    assert prims["Disassemble"].execute(ctx).status is OutcomeStatus.DONE
    assert isinstance(ctx.logs.records["Disassemble"], UnscrewRecord)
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
    record = ctx.logs.records["Insert"]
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
    record = ctx.logs.records["Disassemble"]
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
                depth[bias_z, floor] = top - ctx.logs.records["Insert"].final_tcp[2]
        assert twin.oracle.is_removed(ctx.task.screw_id)
        arrays, meta = ctx.logs.records["Disassemble"].to_arrays()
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


class LookingVision(OracleVision):
    """True pose plus a bias per look (the n-th call gets ``biases[n]``: x, y, z in m, θ in
    rad), recording the TCP each frame was estimated from."""

    def __init__(self, oracle, biases):
        super().__init__(oracle)
        self.biases, self.tcps = list(biases), []

    def estimate_pose_vision(self, frame, ctx):
        self.tcps.append(ctx.backend.tcp_pose())
        bx, by, bz, bt = self.biases[len(self.tcps) - 1]
        x, y, z, t = self.oracle.screw_pose(ctx.task.screw_id)
        return PoseEstimate((x + bx, y + by, z + bz, t + bt), Modality.VISION)


def test_a_refined_mate_vision_looks_again_from_the_first_looks_height_and_yaw(twin):
    # The first look is 3 mm off (beyond the 1 mm capture tolerance), the second exact in x, y
    # but 5 mm high and turned by 0.2 rad: the refinement must take its x, y only.
    biases = [(0.003, -0.001, 0.002, 0.05), (0.0, 0.0, 0.005, 0.2)]
    task = twin.new_task(20)
    vision = LookingVision(twin.oracle, biases)
    ctx = TaskContext(task, twin.backend, vision, np.random.default_rng(20))
    prims = make_primitives(PrimitiveConfig(vision_refinements=1))
    assert prims["Move"].execute(ctx).status is OutcomeStatus.DONE
    out = prims["Mate_vision"].execute(ctx)
    assert out.status is OutcomeStatus.DONE
    first, second = out.estimates
    assert out.pose_estimate is second and ctx.pose_estimate is second
    assert out.all_estimates() == (first, second)
    # The second look: over the first estimate, at the first look's height and yaw.
    t0, t1 = vision.tcps
    assert (t1.x, t1.y) == pytest.approx(first.pose[:2], abs=2e-4)
    assert t1.z == pytest.approx(t0.z, abs=2e-4) and t1.yaw == pytest.approx(t0.yaw, abs=2e-3)
    truth = twin.oracle.screw_pose(task.screw_id)
    assert second.pose[:2] == pytest.approx(truth[:2], abs=1e-9)
    assert second.pose[2:] == first.pose[2:]  # height and angle stay the first look's
    # Aligned over the refined estimate, at hover height above it: within the tolerance.
    assert np.hypot(*twin.oracle.socket_offset(task.screw_id)[:2]) < 0.0003
    end = twin.backend.tcp_pose()
    assert end.z == pytest.approx(first.pose[2] + PrimitiveConfig().hover_m, abs=3e-4)


def test_the_paper_mate_vision_looks_once():
    assert PrimitiveConfig().vision_refinements == 0


def test_an_unrefined_mate_vision_records_its_one_estimate(twin):
    vision = LookingVision(twin.oracle, [(0.003, 0.0, 0.0, 0.0)])
    ctx = TaskContext(twin.new_task(21), twin.backend, vision, np.random.default_rng(21))
    prims = make_primitives()
    prims["Move"].execute(ctx)
    out = prims["Mate_vision"].execute(ctx)
    assert len(vision.tcps) == 1 and out.estimates == ()
    assert out.all_estimates() == (out.pose_estimate,)


@pytest.mark.parametrize("bad", [-1, 1.0, True, None])
def test_vision_refinements_must_be_an_int_of_at_least_0(bad):
    with pytest.raises(ValueError, match="vision_refinements"):
        PrimitiveConfig(vision_refinements=bad)


def test_a_mate_force_whose_probe_touched_nothing_reprobes_from_the_layout_pose(twin):
    from nesytamp.perception.registry import ModelRegistry
    from nesytamp.perception.shipped import SHIPPED_DIR

    force_pose = ModelRegistry(SHIPPED_DIR / "models").current("force_pose")

    class ForceModel(OracleVision):
        def estimate_pose_force(self, probe, ctx):
            arrays, meta = probe.to_arrays()
            out = force_pose.forward(force_pose.spec.featurise(arrays, meta))
            return PoseEstimate(force_pose.spec.decode(out, meta), Modality.FORCE)

    outcomes, offsets = {}, {}
    # Task 31: its coarse pose is 1.2 mm off the screw. (Task 30's is 8.3 mm off laterally and
    # 2 mm in height, a 2.8σ draw: a probe from there starts beyond the 7 mm of lateral offset
    # force_pose was pretrained on, and its estimate errs by 1.3 mm.)
    for reprobe in (False, True):
        task = twin.new_task(31)
        ctx = TaskContext(task, twin.backend, ForceModel(twin.oracle), np.random.default_rng(31))
        prims = make_primitives(PrimitiveConfig(reprobe_from_coarse=reprobe))
        prims["Move"].execute(ctx)
        # A vision estimate 8 mm off and 25 mm high (both modalities disturbed): the top touch
        # ends above the head, the side touches pass over it.
        x, y, z, t = twin.oracle.screw_pose(task.screw_id)
        bad = PoseEstimate((x + 0.008, y, z + 0.025, t), Modality.VISION)
        ctx.pose_estimate = bad
        outcomes[reprobe] = [prims["Mate_force"].execute(ctx)]
        if reprobe:
            assert ctx.logs.probe_failed_at == [bad.pose]
            outcomes[reprobe].append(prims["Mate_force"].execute(ctx))
        offsets[reprobe] = np.hypot(*twin.oracle.socket_offset(task.screw_id)[:2])
    # The paper's Mate_force "finds" the head where the estimate put it: nothing was touched.
    (paper,) = outcomes[False]
    assert paper.status is OutcomeStatus.DONE and offsets[False] > 0.006
    # Re-probing: the first probe fails, naming why; the second, from the layout's pose,
    # finds the head.
    first, second = outcomes[True]
    assert first.status is OutcomeStatus.FAILED and "touched nothing" in first.message
    assert second.status is OutcomeStatus.DONE and offsets[True] < 0.001


def test_reprobe_from_coarse_must_be_a_bool():
    assert not PrimitiveConfig().reprobe_from_coarse  # the paper's Mate_force by default
    with pytest.raises(ValueError, match="reprobe_from_coarse"):
        PrimitiveConfig(reprobe_from_coarse=1)
