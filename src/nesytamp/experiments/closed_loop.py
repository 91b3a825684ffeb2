"""One closed-loop run on the twin: tasks through the forward flow, the backward learning flow
after each, background model updates, and everything recorded to disk.

    run = ClosedLoopRun(RunConfig(seed=0, scenario="all"), out=Path("runs/exp"))
    summary = run.run()          # per-iteration SUS / n̄, written under out/

Wiring (what each part may see):

    Twin ──backend──► primitives, NeuralPerception ──► ForwardFlow ──trace──► LearningHook
      │                                                     │                   (backward flow
      └──oracle──► GradingHook (truth log; read only by grading after the fact)  → buffers →
                   harness: was the screw really removed?                        updater)

The flow, perception and learning get the backend only; the oracle goes to the grading hook
and the harness's removal check, which grade and never label.

On disk, under ``out``: ``config.json`` (run config, seed, code version), ``tasks.jsonl`` (one
record per task), ``traces.jsonl`` (the full trace of each task, ``nesytamp.trace`` JSON form),
``metrics.json`` (SUS and n̄ per iteration, label precision per rule, pose errors),
``updates.json`` (every background update: model, version, samples, duration, promoted or not),
``models/`` (the model registry: every version with its lineage), ``buffer.sqlite`` (the sample
buffers), ``sensors.sqlite`` (every sensed input, and each task's telemetry:
``execution.telemetry``), ``truth.json`` (the graded truth per input),
``priors.json`` (a mode with transition priors: each key's outcomes and prior);
with ``return_nominal``, ``forgetting.json`` and ``return_nominal/`` (the two frozen runs).
"""

from __future__ import annotations

import json
import math
import shutil
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nesytamp.errors import NesytampError
from nesytamp.execution.backend import RGBDFrame
from nesytamp.execution.context import Perception, PerceptionWrapper, TaskContext
from nesytamp.execution.exploration import ExplorationTrust
from nesytamp.execution.primitives import PrimitiveConfig, make_primitives
from nesytamp.execution.records import FT_ARRAYS
from nesytamp.execution.telemetry import StepClock, TelemetryBackend
from nesytamp.experiments.grading import GradingHook
from nesytamp.experiments.metrics import TaskOutcome, per_iteration
from nesytamp.experiments.modes import (
    capture_tolerance,
    learning_mode,
    make_mode_anchor,
    make_replay,
    primitive_config,
    rule_options,
)
from nesytamp.experiments.sensing import sensing_variant
from nesytamp.forward_flow import FlowConfig, ForwardFlow
from nesytamp.learning.backward import BackwardFlow
from nesytamp.learning.buffer import SampleBuffer
from nesytamp.learning.grading import precision
from nesytamp.learning.hook import LearningHook
from nesytamp.learning.retention import RecordHolder, RetentionPolicy, TrainingData
from nesytamp.learning.rules.geometric import GeometryConfig
from nesytamp.learning.samples import model_kinds
from nesytamp.learning.training.priors import PriorFusion
from nesytamp.learning.training.updater import perception_updater
from nesytamp.perception.checkpoint import code_version
from nesytamp.perception.features import vision_window
from nesytamp.perception.neural import NeuralPerception
from nesytamp.perception.registry import ModelRegistry
from nesytamp.perception.store import SensorStore
from nesytamp.perception.training import finetune_policy
from nesytamp.planning.planner import UPPlanner
from nesytamp.sim.disturbances import DisturbanceConfig, preset
from nesytamp.sim.twin import Twin
from nesytamp.trace import TaskStatus, trace_to_dict
from nesytamp.values import PoseEstimate, PredicateValue

DEFAULT_PRETRAINED = Path("runs/pretrain")


class RunError(NesytampError, RuntimeError):
    """The run cannot start (missing pretrained models, output directory in use...)."""


@dataclass(frozen=True)
class RunConfig:
    """One run. ``iterations``: stop once this many iterations have been seen (iteration k =
    tasks that started with k model updates applied); ``tasks_last_iteration``: how many tasks
    the last iteration runs — on the final models: once it starts no further update is started
    (samples are still collected), so it is not cut short by an update that a fast-collecting
    rule set would trigger within it; ``max_tasks`` bounds the run whatever happens.
    ``learning=False`` freezes the models (the no-continual-learning ablation). ``mode`` names a
    row of ``nesytamp.experiments.modes.MODES`` (rule set, validation gate, replay, exploratory
    fallback): ``paper`` is the paper's loop exactly, ``improved`` the project's.
    ``sensing`` names a row of ``nesytamp.experiments.sensing.SENSING``: ``both`` (the paper),
    or the ``vision_only`` / ``force_only`` ablations. ``sync_updates``: after a task that
    started a model update, wait for it before the next task, so which task first runs on the
    new version no longer depends on wall time (runs become bit-reproducible whatever the
    machine's load; off = the paper's background updates). ``return_nominal``: after the run,
    this many tasks on the nominal twin with the pretrained and then with the final models,
    frozen, to measure forgetting (``nesytamp.experiments.forgetting``; 0 = not measured).
    ``finetune`` names the update's training policy (epochs, rate per model kind) in
    ``nesytamp.perception.training.FINETUNE_POLICIES``. ``domain``: the PDDL file the run
    plans with (its ``<stem>.json`` metadata beside it; None: the packaged domain).
    ``retention_tasks``: the sensor store drops unreferenced records older than this many
    tasks (``nesytamp.learning.retention``; 0 keeps every record), except the training samples
    of each served version and its ``retention_ancestors`` nearest ancestors (and every record
    the updates may still read). ``compact_store``: the sensor store keeps of each wrist frame
    only the square the vision models read and rounds the F/T traces to float32
    (``perception.store``; every vision feature as sensed, the force models' within float32
    rounding); False keeps every record as sensed. ``depth_quantum_m``: store
    the wrist depth in this step (metres; e.g. ``perception.store.DEPTH_QUANTUM_M``, 0.01 mm:
    0.43 of the lossless bytes) instead of losslessly (None); the loop's own decisions are
    unchanged, but the backward flow and the updates read the stored frames (see
    ``perception.store``)."""

    seed: int = 0
    scenario: str = "all"
    disturbance: DisturbanceConfig | None = None  # overrides the preset named by ``scenario``
    iterations: int = 4
    tasks_last_iteration: int = 40
    max_tasks: int = 600
    n_th: int = 10
    threshold: int = 75
    mode: str = "paper"
    learning: bool = True
    pretrained: str = str(DEFAULT_PRETRAINED)
    sensing: str = "both"
    sync_updates: bool = False
    return_nominal: int = 0
    finetune: str = "default"  # a row of perception.training.FINETUNE_POLICIES
    domain: str | None = None  # a PDDL file, its metadata beside it; None: the packaged one
    retention_tasks: int = RetentionPolicy().keep_tasks  # 0: the sensor store keeps everything
    retention_ancestors: int = RetentionPolicy().keep_ancestors
    compact_store: bool = True  # False: every record as sensed
    depth_quantum_m: float | None = None  # None: depth stored losslessly

    def __post_init__(self) -> None:
        for name in ("iterations", "tasks_last_iteration", "max_tasks", "n_th", "threshold"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"RunConfig.{name} must be an int >= 1, got {v!r}")
        for name in ("seed", "return_nominal", "retention_tasks", "retention_ancestors"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 0:
                raise ValueError(f"RunConfig.{name} must be an int >= 0, got {v!r}")
        q = self.depth_quantum_m
        if q is not None and (isinstance(q, bool) or not isinstance(q, float) or not 0 < q < 1e-3):
            raise ValueError(f"RunConfig.depth_quantum_m must be None or in (0, 1e-3) m, got {q!r}")
        learning_mode(self.mode)  # KeyError listing the modes
        sensing_variant(self.sensing)  # KeyError listing the variants
        finetune_policy(self.finetune)  # KeyError listing the policies
        for name in ("learning", "sync_updates", "compact_store"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"RunConfig.{name} must be a bool, got {getattr(self, name)!r}")

    def disturbance_config(self) -> DisturbanceConfig:
        return self.disturbance if self.disturbance is not None else preset(self.scenario)


@dataclass
class TaskRecord:
    """What the harness keeps of one task (``tasks.jsonl``)."""

    index: int
    task_id: str
    screw_id: str
    iteration: int
    status: str
    replans: int
    removed: bool  # graded by the oracle: was the screw really out at the end?
    plans: list[list[str]]
    served: dict[str, str | None]
    samples: int
    sim_s: float
    wall_s: float
    wall_perception_s: float = 0.0
    message: str = ""
    verdicts: dict[str, int] = field(default_factory=dict)
    telemetry: str | None = None  # the sensor store's ref of the task's TelemetryRecord


class TimedPerception(PerceptionWrapper):
    """Measures perception's share of the wall time (``seconds``; benchmarks, reports)."""

    def __init__(self, inner: Perception) -> None:
        super().__init__(inner)
        self.seconds = 0.0

    def _time(self, fn: Callable[..., Any], *args: Any) -> Any:
        t0 = time.perf_counter()
        try:
            return fn(*args)
        finally:
            self.seconds += time.perf_counter() - t0

    def evaluate(self, predicate: str, ctx: TaskContext) -> PredicateValue | None:
        return self._time(self.inner.evaluate, predicate, ctx)

    def estimate_pose_vision(self, frame: RGBDFrame, ctx: TaskContext) -> PoseEstimate:
        return self._time(self.inner.estimate_pose_vision, frame, ctx)

    def estimate_pose_force(self, probe: object, ctx: TaskContext) -> PoseEstimate:
        return self._time(self.inner.estimate_pose_force, probe, ctx)


class ClosedLoopRun:
    """Builds every part of one run and runs its tasks (see the module docstring)."""

    def __init__(self, config: RunConfig, out: Path | str, overwrite: bool = False) -> None:
        self.config = config
        self.out = Path(out)
        if (self.out / "tasks.jsonl").exists() and not overwrite:
            raise RunError(f"{self.out} already holds a run; pass overwrite=True to replace it")
        pre = Path(config.pretrained) / "models"
        if not pre.is_dir():
            raise RunError(
                f"no pretrained models at {pre}: run `nesytamp pretrain --out "
                f"{config.pretrained}` first"
            )
        if self.out.exists() and overwrite:
            shutil.rmtree(self.out)
        self.out.mkdir(parents=True, exist_ok=True)
        shutil.copytree(pre, self.out / "models")

        self.sensing = sensing_variant(config.sensing)
        self.domain = self.sensing.domain(
            self.out, None if config.domain is None else Path(config.domain)
        )
        self.twin = Twin.create(seed=config.seed, disturbance=config.disturbance_config())
        self.telemetry = TelemetryBackend(self.twin.task_backend)
        self.registry = ModelRegistry(self.out / "models")
        self.store = SensorStore(
            self.out / "sensors.sqlite",
            config.depth_quantum_m,
            window=vision_window if config.compact_store else None,
            float32_arrays=FT_ARRAYS if config.compact_store else (),
        )
        self.buffer = SampleBuffer(self.out / "buffer.sqlite", model_kinds(self.domain.neural()))
        self.mode = learning_mode(config.mode)
        self.perception, self.priors, self.flow_perception = self._stack_perception()
        self.updater = None
        self.retention = RetentionPolicy(
            keep_tasks=config.retention_tasks, keep_ancestors=config.retention_ancestors
        )
        self.record_holders: list[RecordHolder] = [self.buffer]
        if config.learning:
            replay = make_replay(self.mode, self.buffer, self.store, config.pretrained, config.seed)
            anchor = make_mode_anchor(
                self.mode,
                self.registry,
                self.buffer,
                self.store,
                config.pretrained,
                config.seed,
                replay,
            )
            self.updater = perception_updater(
                self.buffer,
                self.registry,
                self.store,
                threshold=config.threshold,
                gate=self.mode.gate,
                cfg=finetune_policy(config.finetune),
                seed=config.seed,
                replay=replay,
                anchor=anchor,
            )
            held = self.updater.holdout_every if self.updater.gate else None
            training = TrainingData(self.buffer, self.retention.keep_ancestors, held)
            self.record_holders = [training, *(h for h in (replay, anchor) if h is not None)]
        options = rule_options(
            self.mode,
            store=self.store,
            capture_tolerance_m=capture_tolerance(self.twin.layout),
        )
        self.backward = BackwardFlow(self.domain, self.mode.rules, **options)
        self.learning_hook = LearningHook(self.backward, self.updater)
        self.grading = GradingHook(self.twin.oracle)
        pconfig = primitive_config(self.mode, PrimitiveConfig())
        self.flow = ForwardFlow(
            self.domain,
            UPPlanner(self.domain),
            self.sensing.primitives(make_primitives(pconfig), pconfig),
            FlowConfig(n_th=config.n_th),
            hooks=[
                self.grading,
                self.learning_hook,
                *([self.priors] if self.priors else []),
                StepClock(self.telemetry),
            ],
        )
        self.records: list[TaskRecord] = []
        cfg = asdict(config) | {"disturbance": asdict(config.disturbance_config())}
        (self.out / "config.json").write_text(
            json.dumps({"config": cfg, "code_version": code_version()}, indent=2, default=str)
        )

    @property
    def iteration(self) -> int:
        return self.updater.iteration if self.updater is not None else 0

    def _stack_perception(self) -> tuple[TimedPerception, PriorFusion | None, Perception]:
        """The perception the flow uses, as a stack of wrappers, innermost first:

        1. ``NeuralPerception``: the served models (every input stored first);
        2. ``TimedPerception``: times the models' calls, and nothing above them;
        3. the sensing variant's wrapper, if any (``vision_only`` / ``force_only`` withhold a
           modality's predicates);
        4. ``PriorFusion`` (modes with transition priors): fuses a learnt prior into the
           vision preconditions it receives;
        5. ``ExplorationTrust`` (modes that trust exploration): withholds the vision
           preconditions while the tool stands where an exploratory Mate_force put it — outside
           the priors, so a value it withholds is never perceived nor fused.

        Returns (the timed models, the priors or None, the top of the stack)."""
        timed = TimedPerception(NeuralPerception(self.registry, self.store, self.domain))
        top: Perception = self.sensing.perception(timed, self.domain)
        priors = None
        if self.mode.transition_priors:
            geometry = GeometryConfig(capture_tolerance_m=capture_tolerance(self.twin.layout))
            top = priors = PriorFusion(top, self.domain, geometry, self.store)
        if self.mode.trust_exploration:
            top = ExplorationTrust(top, self.domain)
        return timed, priors, top

    def run_task(self, index: int) -> TaskRecord:
        iteration = self.iteration
        if self.updater is not None and iteration >= self.config.iterations - 1:
            self.updater.hold()  # the last iteration evaluates the final models
        served = dict(self.perception.unwrapped.served_versions())
        task = self.twin.new_task(index)
        rng = np.random.default_rng([self.config.seed, index])
        ctx = TaskContext(task, self.telemetry, self.flow_perception, rng)
        self.telemetry.begin()
        t0, s0, p0 = time.perf_counter(), self.telemetry.time_s(), self.perception.seconds
        trace = self.flow.run(ctx)
        wall = time.perf_counter() - t0
        telemetry = self.store.put_record(
            self.telemetry.record(), task_id=task.task_id, screw_id=task.screw_id
        )
        corrections = self.learning_hook.corrections[-1]
        if self.config.sync_updates and self.updater is not None:
            self.updater.wait_idle()
        removed = self.twin.oracle.is_removed(task.screw_id)
        if trace.status is TaskStatus.SUCCESS and not removed:
            # The flow believed the goal verified but the screw is still in: a false success.
            message = f"{trace.message}; oracle: screw NOT removed"
        else:
            message = trace.message
        verdicts: dict[str, int] = {}
        for d in corrections.decisions:
            key = f"{d.rule}:{d.verdict}"
            verdicts[key] = verdicts.get(key, 0) + 1
        record = TaskRecord(
            index=index,
            task_id=task.task_id,
            screw_id=task.screw_id,
            iteration=iteration,
            status=str(trace.status),
            replans=trace.replans,
            removed=removed,
            plans=[list(p) for p in trace.plans],
            served=served,
            samples=len(corrections.samples),
            sim_s=self.telemetry.time_s() - s0,
            wall_s=wall,
            wall_perception_s=self.perception.seconds - p0,
            message=message,
            verdicts=verdicts,
            telemetry=telemetry,
        )
        with open(self.out / "tasks.jsonl", "a") as f:
            f.write(json.dumps(asdict(record)) + "\n")
        with open(self.out / "traces.jsonl", "a") as f:
            f.write(json.dumps(trace_to_dict(trace)) + "\n")
        self.records.append(record)
        if self.retention.due(len(self.records)):
            self.retention.sweep(self.store, self.record_holders, index + 1)
        return record

    def done(self) -> bool:
        cfg = self.config
        if len(self.records) >= cfg.max_tasks:
            return True
        if self.updater is None:
            return False
        if self.iteration >= cfg.iterations:
            return True
        last = cfg.iterations - 1
        return sum(r.iteration == last for r in self.records) >= cfg.tasks_last_iteration

    def run(
        self, progress: Callable[[TaskRecord], None] | None = None, start: int = 0
    ) -> dict[str, Any]:
        """Run tasks ``start``, ``start + 1``, ... until ``done``; write and return the summary.
        (``nesytamp.experiments.protocol.run_protocol`` adds the return to nominal that
        ``config.return_nominal`` asks for.)"""
        index = start
        try:
            while not self.done():
                record = self.run_task(index)
                index += 1
                if progress is not None:
                    progress(record)
        finally:
            if self.updater is not None:
                self.updater.close(timeout=120)
            self.twin.close()
        return self.write_summary()

    def write_summary(self) -> dict[str, Any]:
        n_th = self.config.n_th
        outcomes = [
            TaskOutcome(
                r.iteration,
                r.replans,
                r.status == TaskStatus.SUCCESS,
                faulted=r.status == TaskStatus.FAULTED,
            )
            for r in self.records
        ]
        rows = per_iteration(outcomes, n_th)
        samples = [s.sample for m in self.buffer.models for s in self.buffer.all(m)]
        prec = precision(samples, self.grading.truth, skip_missing=True)
        accuracy = {k: v[0] / v[1] for k, v in self.grading.hits.items() if v[1]}
        removed = {
            it: sum(r.removed for r in self.records if r.iteration == it)
            / max(1, sum(r.iteration == it for r in self.records))
            for it in sorted({r.iteration for r in self.records})
        }
        summary = {
            "iterations": [asdict(r) for r in rows],
            "removed_rate": removed,
            "label_precision": {
                k: {"correct": v.correct, "total": v.total} for k, v in prec.items()
            },
            "online_accuracy": accuracy,
            "pose_errors": self.grading.pose_errors,
            "tasks": len(self.records),
            **({"transition_priors": self._prior_figures()} if self.priors is not None else {}),
            "wall_s": sum(r.wall_s for r in self.records),
            "sim_s": sum(r.sim_s for r in self.records),
        }
        (self.out / "metrics.json").write_text(json.dumps(summary, indent=2))
        events = [] if self.updater is None else [_event(e) for e in self.updater.events()]
        (self.out / "updates.json").write_text(json.dumps(events, indent=2, default=str))
        self.grading.truth.save(self.out / "truth.json")
        if self.priors is not None:
            self.priors.priors.save(self.out / "priors.json")
        return summary

    def _prior_figures(self) -> dict[str, int]:
        """How many vision values a transition prior was fused into, how many decisions it
        turned, and how many of those the oracle's truth log says were right (grading only)."""
        assert self.priors is not None
        truth = self.grading.truth.predicates
        graded = [truth[(ref, name)] == value for ref, name, value in self.priors.turned
                  if (ref, name) in truth]  # fmt: skip
        return {
            "fused": self.priors.fused,
            "turned": len(self.priors.turned),
            "turned_graded": len(graded),
            "turned_right": sum(graded),
        }


def _event(e: Any) -> dict[str, Any]:
    d = asdict(e) if hasattr(e, "__dataclass_fields__") else dict(vars(e))
    return {k: (v if not isinstance(v, float) or math.isfinite(v) else None) for k, v in d.items()}
