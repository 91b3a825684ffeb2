"""Geometric truth on the twin, graded by the oracle: real wrist captures (TCP in the store), a
real engaged Insert (its record in the store), with and without tool wear.

The oracle only *grades* here (and finds, for the test set-up, where the worn socket must be
aimed so that the Insert engages); the rule reads the store and the trace only.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from nesytamp.domain import load_domain
from nesytamp.domain.predicates import get_predicate
from nesytamp.execution.backend import TcpPose
from nesytamp.execution.probes import run_force_probe, run_insert
from nesytamp.execution.records import VisionCapture
from nesytamp.learning.rules.geometric import GeometryConfig, judge, verified_axis
from nesytamp.perception.store import SensorStore
from nesytamp.pretraining.datagen import place_tool
from nesytamp.trace import TaskStatus
from nesytamp.values import Modality, PoseEstimate

from .traces import TraceBuilder, pv

DOMAIN = load_domain()
LEAD = 0.1  # run_insert turns the tool to θ - lead_rad before descending


def _engage(twin, task_index, rng):
    """Aim the (possibly worn) socket at the true axis and insert, retrying from a fresh task
    with another hex angle until the socket engages (about half the angles engage at once);
    returns the task's screw id, the Insert record and the believed target pose."""
    for _ in range(10):
        sid = twin.new_task(task_index).screw_id
        sp = twin.oracle.screw_pose(sid)
        theta = sp[3] + rng.uniform(-0.5, 0.5)
        yaw = theta - LEAD
        place_tool(twin, TcpPose(sp[0], sp[1], sp[2] + 0.02, yaw))
        dx, dy, _ = twin.oracle.socket_offset(sid)  # the wear, as the true tip sees it
        target = (sp[0] - dx, sp[1] - dy, sp[2], theta)
        place_tool(twin, TcpPose(target[0], target[1], sp[2] + 0.02, yaw))
        record = run_insert(twin.backend, target)
        if twin.oracle.is_engaged(sid):
            return sid, record, target
    raise AssertionError("set-up: no Insert engaged in 10 attempts")


@pytest.mark.parametrize("wear_mm", [0.0, 1.5])
def test_geometric_truth_agrees_with_the_oracle(tmp_path: Path, wear_mm: float) -> None:
    from nesytamp.cad import socket_for
    from nesytamp.sim.disturbances import DisturbanceConfig
    from nesytamp.sim.twin import Twin

    dist = DisturbanceConfig(tool_wear_mm_per_task=wear_mm / 100, tool_wear_max_mm=wear_mm)
    twin = Twin.create(seed=2, disturbance=dist if wear_mm else None)
    store = SensorStore(tmp_path / "s.sqlite")
    rng = np.random.default_rng(3)
    tol = socket_for(twin.layout.screw).capture_tolerance  # the socket's CAD data
    cfg = GeometryConfig(tol, wear_bound_m=wear_mm * 1e-3 * 1.1)
    try:
        sid, record, target = _engage(twin, 100, rng)
        insert_ref = store.put_record(record)
        final = PoseEstimate(target, Modality.FORCE, "f@0", "ft/est")
        b = TraceBuilder(DOMAIN).plan("Insert")
        b.step("Insert", {}, pose=final, effect={"socketed": pv("socketed", 0.95, insert_ref)})
        trace = b.build(TaskStatus.SUCCESS, final)
        axis = verified_axis(trace, store, cfg)
        assert axis is not None and axis.source == "engaged_tcp"

        sp = twin.oracle.screw_pose(sid)
        checked = decided = same_yaw_decided = 0
        for k in range(24):
            same_yaw = k % 2 == 0
            yaw = axis.yaw if same_yaw else axis.yaw + rng.uniform(-0.5, 0.5)
            r = 3e-3 * math.sqrt(rng.uniform())
            phi = rng.uniform(0, 2 * math.pi)
            h = rng.uniform(0.006, 0.07)
            tcp = TcpPose(axis.x + r * math.cos(phi), axis.y + r * math.sin(phi), sp[2] + h, yaw)
            place_tool(twin, tcp)
            capture = VisionCapture(twin.backend.capture_rgbd(), twin.backend.tcp_pose())
            ref = store.put_record(capture)
            dx, dy, _ = twin.oracle.socket_offset(sid)
            offset, height = math.hypot(dx, dy), -twin.oracle.insertion(sid)
            truth = {
                "target_aim": offset <= tol,
                "above_screw": get_predicate("above_screw").region.contains(offset, height, tol),
            }
            step = (
                TraceBuilder(DOMAIN)
                .plan("Insert")
                .step(
                    "Insert",
                    {
                        "target_aim": pv("target_aim", 0.5, ref),
                        "above_screw": pv("above_screw", 0.5, ref),
                    },
                    precondition_failed=("target_aim",),
                )
                .build()
                .steps[0]
            )
            for name, value in step.preconditions.items():
                j = judge(value, step, trace, axis, store, cfg)
                checked += 1
                if j.truth is not None:
                    decided += 1
                    same_yaw_decided += same_yaw
                    assert j.truth == truth[name], (name, j, offset, height)
        # Geometry decides most captures, and never disagrees with the oracle.
        assert checked == 48 and decided >= 40
        assert same_yaw_decided >= 22
    finally:
        store.close()
        twin.close()


def test_a_top_touch_on_the_flat_head_top_measures_its_height(tmp_path: Path) -> None:
    """The pose label's z: a real force probe's top touch, 2.5 and 4 mm off the axis (the
    socket's rim on the flat top), gives the head top within 0.2 mm although the final pose is
    1 mm low; a probe centred on the axis (its top touch may sink into the lead-in) measured
    no height, and the final pose built on it neither: the height is unmeasured."""
    from nesytamp.sim.twin import Twin

    twin = Twin.create(seed=2)
    store = SensorStore(tmp_path / "s.sqlite")
    rng = np.random.default_rng(4)
    cfg = GeometryConfig(0.001)
    try:
        for k, off in enumerate((0.0025, 0.004, 0.0)):
            sid = twin.new_task(k).screw_id
            sp = twin.oracle.screw_pose(sid)  # set-up: where to probe, and the grade
            phi = rng.uniform(0, 2 * math.pi)
            centre = (sp[0] + off * math.cos(phi), sp[1] + off * math.sin(phi), sp[2], sp[3])
            ref = store.put_record(run_force_probe(twin.backend, centre, rng))
            final = PoseEstimate((sp[0], sp[1], sp[2] - 0.001, sp[3]), Modality.FORCE, "f", ref)
            b = TraceBuilder(DOMAIN).plan("Mate_force", "Insert")
            b.step("Mate_force", {}, pose=final)
            b.step("Insert", {}, pose=final, effect={"socketed": pv("socketed", 0.95, "x")})
            axis = verified_axis(b.build(TaskStatus.SUCCESS, final), store, cfg)
            assert axis is not None
            if off:
                assert axis.z_source == "top_touch"
                assert abs(axis.z - sp[2]) < 0.0002, (off, axis.z - sp[2])
            else:
                assert (axis.z_source, axis.z) == ("unmeasured", final.pose[2])
    finally:
        store.close()
        twin.close()
