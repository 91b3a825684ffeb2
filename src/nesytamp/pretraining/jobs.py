"""Pretraining's jobs and the pool that runs them: a data job (a chunk of samples of one
generator, on a twin of its own) or a training job (one model on the run's train split), each
fully determined by (seed, job), run in spawned worker processes with one sim and one torch
thread each, so the same seed gives the same data and weights whatever the number of workers."""

from __future__ import annotations

import multiprocessing as mp
import os
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from nesytamp.perception.checkpoint import jsonable
from nesytamp.perception.specs import MODEL_SPECS, TaskType
from nesytamp.perception.store import SensorStore
from nesytamp.perception.training import ArrayDataset, TrainConfig, evaluate, train
from nesytamp.pretraining.config import (
    KIND_CODES,
    PretrainConfig,
    PretrainError,
    at_approach_height,
)


@dataclass(frozen=True)
class DataJob:
    """``n`` samples of generator ``kind``, tasks ``first_task``.., on a twin seeded ``seed``."""

    kind: str
    chunk: int
    n: int
    seed: int
    first_task: int
    split: str
    disturbance: str

    @property
    def job_id(self) -> str:
        return f"{self.kind}-{self.chunk:03d}"


def job_seed(seed: int, *parts: int) -> int:
    """A deterministic 31-bit seed for one job of a run."""
    return int(np.random.SeedSequence([seed, *parts]).generate_state(1)[0] >> 1)


def data_jobs(
    cfg: PretrainConfig, seed: int, stream: int = 0, task_offset: int = 0
) -> list[DataJob]:
    """The data jobs of a run, in a fixed order. ``stream`` separates evaluation data from
    pretraining data; ``task_offset`` is added to every task index (a disturbance schedule
    depends on it: camera displacement starts at a task, tool wear grows with it)."""
    jobs = []
    for kind, total in cfg.counts().items():
        size = cfg.chunk[kind]
        for c in range(-(-total // size)):
            n = min(size, total - c * size)
            split = "test" if c % cfg.test_every == cfg.test_every - 1 else "train"
            jseed = job_seed(seed, stream, KIND_CODES[kind], c)
            first = task_offset + c * size
            jobs.append(DataJob(kind, c, n, jseed, first, split, cfg.disturbance))
    return jobs


def worker_init() -> None:
    # One sim + one torch thread per worker process: the pool's parallelism is the processes.
    os.environ.setdefault("MUJOCO_GL", "egl")
    torch.set_num_threads(1)


def run_data_job(job: DataJob, store_path: str) -> list[dict[str, Any]]:
    """Generate one job's records into the store; returns their label rows (no I/O else)."""
    from nesytamp.pretraining.datagen import GENERATORS
    from nesytamp.sim.disturbances import preset
    from nesytamp.sim.pack import PackLayout
    from nesytamp.sim.twin import Twin

    twin = Twin.create(
        seed=job.seed,
        layout=PackLayout(pack_seed=job.seed % 100_000),
        disturbance=preset(job.disturbance),
    )
    rng = np.random.default_rng(job.seed)
    gen = GENERATORS[job.kind]
    items, rows = [], []
    try:
        for i in range(job.n):
            task_index = job.first_task + i
            out = gen(twin, rng, task_index)
            for lr in out if isinstance(out, list) else [out]:
                arrays, meta = lr.record.to_arrays()
                meta = {**meta, "task_id": f"{job.job_id}/{task_index}", "screw_id": lr.screw_id}
                items.append((lr.record.KIND, arrays, meta))
                rows.append(
                    {
                        "kind": lr.record.KIND,
                        "job": job.job_id,
                        "split": job.split,
                        "task_index": task_index,
                        "screw_id": lr.screw_id,
                        "labels": {k: list(v) for k, v in lr.labels.items()},
                        "truth": jsonable(lr.truth),
                    }
                )
    finally:
        twin.close()
    with SensorStore(store_path) as store:
        refs = store.put_many(items)
    for row, ref in zip(rows, refs, strict=True):
        row["ref"] = ref
    return rows


def model_dataset(
    name: str, rows: Sequence[Mapping[str, Any]], store: SensorStore
) -> ArrayDataset | None:
    """Model ``name``'s dataset from label ``rows`` and their stored inputs (None if empty)."""
    spec = MODEL_SPECS[name]
    xs, ys, gs = [], [], []
    for row in rows:
        stored = store.get(row["ref"])
        xs.append(spec.featurise(stored.arrays, stored.meta))
        ys.append(spec.target(tuple(row["labels"][name]), stored.meta))
        if spec.geometry_fn is not None:
            # Geometry classifiers fit the oracle geometry of each frame as well (training).
            gs.append(spec.geometry_target(row["truth"], stored.meta))
    if not xs:
        return None
    return ArrayDataset(np.stack(xs), np.stack(ys), np.stack(gs) if gs else None)


def model_rows(name: str, rows: Sequence[Mapping[str, Any]], split: str) -> list[Mapping[str, Any]]:
    """The rows of ``split`` that train/test ``name`` (vision_pose: approach-height frames)."""
    out = [r for r in rows if r["split"] == split and name in r["labels"]]
    if name == "vision_pose":
        out = [r for r in out if at_approach_height(r["truth"]["tip_height_m"])]
    return out


def run_train_job(
    name: str, cfg: TrainConfig, seed: int, rows: Sequence[Mapping[str, Any]], store_path: str
) -> dict[str, Any]:
    """Train one model on the train split of the run's label ``rows``; evaluate on its test
    split."""
    with SensorStore(store_path) as store:
        train_data = model_dataset(name, model_rows(name, rows, "train"), store)
        test_data = model_dataset(name, model_rows(name, rows, "test"), store)
    if train_data is None:
        raise PretrainError(f"{name}: no training samples (increase the data counts)")
    spec = MODEL_SPECS[name]
    module, metrics = train(
        name, train_data, cfg, job_seed(seed, 99, sorted(MODEL_SPECS).index(name))
    )
    test = evaluate(spec, module, test_data) if test_data is not None else {}
    if spec.task is TaskType.CLASSIFIER:
        metrics["train_positive_rate"] = float(train_data.y.mean())
    return {
        "name": name,
        "state": {k: v.detach().numpy().copy() for k, v in module.state_dict().items()},
        "metrics": metrics,
        "test": test,
        "data_hash": train_data.digest(),
        "n_train": len(train_data),
        "n_test": 0 if test_data is None else len(test_data),
    }


def _pool(workers: int):
    ctx = mp.get_context("spawn")
    return ctx.Pool(workers, initializer=worker_init, maxtasksperchild=None)


def _call(args: tuple[Callable[..., Any], tuple[Any, ...]]) -> Any:
    fn, a = args
    return fn(*a)


def run_jobs(
    calls: Sequence[tuple[Callable[..., Any], tuple[Any, ...]]],
    workers: int,
    on_done: Callable[[int, Any], None] | None = None,
) -> list[Any]:
    """Run ``calls`` (function, args) on ``workers`` processes (in-process if 1); results in
    call order. ``on_done(index, result)`` is called as each finishes."""
    results: list[Any] = [None] * len(calls)
    if workers == 1:
        worker_init()
        for i, call in enumerate(calls):
            results[i] = _call(call)
            if on_done:
                on_done(i, results[i])
        return results
    with _pool(workers) as pool:
        it: Iterator[tuple[int, Any]] = pool.imap_unordered(_indexed, list(enumerate(calls)))
        for i, res in it:
            results[i] = res
            if on_done:
                on_done(i, res)
    return results


def _indexed(item: tuple[int, tuple[Callable[..., Any], tuple[Any, ...]]]) -> tuple[int, Any]:
    i, call = item
    return i, _call(call)
