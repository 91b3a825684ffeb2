"""The sensor store over a run with the retention policy on: the database file's size, the
records it holds and the records dropped, every 10 tasks.

One closed-loop run, seed 0, scenario ``all``, paper mode, threshold 75, updates waited for,
120 tasks, ``retention_tasks=20`` (a sweep every 2 tasks): short enough for ``make bench``, long
enough to pass the knock at task 50, whose replans store the most records per task. The file
stops growing once the sweeps free as many pages as the new tasks fill (SQLite reuses freed
pages; it never shrinks the file). Each task's own records are also weighed as the task ends
(before any sweep can reach them): the encoded bytes per task by record kind, the telemetry
record included. The run uses the default store (``RunConfig.compact_store``: each frame's
vision window, float32 F/T traces); two more runs of the same workload are weighed the same way, one
storing whole frames and float64 traces (``compact_store=False``, every record as sensed), one
compact with depth in 0.01 mm steps (``RunConfig.depth_quantum_m``).
"""

from __future__ import annotations

import sqlite3
import tempfile
from pathlib import Path

from nesytamp.learning.retention import RetentionPolicy

TASKS = 120
KEEP = 20
BUDGET_KB = 250  # per task (issue: throughput and storage)


_TASK_BYTES = (
    "SELECT s.kind, SUM(LENGTH(a.data)) FROM samples s JOIN arrays a ON a.ref = s.ref "
    "WHERE json_extract(s.meta, '$.task_id') = ? GROUP BY s.kind"
)
_TASK_FRAMES = (
    "SELECT COUNT(*) FROM samples WHERE kind = 'rgbd' AND json_extract(meta, '$.task_id') = ?"
)


def measure(
    root: Path,
    tasks: int = TASKS,
    keep: int = KEEP,
    depth_quantum_m: float | None = None,
    compact: bool = True,
) -> list[dict[str, float]]:
    """Run the workload under ``root``; one row per task: size of ``sensors.sqlite`` and of its
    write-ahead log (MB), records held, records dropped so far, the encoded bytes of the
    task's own records by kind (``bytes:<kind>``) and its frame count (``frames``)."""
    from nesytamp.experiments.closed_loop import ClosedLoopRun, RunConfig
    from nesytamp.perception.shipped import install_shipped

    pre = root / "pretrain"
    if not pre.exists():
        install_shipped(pre)
    out = root / f"run-{'compact' if compact else 'whole'}-{depth_quantum_m}"
    config = RunConfig(
        seed=0,
        scenario="all",
        max_tasks=tasks,
        threshold=75,
        retention_tasks=keep,
        pretrained=str(pre),
        sync_updates=True,
        depth_quantum_m=depth_quantum_m,
        compact_store=compact,
    )
    run = ClosedLoopRun(config, out)
    rows: list[dict[str, float]] = []

    reader: list[sqlite3.Connection] = []

    def progress(record) -> None:  # type: ignore[no-untyped-def]
        wal = out / "sensors.sqlite-wal"
        if not reader:
            reader.append(sqlite3.connect(f"file:{out / 'sensors.sqlite'}?mode=ro", uri=True))
        weighed = reader[0].execute(_TASK_BYTES, (record.task_id,)).fetchall()
        (frames,) = reader[0].execute(_TASK_FRAMES, (record.task_id,)).fetchone()
        rows.append(
            {
                "task": record.index + 1,
                "db_mb": (out / "sensors.sqlite").stat().st_size / 1e6,
                "wal_mb": wal.stat().st_size / 1e6 if wal.exists() else 0.0,
                "records": len(run.store),
                "dropped": run.store.dropped(),
                "frames": float(frames),
                **{f"bytes:{kind}": float(n) for kind, n in weighed},
            }
        )

    try:
        run.run(progress=progress)
    finally:
        for c in reader:
            c.close()
    return rows


def _per_kind(rows: list[dict[str, float]]) -> dict[str, float]:
    """Mean kB per task of each record kind."""
    kinds = sorted({k for r in rows for k in r if k.startswith("bytes:")})
    return {k.split(":", 1)[1]: sum(r.get(k, 0.0) for r in rows) / len(rows) / 1e3 for k in kinds}


def format_section(
    rows: list[dict[str, float]],
    whole: list[dict[str, float]],
    quantized: list[dict[str, float]],
    tasks: int = TASKS,
    keep: int = KEEP,
) -> str:
    lines = [
        "## Sensor storage under the retention policy",
        "",
        f"One run (`benchmarks/bench_storage.py`): seed 0, scenario `all`, paper mode, threshold "
        f"75, `--sync-updates`, {tasks} tasks, `retention_tasks={keep}`, the default store. "
        "Every 10 tasks: the store's database file and its write-ahead log, the records it "
        "holds, the records the sweeps dropped.",
        "",
        "| tasks | sensors.sqlite (MB) | WAL (MB) | records held | records dropped |",
        "|---:|---:|---:|---:|---:|",
    ]
    for r in rows:
        if int(r["task"]) % 10 == 0:
            lines.append(
                f"| {int(r['task'])} | {r['db_mb']:.1f} | {r['wal_mb']:.1f} | "
                f"{int(r['records'])} | {int(r['dropped'])} |"
            )
    last = rows[-1]
    total = int(last["records"] + last["dropped"])
    peak = max(r["db_mb"] for r in rows)
    first_peak = next(int(r["task"]) for r in rows if r["db_mb"] == peak)
    per, per_w, per_q = _per_kind(rows), _per_kind(whole), _per_kind(quantized)
    frames = sum(r["frames"] for r in rows) / len(rows)
    kb = sum(per.values())
    lines += [
        "",
        f"{total} records sensed, {int(last['records'])} held at the end "
        f"({100 * last['records'] / total:.0f} %): the inputs the updates may still read "
        "(`retention.TrainingData`: pending samples, the training samples of each served "
        f"version and of its {RetentionPolicy().keep_ancestors} nearest ancestors) and the last "
        f"{keep} tasks'. The file reached its largest, {peak:.1f} MB, at task {first_peak} "
        f"and did not grow after it over the {tasks - first_peak} tasks left: SQLite reuses "
        "the pages a sweep frees (it never shrinks the file), so the size is the most the "
        "window ever held.",
        "",
        "Encoded bytes each task stored (its own records, weighed as it ended), mean over the "
        f"{tasks} tasks, in three runs of the same workload: the default store "
        "(`RunConfig.compact_store`: of each wrist frame the 64 x 64 square the vision models "
        "read, lossless; the F/T traces as float32; every array of 1 kB or more in byte planes, "
        "depth after raster differences, `perception.array_codec`), every record as sensed "
        "(`compact_store=False`: whole 128 x 128 frames, float64 traces), and the default "
        "with depth in 0.01 mm steps (`RunConfig.depth_quantum_m`; see `perception.store`):",
        "",
        "| record kind | kB per task (default) | as sensed | default, depth in 0.01 mm |",
        "|---|---:|---:|---:|",
    ]
    for k in sorted(per_w, key=lambda k: -per_w[k]):
        lines.append(
            f"| `{k}` | {per.get(k, 0.0):.1f} | {per_w[k]:.1f} | {per_q.get(k, 0.0):.1f} |"
        )
    lines += [
        f"| all | **{kb:.1f}** | {sum(per_w.values()):.1f} | {sum(per_q.values()):.1f} |",
        "",
        f"Default store: **{kb:.1f} kB per task** against the budget of {BUDGET_KB} kB "
        f"({'within' if kb <= BUDGET_KB else 'over'}), "
        f"{sum(per_w.values()) / kb:.2f}x less than as sensed; {frames:.1f} wrist frames per "
        f"task at {per.get('rgbd', 0.0) / max(frames, 1e-9):.1f} kB each (the window's lossless "
        "depth, whose noise fills the float's low bits that no lossless coder removes, and its "
        "RGB). Depth in 0.01 mm steps "
        f"takes a task to {sum(per_q.values()):.1f} kB, but it is not the default: the backward "
        "flow and the updates read the stored frames, so such a run is not the run a store "
        "kept as sensed makes (`perception.store`).",
    ]
    return "\n".join(lines) + "\n"


def run() -> str:
    from nesytamp.perception.store import DEPTH_QUANTUM_M

    with tempfile.TemporaryDirectory(prefix="nesytamp-bench-storage-") as tmp:
        rows = measure(Path(tmp))
        whole = measure(Path(tmp), compact=False)
        quantized = measure(Path(tmp), depth_quantum_m=DEPTH_QUANTUM_M)
        return format_section(rows, whole, quantized)
