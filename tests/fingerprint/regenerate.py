"""Regenerate ``reference.json`` from the code checked out here (see ``fingerprint``)."""

from __future__ import annotations

import tempfile
from pathlib import Path

from tests.fingerprint.fingerprint import REFERENCE, dumps, fingerprint

if __name__ == "__main__":
    with tempfile.TemporaryDirectory() as tmp:
        REFERENCE.write_text(dumps(fingerprint(Path(tmp))))
    print(f"wrote {REFERENCE}")
