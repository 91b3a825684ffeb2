"""Oracle-labelled sensor data from the twin: the pretraining and evaluation data of perception.

Every sample is sensed exactly as the task loop senses it (``capture_rgbd``, ``run_force_probe``,
``run_insert``, ``run_unscrew`` on the twin's ``RobotBackend``) and labelled by the twin's
``PackOracle``: this is the only place perception touches the oracles, and only to label data
for pretraining and evaluation. Labels (``Sample`` conventions): a world pose [x, y, z, θ] for
the pose models, 0.0 / 1.0 for the classifiers.

What the labels mean (ground truth, read from the simulation after the sensing):

- ``vision_pose``, ``force_pose``: the true screw pose (head top centre, hex angle); the vision
  pose model is trained and judged on frames from approach height only
  (``pretrain.at_approach_height``: the socket tip 10-50 mm above the head top);
- each neural predicate (``nesytamp.domain.predicates``): its definition's judgement of the
  oracle's ``ScrewRelation`` right after the sensing (for a vision frame, where the true socket
  tip is; for an Insert, whether the head is engaged after the program and its push test; for
  an unscrew record, whether the screw is free after its last step), on the records of its
  classifier's kind from the generators its definition names.

``vision_mount`` frames are vision frames taken with the wrist camera off its nominal mounting
by a random offset within ``MOUNT_SHIFT_MAX_M`` / ``MOUNT_ROTATION_MAX_RAD`` (a bracket's
tolerance), labelled for the two vision *classifiers* only. The classifiers judge a relation
that the frame shows whatever the mounting — where the socket, which is in view, is relative to
the screw head — so they are taught not to depend on the mounting. The pose estimator is not:
its output is the screw relative to the TCP, which a frame gives only through the camera's
extrinsics (as a calibrated hand-eye pose does on a real cell), so a displaced camera biases it;
that is the disturbance cross-validation by force exists to catch.

Vision frames are taken with the arm placed directly at the sampled pose (joint angles from the
arm's inverse kinematics, at rest), which renders exactly what a move there would show and is
some twenty times faster; frames of a socket resting on the head come from a real guarded
descent. Force records always come from real contact motions.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import mujoco
import numpy as np

from nesytamp.domain.predicates import ScrewRelation, neural_predicates
from nesytamp.errors import NesytampError
from nesytamp.execution.backend import MotionStatus, TcpPose
from nesytamp.execution.primitives import PrimitiveConfig
from nesytamp.execution.probes import ProbeMotionError, run_force_probe, run_insert, run_unscrew
from nesytamp.execution.records import InsertRecord, UnscrewRecord, VisionCapture
from nesytamp.perception.specs import MODEL_SPECS
from nesytamp.sim.disturbances import apply_disturbance, random_unit
from nesytamp.sim.twin import Twin

# The camera-mounting offsets of vision_mount frames: up to 3 mm and 1.5° (uniform magnitudes,
# directions uniform on the sphere).
MOUNT_SHIFT_MAX_M = 0.003
MOUNT_ROTATION_MAX_RAD = math.radians(1.5)
# Disassemble's turns and speed: the disassembled records must look like the loop's.
UNSCREW_TURNS = PrimitiveConfig().unscrew_turns
UNSCREW_STEP_RAD = math.pi / 2  # run_unscrew's default step, as Disassemble uses it
UNSCREW_SPEED_RAD_S = PrimitiveConfig().unscrew_speed_rad_s


class PlacementError(NesytampError, RuntimeError):
    """The arm cannot reach a sampled pose with the tool down (inverse kinematics failed)."""


@dataclass(frozen=True)
class LabelledRecord:
    """One sensed record, its labels (model name -> label) and diagnostic ground truth."""

    record: Any
    labels: dict[str, tuple[float, ...]]
    truth: dict[str, Any]
    task_index: int
    screw_id: str


def place_tool(twin: Twin, tcp: TcpPose) -> None:
    """Put the arm at rest with its nominal TCP at ``tcp`` (data generation only)."""
    ctl = twin.backend.controller
    q = ctl.kin.solve(np.array([tcp.x, tcp.y, tcp.z]), tcp.yaw, ctl.joint_positions())
    if q is None:
        raise PlacementError(f"no tool-down joint solution for {tcp}")
    scene = twin.scene
    d, ix = scene.data, scene.index
    d.qpos[ix.arm_qpos] = q
    d.qvel[ix.arm_dof] = 0.0
    d.ctrl[ix.arm_act] = q
    mujoco.mj_forward(scene.model, d)
    scene.mechanics.after_step(scene.model, d)
    ctl.sync()


def _disc(rng: np.random.Generator, radius: float) -> np.ndarray:
    r = radius * math.sqrt(rng.uniform())
    phi = rng.uniform(0.0, 2 * math.pi)
    return np.array([r * math.cos(phi), r * math.sin(phi)])


def predicate_labels(kind: str, source: str, rel: ScrewRelation) -> dict[str, tuple[float]]:
    """The neural predicates' labels of a record of store ``kind`` made by generator
    ``source``: each predicate whose classifier reads that kind and whose definition names that
    source, judged on ``rel`` (0.0 / 1.0), in definition order."""
    return {
        name: (float(p.holds(rel)),)
        for name, p in neural_predicates().items()
        if source in p.data_sources and MODEL_SPECS[name].record_kind == kind
    }


def _tip_truth(twin: Twin, sid: str) -> dict[str, float]:
    """Where the true socket tip is: relative to the screw axis (world, m), its height above
    the head top, and its offset from the nominal TCP in the tool frame (the tool wear: zero on
    a new tool), which says where the socket really goes when the TCP is sent to a pose."""
    dx, dy, dth = twin.oracle.socket_offset(sid)
    sp = twin.oracle.screw_pose(sid)
    tcp = twin.backend.tcp_pose()
    wx, wy = sp[0] + dx - tcp.x, sp[1] + dy - tcp.y
    c, s = math.cos(tcp.yaw), math.sin(tcp.yaw)
    return {
        "tip_offset_m": math.hypot(dx, dy),
        "tip_dx_m": dx,
        "tip_dy_m": dy,
        "tip_dtheta_rad": dth,
        "tip_height_m": -twin.oracle.insertion(sid),
        "wear_tool_x_m": c * wx + s * wy,
        "wear_tool_y_m": -s * wx + c * wy,
    }


def vision_sample(
    twin: Twin, rng: np.random.Generator, task_index: int, mounting: bool = False
) -> LabelledRecord:
    """One wrist frame from a pose sampled around the true screw, as the task loop meets them.

    Lateral offset of the TCP from the screw axis: 35 % aligned as after a Mate (2-D Gaussian,
    0.35 mm per axis), 45 % as after Move to the coarse pose (3 mm per axis, clipped at 9 mm),
    20 % as after a missed Insert (uniform over a 1.5-5 mm annulus). Height of the socket tip
    above the head top: 10-50 mm (62 %, the approach height Mate_vision looks from), 0.5-8 mm
    (18 %), 50-90 mm (12 %), or resting on the head after a guarded descent (8 %). Tool yaw
    uniform in [-45°, 75°] (Move's 0, Mate's hex angle in ±30°, the probe's and Insert's
    θ - 15°, with margin).

    ``mounting``: the camera sits off its nominal mounting for this frame (a ``vision_mount``
    frame, see the module docstring; no ``vision_pose`` label). The next task restores it.
    """
    task = twin.new_task(task_index)
    sid = task.screw_id
    sp = twin.oracle.screw_pose(sid)
    u = rng.uniform()
    if u < 0.35:
        d = rng.normal(0.0, 0.00035, 2)
    elif u < 0.80:
        d = np.clip(rng.normal(0.0, 0.003, 2), -0.009, 0.009)
    else:
        r, phi = rng.uniform(0.0015, 0.005), rng.uniform(0, 2 * math.pi)
        d = np.array([r * math.cos(phi), r * math.sin(phi)])
    yaw = rng.uniform(-math.pi / 4, 5 * math.pi / 12)
    mode = rng.uniform()
    x, y = sp[0] + d[0], sp[1] + d[1]
    if mode < 0.08:
        place_tool(twin, TcpPose(x, y, sp[2] + 0.003, yaw))
        res = twin.backend.guarded_move(TcpPose(x, y, sp[2] - 0.005, yaw), 10.0, 0.01)
        if res.status not in (MotionStatus.CONTACT, MotionStatus.REACHED):
            raise ProbeMotionError("vision contact descent", res)
    else:
        h = (
            rng.uniform(0.0005, 0.008)
            if mode < 0.26
            else rng.uniform(0.050, 0.090)
            if mode < 0.38
            else rng.uniform(0.010, 0.050)
        )
        place_tool(twin, TcpPose(x, y, sp[2] + h, yaw))
    if mounting:  # drawn after the pose: the same rng state samples the same pose
        shift = random_unit(rng, 3) * rng.uniform(0.0, MOUNT_SHIFT_MAX_M)
        rotation = random_unit(rng, 3) * rng.uniform(0.0, MOUNT_ROTATION_MAX_RAD)
        state = replace(
            twin.disturbance,
            camera_shift=tuple(float(v) for v in shift),
            camera_rotation=tuple(float(v) for v in rotation),
        )
        apply_disturbance(twin.scene.model, state)
    frame = twin.backend.capture_rgbd()
    capture = VisionCapture(frame, twin.backend.tcp_pose())
    truth = _tip_truth(twin, sid)
    source = "vision_mount" if mounting else "vision"
    labels: dict[str, tuple[float, ...]] = dict(
        predicate_labels(VisionCapture.KIND, source, twin.oracle.relation(sid))
    )
    if not mounting:
        labels["vision_pose"] = tuple(sp)
    return LabelledRecord(capture, labels, truth, task_index, sid)


def vision_mount_sample(twin: Twin, rng: np.random.Generator, task_index: int) -> LabelledRecord:
    """A vision frame with the camera off its nominal mounting (``vision_sample``)."""
    return vision_sample(twin, rng, task_index, mounting=True)


def probe_sample(twin: Twin, rng: np.random.Generator, task_index: int) -> LabelledRecord:
    """A force probe around an estimate off the true screw by up to 7 mm laterally (uniform
    over the disc), ±8 mm in height and ±0.3 rad in angle: the errors Mate_force starts from
    (a vision estimate under camera displacement is several mm off, in z too)."""
    task = twin.new_task(task_index)
    sid = task.screw_id
    sp = twin.oracle.screw_pose(sid)
    d = _disc(rng, 0.007)
    center = (
        sp[0] + d[0],
        sp[1] + d[1],
        sp[2] + rng.uniform(-0.008, 0.008),
        sp[3] + rng.uniform(-0.3, 0.3),
    )
    place_tool(twin, TcpPose(center[0], center[1], center[2] + 0.03, center[3]))
    probe = run_force_probe(twin.backend, center, rng)
    truth = {"center_error_m": float(np.hypot(*d)), **_tip_truth(twin, sid)}
    return LabelledRecord(probe, {"force_pose": tuple(sp)}, truth, task_index, sid)


def _insert_pose(rng: np.random.Generator, sp, near: float) -> tuple[float, ...]:
    """An Insert target off the true pose: within 0.8 mm with probability ``near`` (mostly
    engages), else 0.8-3 mm (mostly fails); ±0.5 rad in angle, ±3 mm in height (Insert's
    guarded descent finds the head top from an estimate that far off)."""
    r = 0.0008 * math.sqrt(rng.uniform()) if rng.uniform() < near else rng.uniform(0.0008, 0.003)
    phi = rng.uniform(0, 2 * math.pi)
    return (
        sp[0] + r * math.cos(phi),
        sp[1] + r * math.sin(phi),
        sp[2] + rng.uniform(-0.003, 0.003),
        sp[3] + rng.uniform(-0.5, 0.5),
    )


# Draws of an Insert target before an insert sample gives up (``insert_sample``).
INSERT_ATTEMPTS = 3


def insert_sample(
    twin: Twin,
    rng: np.random.Generator,
    task_index: int,
    near: float = 0.5,
    source: str = "insert",
) -> LabelledRecord:
    """One Insert (with push test) at a target sampled by ``_insert_pose``.

    A target whose program cannot finish (a motion of the push test that times out, as a
    socket wedged on a tilted or worn head can make it) yields no record: the task is set up
    afresh and another target drawn from the same ``rng`` (so the data stay a function of the
    seed), up to ``INSERT_ATTEMPTS`` draws; then the last ``ProbeMotionError`` is raised."""
    for attempt in range(INSERT_ATTEMPTS):
        task = twin.new_task(task_index)
        sid = task.screw_id
        sp = twin.oracle.screw_pose(sid)
        pose = _insert_pose(rng, sp, near)
        place_tool(twin, TcpPose(pose[0], pose[1], sp[2] + 0.02, pose[3]))
        try:
            rec = run_insert(twin.backend, pose)
            break
        except ProbeMotionError:
            if attempt == INSERT_ATTEMPTS - 1:
                raise
    truth = {
        "target_error_m": math.hypot(pose[0] - sp[0], pose[1] - sp[1]),
        **_tip_truth(twin, sid),
    }
    labels = predicate_labels(InsertRecord.KIND, source, twin.oracle.relation(sid))
    return LabelledRecord(rec, labels, truth, task_index, sid)


def unscrew_samples(
    twin: Twin, rng: np.random.Generator, task_index: int, prefix_every: int = 2
) -> list[LabelledRecord]:
    """An Insert (near the screw: 85 % engage) then a 7-turn unscrew in quarter-turn steps.

    Gives the Insert as a ``socketed`` sample, the whole unscrew record and its prefixes (every
    ``prefix_every`` steps: a Disassemble cut short, or one of fewer turns) as ``disassembled``
    samples, each labelled by whether the screw was free after that step. An Insert that missed
    gives the free-spinning negative records. An unscrew ended by a protective stop yields the
    Insert sample only."""
    first = insert_sample(twin, rng, task_index, near=0.85, source="unscrew")
    sid = first.screw_id
    engaged = twin.oracle.is_engaged(sid)
    after_step: list[ScrewRelation] = []
    try:
        rec = run_unscrew(
            twin.backend,
            2 * math.pi * UNSCREW_TURNS,
            UNSCREW_STEP_RAD,
            UNSCREW_SPEED_RAD_S,
            on_step=lambda _i: after_step.append(twin.oracle.relation(sid)),
        )
    except ProbeMotionError as exc:
        if exc.status is not MotionStatus.FORCE_LIMIT:
            raise
        # A protective stop (the socket pressing on a head it did not catch as the breakaway
        # torque builds: ~1 in 12 here) ends the program as it would end Disassemble. The
        # Insert before it is still a valid socketed sample; the cut-off unscrew is not kept.
        return [first]
    out = [first]
    for m in [*range(prefix_every, rec.n_steps, prefix_every), rec.n_steps]:
        part = (
            rec
            if m == rec.n_steps
            else UnscrewRecord(rec.angle[:m], rec.torque[:m], rec.travel[:m], rec.statuses[:m])
        )
        truth = {
            "steps": m,
            "travel_m": float(rec.travel[m - 1]),
            "engaged": float(engaged),
        }
        labels = predicate_labels(UnscrewRecord.KIND, "unscrew", after_step[m - 1])
        out.append(LabelledRecord(part, labels, truth, task_index, sid))
    return out


Generator = Callable[[Twin, np.random.Generator, int], LabelledRecord | list[LabelledRecord]]
GENERATORS: dict[str, Generator] = {
    "vision": vision_sample,
    "vision_mount": vision_mount_sample,
    "probe": probe_sample,
    "insert": insert_sample,
    "unscrew": unscrew_samples,
}
