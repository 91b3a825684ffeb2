"""Durable per-model sample buffers: the backward flow's corrected samples, in SQLite.

One database file holds the buffers of all perception models (one logical buffer per ``model``
value). Durability: the database runs in WAL mode with ``synchronous=FULL``, so ``append``
returns only after its transaction is committed and the WAL fsynced — an acknowledged sample
survives the process being killed (and, as far as the disk honours fsync, power loss).

Schema (table ``samples``, one row per sample; ``meta`` holds ``schema_version`` and the
model → label kind map the file was created with):

=====================  =======  ===========================================================
column                 type     meaning
=====================  =======  ===========================================================
id                     INTEGER  primary key, strictly increasing in append order
model                  TEXT     the perception model the sample trains (buffer name)
input_ref              TEXT     the stored sensor sample (``perception`` SensorStore ref)
label                  TEXT     JSON array of floats: [x, y, z, θ] (world frame) or [0|1]
source_rule            TEXT     the rule that produced it, e.g. ``paper.cross_modal``
task_id                TEXT     the task it came from
model_version          TEXT     version of the model whose output it corrects (NULL = unknown)
meta                   TEXT     JSON object: rule details (step index, confidences ...)
created                REAL     Unix time (s) of the append
consumed_by_version    TEXT     NULL while pending; the model version whose update used it
=====================  =======  ===========================================================

Table ``updates`` keeps the lineage of every model version an update produced (see
``UpdateRecord``); it is written in the same transaction that marks the samples consumed, so
"consumed" always names a version whose lineage is on disk.

Thread safety: one connection guarded by a lock (operations are short; the trainer never holds
it), so the task loop can append while the updater thread reads.
"""

from __future__ import annotations

import json
import math
import sqlite3
import threading
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

from nesytamp.errors import NesytampError, UnknownNameError
from nesytamp.learning.samples import LabelKind, Sample, check_label

SCHEMA_VERSION = 2  # 2: updates keyed by (model, version)
PROMOTED = "promoted"  # ``UpdateRecord.status`` of a version the update made the served one
T = TypeVar("T")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS samples (
    id INTEGER PRIMARY KEY AUTOINCREMENT,
    model TEXT NOT NULL,
    input_ref TEXT NOT NULL,
    label TEXT NOT NULL,
    source_rule TEXT NOT NULL,
    task_id TEXT NOT NULL,
    model_version TEXT,
    meta TEXT NOT NULL,
    created REAL NOT NULL,
    consumed_by_version TEXT
);
CREATE INDEX IF NOT EXISTS samples_by_model ON samples (model, consumed_by_version, id);
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS updates (
    version TEXT NOT NULL,
    model TEXT NOT NULL,
    parent_version TEXT,
    status TEXT NOT NULL,
    reason TEXT NOT NULL,
    train_ids TEXT NOT NULL,
    holdout_ids TEXT NOT NULL,
    consumed_ids TEXT NOT NULL,
    rule_mix TEXT NOT NULL,
    metrics TEXT NOT NULL,
    started REAL NOT NULL,
    ended REAL NOT NULL,
    PRIMARY KEY (model, version)
);
"""


class SampleBufferError(NesytampError):
    """Base of the sample buffer's errors."""


class UnknownModelError(SampleBufferError, UnknownNameError):
    """A sample or query names a model the buffer was not created for."""


class InvalidSampleError(SampleBufferError, ValueError):
    """A sample's label does not fit its model (non-finite, wrong length, not 0/1)."""


class ConsumeError(SampleBufferError, ValueError):
    """``mark_consumed`` named ids that do not exist or were already consumed."""


class BufferSchemaError(SampleBufferError):
    """The database file was created with another schema version or another model set."""


@dataclass(frozen=True)
class UpdateRecord:
    """Lineage of one model version produced by an update: the version it was fine-tuned from,
    the buffer ids it trained on / was validated on / consumed, the rule mix of its training
    samples, its metrics, whether it was promoted and why, and when (Unix seconds)."""

    version: str
    model: str
    parent_version: str | None
    status: str
    reason: str
    train_ids: tuple[int, ...]
    holdout_ids: tuple[int, ...]
    consumed_ids: tuple[int, ...]
    rule_mix: Mapping[str, int]
    metrics: Mapping[str, float]
    started: float
    ended: float


@dataclass(frozen=True)
class StoredSample:
    """A sample as stored: its buffer id, when it was appended, and which update used it."""

    id: int
    sample: Sample
    created: float
    consumed_by_version: str | None

    @property
    def pending(self) -> bool:
        return self.consumed_by_version is None


class SampleBuffer:
    """Durable buffers of corrected samples, one per perception model.

    ``models`` maps every model name the buffer accepts to its label kind (see
    ``nesytamp.learning.samples.model_kinds``); reopening a file with a different map is a
    ``BufferSchemaError``, because old rows would then be unchecked.
    """

    def __init__(self, path: str | Path, models: Mapping[str, LabelKind]) -> None:
        if not models:
            raise ValueError("sample buffer: no models given")
        self.path = Path(path)
        self.models: dict[str, LabelKind] = {m: LabelKind(k) for m, k in sorted(models.items())}
        self._lock = threading.Lock()
        self.path.parent.mkdir(parents=True, exist_ok=True)
        # isolation_level=None: we issue BEGIN/COMMIT ourselves so a commit is explicit.
        self._db = sqlite3.connect(
            self.path, isolation_level=None, check_same_thread=False, timeout=30.0
        )
        try:
            self._setup()
        except BaseException:
            self._db.close()
            raise

    def _setup(self) -> None:
        mode = self._db.execute("PRAGMA journal_mode=WAL").fetchone()[0]
        if mode.lower() != "wal":
            raise BufferSchemaError(f"{self.path}: could not switch to WAL (journal_mode={mode})")
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.execute("PRAGMA foreign_keys=ON")
        self._db.executescript(_SCHEMA)
        want = {"schema_version": str(SCHEMA_VERSION), "models": json.dumps(self.models)}
        have = dict(self._db.execute("SELECT key, value FROM meta").fetchall())
        if not have:
            self._db.execute("BEGIN IMMEDIATE")
            self._db.executemany("INSERT INTO meta VALUES (?, ?)", list(want.items()))
            self._db.execute("COMMIT")
        elif have != want:
            raise BufferSchemaError(
                f"{self.path}: created with {have}, opened with {want}: refusing to mix"
            )

    # --- writing --------------------------------------------------------------------------

    def append(self, sample: Sample) -> int:
        """Store ``sample``; returns its id once the commit is on disk (acknowledged)."""
        return self.append_many([sample])[0]

    def append_many(self, samples: Sequence[Sample]) -> list[int]:
        """Store ``samples`` in one transaction (all or nothing); their ids once on disk."""
        rows = [self._row(s) for s in samples]  # validate every sample before writing any
        if not rows:
            return []
        now = time.time()
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                ids = [
                    self._db.execute(
                        "INSERT INTO samples (model, input_ref, label, source_rule, task_id, "
                        "model_version, meta, created) VALUES (?, ?, ?, ?, ?, ?, ?, ?)",
                        (*row, now),
                    ).lastrowid
                    for row in rows
                ]
                self._db.execute("COMMIT")
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
        return [int(i) for i in ids if i is not None]

    def _row(self, s: Sample) -> tuple[object, ...]:
        if not isinstance(s, Sample):
            raise InvalidSampleError(f"expected a Sample, got {type(s).__name__}")
        kind = self.models.get(s.model)
        if kind is None:
            raise UnknownModelError("model", s.model, sorted(self.models), "in this sample buffer")
        # Sample validates its label at construction; check again since the row must be right
        # for the model's kind, and frozen dataclasses can be bypassed.
        problem = check_label(kind, tuple(s.label))
        if problem is not None:
            raise InvalidSampleError(f"sample for {s.model!r} from task {s.task_id!r}: {problem}")
        if not s.input_ref or not s.source_rule or not s.task_id:
            raise InvalidSampleError(f"sample for {s.model!r}: empty input_ref/rule/task_id: {s}")
        try:
            meta = json.dumps(s.meta, allow_nan=False, sort_keys=True)
        except (TypeError, ValueError) as e:
            raise InvalidSampleError(f"sample for {s.model!r}: meta is not plain JSON: {e}") from e
        label = json.dumps(list(s.label), allow_nan=False)
        return (s.model, s.input_ref, label, s.source_rule, s.task_id, s.model_version, meta)

    def mark_consumed(self, ids: Iterable[int], version: str) -> None:
        """Record that the update producing ``version`` used the samples ``ids``.

        All or nothing: an id that does not exist or is already consumed is a ``ConsumeError``
        and nothing changes.
        """
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                self._consume(ids, version)
                self._db.execute("COMMIT")
            except BaseException:
                self._db.execute("ROLLBACK")
                raise

    def record_update(self, rec: UpdateRecord) -> None:
        """Write ``rec``'s lineage and mark its ``consumed_ids`` consumed by ``rec.version``,
        in one transaction (a duplicate version or a bad id changes nothing)."""
        self._check_model(rec.model)
        row = (
            rec.version,
            rec.model,
            rec.parent_version,
            rec.status,
            rec.reason,
            json.dumps(list(rec.train_ids)),
            json.dumps(list(rec.holdout_ids)),
            json.dumps(list(rec.consumed_ids)),
            json.dumps(dict(rec.rule_mix), sort_keys=True),
            json.dumps(dict(rec.metrics), sort_keys=True),  # NaN allowed: a metric may be NaN
            float(rec.started),
            float(rec.ended),
        )
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                self._consume(rec.consumed_ids, rec.version)
                try:
                    self._db.execute(f"INSERT INTO updates VALUES ({','.join('?' * 12)})", row)
                except sqlite3.IntegrityError as e:
                    raise ConsumeError(
                        f"update {rec.model} {rec.version!r} already recorded: {e}"
                    ) from e
                self._db.execute("COMMIT")
            except BaseException:
                self._db.execute("ROLLBACK")
                raise

    def updates(self, model: str | None = None) -> list[UpdateRecord]:
        """Lineage of every recorded update (of ``model``, or all), in the order written."""
        q = "SELECT * FROM updates"
        args: tuple[str, ...] = ()
        if model is not None:
            self._check_model(model)
            q, args = q + " WHERE model = ?", (model,)
        with self._lock:
            rows = self._db.execute(q + " ORDER BY rowid", args).fetchall()
        return [
            UpdateRecord(
                version=r[0],
                model=r[1],
                parent_version=r[2],
                status=r[3],
                reason=r[4],
                train_ids=tuple(json.loads(r[5])),
                holdout_ids=tuple(json.loads(r[6])),
                consumed_ids=tuple(json.loads(r[7])),
                rule_mix=json.loads(r[8]),
                metrics=json.loads(r[9]),
                started=r[10],
                ended=r[11],
            )
            for r in rows
        ]

    def _consume(self, ids: Iterable[int], version: str) -> None:
        """Inside a transaction: mark ``ids`` consumed or raise ``ConsumeError``."""
        ids = sorted({int(i) for i in ids})
        if not version:
            raise ConsumeError("mark_consumed: empty version")
        changed = 0
        for chunk in _chunks(ids, 500):
            marks = ",".join("?" * len(chunk))  # only placeholders are formatted in
            cur = self._db.execute(
                "UPDATE samples SET consumed_by_version = ? "
                f"WHERE id IN ({marks}) AND consumed_by_version IS NULL",
                (version, *chunk),
            )
            changed += cur.rowcount
        if changed != len(ids):
            raise ConsumeError(
                f"mark_consumed({version!r}): {len(ids) - changed} of {len(ids)} ids "
                "do not exist or were already consumed"
            )

    # --- reading --------------------------------------------------------------------------

    def pending(self, model: str) -> list[StoredSample]:
        """The model's samples not yet used by an update, oldest first."""
        return self._select(model, "AND consumed_by_version IS NULL")

    def all(self, model: str) -> list[StoredSample]:
        """Every sample of the model ever appended, oldest first."""
        return self._select(model, "")

    def input_refs(self) -> set[str]:
        """The sensor-store ref of every sample ever appended (any model): what the buffer
        refers to, so a retention policy keeps it."""
        with self._lock:
            return {r for (r,) in self._db.execute("SELECT DISTINCT input_ref FROM samples")}

    def training_refs(self, ancestors: int, holdout_every: int | None = None) -> set[str]:
        """The sensor-store refs the continual updates may still read (any model): every
        pending sample's; every held-out sample's (buffer id a multiple of ``holdout_every``,
        when the gate is on: it validates on all of them); and the samples consumed by the
        served version, by its ``ancestors`` nearest ancestors, and by every update recorded
        after it (rejected ones, whose samples replay has not yet been offered).

        The served version is the version of the model's last promoted update in this buffer
        (the updater is the only one that promotes during a run); with none promoted, every
        consumed sample is kept. Samples consumed by older ancestors are the only ones left
        out: nothing reads them again (replay holds its own picks, ``input_refs``)."""
        if isinstance(ancestors, bool) or not isinstance(ancestors, int) or ancestors < 0:
            raise ValueError(f"training_refs: ancestors must be an int >= 0, got {ancestors!r}")
        with self._lock:
            refs = {
                r
                for (r,) in self._db.execute(
                    "SELECT DISTINCT input_ref FROM samples WHERE consumed_by_version IS NULL"
                )
            }
            if holdout_every is not None:
                refs.update(
                    r
                    for (r,) in self._db.execute(
                        "SELECT DISTINCT input_ref FROM samples WHERE id % ? = 0", (holdout_every,)
                    )
                )
            for model in self.models:
                ups = self._db.execute(
                    "SELECT version, parent_version, status FROM updates WHERE model = ? "
                    "ORDER BY rowid",
                    (model,),
                ).fetchall()
                keep = _kept_versions(ups, ancestors)
                if keep is None:
                    q = "SELECT DISTINCT input_ref FROM samples WHERE model = ?"
                    refs.update(r for (r,) in self._db.execute(q, (model,)))
                    continue
                for chunk in _chunks(sorted(keep), 500):
                    marks = ",".join("?" * len(chunk))  # only placeholders are formatted in
                    q = (
                        "SELECT DISTINCT input_ref FROM samples WHERE model = ? AND "
                        f"consumed_by_version IN ({marks})"
                    )
                    refs.update(r for (r,) in self._db.execute(q, (model, *chunk)))
        return refs

    def count_pending(self, model: str) -> int:
        self._check_model(model)
        with self._lock:
            row = self._db.execute(
                "SELECT COUNT(*) FROM samples WHERE model = ? AND consumed_by_version IS NULL",
                (model,),
            ).fetchone()
        return int(row[0])

    def count(self, model: str | None = None) -> int:
        """Samples of ``model`` (or of all models) ever appended."""
        with self._lock:
            if model is None:
                return int(self._db.execute("SELECT COUNT(*) FROM samples").fetchone()[0])
            self._check_model(model)
            q = "SELECT COUNT(*) FROM samples WHERE model = ?"
            return int(self._db.execute(q, (model,)).fetchone()[0])

    def ids(self) -> set[int]:
        """Every stored id (for durability checks)."""
        with self._lock:
            return {int(r[0]) for r in self._db.execute("SELECT id FROM samples")}

    def durability(self) -> dict[str, str]:
        """The connection's journal mode and sync level (``wal`` / ``2`` = FULL)."""
        with self._lock:
            mode = self._db.execute("PRAGMA journal_mode").fetchone()[0]
            sync = self._db.execute("PRAGMA synchronous").fetchone()[0]
        return {"journal_mode": str(mode), "synchronous": str(sync)}

    def integrity_check(self) -> str:
        """SQLite's ``PRAGMA integrity_check``: ``"ok"`` or the problems it found."""
        with self._lock:
            rows = self._db.execute("PRAGMA integrity_check").fetchall()
        return "\n".join(str(r[0]) for r in rows)

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def __enter__(self) -> SampleBuffer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _check_model(self, model: str) -> None:
        if model not in self.models:
            raise UnknownModelError("model", model, sorted(self.models), "in this sample buffer")

    def _select(self, model: str, where: str) -> list[StoredSample]:
        self._check_model(model)
        with self._lock:
            rows = self._db.execute(
                "SELECT id, model, input_ref, label, source_rule, task_id, model_version, meta, "
                f"created, consumed_by_version FROM samples WHERE model = ? {where} ORDER BY id",
                (model,),
            ).fetchall()
        return [_stored(r) for r in rows]


def _stored(r: tuple[object, ...]) -> StoredSample:
    id_, model, ref, label, rule, task, version, meta, created, consumed = r
    values = json.loads(str(label))
    if not all(isinstance(v, (int, float)) and math.isfinite(v) for v in values):
        raise InvalidSampleError(f"stored sample {id_}: corrupt label {label!r}")
    sample = Sample(
        model=str(model),
        input_ref=str(ref),
        label=tuple(values),
        source_rule=str(rule),
        task_id=str(task),
        model_version=None if version is None else str(version),
        meta=json.loads(str(meta)),
    )
    consumed_by = None if consumed is None else str(consumed)
    return StoredSample(int(str(id_)), sample, float(str(created)), consumed_by)


def _kept_versions(
    updates: Sequence[tuple[str, str | None, str]], ancestors: int
) -> set[str] | None:
    """Of one model's updates ``(version, parent_version, status)`` in the order recorded: the
    versions whose consumed samples stay (``training_refs``); None when none was promoted."""
    served = next((k for k in range(len(updates) - 1, -1, -1) if updates[k][2] == PROMOTED), None)
    if served is None:
        return None
    parent = {v: p for v, p, _ in updates}
    keep = {v for v, _, _ in updates[served + 1 :]}
    v: str | None = updates[served][0]
    for _ in range(ancestors + 1):
        if v is None:
            break
        keep.add(v)
        v = parent.get(v)
    return keep


def _chunks(items: list[T], n: int) -> Iterable[list[T]]:
    for i in range(0, len(items), n):
        yield items[i : i + n]
