"""Learning: backward flow per trace, acknowledged buffer appends, and background model updates.

An update here is the full ``ContinualUpdater`` path on the real perception stack: 75 pending
samples snapshotted from the SQLite buffer, inputs read from the SensorStore and featurised,
``perception.training.finetune`` with the default ``FinetuneConfig``, register (safetensors
checkpoint, fsync), promote (load + verify + pointer swap), lineage written. Inputs are the
perception tests' synthetic records (``tests.perception.synth``): the same shapes and models as
on the twin, so the cost is the same. Each model's served v0001 is a 1-epoch model from scratch.

The loop-gap figure: while the heaviest update (vision_pose) trains, a stand-in task loop runs
one vision inference and one acknowledged ``submit`` per "task", as fast as it can; the gaps
between its ``on_task_end`` calls returning show whether the update stalls the loop.
"""

from __future__ import annotations

import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
from tests.learning.traces import worked_case
from tests.perception import synth

from nesytamp.domain import load_domain
from nesytamp.learning.backward import BackwardFlow
from nesytamp.learning.buffer import SampleBuffer
from nesytamp.learning.samples import Sample, model_kinds
from nesytamp.learning.training.updater import UpdateStatus, perception_updater
from nesytamp.perception.registry import ModelRegistry
from nesytamp.perception.specs import MODEL_SPECS
from nesytamp.perception.store import SensorStore
from nesytamp.perception.training import (
    ArrayDataset,
    FinetuneConfig,
    TrainConfig,
    candidate_from_training,
    train,
)

N_UPDATE = 75  # the paper's threshold
BUDGET_S = 10.0  # DESIGN.md §9: background update on 75 new samples
MODELS_TIMED = ("socketed", "disassembled", "force_pose", "target_aim", "above_screw")
LOOP_MODEL = "vision_pose"


def _record_and_label(name: str, rng: np.random.Generator) -> tuple[object, tuple[float, ...]]:
    """A synthetic input for model ``name`` and a plausible label for it."""
    if name in ("vision_pose", "above_screw", "target_aim"):
        rec = synth.vision_capture(rng)
        if name != "vision_pose":
            return rec, (float(rng.integers(0, 2)),)
        t = rec.tcp
        off = rng.normal(0, 0.002, 2)
        return rec, (t.x + off[0], t.y + off[1], t.z - 0.01, t.yaw + float(rng.normal(0, 0.1)))
    if name == "force_pose":
        rec = synth.force_probe(rng)
        c = rec.center
        off = rng.normal(0, 0.001, 2)
        return rec, (c[0] + off[0], c[1] + off[1], c[2], c[3])
    if name == "socketed":
        engaged = bool(rng.integers(0, 2))
        return synth.insert_record(rng, engaged), (float(engaged),)
    free = bool(rng.integers(0, 2))
    return synth.unscrew_record(rng, free), (float(free),)


def _served_root(registry: ModelRegistry, name: str, rng: np.random.Generator) -> None:
    spec = MODEL_SPECS[name]
    recs = [_record_and_label(name, rng) for _ in range(16)]
    x = np.stack([spec.featurise(*r.to_arrays()) for r, _ in recs])  # type: ignore[attr-defined]
    y = np.stack([spec.target(lab, r.to_arrays()[1]) for r, lab in recs])  # type: ignore[attr-defined]
    if spec.task.value == "classifier":
        y = y.reshape(-1).astype(np.int64)
    data = ArrayDataset(x, y)
    cfg = TrainConfig(epochs=1, batch_size=16)
    module, metrics = train(name, data, cfg, seed=0)
    version = registry.register(candidate_from_training(name, module, data, metrics, cfg, 0))
    registry.promote(name, version)


def _samples(name: str, n: int, store: SensorStore, rng: np.random.Generator) -> list[Sample]:
    out = []
    for i in range(n):
        rec, label = _record_and_label(name, rng)
        ref = store.put_record(rec)
        out.append(Sample(name, ref, label, "bench", f"t{i}", "v0001"))
    return out


def _bench_backward() -> tuple[float, float]:
    domain = load_domain()
    flow = BackwardFlow(domain)
    trace = worked_case(domain)
    times = []
    for _ in range(2000):
        t0 = time.perf_counter()
        flow.process(trace)
        times.append(time.perf_counter() - t0)
    return statistics.median(times) * 1e6, float(np.percentile(times, 99)) * 1e6


def _bench_append(root: Path) -> tuple[float, float, float]:
    models = model_kinds(load_domain().neural())
    with SampleBuffer(root / "append.sqlite", models) as buf:
        s = Sample("target_aim", "rgbd:x", (1.0,), "bench", "t0")
        times = []
        for _ in range(300):
            t0 = time.perf_counter()
            buf.append(s)
            times.append(time.perf_counter() - t0)
        batch = [s] * 3
        t0 = time.perf_counter()
        for _ in range(100):
            buf.append_many(batch)
        per_task = (time.perf_counter() - t0) / 100
    return statistics.median(times) * 1e3, float(np.percentile(times, 99)) * 1e3, per_task * 1e3


def run() -> str:
    back_med, back_p99 = _bench_backward()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        app_med, app_p99, app_task = _bench_append(root)
        rng = np.random.default_rng(0)
        registry = ModelRegistry(root / "models")
        store = SensorStore(root / "store.sqlite")
        buffer = SampleBuffer(root / "buffer.sqlite", model_kinds(load_domain().neural()))
        for name in (*MODELS_TIMED, LOOP_MODEL):
            _served_root(registry, name, rng)
        up = perception_updater(buffer, registry, store, threshold=N_UPDATE, seed=0)
        cfg = FinetuneConfig()

        # Idle machine (no task loop): one update per model.
        for name in MODELS_TIMED:
            buffer.append_many(_samples(name, N_UPDATE, store, rng))
            up.on_task_end()
            up.wait_idle(600.0)
            ev = up.events()[-1]
            assert ev.status is UpdateStatus.PROMOTED, ev.reason
            rows.append((name, "idle", ev.duration_s, ev.metrics.get("seconds", float("nan"))))

        # vision_pose while a task loop runs.
        vision = _samples(LOOP_MODEL, N_UPDATE - 1, store, rng)
        buffer.append_many(vision)
        extra = _samples("target_aim", N_UPDATE - 2, store, rng)
        probe_rec, _ = _record_and_label("vision_pose", rng)
        probe = MODEL_SPECS["vision_pose"].featurise(*probe_rec.to_arrays())  # type: ignore[attr-defined]
        trigger = _samples(LOOP_MODEL, 1, store, rng)
        gaps: list[float] = []
        up.submit(trigger)  # the 75th: starts the update
        last = time.perf_counter()
        tasks = 0
        while up.running():
            registry.current(LOOP_MODEL).forward(probe)
            if tasks < N_UPDATE - 2:  # target_aim stays under its threshold: no second update
                up.submit([extra[tasks]])
            else:
                up.on_task_end()
            now = time.perf_counter()
            gaps.append(now - last)
            last = now
            tasks += 1
        up.wait_idle(600.0)
        ev = [e for e in up.events() if e.model == LOOP_MODEL][-1]
        assert ev.status is UpdateStatus.PROMOTED, ev.reason
        rows.append((LOOP_MODEL, "task loop running", ev.duration_s, ev.metrics["seconds"]))
        store.close()
        buffer.close()

    lines = [
        "## Learning: backward flow, buffer, background updates",
        "",
        f"Backward flow (paper rules) on the worked-case trace: median {back_med:.1f} µs, "
        f"p99 {back_p99:.1f} µs per trace.",
        "",
        f"Acknowledged buffer append (SQLite WAL, synchronous=FULL, one commit + fsync each): "
        f"median {app_med:.2f} ms, p99 {app_p99:.2f} ms; a task's 3 samples in one "
        f"`append_many`: {app_task:.2f} ms.",
        "",
        f"Background update on {N_UPDATE} samples, default `FinetuneConfig` (epochs "
        f"{cfg.epochs}, batch {cfg.batch_size}, lr {cfg.lr:g}, Adam, {cfg.threads} torch "
        "thread: `FinetuneConfig.threads`). *update* = the updater's whole update (snapshot, "
        "featurise, fine-tune, register, promote, lineage); *fine-tune* = the training loop "
        f"alone. Budget ≤ {BUDGET_S:g} s (DESIGN.md §9).",
        "",
        "| model | conditions | update (s) | fine-tune (s) | within budget |",
        "|---|---|---:|---:|---|",
    ]
    for name, cond, dur, fit in rows:
        ok = "yes" if dur <= BUDGET_S else "**no**"
        lines.append(f"| {name} | {cond} | {dur:.2f} | {fit:.2f} | {ok} |")
    g = np.asarray(gaps) * 1e3
    lines += [
        "",
        f"Task loop during the {LOOP_MODEL} update: {len(g)} stand-in tasks (one vision "
        "inference + one acknowledged submit each) completed while it trained; gap between "
        f"`on_task_end` returns: median {np.median(g):.2f} ms, p99 {np.percentile(g, 99):.2f} ms, "
        f"max {g.max():.2f} ms (the update itself took {rows[-1][2]:.2f} s: the loop is not "
        "blocked, it shares the two cores with the trainer).",
    ]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(run())
