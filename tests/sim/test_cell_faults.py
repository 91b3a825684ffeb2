"""Fault injection on the twin (``nesytamp.sim.faults``) and what the backend makes of each
fault: a typed ``SensorFault`` for a sensor without data, FAULT / FORCE_LIMIT results that
latch until the twin is reset, and every injection undone on exit."""

from __future__ import annotations

import numpy as np
import pytest

from nesytamp.execution.backend import MotionStatus, SensorFault, TcpPose
from nesytamp.sim.backend import _invalid_frame
from nesytamp.sim.faults import FaultInjector, FaultKind, FaultPlan
from nesytamp.sim.twin import Twin


@pytest.fixture(scope="module")
def twin() -> Twin:
    t = Twin.create(seed=2)
    yield t
    t.close()


def _above_home(twin: Twin, dz: float = -0.05) -> TcpPose:
    x, y, z, yaw = twin.home_pose
    return TcpPose(x + 0.03, y, z + dz, yaw)


def test_a_dropped_camera_frame_is_a_sensor_fault_never_a_stale_frame(twin):
    twin.reset()
    b = twin.backend
    real = b.camera
    with FaultInjector(twin, FaultPlan(FaultKind.CAMERA_DROPOUT, frame=1), "s0") as inj:
        frame = b.capture_rgbd()
        assert frame.depth.max() > 0.0 and not inj.fired
        with pytest.raises(SensorFault, match="camera frame dropout") as err:
            b.capture_rgbd()
        assert err.value.sensor == "camera" and inj.fired
        with pytest.raises(SensorFault):  # and every later frame
            b.capture_rgbd()
    assert b.camera is real
    assert b.capture_rgbd().depth.max() > 0.0


@pytest.mark.parametrize(
    ("rgb", "depth", "match"),
    [
        (None, None, "no image"),
        (np.zeros((128, 128, 3), np.uint8), np.zeros((128, 128), np.float32), "black frame"),
        (np.zeros((128, 128, 3), np.uint8), np.full((128, 128), np.nan, np.float32), "NaN"),
        (np.zeros((64, 128, 3), np.uint8), np.ones((64, 128), np.float32), "expected"),
        (np.zeros((128, 128, 3), np.float32), np.ones((128, 128), np.float32), "expected"),
    ],
)
def test_invalid_frames_are_named(rgb, depth, match):
    assert match in _invalid_frame(rgb, depth, (128, 128))


def test_an_ft_dropout_faults_the_motion_and_latches_until_reset(twin):
    twin.reset()
    b = twin.backend
    with FaultInjector(twin, FaultPlan(FaultKind.FT_DROPOUT, at_s=0.05), "s0") as inj:
        res = b.move_tcp(_above_home(twin), 0.1)
        assert inj.fired and res.status is MotionStatus.FAULT
        assert "F/T sensor dropout" in res.message and b.faulted
        with pytest.raises(SensorFault, match="F/T") as err:
            b.read_wrench()
        assert err.value.sensor == "force_torque"
        ctrl = twin.scene.data.ctrl.copy()
        assert b.move_tcp(TcpPose(*twin.home_pose), 0.1).status is MotionStatus.FAULT
        assert np.array_equal(ctrl, twin.scene.data.ctrl)
        with pytest.raises(SensorFault, match="faulted"):
            b.capture_rgbd()  # no frame of a cell in an unknown state
    twin.reset()
    assert b.faulted is None and np.isfinite(b.read_wrench()).all()


def test_a_sudden_contact_is_a_protective_stop_that_latches(twin):
    twin.reset()
    b = twin.backend
    plan = FaultPlan(FaultKind.SUDDEN_CONTACT, at_s=0.0, contact_force_n=120.0)
    with FaultInjector(twin, plan, "s0") as inj:
        res = b.move_tcp(_above_home(twin), 0.1)
        assert inj.fired and res.status is MotionStatus.FORCE_LIMIT
        assert res.message.startswith("protective stop") and b.faulted
        assert b.move_tcp(TcpPose(*twin.home_pose), 0.1).status is MotionStatus.FAULT
        # The protective stop cut the spindle's torque.
        act = twin.scene.index.spindle_act
        assert np.array_equal(twin.scene.model.actuator_forcerange[act], (0.0, 0.0))
    assert not twin.scene.data.xfrc_applied.any()
    twin.reset()
    assert b.faulted is None
    assert b.move_tcp(TcpPose(*twin.home_pose), 0.1).status is MotionStatus.REACHED


def test_seized_screw_and_cam_out_injections_are_undone_on_exit(twin):
    twin.reset()
    m, mech = twin.scene.model, twin.scene.mechanics
    dof = m.joint("screw_s3_rot").dofadr[0]
    normal = mech.breakaway("s3")
    with FaultInjector(twin, FaultPlan(FaultKind.SEIZED_SCREW, seized_breakaway_nm=14.0), "s3"):
        assert mech.breakaway("s3") == 14.0 and m.dof_frictionloss[dof] == 14.0
    assert mech.breakaway("s3") == normal == m.dof_frictionloss[dof]
    heads = [m.geom(f"screw_s3_head{i}").id for i in range(3)]
    bits = m.geom_contype[heads].copy(), m.geom_conaffinity[heads].copy()
    with FaultInjector(twin, FaultPlan(FaultKind.CAM_OUT, cam_out_turns=0.5), "s3") as inj:
        twin.scene.data.qpos[m.joint("screw_s3_rot").qposadr[0]] = 4.0  # as if turned
        twin.scene.step(1)
        assert inj.fired and not m.geom_contype[heads].any()
        twin.scene.data.qpos[m.joint("screw_s3_rot").qposadr[0]] = 0.0
    assert np.array_equal(m.geom_contype[heads], bits[0])
    assert np.array_equal(m.geom_conaffinity[heads], bits[1])
    assert twin.scene._observers == []
    twin.reset()


def test_fault_plans_and_breakaway_overrides_are_validated(twin):
    with pytest.raises(ValueError):
        FaultPlan("melted")
    with pytest.raises(ValueError, match="at_s"):
        FaultPlan(FaultKind.FT_DROPOUT, at_s=float("nan"))
    with pytest.raises(ValueError, match="frame"):
        FaultPlan(FaultKind.CAMERA_DROPOUT, frame=-1)
    with pytest.raises(ValueError, match="breakaway"):
        twin.scene.mechanics.set_breakaway("s0", 0.0)
    with pytest.raises(KeyError, match="s99"):
        twin.scene.mechanics.set_breakaway("s99", 5.0)
    with pytest.raises(ValueError, match="not an observer"):
        twin.scene.remove_observer(lambda s: None)
