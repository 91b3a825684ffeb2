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
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from nesytamp.atomic import write_text_atomic
from nesytamp.domain.predicates import get_predicate, neural_predicates
from nesytamp.errors import NesytampError
from nesytamp.perception.checkpoint import code_version, jsonable
from nesytamp.perception.registry import Candidate, ModelRegistry
from nesytamp.perception.specs import MODEL_SPECS, TaskType
from nesytamp.perception.store import SensorStore
from nesytamp.perception.training import (
    ArrayDataset,
    TrainConfig,
    evaluate,
    train,
)


def _jsonl(rows: list[dict[str, Any]]) -> str:
    """One JSON object per line, keys sorted (``labels.jsonl``)."""
    return "".join(json.dumps(row, sort_keys=True) + "\n" for row in rows)


KIND_CODES = {"vision": 1, "probe": 2, "insert": 3, "unscrew": 4, "vision_mount": 5}
# The vision pose model is trained and judged on frames with the socket tip this far above the
# head top (m), where Mate_vision looks from: closer, the head leaves the view; farther, a pixel
# spans too much.
APPROACH_MIN_M = 0.010
APPROACH_MAX_M = 0.050


def at_approach_height(height_m: float) -> bool:
    """Whether a frame taken with the tip ``height_m`` above the head is one the vision pose
    model is trained and judged on."""
    return APPROACH_MIN_M <= height_m <= APPROACH_MAX_M


# Which generator's records train the pose models (a classifier's: its predicate's definition).
POSE_SOURCES: Mapping[str, tuple[str, ...]] = {"vision_pose": ("vision",), "force_pose": ("probe",)}


def model_sources(name: str) -> tuple[str, ...]:
    """The generators whose records train model ``name``."""
    if name in POSE_SOURCES:
        return POSE_SOURCES[name]
    return get_predicate(name).data_sources


class PretrainError(NesytampError, RuntimeError):
    """A pretraining run cannot proceed (existing output, a failed job, unusable data)."""


def _default_train() -> dict[str, TrainConfig]:
    # Vision: thousands of frames, a CNN: few epochs of large batches. Force: a few hundred
    # records, small MLPs: many epochs of small batches (seconds either way). The geometry
    # classifiers (target_aim, above_screw) at 4e-3 with a 3-epoch warm-up: held out on 1,500
    # fresh nominal frames, target_aim reached 98.0-98.3 % over four seeds on 2,400 training
    # frames, 98.8-98.9 % on 3,300 (at 2e-3 without warm-up 96.2-98.3 %; without warm-up at
    # 4e-3 one seed in three lost the head for good: 89 %).
    by_kind = {
        "vision_region": TrainConfig(epochs=40, batch_size=64, lr=4e-3, warmup_epochs=3),
        "insert_trace": TrainConfig(epochs=150, batch_size=32, lr=2e-3),
        "unscrew_trace": TrainConfig(epochs=150, batch_size=32, lr=2e-3),
    }
    return {
        "vision_pose": TrainConfig(epochs=45, batch_size=64, lr=2e-3),
        "force_pose": TrainConfig(epochs=400, batch_size=16, lr=2e-3, weight_decay=1e-4),
        **{name: by_kind[p.model] for name, p in neural_predicates().items()},
    }


@dataclass(frozen=True)
class PretrainConfig:
    """How much data of each kind (and in what chunks), how to train, where to run.

    Default sizes fit ``nesytamp pretrain`` into 5 minutes on two cores: ~16 ms per frame,
    ~0.9 s per force probe, ~0.35 s per Insert, ~1.2 s per unscrew task on the twin. Vision
    frames are the cheap data and the vision classifiers' accuracy grows with them (see
    ``_default_train``): 4,000 (3,250 for training).
    """

    n_vision: int = 4000
    n_probe: int = 150  # f_F: 0.18 mm median, 0.49 p95 on 100 fresh probes (60: 0.31 / 0.81)
    n_insert: int = 100
    n_unscrew: int = 25
    # Frames with the camera off its mounting, for the vision classifiers (datagen).
    n_vision_mount: int = 1500
    chunk: Mapping[str, int] = field(
        default_factory=lambda: {
            "vision": 150,
            "probe": 10,
            "insert": 15,
            "unscrew": 5,
            "vision_mount": 150,
        }
    )
    test_every: int = 5
    disturbance: str = "coarse"
    workers: int = 2
    train: Mapping[str, TrainConfig] = field(default_factory=_default_train)

    def __post_init__(self) -> None:
        for name in ("n_vision", "n_probe", "n_insert", "n_unscrew", "n_vision_mount"):
            if getattr(self, name) < 0:
                raise ValueError(f"PretrainConfig.{name}: must be >= 0")
        if sorted(self.chunk) != sorted(KIND_CODES) or min(self.chunk.values()) < 1:
            raise ValueError(f"PretrainConfig.chunk: a size >= 1 for each of {sorted(KIND_CODES)}")
        if self.test_every < 2:
            raise ValueError("PretrainConfig.test_every: must be >= 2")
        if self.workers < 1:
            raise ValueError("PretrainConfig.workers: must be >= 1")
        unknown = sorted(set(self.train) - set(MODEL_SPECS))
        if unknown:
            raise ValueError(f"PretrainConfig.train: unknown models {unknown}")

    def counts(self) -> dict[str, int]:
        return {
            "vision": self.n_vision,
            "probe": self.n_probe,
            "insert": self.n_insert,
            "unscrew": self.n_unscrew,
            "vision_mount": self.n_vision_mount,
        }

    def scaled(self, factor: float) -> PretrainConfig:
        """The same run with every sample count times ``factor`` (at least one chunk each)."""
        from dataclasses import replace

        n = {k: max(self.chunk[k], round(v * factor)) if v else 0 for k, v in self.counts().items()}
        return replace(
            self,
            n_vision=n["vision"],
            n_probe=n["probe"],
            n_insert=n["insert"],
            n_unscrew=n["unscrew"],
            n_vision_mount=n["vision_mount"],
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


# ---------------------------------------------------------------------------------------------
# worker side


def _worker_init() -> None:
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


def _dataset(
    name: str, rows: Sequence[Mapping[str, Any]], store: SensorStore
) -> ArrayDataset | None:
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
        train_data = _dataset(name, model_rows(name, rows, "train"), store)
        test_data = _dataset(name, model_rows(name, rows, "test"), store)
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


# ---------------------------------------------------------------------------------------------
# orchestration


def _pool(workers: int):
    ctx = mp.get_context("spawn")
    return ctx.Pool(workers, initializer=_worker_init, maxtasksperchild=None)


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
        _worker_init()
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
        _worker_init()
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
        with ProcessPoolExecutor(cfg.workers, mp_context=ctx, initializer=_worker_init) as ex:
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
            data = _dataset(name, model_rows(name, rows, "train"), store)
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
    tcfg = {n: cfg.train.get(n, _default_train()[n]) for n in names}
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
