"""Crash durability: real child processes killed with SIGKILL at random points.

Four families, each a loop of "start a child that works on real files, wait a random time,
SIGKILL it, reopen everything in the parent and check":

- **buffer appends** — the child appends samples to a ``SampleBuffer`` (single appends and
  3-sample transactions) and reports every id ``append`` returned (= acknowledged). After the
  kill: ``PRAGMA integrity_check`` is ok, every acknowledged id is present, every row reads back
  as a valid ``Sample``.
- **checkpoint saves** — the child saves checkpoint after checkpoint (``save_checkpoint``, the
  version's weights derived from its number) and reports each one saved. After the kill: every
  acknowledged version is present; every version directory loads and holds exactly the weights
  of its number; every leftover temporary directory is either refused by ``load_checkpoint`` or
  (killed between its last fsync and the rename) complete and exactly right — a half-written
  checkpoint never loads.
- **model updates** — the child runs the real continual-learning stack (``SensorStore``,
  ``ModelRegistry``, ``SampleBuffer``, ``ContinualUpdater`` with the real ``finetune`` and, in
  every other child, the gate with the real ``HeldOutEvaluator``) on synthetic Insert records
  with a low threshold, so it is always fine-tuning, registering, promoting or writing lineage
  while the main thread appends samples. It reports acknowledged sample ids and every promotion.
  After the kill: the buffer is intact and loses no acknowledged sample; a fresh registry serves
  a complete model that is no older than the last acknowledged promotion and was promoted by the
  gate (never a rejected candidate); every version directory loads; every sample marked consumed
  names a version whose lineage row exists and whose checkpoint loads.

- **retention sweeps** — the child runs a loop's store traffic: per task it stores three records
  (the task's id in their meta), appends a buffer sample on one of them, and after every task
  sweeps the store with a ``RetentionPolicy`` that keeps one task, while a second thread keeps
  reading the buffer's records as an updater does. It reports each acknowledged sample. After
  the kill: both databases pass ``integrity_check``, no acknowledged sample is lost and every
  one's record reads back whole, no record is half deleted (arrays without their row or the
  reverse), and every record gone is one the policy dropped and no sample refers to.

Children come from a ``forkserver`` that has imported torch and the project but run no torch
operation, so they start in milliseconds and do not inherit a parent's OpenMP threads.
"""

from __future__ import annotations

import contextlib
import functools
import multiprocessing as mp
import os
import re
import shutil
import signal
import sqlite3
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from tests.reliability.common import KILLS, FamilyResult, describe_exception

_CTX: Any = None


def context() -> Any:
    global _CTX
    if _CTX is None:
        _CTX = mp.get_context("forkserver")
        _CTX.set_forkserver_preload(["tests.reliability.crash"])
    return _CTX


# ---------------------------------------------------------------------------------------------
# shared set-up (imported lazily so the forkserver preload stays cheap to parse)


@functools.cache
def _models() -> dict[str, Any]:
    from nesytamp.domain import load_domain
    from nesytamp.learning.samples import model_kinds

    return model_kinds(load_domain().neural())


def _sample(i: int, model: str = "vision_pose") -> Any:
    from nesytamp.learning.samples import Sample

    if model in ("vision_pose", "force_pose"):
        label: tuple[float, ...] = (0.5 + 1e-4 * i, -0.01, 0.02, 0.1)
    else:
        label = (float(i % 2),)
    return Sample(model, f"rgbd:{i:024x}", label, "paper.cross_modal", f"task{i}", "v0001")


def _kill(proc: Any, conn: Any, acked: list[Any]) -> None:
    os.kill(proc.pid, signal.SIGKILL)
    proc.join()
    while True:  # whatever is already in the pipe was acknowledged before the kill
        try:
            acked.append(conn.recv())
        except (EOFError, OSError):
            break
    conn.close()


def _run_child(
    target: Any,
    args: tuple,
    window: tuple[float, float],
    rng: Any,
    kill_when: Any = None,
) -> list[Any]:
    """Start ``target(conn, *args)``, wait for its first acknowledgement, collect for a random
    time drawn from ``window`` (or, with ``kill_when``, until ``kill_when()`` is true, then
    0-2 ms more), SIGKILL it; return everything it acknowledged."""
    ctx = context()
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=target, args=(child, *args), daemon=True)
    proc.start()
    child.close()
    acked: list[Any] = []
    if not parent.poll(60.0):
        _kill(proc, parent, acked)
        raise RuntimeError(f"{target.__name__}: the child never acknowledged anything")
    deadline = time.monotonic() + float(rng.uniform(*window))
    while time.monotonic() < deadline:
        if kill_when is not None and kill_when():
            deadline = time.monotonic() + float(rng.uniform(0.0, 0.002))
            kill_when = None
        if parent.poll(0.0 if kill_when is not None else 0.002):
            try:
                acked.append(parent.recv())
            except EOFError:
                break
    if proc.exitcode is not None:
        raise RuntimeError(f"{target.__name__}: the child died by itself ({proc.exitcode})")
    _kill(proc, parent, acked)
    return acked


# ---------------------------------------------------------------------------------------------
# (a) buffer appends


def _buffer_child(conn: Any, path: str, start: int, batch: bool) -> None:
    from nesytamp.learning.buffer import SampleBuffer

    buf = SampleBuffer(path, _models())
    i = start
    while True:
        if batch:
            ids = buf.append_many([_sample(i), _sample(i, "target_aim"), _sample(i, "socketed")])
        else:
            ids = [buf.append(_sample(i))]
        for k in ids:
            conn.send(k)
        i += 1


def crash_buffer(kills: int = KILLS, seed: int = 0) -> FamilyResult:
    from nesytamp.learning.buffer import SampleBuffer

    result = FamilyResult("SIGKILL during buffer appends", samples_lost=0)
    rng = np.random.default_rng(seed)
    acknowledged: set[int] = set()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="nesytamp-kill-buffer-") as tmp:
        path = str(Path(tmp) / "buffer.sqlite")
        for run in range(kills):
            acked = _run_child(_buffer_child, (path, run * 10**6, bool(run % 2)), (0, 0.15), rng)
            acknowledged.update(acked)
            result.cases += 1
            result.faults += 1
            try:
                with SampleBuffer(path, _models()) as buf:
                    if buf.integrity_check() != "ok":
                        result.problem("unsafe", f"run {run}: integrity_check failed")
                    lost = acknowledged - buf.ids()
                    result.samples_lost += len(lost)
                    if lost:
                        result.problem("unsafe", f"run {run}: lost {sorted(lost)[:5]}")
                    rows = sum(len(buf.all(m)) for m in buf.models)
                    if rows != buf.count():
                        result.problem("unsafe", f"run {run}: {buf.count()} rows, {rows} readable")
            except Exception as exc:
                result.problem("untyped", f"run {run}: reopening: {describe_exception(exc)}")
    result.notes.append(f"{len(acknowledged)} acknowledged samples, all checked after each kill")
    result.seconds = time.perf_counter() - t0
    return result


# ---------------------------------------------------------------------------------------------
# (a') retention sweeps


def _record(task: int, k: int) -> tuple[str, dict[str, Any], dict[str, Any]]:
    arrays = {"depth": np.full((8, 8), task + 0.01 * k, dtype=np.float32)}
    return "rgbd", arrays, {"task_id": f"task{task:05d}", "k": k}


def _retention_child(conn: Any, root: str, start: int) -> None:
    import threading

    from nesytamp.learning.buffer import SampleBuffer
    from nesytamp.learning.retention import RetentionPolicy
    from nesytamp.learning.samples import Sample
    from nesytamp.perception.store import SensorStore

    store = SensorStore(Path(root) / "sensors.sqlite")
    buf = SampleBuffer(Path(root) / "buffer.sqlite", _models())
    policy = RetentionPolicy(keep_tasks=1, every_tasks=1)

    def reader() -> None:  # an updater reading the buffer's inputs while sweeps run
        while True:
            for s in buf.all("target_aim")[-5:]:
                store.get(s.sample.input_ref)

    threading.Thread(target=reader, daemon=True).start()
    task = start
    while True:
        refs = store.put_many([_record(task, k) for k in range(3)])
        sid = buf.append(Sample("target_aim", refs[task % 3], (1.0,), "test", f"task{task:05d}"))
        conn.send((sid, refs[task % 3]))
        policy.sweep(store, [buf], task + 1)
        task += 1


def crash_retention(kills: int = KILLS, seed: int = 0) -> FamilyResult:
    from nesytamp.learning.buffer import SampleBuffer
    from nesytamp.perception.store import SensorStore

    result = FamilyResult("SIGKILL during retention sweeps", samples_lost=0)
    rng = np.random.default_rng(seed)
    acknowledged: dict[int, str] = {}
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="nesytamp-kill-retention-") as tmp:
        for run in range(kills):
            acked = _run_child(_retention_child, (tmp, run * 10**4), (0.05, 0.3), rng)
            acknowledged.update(dict(acked))
            result.cases += 1
            result.faults += 1
            try:
                for name in ("sensors.sqlite", "buffer.sqlite"):
                    with contextlib.closing(sqlite3.connect(Path(tmp) / name)) as db:
                        if db.execute("PRAGMA integrity_check").fetchone()[0] != "ok":
                            result.problem("unsafe", f"run {run}: {name} integrity_check failed")
                        if name == "sensors.sqlite":
                            half = (
                                db.execute(
                                    "SELECT COUNT(*) FROM samples WHERE ref NOT IN "
                                    "(SELECT ref FROM arrays) OR ref IN (SELECT ref FROM dropped)"
                                ).fetchone()[0]
                                + db.execute(
                                    "SELECT COUNT(*) FROM arrays WHERE ref NOT IN "
                                    "(SELECT ref FROM samples)"
                                ).fetchone()[0]
                            )
                            if half:
                                result.problem("unsafe", f"run {run}: {half} half-deleted rows")
                with (
                    SampleBuffer(Path(tmp) / "buffer.sqlite", _models()) as buf,
                    SensorStore(Path(tmp) / "sensors.sqlite") as store,
                ):
                    lost = set(acknowledged) - buf.ids()
                    result.samples_lost += len(lost)
                    if lost:
                        result.problem("unsafe", f"run {run}: lost samples {sorted(lost)[:5]}")
                    for sid, ref in acknowledged.items():
                        if store.get(ref).arrays["depth"].shape != (8, 8):
                            result.problem("unsafe", f"run {run}: sample {sid}'s record damaged")
            except Exception as exc:
                result.problem("untyped", f"run {run}: reopening: {describe_exception(exc)}")
        with SensorStore(Path(tmp) / "sensors.sqlite") as store:
            dropped = store.dropped()
    result.notes.append(
        f"{len(acknowledged)} acknowledged samples, each one's record read back after every "
        f"kill; {dropped} records dropped by the sweeps"
    )
    result.seconds = time.perf_counter() - t0
    return result


# ---------------------------------------------------------------------------------------------
# (b) checkpoint saves

CKPT_MODEL = "socketed"


def _weights(k: int) -> dict[str, Any]:
    """The weights of checkpoint number ``k``: the model's shapes, values drawn from seed k."""
    import torch

    from nesytamp.perception.specs import MODEL_SPECS

    gen = torch.Generator().manual_seed(k)
    shapes = MODEL_SPECS[CKPT_MODEL].skeleton().state_dict()
    return {name: torch.randn(t.shape, generator=gen) for name, t in sorted(shapes.items())}


def _card(k: int) -> Any:
    from nesytamp.perception.checkpoint import ModelCard, code_version, utc_now
    from nesytamp.perception.specs import MODEL_SPECS

    return ModelCard(
        model=CKPT_MODEL,
        version=f"v{k:04d}",
        parent_version=None,
        created=utc_now(),
        training_data_hash=f"kill-test-{k}",
        metrics={},
        spec=MODEL_SPECS[CKPT_MODEL].card_info(),
        train_config={},
        code_version=code_version(),
    )


def _checkpoint_child(conn: Any, root: str, start: int) -> None:
    import torch

    from nesytamp.perception.checkpoint import save_checkpoint

    torch.set_num_threads(1)
    conn.send(("ready", start))
    k = start
    while True:
        save_checkpoint(Path(root) / f"v{k:04d}", _weights(k), _card(k))
        conn.send(("saved", k))
        k += 1


_TMP_RE = re.compile(r"^\.tmp-v(\d{4,})-[0-9a-f]+$")
_VER_RE = re.compile(r"^v(\d{4,})$")


def _same(a: dict[str, Any], b: dict[str, Any]) -> bool:
    import torch

    return set(a) == set(b) and all(torch.equal(a[k], b[k]) for k in a)


def crash_checkpoints(kills: int = KILLS, seed: int = 0) -> FamilyResult:
    from nesytamp.perception.checkpoint import CheckpointError, load_checkpoint
    from nesytamp.perception.specs import MODEL_SPECS

    spec = MODEL_SPECS[CKPT_MODEL]
    result = FamilyResult("SIGKILL during checkpoint saves")
    rng = np.random.default_rng(seed)
    saved: set[int] = set()
    outcome = Counter[str]()
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="nesytamp-kill-ckpt-") as tmp:
        root = Path(tmp) / CKPT_MODEL
        root.mkdir()
        checked: set[str] = set()
        for run in range(kills):
            versions = [int(m.group(1)) for p in root.iterdir() if (m := _VER_RE.match(p.name))]
            start = max(versions, default=0) + 1
            acked = _run_child(_checkpoint_child, (str(root), start), (0.0, 0.3), rng)
            saved.update(k for what, k in acked if what == "saved")
            result.cases += 1
            result.faults += 1
            present = set()
            for p in sorted(root.iterdir()):
                ver, tmpdir = _VER_RE.match(p.name), _TMP_RE.match(p.name)
                if ver:
                    present.add(int(ver.group(1)))
                if p.name in checked or not (ver or tmpdir):
                    continue
                k = int((ver or tmpdir).group(1))  # type: ignore[union-attr]
                try:
                    state, card = load_checkpoint(p, spec)
                except CheckpointError:
                    if ver:
                        result.problem("unsafe", f"run {run}: complete version {p.name} refused")
                    else:
                        outcome["temporary directory refused"] += 1
                    continue
                except Exception as exc:
                    result.problem("untyped", f"run {run}: {p.name}: {describe_exception(exc)}")
                    continue
                if not _same(state, _weights(k)) or card.version != f"v{k:04d}":
                    result.problem("unsafe", f"run {run}: {p.name} loaded other weights")
                elif tmpdir:
                    outcome["temporary directory complete (killed before rename)"] += 1
                if ver:
                    checked.add(p.name)  # versions are immutable: check each once
            lost = saved - present
            if lost:
                result.problem(
                    "unsafe", f"run {run}: acknowledged checkpoints lost: {sorted(lost)}"
                )
            # Leftover temporary directories of killed saves are garbage: clear them so the
            # next round checks only its own.
            for p in root.iterdir():
                if _TMP_RE.match(p.name):
                    shutil.rmtree(p)
        result.notes.append(
            f"{len(saved)} acknowledged checkpoints, all present and exact; "
            + ", ".join(f"{v} {k}" for k, v in sorted(outcome.items()))
        )
    result.seconds = time.perf_counter() - t0
    return result


# ---------------------------------------------------------------------------------------------
# (c) model updates and promotions

UPDATE_MODEL = "socketed"
RULE = "paper.flip_lowest_confidence"
# What the child's update thread is doing (``idle``: no update running, the loop appends).
PHASES = ("idle", "train", "gate", "register", "promote", "lineage")
# Kill targets, in turn: a random moment, or right as the update enters a phase.
TARGETS = ("random", "train", "register", "promote", "lineage")


def _setup_update_root(root: Path, seed: int) -> None:
    """A registry serving a weakly pretrained ``socketed`` v0001 (as the learning tests do)."""
    from nesytamp.perception.registry import ModelRegistry
    from nesytamp.perception.specs import MODEL_SPECS
    from nesytamp.perception.training import (
        ArrayDataset,
        TrainConfig,
        candidate_from_training,
        train,
    )
    from tests.perception import synth

    spec = MODEL_SPECS[UPDATE_MODEL]
    rng = np.random.default_rng(seed)
    labels = rng.integers(0, 2, 32)
    x = np.stack([spec.featurise(*synth.insert_record(rng, bool(y)).to_arrays()) for y in labels])
    data = ArrayDataset(x, labels.astype(np.int64))
    cfg = TrainConfig(epochs=3, batch_size=16)
    module, metrics = train(UPDATE_MODEL, data, cfg, seed=seed)
    registry = ModelRegistry(root / "models")
    cand = candidate_from_training(UPDATE_MODEL, module, data, metrics, cfg, seed)
    registry.promote(UPDATE_MODEL, registry.register(cand))


def _update_child(conn: Any, root: str, seed: int, gate: bool, phase: Any) -> None:
    import torch

    from nesytamp.learning.buffer import SampleBuffer
    from nesytamp.learning.samples import Sample
    from nesytamp.learning.training.updater import ContinualUpdater, UpdateStatus
    from nesytamp.perception.registry import ModelRegistry
    from nesytamp.perception.store import SensorStore
    from nesytamp.perception.training import FinetuneConfig, HeldOutEvaluator, finetune
    from tests.perception import synth

    torch.set_num_threads(1)

    def mark(name: str) -> None:
        phase.value = PHASES.index(name)

    class TrackedRegistry(ModelRegistry):
        def register(self, candidate: Any, lineage: Any = None) -> str:
            mark("register")
            return super().register(candidate, lineage)

        def promote(self, name: str, version: str) -> Any:
            mark("promote")
            return super().promote(name, version)

    class TrackedBuffer(SampleBuffer):
        def record_update(self, rec: Any) -> None:
            mark("lineage")
            super().record_update(rec)
            mark("idle")

    class TrackedEvaluator(HeldOutEvaluator):
        def served_loss(self, model_name: str, samples: Any) -> float:
            mark("gate")
            return super().served_loss(model_name, samples)

    def trainer(*args: Any, **kwargs: Any) -> Any:
        mark("train")
        return finetune(*args, **kwargs)

    base = Path(root)
    store = SensorStore(base / "store.sqlite")
    registry = TrackedRegistry(base / "models")
    buffer = TrackedBuffer(base / "buffer.sqlite", _models())
    updater = ContinualUpdater(
        buffer,
        registry,
        trainer,
        store,
        threshold=10,
        gate=gate,
        cfg=FinetuneConfig(epochs=3, batch_size=8),
        seed=seed,
        evaluator=TrackedEvaluator(registry, store) if gate else None,
        models=[UPDATE_MODEL],
        on_failure="record",
    )
    rng = np.random.default_rng(seed)
    # Warm up torch (its first backward pass costs a second or more) so kills land in the
    # steady state of the loop, not in the library's initialisation.
    net = torch.nn.Linear(4, 2)
    torch.optim.Adam(net.parameters()).zero_grad()
    net(torch.zeros(1, 4)).sum().backward()
    registry.current(UPDATE_MODEL)
    conn.send(("ready", None))
    reported = 0
    task = 0
    while True:
        batch = []
        for _ in range(5):
            engaged = bool(rng.integers(0, 2))
            ref = store.put_record(synth.insert_record(rng, engaged), task_id=f"c{seed}t{task}")
            batch.append(Sample(UPDATE_MODEL, ref, (float(engaged),), RULE, f"c{seed}t{task}"))
        for i in updater.submit(batch):
            conn.send(("sample", i))
        task += 1
        events = updater.events()
        for ev in events[reported:]:
            if ev.status is UpdateStatus.PROMOTED:
                conn.send(("promoted", ev.version))
            elif ev.status is UpdateStatus.FAILED:
                conn.send(("failed", ev.reason))
        reported = len(events)


def _version_number(v: str | None) -> int:
    return int(v[1:]) if v else 0


def crash_updates(kills: int = KILLS, seed: int = 0) -> FamilyResult:
    from nesytamp.learning.buffer import SampleBuffer
    from nesytamp.perception.checkpoint import CheckpointError
    from nesytamp.perception.registry import ModelRegistry

    result = FamilyResult("SIGKILL during model updates/promotions", samples_lost=0)
    rng = np.random.default_rng(seed)
    acknowledged: set[int] = set()
    last_promoted = 1
    phases = Counter[str]()
    failures: list[str] = []
    loaded_versions: set[str] = set()
    window = (0.1, 2.0) if kills >= 50 else (0.1, 0.8)
    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="nesytamp-kill-update-") as tmp:
        root = Path(tmp)
        _setup_update_root(root, seed)
        for run in range(kills):
            phase = context().Value("i", 0, lock=False)
            target = TARGETS[run % len(TARGETS)]
            when = (
                None
                if target == "random"
                else (lambda p=phase, t=target: p.value == PHASES.index(t))
            )
            acked = _run_child(
                _update_child, (str(root), seed + run, run % 2 == 0, phase), window, rng, when
            )
            phases[PHASES[phase.value]] += 1
            result.cases += 1
            result.faults += 1
            acknowledged.update(i for what, i in acked if what == "sample")
            failures += [why for what, why in acked if what == "failed"]
            for what, v in acked:
                if what == "promoted":
                    last_promoted = max(last_promoted, _version_number(v))
            try:
                _check_update_root(root, run, acknowledged, last_promoted, loaded_versions, result)
            except (CheckpointError, sqlite3.Error) as exc:
                result.problem("unsafe", f"run {run}: {describe_exception(exc)}")
            except Exception as exc:
                result.problem("untyped", f"run {run}: {describe_exception(exc)}")
        with SampleBuffer(root / "buffer.sqlite", _models()) as buf:
            n_updates = len(buf.updates(UPDATE_MODEL))
        n_versions = len(ModelRegistry(root / "models").versions(UPDATE_MODEL))
    result.notes.append(
        f"{len(acknowledged)} acknowledged samples; {n_versions} versions registered, "
        f"{last_promoted - 1} promotions acknowledged, {n_updates} lineage rows; the update "
        "thread was in "
        + ", ".join(f"{k} {v}×" for k, v in sorted(phases.items()))
        + " when killed"
    )
    if failures:
        result.notes.append(f"{len(failures)} updates failed in a child: {failures[:2]}")
        result.problem("unsafe", f"an update failed in a child: {failures[0]}")
    result.seconds = time.perf_counter() - t0
    return result


def _check_update_root(
    root: Path,
    run: int,
    acknowledged: set[int],
    last_promoted: int,
    loaded: set[str],
    result: FamilyResult,
) -> None:
    from nesytamp.learning.buffer import SampleBuffer
    from nesytamp.perception.registry import ModelRegistry

    with SampleBuffer(root / "buffer.sqlite", _models()) as buf:
        if buf.integrity_check() != "ok":
            result.problem("unsafe", f"run {run}: buffer integrity_check failed")
        lost = acknowledged - buf.ids()
        result.samples_lost = (result.samples_lost or 0) + len(lost)
        if lost:
            result.problem("unsafe", f"run {run}: acknowledged samples lost: {sorted(lost)[:5]}")
        samples = buf.all(UPDATE_MODEL)
        lineage = {u.version for u in buf.updates(UPDATE_MODEL)}
    registry = ModelRegistry(root / "models")
    served = registry.current(UPDATE_MODEL)  # a fresh process: from CURRENT.json
    if _version_number(served.version) < last_promoted:
        result.problem(
            "unsafe", f"run {run}: serves {served.version}, older than acknowledged promotion"
        )
    gate = served.card.lineage.get("gate", {"accepted": True})
    if not gate.get("accepted", False):
        result.problem("unsafe", f"run {run}: serves {served.version}, a rejected candidate")
    for version in registry.versions(UPDATE_MODEL):
        if version not in loaded:
            registry.load(UPDATE_MODEL, version)  # CheckpointError = a broken version
            loaded.add(version)
    versions = set(registry.versions(UPDATE_MODEL))
    for s in samples:
        v = s.consumed_by_version
        if v is not None and (v not in lineage or v not in versions):
            result.problem("unsafe", f"run {run}: sample {s.id} consumed by {v} without lineage")
            break


with contextlib.suppress(ImportError):  # the forkserver preloads this module: warm it up
    # Imports only, no torch operation (a forked child must not inherit a started thread
    # pool). torch._dynamo is what the first optimiser construction imports (~1 s).
    import torch._dynamo  # noqa: F401

    import nesytamp.learning.training.updater
    import nesytamp.perception.training  # noqa: F401
    import tests.perception.synth  # noqa: F401

    _models()  # parse the domain once here (unified-planning's imports take ~1 s)
