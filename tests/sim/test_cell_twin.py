"""The Twin's set-up of tasks, its separation of backend and oracle, and fault handling."""

from __future__ import annotations

import dataclasses
import math

import pytest

from nesytamp.execution.backend import MotionStatus, TcpPose
from nesytamp.sim.disturbances import DisturbanceConfig
from nesytamp.sim.twin import Twin


def test_tool_wear_and_coarse_noise_act_on_the_truth_not_on_the_kinematics():
    cfg = DisturbanceConfig(tool_wear_mm_per_task=0.5, tool_wear_max_mm=2.0, coarse_sigma_mm=3.0)
    twin = Twin.create(seed=4, disturbance=cfg)
    try:
        task = twin.new_task(4, "s3")
        assert task.coarse_pose == twin.layout.nominal_pose("s3")
        true = twin.oracle.screw_pose("s3")
        dx, dy, _ = twin.disturbance.pack_offset
        assert math.dist(true[:2], task.coarse_pose[:2]) == pytest.approx(
            math.hypot(dx, dy), abs=1e-3
        )
        # The true socket tip sits 2 mm off the nominal TCP the controller believes in.
        x, y, z, _ = task.coarse_pose
        assert twin.backend.move_tcp(TcpPose(x, y, z + 0.03, 0.0), 0.2).ok
        tcp = twin.backend.tcp_pose().xyz
        tip = twin.scene.data.site_xpos[twin.scene.index.socket_tip_site]
        assert math.dist(tcp[:2], tip[:2]) == pytest.approx(2e-3, abs=1e-4)
        assert math.dist(tcp, (x, y, z + 0.03)) < 2e-4
    finally:
        twin.close()


def test_simulator_instability_is_a_latched_fault_until_reset():
    twin = Twin.create(seed=1)
    try:
        b = twin.backend
        x, y, z, yaw = twin.home_pose
        twin.scene.data.qvel[0] = float("nan")  # what a blown-up integration leaves behind
        res = b.move_tcp(TcpPose(x, y, z - 0.05, yaw), 0.1)
        assert res.status is MotionStatus.FAULT
        assert b.faulted
        again = b.move_tcp(TcpPose(x, y, z - 0.05, yaw), 0.1)
        assert again.status is MotionStatus.FAULT and "reset" in again.message
        assert b.rotate_spindle(1.0).status is MotionStatus.FAULT
        twin.reset()
        assert b.faulted is None
        assert b.move_tcp(TcpPose(x, y, z - 0.05, yaw), 0.1).status is MotionStatus.REACHED
    finally:
        twin.close()


def test_twin_validates_its_inputs():
    with pytest.raises(ValueError, match="seed"):
        Twin.create(seed=-1)
    twin = Twin.create(seed=0)
    try:
        with pytest.raises(ValueError, match="task_index"):
            twin.new_task(-2)
        with pytest.raises(KeyError, match="s99"):
            twin.new_task(0, "s99")
        ids = twin.layout.screw_ids
        assert [twin.new_task(i).screw_id for i in range(len(ids) + 1)] == [*ids, ids[0]]
    finally:
        twin.close()


def test_controller_config_validation_names_the_field():
    from nesytamp.sim.control_config import ControllerConfig

    with pytest.raises(ValueError, match="force_cap_n"):
        ControllerConfig(force_cap_n=0.0)
    with pytest.raises(ValueError, match="guard_lateral_filter"):
        ControllerConfig(guard_lateral_filter=0.9)
    assert dataclasses.replace(ControllerConfig(), force_cap_n=80.0).force_cap_n == 80.0


def test_place_tool_teleports_at_rest_without_time_passing():
    twin = Twin.create(seed=0)
    try:
        x, y, z, _ = twin.oracle.screw_pose("s5")
        t = twin.backend.time_s()
        twin.place_tool(TcpPose(x, y, z + 0.02, 0.3))
        assert twin.backend.time_s() == t
        assert math.dist(twin.backend.tcp_pose().xyz, (x, y, z + 0.02)) < 1e-6
        assert twin.backend.controller.hold(0.5) is None  # it stays put: references synced
        assert math.dist(twin.backend.tcp_pose().xyz, (x, y, z + 0.02)) < 1e-5
        with pytest.raises(ValueError, match="no tool-down"):
            twin.place_tool(TcpPose(3.0, 0.0, 0.1, 0.0))
    finally:
        twin.close()
