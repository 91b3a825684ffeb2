"""Same code behaviour, same records: the fingerprint run matches the committed reference
(see ``fingerprint``; ``python -m tests.fingerprint.regenerate`` re-makes it after a
deliberate change of behaviour)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from tests.fingerprint.fingerprint import MODES, load_reference


def _first_difference(a: Any, b: Any, path: str = "") -> str | None:
    if type(a) is not type(b):
        return f"{path}: {a!r} != {b!r}"
    if isinstance(a, dict):
        for k in sorted(set(a) | set(b)):
            if k not in a or k not in b:
                return f"{path}/{k}: only in {'the run' if k in a else 'the reference'}"
            d = _first_difference(a[k], b[k], f"{path}/{k}")
            if d:
                return d
        return None
    if isinstance(a, list):
        for i, (x, y) in enumerate(zip(a, b, strict=False)):
            d = _first_difference(x, y, f"{path}[{i}]")
            if d:
                return d
        return None if len(a) == len(b) else f"{path}: length {len(a)} != {len(b)}"
    return None if a == b else f"{path}: {a!r} != {b!r}"


def test_the_reference_covers_what_it_must_guard():
    ref = load_reference()
    for mode in MODES:
        fp = ref[mode]
        assert any(u[3] == "promoted" for u in fp["updates"]), f"{mode}: no promoted update"
        assert any("Mate_force" in p for t in fp["tasks"] for p in t["plans"]), mode
        assert fp["samples"] and fp["label_counts"]
    # The handler's later steps: a retraction of an earlier step's effect (walk-back), or an
    # observation overridden (steps 3-4), in some recovery of some mode.
    later = [
        r
        for mode in MODES
        for r in ref[mode]["recoveries"]
        if r["overridden"]
        or any(step == "perceived" for step, _ in r["retracted"])
        or len({step for step, _ in r["retracted"]}) > 1
    ]
    assert later, "no recovery went past the handler's first step"


@pytest.mark.slow
def test_the_run_matches_the_reference(tmp_path: Path):
    out = tmp_path / "fingerprint.json"
    root = Path(__file__).resolve().parents[2]
    subprocess.run(
        [sys.executable, "-m", "tests.fingerprint.regenerate", "--out", str(out)],
        cwd=root,
        check=True,
        capture_output=True,
        timeout=1800,
    )
    diff = _first_difference(json.loads(out.read_text()), load_reference())
    assert diff is None, f"behaviour changed at {diff}"
