"""Continual updates: when a model's buffer holds ``threshold`` new samples, fine-tune it in the
background, optionally gate the candidate, register it with its lineage and promote it.

Procedure of one update of model M (paper §IV-B "Continual Learning Trigger", threshold 75):

1. Trigger — after every task the loop calls ``on_task_end()`` (``submit(samples)`` appends the
   task's samples to the durable buffer first). If M's pending count has reached ``threshold``
   and no update of M is running, the ids of all of M's pending samples are snapshotted (in the
   loop's thread, so an update uses exactly the samples counted) and the update starts in a
   background thread. Tasks keep running on the served version meanwhile; samples appended
   later wait for the next update. At most ``max_parallel`` updates train at once (default 1:
   the machine has two cores, one of them runs the task loop).
2. Data — without the gate (paper mode), every snapshotted sample is training data. With the
   gate, samples whose buffer id is a multiple of ``holdout_every`` (default 5: 20 %,
   deterministic and stable across restarts) are held out; the gate evaluates on every
   held-out sample of M in the buffer, from this and earlier updates.
3. Fine-tuning — ``trainer(registry, M, samples, store, cfg, seed, replay)`` (shipped:
   ``perception.training.finetune``, wired by ``perception_updater``) starts from the
   served version's weights and fine-tunes on the training samples (inputs read from the sensor
   store by ``input_ref``). Learning rate, epochs, batch size, optimiser and loss are those of
   ``cfg``, the perception package's ``FinetuneConfig`` (``nesytamp.perception.training``),
   documented there; ``replay`` (off in paper mode) supplies earlier data to mix in. The seed is
   derived from the updater's seed, M and the number of M's updates so far: same seed, same
   samples → same candidate.
4. Gate (``gate=True``) — the candidate is promoted only if its held-out loss (shipped:
   ``perception.training.HeldOutEvaluator``: the training loss, MSE of the pose target or
   cross-entropy, on the held-out inputs) is not worse than the served model's
   (``candidate <= served``); with no held-out sample it is rejected, since nothing shows it
   is not worse, and so it is when either loss is NaN or the candidate's is infinite.
   With an ``anchor`` (improved mode: ``learning.training.anchor.NominalAnchor``), a candidate
   the gate accepts must also keep the pretrained version's figures on a fixed slice of nominal
   pretraining data, or it is rejected as forgetting.
5. Register and promote — the candidate is registered whatever the gate decided (every version
   is kept), with its lineage: parent version, the sample ids used for training and for
   validation, the rule mix, metrics and the gate decision. If accepted, the registry promotes
   it atomically (the loop sees the old or the new version, never a mix). The snapshot's
   samples are then marked consumed by the candidate's version and the lineage is written to
   the buffer's database in the same transaction. (A crash between promotion and that write
   leaves the lineage in the registry's card and the samples pending: they are used again.)
   A rejected candidate consumes its samples too (they stay in the buffer, e.g. for replay);
   otherwise the same data would re-trigger the same rejected update after every task.

An iteration (paper Table IV) is an update applied, i.e. promoted: ``iteration`` counts them.
A failure inside the background thread is recorded as a FAILED ``UpdateEvent`` with its cause
and raised in the loop as ``UpdateFailedError`` at the next ``on_task_end``/``wait_idle``
(unless ``on_failure="record"``); its samples stay pending.
"""

from __future__ import annotations

import enum
import math
import threading
import time
import traceback
import zlib
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

from nesytamp.errors import NesytampError
from nesytamp.learning.buffer import PROMOTED as PROMOTED_STATUS
from nesytamp.learning.buffer import SampleBuffer, StoredSample, UpdateRecord
from nesytamp.learning.samples import Sample
from nesytamp.perception.training import (
    FinetuneConfig,
    FinetunePolicy,
    HeldOutEvaluator,
    finetune,
)


class Trainer(Protocol):
    """Fine-tunes the served version of ``model_name`` on ``samples`` and returns a candidate
    (not yet registered). ``nesytamp.perception.training.finetune`` is the real one."""

    def __call__(
        self,
        registry: Any,
        model_name: str,
        samples: Sequence[Sample],
        store: Any,
        cfg: Any,
        seed: int,
        replay: Any = None,
    ) -> Any: ...


class Registry(Protocol):
    """Versioned models with atomic promotion (``nesytamp.perception.registry.ModelRegistry``).
    ``current_version`` is None when nothing was ever promoted."""

    def current_version(self, name: str) -> str | None: ...

    def register(self, candidate: Any, lineage: Mapping[str, Any]) -> str: ...

    def promote(self, name: str, version: str) -> Any: ...


class Evaluator(Protocol):
    """Held-out loss (lower is better) of the served model and of a candidate."""

    def served_loss(self, model_name: str, samples: Sequence[Sample]) -> float: ...

    def candidate_loss(self, candidate: Any, samples: Sequence[Sample]) -> float: ...


class Anchor(Protocol):
    """A check of what a candidate kept of the nominal condition
    (``nesytamp.learning.training.anchor.NominalAnchor``): ``check`` returns an object with
    ``accepted``, ``reason`` and ``metrics``."""

    def check(self, model: str, candidate: Any) -> Any: ...


class UpdateStatus(enum.StrEnum):
    PROMOTED = PROMOTED_STATUS  # registered and now served
    REJECTED = "rejected"  # registered, not promoted: the gate found it worse (or could not tell)
    FAILED = "failed"  # an exception stopped the update; nothing was promoted or consumed


@dataclass(frozen=True)
class UpdateFailure:
    """Why an update failed: the exception's type, message and formatted traceback."""

    type: str
    message: str
    traceback: str


@dataclass(frozen=True)
class UpdateEvent:
    """One update of one model, as it ended. Times: ``started``/``ended`` Unix seconds,
    ``duration_s`` from a monotonic clock. ``version`` is the registered candidate (None if the
    update failed before registering). ``iteration`` is the updater's count after it."""

    model: str
    status: UpdateStatus
    reason: str
    started: float
    ended: float
    duration_s: float
    parent_version: str | None
    version: str | None
    train_ids: tuple[int, ...]
    holdout_ids: tuple[int, ...]
    rule_mix: Mapping[str, int]
    metrics: Mapping[str, float]
    iteration: int
    failure: UpdateFailure | None = None

    @property
    def n_samples(self) -> int:
        return len(self.train_ids)


class UpdateError(NesytampError, RuntimeError):
    """An update cannot proceed (no served model, samples missing from the buffer, ...)."""


class UpdateFailedError(NesytampError, RuntimeError):
    """A background update raised; ``event`` records it and ``__cause__`` is the exception.
    Usually ``event.status`` is FAILED (nothing promoted or consumed); if only writing the
    lineage to the buffer failed, the event is PROMOTED/REJECTED with ``failure`` set."""

    def __init__(self, event: UpdateEvent) -> None:
        f = event.failure
        what = "failed" if event.status is UpdateStatus.FAILED else f"{event.status}, then raised"
        super().__init__(
            f"background update of {event.model!r} {what}: "
            f"{f.type if f else '?'}: {f.message if f else event.reason}"
        )
        self.event = event


@dataclass
class _Job:
    model: str
    ids: tuple[int, ...]
    thread: threading.Thread | None = None
    error: BaseException | None = field(default=None, repr=False)


class ContinualUpdater:
    """Background, threshold-triggered model updates (procedure: module docstring).

    ``models`` limits which buffers are watched (default: every model of the buffer).
    ``cfg`` is passed to the trainer unchanged (the perception ``FinetuneConfig``).
    ``evaluator`` is required when ``gate`` is on.
    """

    def __init__(
        self,
        buffer: SampleBuffer,
        registry: Registry,
        trainer: Trainer,
        store: Any,
        threshold: int = 75,
        gate: bool = False,
        *,
        cfg: Any = None,
        seed: int = 0,
        evaluator: Evaluator | None = None,
        holdout_every: int = 5,
        replay: Callable[[str], Any] | None = None,
        anchor: Anchor | None = None,
        models: Sequence[str] | None = None,
        max_parallel: int = 1,
        on_failure: str = "raise",
    ) -> None:
        if threshold < 1:
            raise ValueError(f"updater: threshold must be >= 1, got {threshold}")
        if gate and evaluator is None:
            raise ValueError("updater: gate=True needs an evaluator for the held-out loss")
        if holdout_every < 2:
            raise ValueError(f"updater: holdout_every must be >= 2, got {holdout_every}")
        if max_parallel < 1:
            raise ValueError(f"updater: max_parallel must be >= 1, got {max_parallel}")
        if on_failure not in ("raise", "record"):
            raise ValueError(f"updater: on_failure is 'raise' or 'record', got {on_failure!r}")
        self.buffer = buffer
        self.registry = registry
        self.trainer = trainer
        self.store = store
        self.threshold = threshold
        self.gate = gate
        self.cfg = cfg
        self.seed = seed
        self.evaluator = evaluator
        self.holdout_every = holdout_every
        self.replay = replay
        self.anchor = anchor
        self.models = tuple(models) if models is not None else tuple(buffer.models)
        unknown = sorted(set(self.models) - set(buffer.models))
        if unknown:
            raise ValueError(f"updater: models {unknown} have no buffer; known: {buffer.models}")
        self.on_failure = on_failure
        self._slots = threading.BoundedSemaphore(max_parallel)
        self._lock = threading.Lock()
        self._jobs: dict[str, _Job] = {}
        self._events: list[UpdateEvent] = []
        self._unsurfaced: list[tuple[UpdateEvent, BaseException]] = []
        self._updates_of: Counter[str] = Counter()
        self._closed = False
        self._held = False

    # --- the loop's side ------------------------------------------------------------------

    def submit(self, samples: Sequence[Sample]) -> list[int]:
        """Append a task's samples (acknowledged on disk), then ``on_task_end()``."""
        ids = self.buffer.append_many(list(samples))
        self.on_task_end()
        return ids

    def on_task_end(self) -> list[str]:
        """Start an update for every watched model whose pending count reached the threshold
        and that has none running; returns the models started. Raises ``UpdateFailedError``
        for a background failure not yet reported (``on_failure="raise"``)."""
        self._surface()
        if self._closed:
            raise UpdateError("updater: closed, no more updates are started")
        if self._held:
            return []
        started = []
        for model in self.models:
            with self._lock:
                if model in self._jobs:
                    continue
            if self.buffer.count_pending(model) < self.threshold:
                continue
            ids = tuple(s.id for s in self.buffer.pending(model))
            job = _Job(model, ids)
            job.thread = threading.Thread(
                target=self._run, args=(job,), name=f"update-{model}", daemon=True
            )
            with self._lock:
                self._jobs[model] = job
            job.thread.start()
            started.append(model)
        return started

    def hold(self) -> None:
        """Start no further update (samples are still appended; a running update finishes).
        Used for a run's last iteration, which evaluates the final models."""
        self._held = True

    @property
    def held(self) -> bool:
        return self._held

    @property
    def iteration(self) -> int:
        """Updates applied (promoted) so far: the paper's iteration number."""
        with self._lock:
            return sum(1 for e in self._events if e.status is UpdateStatus.PROMOTED)

    def events(self) -> tuple[UpdateEvent, ...]:
        with self._lock:
            return tuple(self._events)

    def running(self) -> tuple[str, ...]:
        with self._lock:
            return tuple(self._jobs)

    def wait_idle(self, timeout: float | None = None) -> bool:
        """Wait until no update runs (True) or ``timeout`` s passed (False); then surfaces
        background failures like ``on_task_end``."""
        deadline = None if timeout is None else time.monotonic() + timeout
        while True:
            with self._lock:
                threads = [j.thread for j in self._jobs.values() if j.thread is not None]
            if not threads:
                break
            for t in threads:
                left = None if deadline is None else max(0.0, deadline - time.monotonic())
                t.join(left)
            if deadline is not None and time.monotonic() >= deadline:
                with self._lock:
                    if self._jobs:
                        return False
                break
        self._surface()
        return True

    def close(self, timeout: float | None = None) -> bool:
        """Stop triggering updates and wait for running ones; True if all finished."""
        self._closed = True
        return self.wait_idle(timeout)

    def _surface(self) -> None:
        with self._lock:
            pending, self._unsurfaced = self._unsurfaced, []
        if pending and self.on_failure == "raise":
            event, exc = pending[0]
            raise UpdateFailedError(event) from exc

    # --- the background side --------------------------------------------------------------

    def _run(self, job: _Job) -> None:
        with self._slots:
            t0_wall, t0 = time.time(), time.monotonic()
            parent: str | None = None
            train_ids: tuple[int, ...] = job.ids
            holdout_ids: tuple[int, ...] = ()
            try:
                parent = self.registry.current_version(job.model)
                event = self._update(job, parent, t0_wall, t0)
            except BaseException as exc:  # recorded and re-raised in the loop's thread
                if self.gate:
                    train_ids = tuple(i for i in job.ids if i % self.holdout_every)
                    holdout_ids = tuple(i for i in job.ids if not i % self.holdout_every)
                event = UpdateEvent(
                    model=job.model,
                    status=UpdateStatus.FAILED,
                    reason=f"{type(exc).__name__}: {exc}",
                    started=t0_wall,
                    ended=time.time(),
                    duration_s=time.monotonic() - t0,
                    parent_version=parent,
                    version=None,
                    train_ids=train_ids,
                    holdout_ids=holdout_ids,
                    rule_mix={},
                    metrics={},
                    iteration=self.iteration,
                    failure=_failure(exc),
                )
                with self._lock:
                    self._unsurfaced.append((event, exc))
            with self._lock:
                if job.error is not None and event.status is not UpdateStatus.FAILED:
                    self._unsurfaced.append((event, job.error))
                self._events.append(event)
                if event.status is not UpdateStatus.FAILED:
                    self._updates_of[job.model] += 1
                del self._jobs[job.model]

    def _update(self, job: _Job, parent: str | None, t0_wall: float, t0: float) -> UpdateEvent:
        model = job.model
        if parent is None:
            raise UpdateError(f"update of {model}: no version of it is served (pretrain first)")
        by_id: dict[int, StoredSample] = {s.id: s for s in self.buffer.all(model)}
        missing = [i for i in job.ids if i not in by_id]
        if missing:
            raise UpdateError(f"update of {model}: snapshotted samples vanished: {missing[:5]}")
        snapshot = [by_id[i] for i in job.ids]
        if self.gate:
            train = [s for s in snapshot if s.id % self.holdout_every]
            # Validation: every held-out sample of the model, from this and earlier updates.
            held = [s for s in by_id.values() if not s.id % self.holdout_every]
        else:
            train, held = snapshot, []
        if not train:
            raise UpdateError(f"update of {model}: no training samples in the snapshot")
        seed = self._update_seed(model)
        replay = self.replay(model) if self.replay is not None else None
        candidate = self.trainer(
            self.registry, model, [s.sample for s in train], self.store, self.cfg, seed, replay
        )
        # The version the trainer actually started from (the served one may have changed).
        parent = getattr(candidate, "parent_version", parent)
        metrics: dict[str, float] = {"seed": float(seed)}
        metrics.update(_numeric(getattr(candidate, "metrics", {}) or {}))
        if self.gate:
            accepted, reason, gate_metrics = self._gate(model, candidate, held)
            metrics.update(gate_metrics)
        else:
            accepted, reason = True, "gate off (paper mode): promoted"
        if accepted and self.anchor is not None:
            verdict = self.anchor.check(model, candidate)
            metrics.update(_numeric(verdict.metrics))
            accepted = bool(verdict.accepted)
            reason = f"{reason}; {verdict.reason}"
        rule_mix = dict(sorted(Counter(s.sample.source_rule for s in train).items()))
        lineage = {
            "parent_version": parent,
            "train_sample_ids": [s.id for s in train],
            "holdout_sample_ids": [s.id for s in held],
            "rule_mix": rule_mix,
            "metrics": metrics,
            "gate": {
                "enabled": self.gate,
                "anchor": self.anchor is not None,
                "accepted": accepted,
                "reason": reason,
            },
        }
        version = self.registry.register(candidate, lineage)
        if accepted:
            self.registry.promote(model, version)
        status = UpdateStatus.PROMOTED if accepted else UpdateStatus.REJECTED
        ended = time.time()
        failure: UpdateFailure | None = None
        try:
            self.buffer.record_update(
                UpdateRecord(
                    version=version,
                    model=model,
                    parent_version=parent,
                    status=str(status),
                    reason=reason,
                    train_ids=tuple(s.id for s in train),
                    holdout_ids=tuple(s.id for s in held),
                    consumed_ids=job.ids,
                    rule_mix=rule_mix,
                    metrics=metrics,
                    started=t0_wall,
                    ended=ended,
                )
            )
        except Exception as exc:
            # The version is registered (its card holds the lineage) and, if accepted, served:
            # the event says so, so ``iteration`` matches what the loop runs on. The samples
            # stay pending (used again by the next update); the loop is told.
            failure = _failure(exc)
            reason += f"; lineage/consumption NOT recorded in the buffer: {failure.message}"
            job.error = exc  # surfaced by _run once the event exists
        with self._lock:
            iteration = sum(1 for e in self._events if e.status is UpdateStatus.PROMOTED)
        return UpdateEvent(
            model=model,
            status=status,
            reason=reason,
            started=t0_wall,
            ended=ended,
            duration_s=time.monotonic() - t0,
            parent_version=parent,
            version=version,
            train_ids=tuple(s.id for s in train),
            holdout_ids=tuple(s.id for s in held),
            rule_mix=rule_mix,
            metrics=metrics,
            iteration=iteration + int(accepted),
            failure=failure,
        )

    def _gate(
        self, model: str, candidate: Any, held: Sequence[StoredSample]
    ) -> tuple[bool, str, dict[str, float]]:
        if not held:
            return False, "gate: no held-out samples, cannot show the candidate is not worse", {}
        assert self.evaluator is not None
        samples = [s.sample for s in held]
        served = float(self.evaluator.served_loss(model, samples))
        cand = float(self.evaluator.candidate_loss(candidate, samples))
        metrics = {"holdout_loss_served": served, "holdout_loss_candidate": cand}
        if cand != cand or served != served:  # NaN: nothing can be concluded
            return False, f"gate: held-out loss is NaN (served {served}, cand {cand})", metrics
        if not math.isfinite(cand):  # inf <= inf would read as "not worse"
            return False, f"gate: candidate's held-out loss is {cand}, not a usable model", metrics
        if cand <= served:
            return True, f"gate: held-out loss {cand:.4g} <= served {served:.4g}", metrics
        return False, f"gate: held-out loss {cand:.4g} > served {served:.4g}: worse", metrics

    def _update_seed(self, model: str) -> int:
        with self._lock:
            k = self._updates_of[model]
        return (self.seed * 1_000_003 + zlib.crc32(model.encode()) * 101 + k) % 2**31


def perception_updater(
    buffer: SampleBuffer,
    registry: Any,
    store: Any,
    threshold: int = 75,
    gate: bool = False,
    cfg: FinetuneConfig | FinetunePolicy | None = None,
    seed: int = 0,
    **options: Any,
) -> ContinualUpdater:
    """The shipped wiring: ``perception.training.finetune`` as the trainer, ``FinetunePolicy``
    (per model kind; or ``cfg`` for every model) and, for the gate, ``HeldOutEvaluator`` on the
    same registry and sensor store. ``options`` go to ``ContinualUpdater`` (replay, models,
    ...)."""
    return ContinualUpdater(
        buffer,
        registry,
        finetune,
        store,
        threshold,
        gate,
        cfg=cfg if cfg is not None else FinetunePolicy(),
        seed=seed,
        evaluator=HeldOutEvaluator(registry, store) if gate else None,
        **options,
    )


def _failure(exc: BaseException) -> UpdateFailure:
    return UpdateFailure(type(exc).__name__, str(exc), "".join(traceback.format_exception(exc)))


def _numeric(d: Mapping[str, Any]) -> dict[str, float]:
    out = {}
    for k, v in d.items():
        if isinstance(v, int | float) and not isinstance(v, bool):
            out[str(k)] = float(v)
    return out
