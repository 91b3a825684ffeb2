"""One task of a finished run, gathered for viewing: its trace, its telemetry, the camera
frames perception read, and the oracle's truth for them (grading only).

Everything comes from the run directory (``ClosedLoopRun``'s files): ``tasks.jsonl`` and
``traces.jsonl`` (the task and its trace), ``sensors.sqlite`` (the telemetry record the task
row refers to, and the ``rgbd`` captures the trace's vision values refer to) and
``truth.json`` (the true screw pose and predicate values per input, which the twin's oracle
wrote while the run went; a real cell has none and views without them). Nothing is re-run.

A record the retention policy has dropped (``learning.retention``) gives that policy's
``RecordDroppedError``, naming the task.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from nesytamp.errors import NesytampError
from nesytamp.execution.records import VisionCapture
from nesytamp.execution.telemetry import TelemetryRecord
from nesytamp.experiments.results import RunResults
from nesytamp.learning.grading import TruthLog
from nesytamp.perception.store import RecordDroppedError, SensorStore
from nesytamp.trace import Trace, trace_from_dict
from nesytamp.values import Modality


class ViewError(NesytampError, ValueError):
    """A task cannot be viewed: not in the run, or the run lacks what viewing needs."""


@dataclass(frozen=True)
class Frame:
    """A wrist RGB-D capture perception read: its store ref and the capture."""

    ref: str
    capture: VisionCapture


@dataclass(frozen=True)
class TaskView:
    """What a viewer shows of task ``index`` of the run at ``run``.

    ``task``: the task's ``tasks.jsonl`` row; ``trace``: its ``Trace``; ``telemetry``: its
    ``TelemetryRecord`` (times in s since ``telemetry.start_s``, the backend clock at the
    task's start); ``frames``: every ``rgbd`` capture the trace refers to, in capture order;
    ``truth``: the oracle's truth log of the run (None when the run has none).
    """

    run: Path
    index: int
    task: dict
    trace: Trace
    telemetry: TelemetryRecord
    frames: tuple[Frame, ...]
    truth: TruthLog | None

    def since_start(self, robot_time_s: float) -> float:
        """A time of the backend's clock as seconds since the task started."""
        return float(robot_time_s) - self.telemetry.start_s


def _vision_refs(trace: Trace) -> list[str]:
    """The ``rgbd`` refs the trace's vision values and pose estimates came from, first-seen
    order."""
    refs: dict[str, None] = {}
    for step in trace.steps:
        values = [*step.preconditions.values()]
        if step.effect_check is not None:
            values += step.effect_check.observed.values()
        for v in values:
            if v.modality is Modality.VISION and v.input_ref:
                refs.setdefault(v.input_ref)
        if step.outcome is not None:
            for est in step.outcome.all_estimates():
                if est.modality is Modality.VISION and est.input_ref:
                    refs.setdefault(est.input_ref)
    return [r for r in refs if r.startswith(f"{VisionCapture.KIND}:")]


def load_task_view(run_dir: Path | str, index: int) -> TaskView:
    """Task ``index`` of the run in ``run_dir`` (module docstring); ``ViewError`` when the task
    is not there or the run recorded no telemetry, ``RecordDroppedError`` when the retention
    policy dropped a record it needs."""
    run = Path(run_dir)
    results = RunResults.load(run)
    rows = [t for t in results.tasks if int(t["index"]) == index]
    if not rows:
        known = [int(t["index"]) for t in results.tasks]
        span = f"{min(known)}-{max(known)}" if known else "none"
        raise ViewError(f"{run}: no task {index} (the run has tasks {span})")
    row = rows[0]
    traces = [t for t in results.traces() if t["task_id"] == row["task_id"]]
    if not traces:
        raise ViewError(f"{run}: traces.jsonl has no trace of {row['task_id']}")
    trace = trace_from_dict(traces[-1])
    if not row.get("telemetry"):
        raise ViewError(
            f"{run}: task {index} has no telemetry record (tasks.jsonl 'telemetry'): the run "
            "was made before tasks recorded their telemetry; re-run it to view it"
        )
    store = SensorStore(run / "sensors.sqlite")
    try:
        stored = store.get(row["telemetry"])
        telemetry = TelemetryRecord.from_arrays(stored.arrays, stored.meta)
        frames = []
        for ref in _vision_refs(trace):
            s = store.get(ref)
            frames.append(Frame(ref, VisionCapture.from_arrays(s.arrays, s.meta)))
    except RecordDroppedError as exc:
        raise RecordDroppedError(f"task {index} of {run} cannot be viewed: {exc}") from None
    finally:
        store.close()
    frames.sort(key=lambda f: f.capture.frame.stamp_s)
    truth_path = run / "truth.json"
    truth = TruthLog.load(truth_path) if truth_path.exists() else None
    return TaskView(run, index, row, trace, telemetry, tuple(frames), truth)


__all__ = ["Frame", "TaskView", "ViewError", "load_task_view"]
