"""Write one task as a Rerun recording (``.rrd``): camera, force, poses, predicates and the
flow's events on one timeline of robot time.

Timeline ``robot_time``: seconds of the backend's clock since the task started (the
telemetry's zero). Entities (world frame = the pack frame, z up, metres; see
``execution.backend``):

- ``camera/rgb`` (``Image``) and ``camera/depth`` (``DepthImage``, metres): every wrist frame
  perception read, at its capture time;
- ``telemetry/wrench`` (``Scalars``, 6 series Fx Fy Fz Tx Ty Tz, N and N·m, sensor frame) and
  ``telemetry/tcp`` (``Scalars``: x, y, z in m, yaw in rad), the task's telemetry
  (``execution.telemetry``, 50 Hz);
- ``world/tcp`` (``Transform3D``: the socket tip, with axes), the same samples in 3-D;
- ``world/estimates/vision`` and ``world/estimates/force`` (``Points3D``): every screw-pose
  estimate a Mate made, labelled with its model version, when its step ended;
- ``grading/oracle_pose`` (``Points3D``) and ``grading/predicates/<name>`` (``Scalars``, 1 =
  true): the twin's truth for the same inputs, kept apart under ``grading/`` because only
  grading may read it — nothing in the loop ever saw it;
- ``predicates/<name>/p_true`` and ``predicates/<name>/value`` (``Scalars``): every neural
  predicate value perceived, with its confidence, when it was perceived (a precondition right
  after its check, an effect right after its verification);
- ``events`` (``TextLog``): each plan, each step (INFO), each mismatch and replan (WARN), the
  task's end; ``events/replans`` (``Scalars``): the replan count n over the task.

A default blueprint puts the images, the wrench and predicate plots, the 3-D view and the log
side by side. The recording id is the run's directory name and the task id, and no wall-clock
timeline is written, so the same task gives the same recording's contents.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nesytamp.errors import NesytampError
from nesytamp.trace import StepKind, StepRecord
from nesytamp.values import Modality, PredicateValue
from nesytamp.viewer.task_view import TaskView

TIMELINE = "robot_time"
APPLICATION_ID = "nesytamp"
WRENCH_NAMES = ("Fx", "Fy", "Fz", "Tx", "Ty", "Tz")
TCP_NAMES = ("x", "y", "z", "yaw")


class RerunUnavailable(NesytampError, ImportError):
    """rerun-sdk is not installed (it is installed by ``make venv``: ``.[dev,viewer]``)."""


def import_rerun() -> Any:
    """The ``rerun`` module, or ``RerunUnavailable`` saying how to install it."""
    try:
        import rerun
    except ImportError as exc:
        raise RerunUnavailable(
            f"writing a Rerun recording needs rerun-sdk ({exc}); install it with "
            "`pip install 'nesytamp[viewer]'` (make venv does)"
        ) from None
    return rerun


@dataclass(frozen=True)
class RecordingSummary:
    """What a written recording holds: its path and the rows logged per entity path."""

    path: Path
    task_id: str
    rows: dict[str, int]


def _step_times(view: TaskView) -> np.ndarray:
    steps = view.telemetry.steps
    if steps.shape[0] != len(view.trace.steps):
        raise ValueError(
            f"task {view.index}: telemetry marks {steps.shape[0]} steps, the trace has "
            f"{len(view.trace.steps)}"
        )
    return steps.astype(float)


def _step_text(step: StepRecord) -> tuple[str, str]:
    """(level, text) of a step's end."""
    if step.kind is StepKind.PRECONDITION_FAILED:
        return "WARN", (
            f"{step.primitive}: NOT RUN, preconditions {list(step.failed_preconditions)} "
            "do not hold → replan"
        )
    assert step.outcome is not None
    if step.outcome.status != "done":
        return "WARN", f"{step.primitive}: {step.outcome.status}: {step.outcome.message} → replan"
    check = step.effect_check
    if check is not None and check.observed:
        obs = ", ".join(
            f"{n}={'T' if v.value else 'F'} ({v.modality} {v.confidence:.2f})"
            for n, v in check.observed.items()
        )
        if not check.ok:
            return "WARN", f"{step.primitive}: verified {obs} → MISMATCH → replan"
        return "INFO", f"{step.primitive}: done; verified {obs}"
    return "INFO", f"{step.primitive}: done"


class _Log:
    """Counts the rows logged per entity (the summary, and what the read-back test checks)."""

    def __init__(self, rr: Any, rec: Any) -> None:
        self.rr, self.rec = rr, rec
        self.rows: dict[str, int] = {}

    def at(self, entity: str, t: float, *archetypes: Any) -> None:
        self.rec.set_time(TIMELINE, duration=float(t))
        self.rec.log(entity, *archetypes)
        self.rows[entity] = self.rows.get(entity, 0) + 1

    def columns(self, entity: str, t: np.ndarray, columns: Any) -> None:
        if len(t) == 0:
            return
        index = self.rr.TimeColumn(TIMELINE, duration=t.astype(float))
        self.rec.send_columns(entity, indexes=[index], columns=columns)
        self.rows[entity] = self.rows.get(entity, 0) + len(t)

    def static(self, entity: str, *archetypes: Any) -> None:
        self.rec.log(entity, *archetypes, static=True)


def _blueprint(rr: Any) -> Any:
    import rerun.blueprint as rrb

    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Vertical(
                rrb.Spatial2DView(origin="camera/rgb", name="wrist RGB"),
                rrb.Spatial2DView(origin="camera/depth", name="wrist depth (m)"),
            ),
            rrb.Vertical(
                rrb.TimeSeriesView(origin="telemetry/wrench", name="F/T wrench (N, N·m)"),
                rrb.TimeSeriesView(origin="predicates", name="predicates: p_true and value"),
                rrb.TimeSeriesView(origin="telemetry/tcp", name="TCP (m, rad)"),
            ),
            rrb.Vertical(
                rrb.Spatial3DView(
                    origin="/",
                    contents=["world/**", "grading/oracle_pose"],
                    name="TCP, estimates, oracle (grading)",
                ),
                rrb.TextLogView(origin="events", name="plans, steps, replans"),
            ),
        ),
        collapse_panels=True,
    )


def _perceived(view: TaskView, times: np.ndarray) -> list[tuple[float, PredicateValue]]:
    """Every perceived (sensed) predicate value with the time it was perceived, each value
    once: one the flow reused from an earlier check is not perceived again."""
    seen: set[tuple[str, str]] = set()
    out = []
    for k, step in enumerate(view.trace.steps):
        groups = [(times[k, 0], step.preconditions.values())]
        if step.effect_check is not None:
            groups.append((times[k, 1], step.effect_check.observed.values()))
        for t, values in groups:
            for v in values:
                if not v.input_ref or (v.input_ref, v.name) in seen:
                    continue
                seen.add((v.input_ref, v.name))
                out.append((float(t), v))
    return out


def write_task_recording(view: TaskView, path: Path | str) -> RecordingSummary:
    """Write ``view`` as a Rerun recording at ``path`` (module docstring)."""
    rr = import_rerun()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    trace, tel = view.trace, view.telemetry
    times = _step_times(view)
    rec = rr.RecordingStream(APPLICATION_ID, recording_id=f"{view.run.name}/{trace.task_id}")
    rec.set_log_time_enabled(False)  # wall-clock time: the same task, the same contents
    rec.save(str(path), default_blueprint=_blueprint(rr))
    log = _Log(rr, rec)

    log.static("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP)
    log.static("world/tcp", rr.TransformAxes3D(0.05))
    log.static("telemetry/wrench", rr.SeriesLines(names=list(WRENCH_NAMES)))
    log.static("telemetry/tcp", rr.SeriesLines(names=list(TCP_NAMES)))
    log.static(
        "grading",
        rr.TextDocument("The twin's truth (oracle): for grading only; the loop never reads it."),
    )

    # telemetry
    log.columns("telemetry/wrench", tel.t, rr.Scalars.columns(scalars=tel.wrench.astype(float)))
    log.columns("telemetry/tcp", tel.t, rr.Scalars.columns(scalars=tel.tcp.astype(float)))
    yaw = tel.tcp[:, 3].astype(float)
    axis_angle = [rr.RotationAxisAngle(axis=[0.0, 0.0, 1.0], radians=float(a)) for a in yaw]
    log.columns(
        "world/tcp",
        tel.t,
        rr.Transform3D.columns(
            translation=tel.tcp[:, :3].astype(float), rotation_axis_angle=axis_angle
        ),
    )

    # camera frames
    for f in view.frames:
        t = view.since_start(f.capture.frame.stamp_s)
        log.at("camera/rgb", t, rr.Image(np.asarray(f.capture.frame.rgb)))
        log.at("camera/depth", t, rr.DepthImage(np.asarray(f.capture.frame.depth), meter=1.0))

    # pose estimates, and the oracle's pose for the same inputs (grading)
    truth = view.truth
    for k, step in enumerate(trace.steps):
        if step.outcome is None:
            continue
        for est in step.outcome.all_estimates():
            if est.modality not in (Modality.VISION, Modality.FORCE):
                continue
            label = f"{est.modality} {est.model_version or ''} after {step.primitive}".strip()
            log.at(
                f"world/estimates/{est.modality}",
                times[k, 1],
                rr.Points3D([est.pose[:3]], labels=[label], radii=0.001),
            )
            if truth is not None and est.input_ref in truth.poses:
                true = truth.poses[est.input_ref]
                log.at(
                    "grading/oracle_pose",
                    times[k, 1],
                    rr.Points3D([true[:3]], labels=["oracle (grading only)"], radii=0.001),
                )

    # predicates
    for t, v in _perceived(view, times):
        base = f"predicates/{v.name}"
        log.at(f"{base}/p_true", t, rr.Scalars([v.p_true]))
        log.at(f"{base}/value", t, rr.Scalars([float(v.value)]))
        if truth is not None and (v.input_ref, v.name) in truth.predicates:
            true = truth.predicates[(v.input_ref, v.name)]
            log.at(f"grading/predicates/{v.name}", t, rr.Scalars([float(true)]))

    # events: plans, steps, mismatches and replans, the end
    log.at("events", 0.0, rr.TextLog(f"plan 0: {' → '.join(trace.plans[0])}", level="INFO"))
    log.at("events/replans", 0.0, rr.Scalars([0.0]))
    plan_no = 1
    for k, step in enumerate(trace.steps):
        start = f"n={step.replans_before} {step.primitive}"
        log.at("events", times[k, 0], rr.TextLog(start, level="INFO"))
        level, text = _step_text(step)
        log.at("events", times[k, 1], rr.TextLog(text, level=level))
        if step.failed:
            log.at("events/replans", times[k, 1], rr.Scalars([float(step.replans_before + 1)]))
            if plan_no < len(trace.plans):
                plan = " → ".join(trace.plans[plan_no])
                log.at("events", times[k, 1], rr.TextLog(f"replan {plan_no}: {plan}", level="WARN"))
                plan_no += 1
    end = max([0.0, *tel.t[-1:].tolist(), *times[:, 1].tolist()])  # the last thing logged
    level = "INFO" if trace.success else "ERROR"
    log.at("events", end, rr.TextLog(f"task {trace.status} with n={trace.replans}", level=level))
    rec.flush()
    rec.disconnect()
    return RecordingSummary(path, trace.task_id, dict(log.rows))


__all__ = ["RecordingSummary", "RerunUnavailable", "write_task_recording"]
