"""Docs and code comments state what is; history lives in git and in the issue notes. No
"session N", no "the slow machine", no commit hash in prose: a code version is written as the
package reports it (``nesytamp 0.1.0+git.<hash>``), in a caption."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# A bare 7-12 digit hex token with a letter and a digit: a commit named in prose. The package's
# own version string (``+git.<hash>``) is the allowed form.
HASH = re.compile(r"(?<![0-9A-Za-z.+_/-])([0-9a-f]{7,12})(?![0-9A-Za-z_])")
SESSION = re.compile(r"\bsessions?[ -]?\d+", re.I)
MACHINE = re.compile(r"\bthe (slow|slower|fast|faster|quiet) machine\b|\bmachine of\b", re.I)


def findings(text: str) -> list[str]:
    out = []
    for n, line in enumerate(text.splitlines(), 1):
        for m in HASH.finditer(line):
            token = m.group(1)
            if re.search(r"[a-f]", token) and re.search(r"\d", token):
                out.append(f"{n}: commit {token}")
        out += [f"{n}: {m.group(0)!r}" for rx in (SESSION, MACHINE) for m in rx.finditer(line)]
    return out


def test_readme_docs_and_sources_carry_no_history():
    files = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    files += sorted((ROOT / "src").rglob("*.py"))
    assert len(files) > 50
    bad = [f"{f.relative_to(ROOT)}:{hit}" for f in files for hit in findings(f.read_text())]
    assert not bad, "history in docs or code:\n" + "\n".join(bad)


def test_the_scan_tells_history_from_a_code_version():
    assert findings("measured at 9080de3, was 183 of 187") == ["1: commit 9080de3"]
    assert findings("in session 12 on the slow machine") == [
        "1: 'session 12'",
        "1: 'the slow machine'",
    ]
    assert findings("code nesytamp 0.1.0+git.590ba3a0e8ed; sha256 digest 1234567") == []
