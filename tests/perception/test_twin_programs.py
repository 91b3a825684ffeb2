"""The probing programs and data generation on the real twin (oracles grade the outcome)."""

from __future__ import annotations

import math

import numpy as np

from nesytamp.execution.backend import TcpPose
from nesytamp.execution.probes import run_force_probe, run_insert, run_unscrew
from nesytamp.execution.records import TOUCH_SIDE, TOUCH_TOP, ForceProbe, InsertRecord
from nesytamp.pretraining import datagen


def test_force_probe_brackets_the_head(twin):
    task = twin.new_task(0)
    sp = twin.oracle.screw_pose(task.screw_id)
    centre = (sp[0] + 0.002, sp[1] - 0.0015, sp[2] + 0.0005, sp[3] + 0.2)
    probe = run_force_probe(twin.backend, centre, np.random.default_rng(0))
    assert isinstance(probe, ForceProbe) and probe.n_touches == 7
    assert probe.touch_kind.tolist() == [TOUCH_TOP] + [TOUCH_SIDE] * 6
    assert probe.contacted.all()
    # The top touch stops on the head top; the last pair's stops bracket the true axis.
    assert abs(probe.contact_tcp[0, 2] - sp[2]) < 0.0006
    mid = 0.5 * (probe.contact_tcp[5, :2] + probe.contact_tcp[6, :2])
    axis = probe.direction[5, :2]
    assert abs(float((mid - np.array(sp[:2])) @ axis)) < 0.0003


def test_insert_engages_when_aligned_and_not_when_off(twin):
    task = twin.new_task(1)
    sid = task.screw_id
    sp = twin.oracle.screw_pose(sid)
    good = run_insert(twin.backend, (sp[0], sp[1], sp[2], sp[3] + 0.25))
    assert isinstance(good, InsertRecord) and twin.oracle.is_engaged(sid)
    assert good.push is not None and good.push.paper_rule_engaged()
    assert good.turn_status == "torque_limit"  # the socket caught the head and stalled
    task = twin.new_task(2)
    sid = task.screw_id
    sp = twin.oracle.screw_pose(sid)
    bad = run_insert(twin.backend, (sp[0] + 0.003, sp[1] + 0.001, sp[2], sp[3]))
    assert not twin.oracle.is_engaged(sid)
    assert bad.push is not None and not bad.push.paper_rule_engaged()


def test_unscrew_record_of_a_removal(twin):
    task = twin.new_task(3)
    sid = task.screw_id
    sp = twin.oracle.screw_pose(sid)
    run_insert(twin.backend, sp)
    assert twin.oracle.is_engaged(sid)
    removed = []
    rec = run_unscrew(
        twin.backend, 2 * math.pi * 7, math.pi, 4 * math.pi,
        on_step=lambda i: removed.append(twin.oracle.is_removed(sid)),
    )  # fmt: skip
    assert twin.oracle.is_removed(sid) and removed[-1] and not removed[0]
    assert rec.torque[0] > 2.0  # breakaway
    # The arm follows the screw out (part of its 6 mm rise goes into the spindle's spring).
    assert rec.travel.max() > 0.002
    assert len(removed) == rec.n_steps


def test_vision_sample_labels_follow_the_geometry(twin):
    rng = np.random.default_rng(4)
    task = twin.new_task(4)
    sp = twin.oracle.screw_pose(task.screw_id)
    datagen.place_tool(twin, TcpPose(sp[0], sp[1], sp[2] + 0.03, 0.1))
    tcp = twin.backend.tcp_pose()
    assert abs(tcp.x - sp[0]) < 1e-6 and abs(tcp.z - sp[2] - 0.03) < 1e-6
    samples = [datagen.vision_sample(twin, rng, 4 + i) for i in range(12)]
    for s in samples:
        t = s.truth
        assert s.labels["target_aim"] == (float(t["tip_offset_m"] <= 0.001),)
        above = t["tip_offset_m"] <= 0.005 and 0.008 <= t["tip_height_m"] <= 0.060
        assert s.labels["above_screw"] == (float(above),)
        assert s.record.frame.rgb.shape == (128, 128, 3)
        assert abs(t["wear_tool_x_m"]) < 1e-6  # a new tool: the socket is where the TCP says


def test_vision_mount_frames_move_the_camera_for_that_frame_only(twin):
    # The same pose sampled twice (same rng state): nominal, then with the camera off its
    # mounting: the frame differs beyond the sensor noise, the classifier labels are the same,
    # there is no pose label, and the next task has the camera back where it was.
    nominal = datagen.vision_sample(twin, np.random.default_rng(9), 7)
    mounted = datagen.vision_mount_sample(twin, np.random.default_rng(9), 7)
    assert "vision_pose" in nominal.labels and "vision_pose" not in mounted.labels
    assert mounted.labels == {k: v for k, v in nominal.labels.items() if k != "vision_pose"}
    assert mounted.truth == nominal.truth
    again = datagen.vision_sample(twin, np.random.default_rng(9), 7)

    def moved(a) -> float:  # mean depth change from the nominal frame, m
        return float(np.abs(a.record.frame.depth - nominal.record.frame.depth).mean())

    assert moved(mounted) > 5 * moved(again), (moved(mounted), moved(again))


def test_an_insert_whose_program_cannot_finish_is_drawn_again(twin, monkeypatch):
    """A push test that times out gives no sample: the task is set up afresh and another
    target drawn from the same rng; when every draw fails, the motion error is raised."""
    import pytest

    from nesytamp.execution.backend import MotionResult, MotionStatus
    from nesytamp.execution.probes import ProbeMotionError

    real, calls = datagen.run_insert, []

    def timeout(backend) -> ProbeMotionError:
        result = MotionResult(MotionStatus.TIMEOUT, backend.tcp_pose(), 0.0, 0.0, "settle")
        return ProbeMotionError("push 0 return", result)

    def flaky(backend, pose):
        calls.append(pose)
        if len(calls) == 1:
            raise timeout(backend)
        return real(backend, pose)

    monkeypatch.setattr(datagen, "run_insert", flaky)
    sample = datagen.insert_sample(twin, np.random.default_rng(5), 3)
    assert len(calls) == 2 and calls[0] != calls[1]  # a second, other target
    assert sample.labels["socketed"] in ((0.0,), (1.0,))

    def broken(backend, pose):
        raise timeout(backend)

    monkeypatch.setattr(datagen, "run_insert", broken)
    with pytest.raises(ProbeMotionError, match="push 0 return"):
        datagen.insert_sample(twin, np.random.default_rng(5), 3)
