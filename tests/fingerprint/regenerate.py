"""Regenerate ``reference.json`` from the code checked out here (see ``fingerprint``), or, with
``--out FILE``, write this code's fingerprint to FILE (what the test compares, computed in a
fresh interpreter: torch's thread count and other process-wide state set by other tests would
otherwise change the floating-point path of the updates)."""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from tests.fingerprint.fingerprint import REFERENCE, dumps, fingerprint

if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=REFERENCE, help="where to write it")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        args.out.write_text(dumps(fingerprint(Path(tmp))))
    print(f"wrote {args.out}")
