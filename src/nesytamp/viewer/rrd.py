"""Read a Rerun recording back with Rerun's own tools: the pinned SDK's chunk reader
(``rerun.chunk.RrdReader``) and its CLI's ``rerun rrd verify``.

``read_recording`` gives, per entity path, the archetypes logged there and, per component
column (``"Scalars:scalars"``, ``"Image:buffer"``, …), the rows in time order with their times
on the ``robot_time`` timeline; static rows apart. ``verify_recording`` runs
``rerun rrd verify`` (the CLI of the installed rerun-sdk) and raises with its output when the
file does not load.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from nesytamp.errors import NesytampError
from nesytamp.viewer.rerun_log import TIMELINE, import_rerun


class RecordingInvalid(NesytampError, ValueError):
    """``rerun rrd verify`` refused the file; the message holds its output."""


@dataclass
class EntityData:
    """What one entity path holds: ``archetypes`` (short names, e.g. ``Scalars``), ``times``
    (s on ``robot_time``) and ``columns`` (component → one value per row, same order) of its
    temporal rows, and ``static`` (component → value) of its static ones."""

    archetypes: set[str] = field(default_factory=set)
    times: np.ndarray = field(default_factory=lambda: np.zeros(0))
    columns: dict[str, list[Any]] = field(default_factory=dict)
    static: dict[str, Any] = field(default_factory=dict)

    @property
    def rows(self) -> int:
        return int(self.times.shape[0])


def read_recording(path: Path | str) -> dict[str, EntityData]:
    """Every entity of the first recording in ``path`` (module docstring), blueprint left
    out; entity paths without their leading ``/``."""
    import_rerun()
    import pyarrow as pa
    from rerun.chunk import RrdReader

    out: dict[str, EntityData] = {}
    parts: dict[str, list[tuple[np.ndarray, dict[str, list[Any]]]]] = {}
    for chunk in RrdReader(str(path)).stream().collect().stream():
        entity = chunk.entity_path.lstrip("/")
        if entity.startswith("__"):  # the recording's properties
            continue
        batch = chunk.to_record_batch()
        data = out.setdefault(entity, EntityData())
        cols: dict[str, list[Any]] = {}
        for i, name in enumerate(batch.schema.names):
            meta = batch.schema.field(i).metadata or {}
            archetype = meta.get(b"rerun:archetype", b"").decode()
            if archetype:
                data.archetypes.add(archetype.rsplit(".", 1)[-1])
                cols[name] = batch.column(i).to_pylist()
        if chunk.is_static:
            data.static.update({k: v[-1] for k, v in cols.items()})
            continue
        t = batch.column(TIMELINE)
        if pa.types.is_duration(t.type):
            t = t.cast(pa.int64())
        parts.setdefault(entity, []).append((np.asarray(t.to_pylist(), dtype=float) * 1e-9, cols))
    for entity, chunks in parts.items():
        times = np.concatenate([t for t, _ in chunks])
        order = np.argsort(times, kind="stable")
        names = sorted({n for _, c in chunks for n in c})
        merged = {n: [v for t, c in chunks for v in c.get(n, [None] * len(t))] for n in names}
        out[entity].times = times[order]
        out[entity].columns = {n: [vals[i] for i in order] for n, vals in merged.items()}
    return out


def rerun_cli() -> str:
    """The ``rerun`` executable of the installed rerun-sdk (beside this interpreter first)."""
    beside = Path(sys.executable).with_name("rerun")
    found = str(beside) if beside.exists() else shutil.which("rerun")
    if found is None:
        raise RecordingInvalid("the rerun CLI is not installed (it comes with rerun-sdk)")
    return found


def verify_recording(path: Path | str) -> str:
    """Run ``rerun rrd verify`` on ``path``; its output, or ``RecordingInvalid``."""
    done = subprocess.run(
        [rerun_cli(), "rrd", "verify", str(path)],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    text = (done.stdout + done.stderr).strip()
    if done.returncode != 0:
        raise RecordingInvalid(f"rerun rrd verify {path}: exit {done.returncode}: {text}")
    return text


__all__ = ["EntityData", "RecordingInvalid", "read_recording", "verify_recording"]
