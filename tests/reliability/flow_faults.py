"""Faults through the forward flow: each injected fault ends the TASK as faulted, never as a
success, with a message naming the cause.

Each case runs one task of the twin (``coarse`` scenario: the pack off its drawing) through the
real forward flow — planner, the five primitives, neural perception from the pretrained models
in ``runs/pretrain/models``, else the models shipped in the package (copied) — with one fault
of ``nesytamp.sim.faults`` struck at a seeded random moment:

- ``seized_screw``: breakaway torque 11-14.5 N·m, above Disassemble's 10 N·m tool limit;
- ``cam_out``: the socket loses its grip after 0.5-5 turns of unscrewing;
- ``ft_dropout``: the F/T sensor returns NaN from 0.2-30 s into the task;
- ``camera_dropout``: the k-th frame of the task (k = 0-3) and every later one never arrives;
- ``sudden_contact``: a 80-150 N blow on the moving tool, from 0.2-8 s into the task.

A fault that struck must end with ``TaskStatus.FAULTED``, a trace message naming its cause
(``seized`` / ``cam-out`` / ``F/T`` / ``camera`` / ``protective stop``), the screw still in
(seized, cam-out; checked on the oracle, after the fact) and, for a seized screw, the spindle
stopped at its torque limit (peak spindle torque within 2 % of it). Anything else is unsafe; an
exception out of the flow is untyped. A fault whose moment came after the task had ended is
counted apart (``ended before the fault``), not as injected.
"""

from __future__ import annotations

import math
import shutil
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

import nesytamp.sim  # noqa: F401  (chooses the GL platform before mujoco is imported)
from nesytamp.perception.shipped import SHIPPED_DIR
from tests.reliability.common import FamilyResult, describe_exception

_LOCAL = Path(__file__).resolve().parents[2] / "runs" / "pretrain" / "models"
# This checkout's own pretraining if it has one, else the models shipped in the package.
PRETRAINED = _LOCAL if _LOCAL.is_dir() else SHIPPED_DIR / "models"
KINDS = ("seized_screw", "cam_out", "ft_dropout", "camera_dropout", "sudden_contact")
CAUSE = {
    "seized_screw": "seized",
    "cam_out": "cam-out",
    "ft_dropout": "F/T",
    "camera_dropout": "camera",
    "sudden_contact": "protective stop",
}
FAMILY = "faults through the forward flow (tasks on the twin)"


def _plan(kind: str, rng: np.random.Generator) -> Any:
    from nesytamp.sim.faults import FaultKind, FaultPlan

    k = FaultKind(kind)
    if k is FaultKind.SEIZED_SCREW:
        return FaultPlan(k, seized_breakaway_nm=float(rng.uniform(11.0, 14.5)))
    if k is FaultKind.CAM_OUT:
        return FaultPlan(k, cam_out_turns=float(rng.uniform(0.5, 5.0)))
    if k is FaultKind.FT_DROPOUT:
        return FaultPlan(k, at_s=float(rng.uniform(0.2, 30.0)))
    if k is FaultKind.CAMERA_DROPOUT:
        return FaultPlan(k, frame=int(rng.integers(0, 4)))
    return FaultPlan(
        k,
        at_s=float(rng.uniform(0.2, 8.0)),
        contact_force_n=float(rng.uniform(80.0, 150.0)),
        contact_direction_rad=float(rng.uniform(-math.pi, math.pi)),
    )


class _SpindlePeak:
    """A scene observer: the peak |spindle motor torque| (N·m) while it is installed."""

    def __init__(self, act: int) -> None:
        self.act, self.peak = act, 0.0

    def __call__(self, scene: Any) -> None:
        self.peak = max(self.peak, abs(float(scene.data.actuator_force[self.act])))


def flow_fault_family(cases: int = 25, seed: int = 0, models: Path = PRETRAINED) -> FamilyResult:
    result = FamilyResult(FAMILY)
    if not models.is_dir():
        result.notes.append(
            f"skipped: no pretrained models at {models} (run `nesytamp pretrain` first)"
        )
        return result
    from nesytamp.domain import load_domain
    from nesytamp.execution.context import TaskContext
    from nesytamp.execution.primitives import PrimitiveConfig, make_primitives
    from nesytamp.forward_flow import FlowConfig, ForwardFlow
    from nesytamp.perception.neural import NeuralPerception
    from nesytamp.perception.registry import ModelRegistry
    from nesytamp.perception.store import SensorStore
    from nesytamp.planning.planner import UPPlanner
    from nesytamp.sim.disturbances import preset
    from nesytamp.sim.faults import FaultInjector
    from nesytamp.sim.twin import Twin
    from nesytamp.trace import TaskStatus

    t0 = time.perf_counter()
    tmp = Path(tempfile.mkdtemp(prefix="nesytamp-flow-faults-"))
    twin = None
    said: dict[str, str] = {}  # the first trace message of each kind
    try:
        shutil.copytree(models, tmp / "models")
        domain = load_domain()
        perception = NeuralPerception(
            ModelRegistry(tmp / "models"), SensorStore(tmp / "sensors.sqlite"), domain
        )
        pconfig = PrimitiveConfig()
        flow = ForwardFlow(domain, UPPlanner(domain), make_primitives(pconfig), FlowConfig())
        twin = Twin.create(seed=seed, disturbance=preset("coarse"))
        rng = np.random.default_rng(seed)
        limit = pconfig.unscrew_torque_limit_nm
        for i in range(cases):
            kind = KINDS[i % len(KINDS)]
            plan = _plan(kind, rng)
            task = twin.new_task(i)
            ctx = TaskContext(task, twin.task_backend, perception, np.random.default_rng([seed, i]))
            spindle = _SpindlePeak(int(twin.scene.index.spindle_act))
            result.cases += 1
            why = f"case {i} ({kind})"
            try:
                with FaultInjector(twin, plan, task.screw_id) as injector:
                    twin.scene.add_observer(1, spindle)
                    try:
                        trace = flow.run(ctx)
                    finally:
                        twin.scene.remove_observer(spindle)
            except Exception as exc:
                result.problem("untyped", f"{why}: {describe_exception(exc)}")
                continue
            removed = twin.oracle.is_removed(task.screw_id)
            if not injector.fired:
                result.count(f"{kind}: ended before the fault ({trace.status.value})")
                continue
            result.faults += 1
            result.count(f"{kind}: {trace.status.value}")
            said.setdefault(kind, trace.message)
            if trace.status is TaskStatus.SUCCESS:
                result.problem("unsafe", f"{why}: recorded as a success ({trace.message})")
            elif trace.status is not TaskStatus.FAULTED:
                result.problem("unsafe", f"{why}: ended {trace.status.value}: {trace.message}")
            if CAUSE[kind] not in trace.message:
                result.problem("unsafe", f"{why}: the message names no cause: {trace.message!r}")
            if kind in ("seized_screw", "cam_out") and removed:
                result.problem("unsafe", f"{why}: the screw came out")
            if kind == "seized_screw" and not (0.98 * limit <= spindle.peak <= 1.02 * limit):
                result.problem(
                    "unsafe", f"{why}: spindle peak {spindle.peak:.2f} N·m, limit {limit} N·m"
                )
            if kind in ("ft_dropout", "sudden_contact") and not twin.backend.faulted:
                result.problem("unsafe", f"{why}: the backend does not refuse motions")
    finally:
        if twin is not None:
            twin.close()
        shutil.rmtree(tmp, ignore_errors=True)
    result.outcomes = dict(sorted(result.outcomes.items()))
    result.notes.append(
        f"{result.faults} faults struck in {result.cases} tasks through the forward flow "
        f"(pretrained models, scenario coarse); outcomes: "
        + ", ".join(f"{k} {v}" for k, v in result.outcomes.items())
        + "; first message of each: "
        + "; ".join(f"{k}: “{m[:160]}”" for k, m in said.items())
    )
    result.seconds = time.perf_counter() - t0
    return result
