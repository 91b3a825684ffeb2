"""The paper's five primitives (Table II) as motion programs on a ``RobotBackend``.

Each is registered under its PDDL name in ``PRIMITIVES``; ``make_primitives(config)`` builds the
set the forward flow needs. A primitive never plans and never checks preconditions (the flow
does), never raises for an ordinary outcome (a motion that ends on a limit is a FAILED outcome,
a sensor/simulator fault a FAULT outcome), and leaves what it sensed in ``ctx.logs`` under its
own name for perception to read (``Insert`` → ``InsertRecord``, ``Disassemble`` →
``UnscrewRecord``, ``Mate_force`` → ``ForceProbe``).

FAULT (the task stops in a safe state) is what a primitive reports for: a simulator or sensor
fault (``MotionStatus.FAULT``, a ``SensorFault`` from the camera or the F/T sensor), a
protective stop (``FORCE_LIMIT``: the backend refuses motions until it is reset, as a UR needs
a protective stop acknowledged), and two faults of the screw found by Disassemble's
torque-angle monitoring: a seized screw (the spindle stalled at its torque limit) and a socket
cam-out (the socket lost its grip before the thread was out). Any other motion that ends short
of its program (a timeout, a workspace refusal, a collision in the backend's reduced-speed zone)
is FAILED, and the flow replans.

Heights are relative to the screw pose the tool is aligned to (``ctx.pose_estimate``, z = top
of the head): *hover* = the socket tip ``hover_m`` above it, where the wrist camera sees the
head and where Move and the Mate primitives leave the tool (the state ``above_screw``).

Options (off by default, the paper's behaviour): ``explore_after_failed_alignments = k`` makes
``Mate_force`` run the slower exploratory program of ``nesytamp.execution.exploration`` (several
probes, the medoid estimate) once k alignments of the task have failed (k Mates ran before it);
``insert_floor_from_coarse`` makes Insert descend at least to the pack's CAD head height.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from nesytamp.execution.backend import MotionResult, MotionStatus, SensorFault, TcpPose
from nesytamp.execution.context import TaskContext
from nesytamp.execution.exploration import (
    ExploreConfig,
    count_alignment,
    explore_force,
    failed_alignments,
)
from nesytamp.execution.primitive import OutcomeStatus, Primitive, PrimitiveOutcome
from nesytamp.execution.probes import ProbeMotionError, run_force_probe, run_insert, run_unscrew
from nesytamp.execution.records import UnscrewRecord
from nesytamp.values import Modality, PoseEstimate


@dataclass(frozen=True)
class PrimitiveConfig:
    """Motion parameters of the five primitives (SI units).

    ``hover_m``: socket tip above the head top while hovering (camera view distance follows from
    the camera mounting); ``unscrew_turns``: how far Disassemble turns (thread length / pitch
    plus a margin). The contact programs' own parameters (the Mate_force touches, the Insert
    descent and turns) are the defaults of ``nesytamp.execution.probes``, tuned there, on which
    the force models were pretrained: a primitive must sense exactly as the pretraining did.
    ``explore_after_failed_alignments``: 0 = never explore; k >= 1 = once k alignments of a task
    have failed, Mate_force runs ``explore`` (``nesytamp.execution.exploration``).
    ``vision_refinements``: how many times Mate_vision, once aligned over its estimate, looks
    again from there and re-aligns over the new estimate (0 = the paper's single look).
    """

    hover_m: float = 0.03
    travel_speed_m_s: float = 0.15
    approach_speed_m_s: float = 0.05
    # 7 turns, as the disassembled classifier was pretrained on (nesytamp.pretraining.datagen):
    # 6 free an M6's thread, the seventh is margin. At 6.25 the record sits on the boundary
    # between the pretraining's 6.0-turn (not yet free) and 6.5-turn (free) prefixes.
    unscrew_turns: float = 7.0
    unscrew_speed_rad_s: float = 12.0
    unscrew_torque_limit_nm: float = 10.0
    retract_m: float = 0.03
    # Disassemble's torque-angle-travel monitoring of a socket cam-out. Once the screw has
    # broken loose (its peak torque above ``breakaway_seen_nm``: the M6's 4.5 N·m breakaway
    # measured 5.0-5.5), the thread drives it out for ``thread_turns`` (M6: 6 mm at 1 mm pitch)
    # and the tool follows it up, 0.55 mm per turn on its axial admittance. A whole turn under
    # torque (every step above ``running_torque_min_nm``; the thread's measured 0.7 N·m) in
    # which the tool rose less than ``min_rise_per_turn_m``, ending half a turn or more before
    # the thread is out, means the socket turns without the screw: it lost its grip. In the
    # 1,353 unscrews with a full running turn the twin has recorded (runs, pretraining), the
    # smallest rise over such a turn was 0.55 mm.
    thread_turns: float = 6.0
    breakaway_seen_nm: float = 4.0
    running_torque_min_nm: float = 0.5
    min_rise_per_turn_m: float = 0.0002
    explore_after_failed_alignments: int = 0
    explore: ExploreConfig = field(default_factory=ExploreConfig)
    # Insert's descent reaches at least the pack's CAD head height (the task's coarse pose z,
    # within ~4.5 mm of the true head: a layout height below the head only makes the guarded
    # descent end on the seat force sooner), see ``Insert``. Off = the paper's behaviour (insert
    # at the estimate as it is).
    insert_floor_from_coarse: bool = False
    # Mate_vision looks again from the aligned view this many times (see ``MateVision``). 0 =
    # the paper's primitive: one frame from the hover pose above the previous estimate.
    vision_refinements: int = 0
    # A Mate_force whose centre already failed a probe in this task starts from the layout's
    # pose instead (see ``MateForce``). Off = the paper's: it probes from the estimate again.
    reprobe_from_coarse: bool = False

    def __post_init__(self) -> None:
        for name in ("insert_floor_from_coarse", "reprobe_from_coarse"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(
                    f"PrimitiveConfig.{name} must be a bool, got {getattr(self, name)!r}"
                )
        for name in ("explore_after_failed_alignments", "vision_refinements"):
            k = getattr(self, name)
            if isinstance(k, bool) or not isinstance(k, int) or k < 0:
                raise ValueError(f"PrimitiveConfig.{name} must be an int >= 0, got {k!r}")
        for name in (
            "hover_m",
            "travel_speed_m_s",
            "approach_speed_m_s",
            "unscrew_turns",
            "unscrew_speed_rad_s",
            "unscrew_torque_limit_nm",
            "retract_m",
            "thread_turns",
            "breakaway_seen_nm",
            "running_torque_min_nm",
            "min_rise_per_turn_m",
        ):
            value = getattr(self, name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value > 0):
                raise ValueError(f"PrimitiveConfig.{name} must be a finite number > 0, got {value}")


def hover_pose(pose: tuple[float, float, float, float], hover_m: float) -> TcpPose:
    """The TCP pose hovering ``hover_m`` above screw pose [x, y, z, θ], socket at angle θ."""
    x, y, z, theta = pose
    return TcpPose(x, y, z + hover_m, theta)


# Motion endings that stop the task (see the module docstring); any other non-ok one fails.
_FAULTS = (MotionStatus.FAULT, MotionStatus.FORCE_LIMIT)


def _outcome(result: MotionResult, what: str, ctx: TaskContext, t0: float, **kw):
    """FAILED / FAULT outcome for a motion that did not end as planned, else None."""
    if result.ok:
        return None
    status = OutcomeStatus.FAULT if result.status in _FAULTS else OutcomeStatus.FAILED
    return PrimitiveOutcome(
        status,
        f"{what}: {result.status.value}: {result.message}",
        sim_seconds=ctx.backend.time_s() - t0,
        tcp_after=ctx.backend.tcp_pose(),
        **kw,
    )


def _probe_failure(exc: ProbeMotionError, ctx: TaskContext, t0: float) -> PrimitiveOutcome:
    status = OutcomeStatus.FAULT if exc.status in _FAULTS else OutcomeStatus.FAILED
    return PrimitiveOutcome(
        status, str(exc), sim_seconds=ctx.backend.time_s() - t0, tcp_after=ctx.backend.tcp_pose()
    )


def _fault(ctx: TaskContext, t0: float, message: str, **kw) -> PrimitiveOutcome:
    return PrimitiveOutcome(
        OutcomeStatus.FAULT,
        message,
        sim_seconds=ctx.backend.time_s() - t0,
        tcp_after=ctx.backend.tcp_pose(),
        **kw,
    )


def _sensor_faults_are_faults(execute):
    """Wrap a primitive's ``execute`` so that a ``SensorFault`` (no camera frame, no F/T
    reading) becomes its FAULT outcome, naming the sensor, instead of an exception."""

    @functools.wraps(execute)
    def run(self, ctx: TaskContext) -> PrimitiveOutcome:
        t0 = ctx.backend.time_s()
        try:
            return execute(self, ctx)
        except SensorFault as exc:
            return PrimitiveOutcome(
                OutcomeStatus.FAULT,
                f"sensor fault ({exc.sensor}): {exc}",
                sim_seconds=ctx.backend.time_s() - t0,
            )

    return run


def _done(ctx: TaskContext, t0: float, **kw) -> PrimitiveOutcome:
    return PrimitiveOutcome(
        OutcomeStatus.DONE,
        sim_seconds=ctx.backend.time_s() - t0,
        tcp_after=ctx.backend.tcp_pose(),
        **kw,
    )


def _lift_then_move(ctx: TaskContext, target: TcpPose, cfg: PrimitiveConfig) -> MotionResult:
    """Rise vertically to the target's height first when the tool is lower (it may be resting
    on a head after a failed Insert), then move across: never drag the socket sideways."""
    here = ctx.backend.tcp_pose()
    if here.z < target.z - 1e-4:
        up = ctx.backend.move_tcp(
            TcpPose(here.x, here.y, target.z, here.yaw), cfg.approach_speed_m_s
        )
        if not up.ok:
            return up
    return ctx.backend.move_tcp(target, cfg.travel_speed_m_s)


@dataclass
class Move:
    """Move the tool to hover above the screw's coarse pose (the pack layout's position).

    The coarse pose becomes the task's current estimate (modality SYMBOLIC: no sensor made it).
    """

    config: PrimitiveConfig
    name: str = "Move"

    @_sensor_faults_are_faults
    def execute(self, ctx: TaskContext) -> PrimitiveOutcome:
        t0 = ctx.backend.time_s()
        coarse = PoseEstimate(ctx.task.coarse_pose, Modality.SYMBOLIC)
        res = _lift_then_move(ctx, hover_pose(coarse.pose, self.config.hover_m), self.config)
        if (failed := _outcome(res, "Move", ctx, t0)) is not None:
            return failed
        ctx.pose_estimate = coarse
        return _done(ctx, t0)


@dataclass
class MateVision:
    """Hover above the current estimate, estimate the precise screw pose from one wrist RGB-D
    frame (f_V) and re-align the tool axis over it, at hover height and the estimated hex angle.

    With ``vision_refinements`` = k > 0, the primitive first moves over the estimate at the
    height and yaw it looked from, then looks again k times: a frame with the screw near the
    image centre (where the estimator is most accurate: on the nominal twin the pretrained
    model's p90 planar error there was 0.35 mm, against 1.74 mm from the offset first view) and
    a move over that estimate, the last one at hover height above it. A later look corrects x
    and y only; z and θ stay the first look's. Every estimate is in the outcome's ``estimates``
    (the backward flow labels each); ``pose_estimate`` is the last, the one the tool is aligned
    to."""

    config: PrimitiveConfig
    name: str = "Mate_vision"

    @_sensor_faults_are_faults
    def execute(self, ctx: TaskContext) -> PrimitiveOutcome:
        t0 = ctx.backend.time_s()
        count_alignment(ctx)  # for Mate_force's exploration option
        start = ctx.pose_estimate.pose if ctx.pose_estimate else ctx.task.coarse_pose
        res = _lift_then_move(ctx, hover_pose(start, self.config.hover_m), self.config)
        if (failed := _outcome(res, "Mate_vision hover", ctx, t0)) is not None:
            return failed
        # Later looks are taken from the first look's height and yaw (the views the estimator
        # was trained on: hover above the pack's CAD height, the tool unturned), not from hover
        # above the estimate: its height and angle errors would take the camera further off
        # with every look.
        first = ctx.backend.tcp_pose()
        estimates: list[PoseEstimate] = []
        looks = 1 + self.config.vision_refinements
        for look in range(looks):
            frame = ctx.backend.capture_rgbd()
            estimate = ctx.perception.estimate_pose_vision(frame, ctx)
            if look:
                # A later look corrects the lateral position only: the height and hex angle
                # stay the first look's (from a centred view the estimator's height rose by
                # 2-3 mm and its angle turned, and Mate_force probes from the height it gets).
                _, _, z, theta = estimates[0].pose
                estimate = replace(estimate, pose=(*estimate.pose[:2], z, theta))
            estimates.append(estimate)
            x, y, _, _ = estimate.pose
            target = (
                hover_pose(estimate.pose, self.config.hover_m)
                if look == looks - 1
                else TcpPose(x, y, first.z, first.yaw)
            )
            res = ctx.backend.move_tcp(target, self.config.approach_speed_m_s)
            what = "Mate_vision align" if look == 0 else f"Mate_vision refinement {look}"
            more = {"estimates": tuple(estimates)} if look else {}
            if failed := _outcome(res, what, ctx, t0, pose_estimate=estimate, **more):
                return failed
        ctx.pose_estimate = estimate
        refs = tuple(e.input_ref or "" for e in estimates)
        if len(estimates) == 1:  # the paper's primitive: its outcome exactly as before
            return _done(ctx, t0, pose_estimate=estimate, input_refs=refs)
        return _done(ctx, t0, pose_estimate=estimate, input_refs=refs, estimates=tuple(estimates))


@dataclass
class MateForce:
    """Estimate the precise screw pose from exploratory contacts around the current estimate
    (f_F over a ``ForceProbe``) and re-align the tool axis over it at hover height.

    A probe that stops on an unexpected contact (an estimate so far off that the top touch
    lands beside the head and the next crossing meets it) leaves its centre in
    ``ctx.logs.probe_failed_at``. With ``reprobe_from_coarse``, so does a probe that touched
    nothing (the Mate_force then fails instead of returning an estimate of no contact), and a
    later Mate_force of the task whose centre is one of those starts from the layout's x, y, z
    instead: the same probe from the same centre fails the same way, and the flow would repeat
    it to n_th (6 of 7 of the improved mode's failures in a measured `both_disturbed` run)."""

    config: PrimitiveConfig
    name: str = "Mate_force"

    @_sensor_faults_are_faults
    def execute(self, ctx: TaskContext) -> PrimitiveOutcome:
        t0 = ctx.backend.time_s()
        center = ctx.pose_estimate.pose if ctx.pose_estimate else ctx.task.coarse_pose
        failed_at = ctx.logs.probe_failed_at
        if self.config.reprobe_from_coarse and tuple(center) in failed_at:
            # The probe already failed from this centre and nothing has moved the estimate
            # since: probing from it again would fail again. The layout's pose is the other
            # start the robot has (its hex angle stays the estimate's).
            x, y, z, _ = ctx.task.coarse_pose
            if (x, y, z, center[3]) not in failed_at:
                center = (x, y, z, center[3])
        res = _lift_then_move(ctx, hover_pose(center, self.config.hover_m), self.config)
        if (failed := _outcome(res, "Mate_force hover", ctx, t0)) is not None:
            return failed
        k = self.config.explore_after_failed_alignments
        failed = failed_alignments(ctx)
        count_alignment(ctx)
        if k and failed >= k:
            return self._explore(ctx, center, t0)
        try:
            probe = run_force_probe(ctx.backend, center, ctx.rng)
        except ProbeMotionError as exc:
            failed_at.append(tuple(center))
            return _probe_failure(exc, ctx, t0)
        if self.config.reprobe_from_coarse and not probe.contacted.any():
            # Not one touch met anything: the head is not where the centre says (an estimate
            # beyond the probe's reach, e.g. 20 mm high), and an estimate from this record
            # would only repeat the centre.
            failed_at.append(tuple(center))
            return PrimitiveOutcome(
                OutcomeStatus.FAILED,
                "Mate_force: the probe touched nothing around its centre "
                f"({center[0]:.4f}, {center[1]:.4f}, {center[2]:.4f}): the head is elsewhere",
                sim_seconds=ctx.backend.time_s() - t0,
                tcp_after=ctx.backend.tcp_pose(),
            )
        ctx.logs.records[self.name] = probe
        estimate = ctx.perception.estimate_pose_force(probe, ctx)
        res = _lift_then_move(ctx, hover_pose(estimate.pose, self.config.hover_m), self.config)
        if failed := _outcome(res, "Mate_force align", ctx, t0, pose_estimate=estimate):
            return failed
        ctx.pose_estimate = estimate
        return _done(ctx, t0, pose_estimate=estimate, input_refs=(estimate.input_ref or "",))

    def _explore(self, ctx: TaskContext, center, t0: float) -> PrimitiveOutcome:
        cfg = self.config
        try:
            found = explore_force(
                ctx,
                center,
                cfg.explore,
                lambda c: _lift_then_move(ctx, hover_pose(c, cfg.hover_m), cfg),
            )
        except ProbeMotionError as exc:
            ctx.logs.probe_failed_at.append(tuple(center))
            return _probe_failure(exc, ctx, t0)
        ctx.logs.records[self.name] = found.probe
        estimate = found.estimate
        res = _lift_then_move(ctx, hover_pose(estimate.pose, cfg.hover_m), cfg)
        if failed := _outcome(res, "Mate_force align", ctx, t0, pose_estimate=estimate):
            return failed
        ctx.pose_estimate = estimate
        ctx.logs.explored = estimate
        refs = tuple(e.input_ref or "" for e in found.estimates)
        message = (
            f"exploratory: {len(refs)} probes, spread {found.spread_m * 1e3:.2f} mm, "
            f"kept probe {found.chosen}"
        )
        return _done(ctx, t0, pose_estimate=estimate, input_refs=refs, message=message)


@dataclass
class Insert:
    """Lower the socket along its axis onto the estimated pose while rotating, so the hex
    drops in at a matching angle; then the lateral push test. Whether it engaged is not decided
    here: the flow's effect check asks force perception (``socketed``) — the cross-validation.

    With ``insert_floor_from_coarse`` (improved mode) the insertion height is the lower of the
    estimate's z and the pack's CAD head height. Why: Insert aims ``depth_m`` below the height
    it is given and lets the seat force end the descent, which seats an estimate up to ~4 mm
    too high; a displaced camera puts vision's z higher than that (6.5-10.6 mm in the six
    improved-mode tasks of a 720-task long run that failed this way). The socket then
    grips the head by its top 1-2 mm only: enough for ``socketed`` and to turn the screw out,
    but the unscrew record (the tool sinking onto the head at breakaway, then back down once
    the thread is out) is unlike any the ``disassembled`` classifier learnt, it reads false
    with the screw out, and the task loops to n_th. Both descents are guarded, so aiming lower
    costs time, not force; a lower estimate is kept."""

    config: PrimitiveConfig
    name: str = "Insert"

    @_sensor_faults_are_faults
    def execute(self, ctx: TaskContext) -> PrimitiveOutcome:
        t0 = ctx.backend.time_s()
        if ctx.pose_estimate is None:
            return PrimitiveOutcome(OutcomeStatus.FAILED, "Insert: no pose estimate to insert at")
        x, y, z, th = ctx.pose_estimate.pose
        if self.config.insert_floor_from_coarse:
            z = min(z, ctx.task.coarse_pose[2])
        try:
            record = run_insert(ctx.backend, (x, y, z, th))
        except ProbeMotionError as exc:
            return _probe_failure(exc, ctx, t0)
        ctx.logs.records[self.name] = record
        return _done(ctx, t0, pose_estimate=ctx.pose_estimate)


@dataclass
class Disassemble:
    """Turn the socket counter-clockwise until the screw is out of its thread (a fixed number of
    turns beyond the thread length, stopping early on the torque limit), then lift the tool.

    Torque-angle monitoring, as a nutrunner's: a stall at the torque limit is a seized (or
    jammed) screw and a torque collapse before the thread is out a socket cam-out; both are
    FAULT outcomes naming the cause (nothing a replan could fix: the screw needs a person).
    Otherwise DONE: whether the screw is out is the flow's effect check (``disassembled``)."""

    config: PrimitiveConfig
    name: str = "Disassemble"

    @_sensor_faults_are_faults
    def execute(self, ctx: TaskContext) -> PrimitiveOutcome:
        t0 = ctx.backend.time_s()
        try:
            record = run_unscrew(
                ctx.backend,
                2 * math.pi * self.config.unscrew_turns,
                speed_rad_s=self.config.unscrew_speed_rad_s,
                torque_limit_nm=self.config.unscrew_torque_limit_nm,
            )
        except ProbeMotionError as exc:
            return _probe_failure(exc, ctx, t0)
        ctx.logs.records[self.name] = record
        why = unscrew_fault(record, self.config)
        if why is not None:
            return _fault(ctx, t0, why, pose_estimate=ctx.pose_estimate)
        return _done(ctx, t0, pose_estimate=ctx.pose_estimate)


def unscrew_fault(record: UnscrewRecord, cfg: PrimitiveConfig) -> str | None:
    """Why an unscrew record shows a fault of the screw (seized / jammed, socket cam-out; see
    ``Disassemble``), or None."""
    turns = record.angle / (2.0 * math.pi)
    if record.statuses[-1] == MotionStatus.TORQUE_LIMIT:
        return (
            f"screw seized: the spindle stalled at its torque limit "
            f"{cfg.unscrew_torque_limit_nm:.1f} N·m after {float(turns[-1]):.2f} turns "
            f"(breakaway or thread torque above the tool's limit)"
        )
    peak = int(record.torque.argmax())
    if record.torque[peak] <= cfg.breakaway_seen_nm:
        return None  # never broke a screw loose: nothing to lose (the effect check will tell)
    torque, travel = record.torque, record.travel
    last = cfg.thread_turns - 0.5
    for s in range(peak + 1, record.n_steps):
        e = int(np.searchsorted(turns, turns[s] + 1.0 - 1e-9))  # one turn later
        if e >= record.n_steps or turns[e] > last:
            break
        rise = float(travel[e] - travel[s])
        if torque[s + 1 : e + 1].min() >= cfg.running_torque_min_nm and (
            rise < cfg.min_rise_per_turn_m
        ):
            return (
                f"socket cam-out: the socket turned from {float(turns[s]):.2f} to "
                f"{float(turns[e]):.2f} turns under {float(torque[s + 1 : e + 1].min()):.2f} "
                f"N·m with the tool rising {rise * 1e3:.2f} mm, before the "
                f"{cfg.thread_turns:g} turns of the thread (it lost its grip on the head)"
            )
    return None


PRIMITIVES: dict[str, Callable[[PrimitiveConfig], Primitive]] = {
    "Move": Move,
    "Mate_vision": MateVision,
    "Mate_force": MateForce,
    "Insert": Insert,
    "Disassemble": Disassemble,
}


def make_primitives(config: PrimitiveConfig | None = None) -> dict[str, Primitive]:
    """One instance of every registered primitive, keyed by its PDDL name."""
    config = config or PrimitiveConfig()
    return {name: factory(config) for name, factory in PRIMITIVES.items()}
