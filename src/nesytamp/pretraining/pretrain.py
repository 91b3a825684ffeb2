"""``nesytamp pretrain``: generate oracle-labelled data on the twin, train every perception model
from scratch, register and promote the results.

Pretraining condition: the twin's ``coarse`` scenario, i.e. nominal sensing (no lighting change,
no camera displacement, no tool wear) with the task variation every scenario has (the pack off
its drawing by a few mm, a fresh hex angle per screw per task). The disturbances are what the
continual-learning loop later adapts to. One exception: the ``vision_mount`` frames
(``n_vision_mount``) are taken with the camera off its nominal mounting by up to 3 mm / 1.5°, and
train only the two vision classifiers, which judge a relation the frame shows whatever the
mounting (``pretraining.datagen``); the pose estimator sees the nominal mounting only.

On-disk format of a pretraining run, under ``out`` (default ``runs/pretrain``)::

    data/sensors.sqlite   SensorStore (see perception.store): every sensed record, kinds
                          rgbd / force_probe / insert / unscrew
    data/labels.jsonl     one JSON object per line and record:
                          {"ref": store ref, "kind": store kind, "job": job id, "split":
                           "train" | "test", "task_index": int, "screw_id": str,
                           "labels": {model: [label...]}, "truth": {diagnostics}}
                          (job ids name the generator: vision, vision_mount, probe,
                          insert, unscrew)
                          labels follow learning.Sample: a world pose [x, y, z, θ] for a pose
                          model, [0.0] / [1.0] for a classifier (meanings: pretraining.datagen)
    data/manifest.json    seed, configuration, counts, timings, code version
    models/               ModelRegistry (perception.registry): <model>/vNNNN + CURRENT.json
    report.json           per model: training metrics and held-out test metrics

Work is split into jobs (a chunk of samples of one generator, or the training of one model),
each fully determined by (seed, job) and run in a pool of worker processes, each with its own
twin: the same seed gives the same data and the same weights whatever the number of workers.
A model's training starts as soon as the data it trains on is in (the vision models' while the
contact data is still being generated: ``_data_and_training``).
Every ``test_every``-th chunk of each generator is held out (split "test").
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import shutil
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch

from nesytamp.atomic import write_text_atomic
from nesytamp.perception.checkpoint import code_version, jsonable
from nesytamp.perception.registry import Candidate, ModelRegistry
from nesytamp.perception.specs import MODEL_SPECS
from nesytamp.perception.store import SensorStore
from nesytamp.perception.training import TrainConfig
from nesytamp.pretraining.config import (
    PretrainConfig,
    PretrainError,
    default_train,
    model_sources,
)
from nesytamp.pretraining.jobs import (
    data_jobs,
    model_dataset,
    model_rows,
    run_data_job,
    run_jobs,
    run_train_job,
    worker_init,
)


def _jsonl(rows: list[dict[str, Any]]) -> str:
    """One JSON object per line, keys sorted (``labels.jsonl``)."""
    return "".join(json.dumps(row, sort_keys=True) + "\n" for row in rows)


def _data_and_training(
    data_dir: Path,
    cfg: PretrainConfig,
    seed: int,
    tcfg: Mapping[str, TrainConfig],
    progress: Callable[[str, int], None] | None,
) -> tuple[list[dict[str, Any]], list[dict[str, Any]], float, float]:
    """Every data job and every training job of a run on ``cfg.workers`` processes; returns
    (label rows in job order, training results, data seconds, training seconds).

    A model's training waits only for the data it trains on: the vision data jobs go first,
    then the vision models' training (the longest jobs), then the contact data, then the force
    models. So the contact data fills the workers while the three vision CNNs train instead of
    one worker idling through the last of them (with the phases one after the other, two
    ~130k-sample trainings and a ~90k one on two workers left one worker idle for a third of
    the training). Every job is determined by (seed, job), so the order changes no result.
    ``data`` seconds: start to the last data job's end; ``training``: first training job
    submitted to the last one's end (the two overlap).
    """
    data_dir.mkdir(parents=True, exist_ok=True)
    store_path = data_dir / "sensors.sqlite"
    SensorStore(store_path).close()  # create the schema before the workers race to it
    jobs = data_jobs(cfg, seed, 0)
    groups: list[tuple[list[int], list[str]]] = []
    for kinds in (("vision", "vision_mount"), ("probe", "insert", "unscrew")):
        idx = [i for i, j in enumerate(jobs) if j.kind in kinds]
        models = [n for n in sorted(tcfg) if set(model_sources(n)) <= set(kinds)]
        groups.append((idx, models))
    covered = sorted(n for _, ms in groups for n in ms)
    if covered != sorted(tcfg):
        raise PretrainError(f"models without a data group: {sorted(set(tcfg) - set(covered))}")
    t0 = time.perf_counter()
    data_out: dict[int, list[dict[str, Any]]] = {}
    train_out: dict[str, dict[str, Any]] = {}
    t_train0: float | None = None
    t_data = 0.0

    def train_call(name: str) -> tuple[Callable[..., Any], tuple[Any, ...]]:
        rows = [r for i in sorted(data_out) for r in data_out[i] if name in r["labels"]]
        return run_train_job, (name, tcfg[name], seed, rows, str(store_path))

    if cfg.workers == 1:
        worker_init()
        for idx, models in groups:
            for i in idx:
                data_out[i] = run_data_job(jobs[i], str(store_path))
                if progress:
                    progress(jobs[i].kind, jobs[i].n)
            t_data = time.perf_counter() - t0
            t_train0 = t_train0 or time.perf_counter()
            for name in models:
                fn, args = train_call(name)
                train_out[name] = fn(*args)
                if progress:
                    progress(f"train:{name}", 1)
    else:
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

        ctx = mp.get_context("spawn")
        with ProcessPoolExecutor(cfg.workers, mp_context=ctx, initializer=worker_init) as ex:
            pending: dict[Any, tuple[str, Any]] = {}

            def submit_data(g: int) -> None:
                data_submitted[g] = True
                for i in groups[g][0]:
                    pending[ex.submit(run_data_job, jobs[i], str(store_path))] = ("data", i)

            left = [set(idx) for idx, _ in groups]
            started = [False] * len(groups)

            def start_ready() -> None:
                # A group's training starts once its data is in; the next group's data is
                # queued behind it (the pool takes jobs in submission order).
                nonlocal t_train0
                for g, (_, models) in enumerate(groups):
                    if started[g] or left[g] or (g > 0 and not data_submitted[g]):
                        continue
                    started[g] = True
                    t_train0 = t_train0 or time.perf_counter()
                    for name in models:
                        fn, args = train_call(name)
                        pending[ex.submit(fn, *args)] = ("train", name)
                    if g + 1 < len(groups):
                        submit_data(g + 1)

            data_submitted = [False] * len(groups)
            submit_data(0)
            start_ready()
            while pending:
                done, _ = wait(list(pending), return_when=FIRST_COMPLETED)
                for fut in done:
                    what, key = pending.pop(fut)
                    res = fut.result()  # a failed job raises here, naming its cause
                    if what == "data":
                        data_out[key] = res
                        if progress:
                            progress(jobs[key].kind, jobs[key].n)
                        for g in range(len(groups)):
                            left[g].discard(key)
                        if not any(left):
                            t_data = time.perf_counter() - t0
                    else:
                        train_out[key] = res
                        if progress:
                            progress(f"train:{key}", 1)
                start_ready()
    if not t_data:
        t_data = time.perf_counter() - t0
    rows = [row for i in range(len(jobs)) for row in data_out[i]]
    write_text_atomic(data_dir / "labels.jsonl", _jsonl(rows))
    results = [train_out[n] for n in sorted(train_out)]
    return rows, results, t_data, time.perf_counter() - (t_train0 or t0)


@dataclass(frozen=True)
class PretrainResult:
    out: Path
    versions: dict[str, str]
    report: dict[str, Any]
    seconds: dict[str, float]


def generate_data(
    out_dir: Path,
    cfg: PretrainConfig,
    seed: int,
    stream: int = 0,
    progress: Callable[[str, int], None] | None = None,
    task_offset: int = 0,
) -> tuple[list[dict[str, Any]], float]:
    """Run the data jobs into ``out_dir/sensors.sqlite``; write ``labels.jsonl``; returns the
    label rows (in job order) and the seconds it took."""
    out_dir.mkdir(parents=True, exist_ok=True)
    store_path = out_dir / "sensors.sqlite"
    SensorStore(store_path).close()  # create the schema before the workers race to it
    jobs = data_jobs(cfg, seed, stream, task_offset)
    t0 = time.perf_counter()
    calls = [(run_data_job, (job, str(store_path))) for job in jobs]
    done = (lambda i, _r: progress(jobs[i].kind, jobs[i].n)) if progress else None
    results = run_jobs(calls, cfg.workers, done)
    rows = [row for res in results for row in res]
    write_text_atomic(out_dir / "labels.jsonl", _jsonl(rows))
    return rows, time.perf_counter() - t0


def _split_counts(rows: Sequence[Mapping[str, Any]]) -> dict[str, dict[str, int]]:
    """Label rows per store kind and split: ``{kind: {"train": n, "test": n}}``."""
    counts: dict[str, dict[str, int]] = {}
    for row in rows:
        c = counts.setdefault(row["kind"], {"train": 0, "test": 0})
        c[row["split"]] += 1
    return counts


def regenerate_data(
    out: Path | str,
    cfg: PretrainConfig,
    seed: int,
    progress: Callable[[str, int], None] | None = None,
) -> dict[str, bool]:
    """Generate the pretraining data of ``(cfg, seed)`` into ``out/data`` for the models already
    served from ``out/models`` (an installed shipped set, ``perception.shipped``), with no
    training. Returns, per model, whether its train split hashes to the served card's
    ``training_data_hash``: True for every model when the twin renders and simulates as it did
    when the models were trained (the data is then the very data they were trained on).

    The data is built in ``out/.data-partial`` and renamed to ``out/data`` when complete, so an
    interrupted run leaves no half-written data where a run would read it."""
    out = Path(out)
    data_dir, partial = out / "data", out / ".data-partial"
    if data_dir.exists():
        raise PretrainError(f"{data_dir} exists: not regenerating over it")
    registry = ModelRegistry(out / "models")
    versions = {n: registry.current_version(n) for n in sorted(MODEL_SPECS)}
    missing = sorted(n for n, v in versions.items() if v is None)
    if missing:
        raise PretrainError(f"{out / 'models'}: no served version of {missing}")
    shutil.rmtree(partial, ignore_errors=True)
    t0 = time.perf_counter()
    rows, t_data = generate_data(partial, cfg, seed, progress=progress)
    match = {}
    with SensorStore(partial / "sensors.sqlite") as store:
        for name, version in versions.items():
            data = model_dataset(name, model_rows(name, rows, "train"), store)
            want = registry.card(name, version).training_data_hash
            match[name] = data is not None and data.digest() == want
    counts = _split_counts(rows)
    manifest = {
        "seed": seed,
        "config": jsonable(asdict(cfg)),
        "counts": counts,
        "seconds": {"data": t_data, "train": 0.0, "total": time.perf_counter() - t0},
        "code_version": code_version(),
        "versions": versions,
        "regenerated_for_models": match,
    }
    (partial / "manifest.json").write_text(json.dumps(manifest, indent=2, sort_keys=True))
    os.replace(partial, data_dir)
    return match


def pretrain(
    out: Path | str,
    cfg: PretrainConfig,
    seed: int,
    overwrite: bool = False,
    progress: Callable[[str, int], None] | None = None,
) -> PretrainResult:
    """Generate the data, train every model, register and promote them (see module doc).

    ``progress(what, n)`` is called as work completes: ``what`` a generator kind (``n``
    samples) or ``"train:<model>"`` (``n`` = 1).
    """
    out = Path(out)
    data_dir = out / "data"
    if data_dir.exists():
        if not overwrite:
            raise PretrainError(
                f"{data_dir} exists; pass overwrite=True (--overwrite) to replace it"
            )
        shutil.rmtree(data_dir)
    t_start = time.perf_counter()
    names = sorted(MODEL_SPECS)
    tcfg = {n: cfg.train.get(n, default_train()[n]) for n in names}
    rows, results, t_data, t_train = _data_and_training(data_dir, cfg, seed, tcfg, progress)
    registry = ModelRegistry(out / "models")
    versions, report = {}, {}
    for res in sorted(results, key=lambda r: r["name"]):
        name = res["name"]
        cand = Candidate(
            model=name,
            parent_version=None,
            state={k: torch.from_numpy(v) for k, v in res["state"].items()},
            training_data_hash=res["data_hash"],
            metrics={**res["metrics"], **{f"test_{k}": v for k, v in res["test"].items()}},
            train_config={
                "kind": "pretrain",
                "seed": seed,
                **asdict(tcfg[name]),
                "data": str(data_dir),
                "condition": cfg.disturbance,
            },
        )
        versions[name] = registry.register(cand, {"source": "pretrain", "seed": seed})
        registry.promote(name, versions[name])
        report[name] = {
            "version": versions[name],
            "n_train": res["n_train"],
            "n_test": res["n_test"],
            "train": res["metrics"],
            "test": res["test"],
        }
    seconds = {"data": t_data, "train": t_train, "total": time.perf_counter() - t_start}
    counts = _split_counts(rows)
    manifest = {
        "seed": seed,
        "config": jsonable(asdict(cfg) | {"train": {k: asdict(v) for k, v in tcfg.items()}}),
        "counts": counts,
        "seconds": seconds,
        "code_version": code_version(),
        "versions": versions,
    }
    (data_dir / "manifest.json").write_text(json.dumps(manifest, indent=2, sort_keys=True))
    (out / "report.json").write_text(json.dumps(jsonable(report), indent=2, sort_keys=True))
    return PretrainResult(out, versions, report, seconds)
