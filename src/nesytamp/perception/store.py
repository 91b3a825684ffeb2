"""``SensorStore``: the durable store of every sensor input perception has read.

The backward learning flow relabels inputs long after they were sensed; a ``Sample`` therefore
carries only a reference (``input_ref``) into this store. One SQLite file in WAL mode with
``synchronous=FULL``: ``put`` returns only after its transaction committed, so an acknowledged
sample survives a crash of the process.

Format (documented because other tools may read it):

- table ``samples(ref TEXT PRIMARY KEY, kind TEXT, meta TEXT, created REAL)``: ``meta`` is a
  JSON object (for an ``rgbd`` capture: ``tcp`` [x, y, z, yaw] and ``camera_pose`` at capture,
  ``intrinsics``, ``stamp_s``, plus whatever the caller adds, e.g. ``task_id``; for a frame
  the store cut, ``stored_window``: ``execution.records.STORED_WINDOW``);
- table ``arrays(ref TEXT, name TEXT, data BLOB, PRIMARY KEY(ref, name))``: each array
  compressed (``perception.array_codec``: WebP for RGB images, byte-shuffled zlib for the rest),
  read back bit for bit, except where the store was opened to write less (below); a store
  written before that encoding holds ``.npy`` bytes (``np.save(..., allow_pickle=False)``) and
  reads as before; object arrays are refused, nothing is ever unpickled;
- table ``dropped(ref TEXT PRIMARY KEY, policy TEXT, task INTEGER)``: the records a retention
  policy deleted (``drop_task_records``), so that asking for one names the policy that dropped
  it (``RecordDroppedError``) instead of saying it never existed. A store written before this
  table existed gains it, empty, when opened.

A ref is ``"<kind>:<sha256 of kind, arrays and meta, 24 hex>"``: content-addressed, so the
same input gives the same ref in a re-run with the same seed, and storing it twice is a no-op.
It hashes the arrays and meta as they were given (sensed), not as stored: a cut frame, a
float32 trace or a quantized depth keeps the ref its input had, whatever the store's encoding.
(A record read back from a cut store and stored again is hashed as it now is: copies keep
their refs when they come from a store that keeps records as sensed, as the pretraining data
does.)

What a store may write instead of the input as sensed (its constructor's options):

- ``window`` (a run's default, ``RunConfig.compact_store``): of an ``rgbd`` frame, only the
  square the vision models read (``features.vision_window``: 64 x 64 of the 128 x 128 wrist
  frame), lossless, the meta saying where it was cut; every vision feature of the stored
  record is the one of the sensed frame bit for bit (``features.rgbd_features`` reads the
  window), so nothing that learns from it changes. What is lost is the frame outside the
  window, which no model reads: a model that would read more needs whole frames
  (``compact_store=False``). 15.3 kB per frame instead of 59.6 kB (docs/benchmarks.md).
- ``float32_arrays`` (the same default: ``execution.records.FT_ARRAYS``, the F/T traces of Insert,
  Unscrew and the probe): float64 arrays of these names rounded to float32, a relative error
  of at most 6e-8 (3 µN at 50 N), far below any F/T sensor's resolution; half the bytes. Every
  model decides on the stored record what it decided on the sensed one
  (``tests/perception/test_compact_store.py``, on real loop records). The TCP logs stay
  float64: the backward flow labels vision_pose from the Unscrew's TCP log, and a label moved
  by float32's 0.03 µm would be a different run from one stored as sensed (in the behaviour
  fingerprint it is: one promoted update of 16 tasks flips); with the F/T traces alone
  rounded, the fingerprint is that of a store kept as sensed.
- ``depth_quantum_m`` (e.g. ``DEPTH_QUANTUM_M`` = 0.01 mm; off by default): depth in that
  step. The camera's noise (σ 0.05-0.2 mm) fills the float's low bits, so lossless depth is the
  largest part of a frame (38 kB of a whole frame, 16.5 kB at 0.01 mm); 0.01 mm is far below
  that noise and moves a vision feature by at most 5e-4 (the relief channel's unit is 1 cm),
  and every vision model decides on a stored frame what it decided on the sensed one
  (``tests/perception/test_depth_quantum.py``). But the backward flow's rules and the updates
  read the stored frames, so a run that quantizes is not the same run as one that does not (in
  the behaviour fingerprint, one improved-mode target_aim label of 16 tasks differs).

A model card's ``training_data_hash`` hashes the features of the records as decoded from the
store (what the model trained on): a cut frame gives the sensed frame's features, so only a
force model's hash tells a compact store from one as sensed, and a re-run with the same seed
hashes the same. The pretraining data is always stored as sensed, so that its features hash to
the shipped models' cards.
"""

from __future__ import annotations

import hashlib
import io
import json
import sqlite3
import threading
import time
from collections.abc import Callable, Collection, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np

from nesytamp.errors import NesytampError
from nesytamp.execution.records import STORED_WINDOW
from nesytamp.perception import array_codec

_SCHEMA = """
CREATE TABLE IF NOT EXISTS samples (
    ref TEXT PRIMARY KEY, kind TEXT NOT NULL, meta TEXT NOT NULL, created REAL NOT NULL);
CREATE TABLE IF NOT EXISTS arrays (
    ref TEXT NOT NULL, name TEXT NOT NULL, data BLOB NOT NULL, PRIMARY KEY (ref, name));
CREATE INDEX IF NOT EXISTS samples_kind ON samples(kind);
CREATE TABLE IF NOT EXISTS dropped (
    ref TEXT PRIMARY KEY, policy TEXT NOT NULL, task INTEGER NOT NULL);
"""

# A record the task loop sensed carries its task's id, ``task<index, 5 digits>``, in its meta
# (``perception.neural``); only those are ever dropped (``drop_task_records``).
_TASK_INDEX_SQL = (
    "CASE WHEN json_extract(meta, '$.task_id') GLOB 'task[0-9]*' "
    "THEN CAST(substr(json_extract(meta, '$.task_id'), 5) AS INTEGER) END"
)


DEPTH_QUANTUM_M = 1e-5  # 0.01 mm: the depth step the decision test checks (module docstring)


class StoreError(NesytampError, ValueError):
    """An input the store refuses (object arrays, non-JSON meta) or a corrupt stored entry."""


class RecordDroppedError(StoreError, KeyError):
    """A record a retention policy deleted; the message names the policy and the task."""

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])


@dataclass(frozen=True)
class StoredSample:
    """One stored sensor input: its ``kind`` (e.g. ``"rgbd"``), named arrays (read-only) and
    JSON metadata."""

    ref: str
    kind: str
    arrays: Mapping[str, np.ndarray]
    meta: Mapping[str, Any]


def _npy_bytes(name: str, arr: np.ndarray) -> bytes:
    arr = np.asarray(arr)
    if arr.dtype.hasobject:
        raise StoreError(f"array {name!r}: object arrays cannot be stored (no pickle)")
    buf = io.BytesIO()
    np.save(buf, arr, allow_pickle=False)
    return buf.getvalue()


def _from_blob(ref: str, name: str, data: bytes) -> np.ndarray:
    try:
        arr = array_codec.decode(data)
    except ValueError as exc:  # ArrayCodecError, or np.load's for a damaged .npy blob
        raise StoreError(f"{ref}: array {name!r} cannot be read: {exc}") from None
    arr.setflags(write=False)
    return arr


# A window function: frame height, width (px) -> (top, left, side) of the square kept.
Window = Callable[[int, int], tuple[int, int, int]]


def _windowed(
    arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any], window: Window
) -> tuple[Mapping[str, np.ndarray], Mapping[str, Any]]:
    """An ``rgbd`` input's ``rgb`` and ``depth`` cut to ``window``, its meta saying where
    (``STORED_WINDOW``); an input already cut, or without both images, as it is."""
    if STORED_WINDOW in meta or "rgb" not in arrays or "depth" not in arrays:
        return arrays, meta
    depth = np.asarray(arrays["depth"])
    if depth.ndim != 2 or np.asarray(arrays["rgb"]).shape[:2] != depth.shape:
        return arrays, meta  # not a frame: the featurisers name what is wrong with it
    h, w = depth.shape
    top, left, side = window(h, w)
    if not (top >= 0 and left >= 0 and side >= 1 and top + side <= h and left + side <= w):
        raise StoreError(f"rgbd window ({top}, {left}, {side}) is not inside a {h} x {w} frame")
    cut = {
        n: np.ascontiguousarray(np.asarray(a)[top : top + side, left : left + side])
        if n in ("rgb", "depth")
        else a
        for n, a in arrays.items()
    }
    return cut, {**meta, STORED_WINDOW: [top, left, h, w]}


def _encode(
    kind: str,
    arrays: Mapping[str, np.ndarray],
    meta: Mapping[str, Any],
    depth_quantum_m: float | None = None,
    window: Window | None = None,
    float32_arrays: Collection[str] = (),
) -> tuple[str, str, str, dict[str, bytes]]:
    """(ref, kind, meta JSON, array blobs) of one input; StoreError if it cannot be stored.
    ``depth_quantum_m``: the step the ``depth`` of an ``rgbd`` input is stored in; ``window``:
    the part of an ``rgbd`` frame kept; ``float32_arrays``: names of float64 arrays
    rounded to float32."""
    if not kind or ":" in kind:
        raise StoreError(f"kind must be a non-empty name without ':', got {kind!r}")
    try:
        meta_text = json.dumps(dict(meta), sort_keys=True, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise StoreError(f"{kind}: meta is not plain finite JSON: {exc}") from None
    # The ref hashes the arrays' .npy bytes and the meta as given (what a record's content is,
    # whatever the store's encoding), so the same input keeps its ref; the blobs are the
    # encoded arrays, and the stored meta says where a cut frame was cut from.
    h = hashlib.sha256(kind.encode())
    for name, arr in sorted(arrays.items()):
        h.update(b"\0" + str(name).encode() + b"\0" + _npy_bytes(name, arr))
    h.update(b"\0meta\0" + meta_text.encode())
    if window is not None and kind == "rgbd":
        arrays, cut_meta = _windowed(arrays, meta, window)
        if cut_meta is not meta:
            meta_text = json.dumps(dict(cut_meta), sort_keys=True, allow_nan=False)
    blobs = {}
    for name, arr in sorted(arrays.items()):
        quantum = depth_quantum_m if (kind, name) == ("rgbd", "depth") else None
        blobs[str(name)] = array_codec.encode(np.asarray(arr), quantum, name in float32_arrays)
    return f"{kind}:{h.hexdigest()[:24]}", kind, meta_text, blobs


class SensorStore:
    """A durable, thread-safe store of sensor inputs keyed by content-addressed refs.

    Safe to share between the task loop and a background updater thread (one connection
    behind a lock); another process may open the same file (WAL allows concurrent readers).
    What this instance writes (any store reads every encoding; module docstring):
    ``depth_quantum_m``: ``rgbd`` depth in this step (metres), None: lossless; ``window``:
    keep of each ``rgbd`` frame only this square (e.g. ``features.vision_window``, the pixels
    the vision models read), None: the whole frame; ``float32_arrays``: the names of float64 arrays
    rounded to float32 (e.g. ``execution.records.FT_ARRAYS``), empty: none.
    """

    def __init__(
        self,
        path: Path | str,
        depth_quantum_m: float | None = None,
        *,
        window: Window | None = None,
        float32_arrays: Collection[str] = (),
    ) -> None:
        if depth_quantum_m is not None and not (0 < depth_quantum_m < 1e-3):
            raise StoreError(f"depth_quantum_m must be in (0, 1 mm), got {depth_quantum_m}")
        self.depth_quantum_m = depth_quantum_m
        if isinstance(float32_arrays, str):
            raise StoreError(f"float32_arrays takes array names, got {float32_arrays!r}")
        self.window, self.float32_arrays = window, frozenset(float32_arrays)
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Lock()
        self._db = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
        self._db.execute("PRAGMA journal_mode=WAL")
        self._db.execute("PRAGMA synchronous=FULL")
        self._db.execute("PRAGMA busy_timeout=10000")
        self._db.executescript(_SCHEMA)

    # --------------------------------------------------------------------------- writing

    def put(self, kind: str, arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any]) -> str:
        """Store one input and return its ref, after the transaction has committed."""
        return self.put_many([(kind, arrays, meta)])[0]

    def put_many(
        self, items: Sequence[tuple[str, Mapping[str, np.ndarray], Mapping[str, Any]]]
    ) -> list[str]:
        """Store several inputs in one transaction (one fsync: bulk data generation); returns
        their refs once it has committed. All or nothing."""
        rows = [
            _encode(k, arrays, meta, self.depth_quantum_m, self.window, self.float32_arrays)
            for k, arrays, meta in items
        ]
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                for ref, kind, meta_text, blobs in rows:
                    cur = self._db.execute(
                        "INSERT OR IGNORE INTO samples(ref, kind, meta, created) "
                        "VALUES (?, ?, ?, ?)",
                        (ref, kind, meta_text, time.time()),
                    )
                    if cur.rowcount:
                        self._db.executemany(
                            "INSERT INTO arrays(ref, name, data) VALUES (?, ?, ?)",
                            [(ref, n, sqlite3.Binary(b)) for n, b in blobs.items()],
                        )
                        # The same content sensed again after its record was dropped.
                        self._db.execute("DELETE FROM dropped WHERE ref = ?", (ref,))
                self._db.execute("COMMIT")
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
        return [r[0] for r in rows]

    def put_record(self, record: Any, **extra_meta: Any) -> str:
        """Store a sensor record (anything with ``KIND`` and ``to_arrays()``, see
        ``nesytamp.execution.records``), adding ``extra_meta`` (e.g. ``task_id``) to its meta."""
        arrays, meta = record.to_arrays()
        clash = sorted(set(meta) & set(extra_meta))
        if clash:
            raise StoreError(f"{record.KIND}: extra meta {clash} would overwrite record fields")
        return self.put(record.KIND, arrays, {**meta, **extra_meta})

    # --------------------------------------------------------------------------- reading

    def get(self, ref: str) -> StoredSample:
        """The stored input ``ref``; KeyError naming it (and this store) when absent."""
        with self._lock:
            row = self._db.execute(
                "SELECT kind, meta FROM samples WHERE ref = ?", (ref,)
            ).fetchone()
            rows = self._db.execute(
                "SELECT name, data FROM arrays WHERE ref = ?", (ref,)
            ).fetchall()
            gone = None
            if row is None:
                gone = self._db.execute(
                    "SELECT policy, task FROM dropped WHERE ref = ?", (ref,)
                ).fetchone()
        if row is None:
            if gone is not None:
                raise RecordDroppedError(
                    f"sensor sample {ref!r} (task {gone[1]}) was dropped from {self.path} "
                    f"by the retention policy: {gone[0]}"
                )
            raise KeyError(f"sensor sample {ref!r} is not in the store {self.path}")
        arrays = {name: _from_blob(ref, name, bytes(data)) for name, data in rows}
        meta = json.loads(row[1])
        return StoredSample(ref, row[0], MappingProxyType(arrays), MappingProxyType(meta))

    def __contains__(self, ref: object) -> bool:
        with self._lock:
            return (
                self._db.execute("SELECT 1 FROM samples WHERE ref = ?", (ref,)).fetchone()
                is not None
            )

    def refs(self, kind: str | None = None) -> list[str]:
        """All refs (of one kind, if given), in insertion order."""
        sql = "SELECT ref FROM samples"
        args: tuple[str, ...] = ()
        if kind is not None:
            sql, args = sql + " WHERE kind = ?", (kind,)
        with self._lock:
            return [r for (r,) in self._db.execute(sql + " ORDER BY rowid", args)]

    def __len__(self) -> int:
        with self._lock:
            return int(self._db.execute("SELECT COUNT(*) FROM samples").fetchone()[0])

    def dropped(self) -> int:
        """How many records a retention policy has dropped from this store."""
        with self._lock:
            return int(self._db.execute("SELECT COUNT(*) FROM dropped").fetchone()[0])

    # --------------------------------------------------------------------------- retention

    def drop_task_records(self, before_task: int, keep: Iterable[str], policy: str) -> int:
        """Delete every record the task loop sensed in a task with index < ``before_task``
        whose ref is not in ``keep``, in one transaction (all or nothing: a crash leaves the
        store as it was before the call, or with all of them gone), each remembered as
        dropped by ``policy`` (a description naming it). Records without a loop task id
        (pretraining inputs copied in for replay or the anchor) are never dropped. Returns
        how many were dropped."""
        with self._lock:
            self._db.execute("BEGIN IMMEDIATE")
            try:
                self._db.execute("CREATE TEMP TABLE IF NOT EXISTS keep_refs(ref TEXT PRIMARY KEY)")
                self._db.execute("DELETE FROM keep_refs")
                self._db.executemany(
                    "INSERT OR IGNORE INTO keep_refs(ref) VALUES (?)", ((r,) for r in keep)
                )
                doomed = self._db.execute(
                    f"SELECT ref, {_TASK_INDEX_SQL} AS task FROM samples "
                    "WHERE task IS NOT NULL AND task < ? "
                    "AND ref NOT IN (SELECT ref FROM keep_refs)",
                    (int(before_task),),
                ).fetchall()
                self._db.executemany(
                    "INSERT OR REPLACE INTO dropped(ref, policy, task) VALUES (?, ?, ?)",
                    [(ref, policy, task) for ref, task in doomed],
                )
                self._db.executemany("DELETE FROM arrays WHERE ref = ?", [(r,) for r, _ in doomed])
                self._db.executemany("DELETE FROM samples WHERE ref = ?", [(r,) for r, _ in doomed])
                self._db.execute("DELETE FROM keep_refs")
                self._db.execute("COMMIT")
            except BaseException:
                self._db.execute("ROLLBACK")
                raise
        return len(doomed)

    def __iter__(self) -> Iterator[str]:
        return iter(self.refs())

    # --------------------------------------------------------------------------- lifetime

    def close(self) -> None:
        with self._lock:
            self._db.close()

    def __enter__(self) -> SensorStore:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
