"""Perception budgets: one inference per model (≤ 2 ms on one core), a fine-tune on 75 samples
(≤ 10 s), and ``nesytamp pretrain`` end to end (≤ 5 min on this 2-core machine).

Inputs are real twin records (one of each kind, sensed by the probing programs); weights are
freshly initialised (inference time does not depend on their values). The pretrain figure is a
full default run (``PretrainConfig()``, both cores); ``NESYTAMP_BENCH_PRETRAIN_SCALE`` scales
its sample counts (e.g. 0.2 for a quick look; the table says which scale ran). The machine is
shared, so the 1-minute load average at the start of each measurement is reported with it.
"""

from __future__ import annotations

import os
import resource
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

os.environ.setdefault("MUJOCO_GL", "egl")

REPEATS = 300


def _load() -> float:
    return os.getloadavg()[0]


def _records():
    """One record of each kind from the twin, with its stored (arrays, meta)."""
    from nesytamp.pretraining import datagen
    from nesytamp.sim.disturbances import preset
    from nesytamp.sim.twin import Twin

    twin = Twin.create(seed=5, disturbance=preset("coarse"))
    rng = np.random.default_rng(0)
    try:
        vision = datagen.vision_sample(twin, rng, 0)
        probe = datagen.probe_sample(twin, rng, 1)
        unscrew = datagen.unscrew_samples(twin, rng, 2)
    finally:
        twin.close()
    return {
        "rgbd": vision.record,
        "force_probe": probe.record,
        "insert": unscrew[0].record,
        "unscrew": unscrew[-1].record,
    }


def _inference(records) -> list[str]:
    from nesytamp.perception.specs import MODEL_SPECS

    rows = []
    for name, spec in sorted(MODEL_SPECS.items()):
        torch.manual_seed(0)
        module = spec.build().eval()
        arrays, meta = records[spec.record_kind].to_arrays()
        feat, fwd = [], []
        with torch.inference_mode():
            for i in range(REPEATS + 20):
                t0 = time.perf_counter()
                x = spec.featurise(arrays, meta)
                t1 = time.perf_counter()
                module(torch.from_numpy(x)[None])
                t2 = time.perf_counter()
                if i >= 20:  # warm-up
                    feat.append(t1 - t0)
                    fwd.append(t2 - t1)
        total = np.add(feat, fwd) * 1e3
        med = float(np.median(total))
        rows.append(
            f"| {name} | {spec.input_shape} | {np.median(feat) * 1e3:.3f} | "
            f"{np.median(fwd) * 1e3:.3f} | {med:.3f} | {np.percentile(total, 95):.3f} | "
            f"{'yes' if med <= 2.0 else '**no**'} |"
        )
    return rows


def _finetune(records) -> list[str]:
    from nesytamp.learning.samples import Sample
    from nesytamp.perception.registry import Candidate, ModelRegistry
    from nesytamp.perception.specs import MODEL_SPECS, TaskType
    from nesytamp.perception.store import SensorStore
    from nesytamp.perception.training import FinetuneConfig, finetune

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        reg = ModelRegistry(Path(tmp) / "models")
        store = SensorStore(Path(tmp) / "sensors.sqlite")
        for name, spec in sorted(MODEL_SPECS.items()):
            torch.manual_seed(0)
            state = spec.build().state_dict()
            reg.promote(name, reg.register(Candidate(name, None, state, "bench")))
            rec = records[spec.record_kind]
            arrays, meta = rec.to_arrays()
            # 75 distinct stored inputs: the same record under 75 task ids (identical features
            # do not make training cheaper: every sample still goes through the network).
            refs = store.put_many(
                [(rec.KIND, arrays, {**meta, "task_id": f"t{i}"}) for i in range(75)]
            )
            if spec.task is TaskType.POSE:
                label = (
                    records["force_probe"].center if name == "force_pose" else (0.5, 0.0, 0.08, 0.0)
                )
                labels = [tuple(label)] * 75
            else:
                labels = [(float(i % 2),) for i in range(75)]
            samples = [
                Sample(name, r, lab, "bench", f"t{i}")
                for i, (r, lab) in enumerate(zip(refs, labels, strict=True))
            ]
            t0 = time.perf_counter()
            cand = finetune(reg, name, samples, store, FinetuneConfig(), seed=0)
            dt = time.perf_counter() - t0
            rows.append(
                f"| {name} | {cand.train_config['epochs']} | {cand.train_config['batch_size']} | "
                f"{dt:.2f} | {'yes' if dt <= 10.0 else '**no**'} |"
            )
        store.close()
    return rows


def _pretrain() -> str:
    from dataclasses import replace

    from nesytamp.pretraining.config import PretrainConfig
    from nesytamp.pretraining.pretrain import pretrain

    scale = float(os.environ.get("NESYTAMP_BENCH_PRETRAIN_SCALE", "1.0"))
    cfg = replace(PretrainConfig().scaled(scale), workers=min(2, os.cpu_count() or 1))
    load = _load()
    cpu0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    with tempfile.TemporaryDirectory() as tmp:
        res = pretrain(Path(tmp) / "run", cfg, seed=0)
    cpu1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (cpu1.ru_utime - cpu0.ru_utime) + (cpu1.ru_stime - cpu0.ru_stime)
    s = res.seconds
    total = s["total"]
    counts = cfg.counts()
    return (
        f"| {scale:g} | {counts['vision']} + {counts['vision_mount']} / {counts['probe']} / "
        f"{counts['insert']} / "
        f"{counts['unscrew']} | {s['data']:.0f} | {s['train']:.0f} | {total:.0f} | {cpu:.0f} | "
        f"{load:.1f} | {'yes' if total <= 300 else '**no**'} |"
    )


def run() -> str:
    torch.set_num_threads(1)  # "one core": the task loop's inference budget
    records = _records()
    load_inf = _load()
    inference = _inference(records)
    load_ft = _load()
    fine = _finetune(records)
    pre = _pretrain()
    return "\n".join(
        [
            "## Perception",
            "",
            f"One inference per model (featurise a stored record + forward pass, batch 1, one "
            f"torch thread; median and p95 of {REPEATS}; load {load_inf:.1f}). Budget ≤ 2 ms.",
            "",
            "| model | input | featurise ms | forward ms | total ms | p95 ms | ≤ 2 ms |",
            "|---|---|---|---|---|---|---|",
            *inference,
            "",
            "Fine-tune of the served version on 75 new samples (`FinetuneConfig()` defaults, one "
            f"torch thread, load {load_ft:.1f}): what one background update costs. Budget ≤ 10 s.",
            "",
            "| model | epochs | batch | seconds | ≤ 10 s |",
            "|---|---|---|---|---|",
            *fine,
            "",
            "`nesytamp pretrain` end to end (data generation on the twin + training, 2 worker "
            "processes; CPU = user + system seconds of the workers; load = 1-min load average "
            "at the start). Budget ≤ 5 min.",
            "",
            "| scale | frames (+ mounting-offset frames) / probes / inserts / unscrew tasks | "
            "data s | train s | total s | "
            "CPU s | load | ≤ 300 s |",
            "|---|---|---|---|---|---|---|---|",
            pre,
            "",
        ]
    )


if __name__ == "__main__":
    print(run())
