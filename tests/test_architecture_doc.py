"""docs/architecture.md's "Where to add things" names real files and real code: every path it
gives exists, and every code name it gives is defined in the package."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "src" / "nesytamp"


def _section() -> str:
    text = (ROOT / "docs" / "architecture.md").read_text()
    start = text.index("## Where to add things")
    end = text.find("\n## ", start + 1)
    return text[start : end if end != -1 else len(text)]


def _tokens() -> list[str]:
    return re.findall(r"`([^`]+)`", _section())


def _is_path(token: str) -> bool:
    return bool(re.fullmatch(r"[\w./-]+\.(py|pddl|json|toml)|[\w./-]+/", token))


def test_every_path_exists() -> None:
    paths = [t for t in _tokens() if _is_path(t)]
    assert len(paths) >= 10, paths
    missing = [
        t for t in paths if not any((base / t).exists() for base in (PACKAGE, ROOT, ROOT / "src"))
    ]
    assert not missing, f"docs/architecture.md names paths that do not exist: {missing}"


def test_every_code_name_is_defined() -> None:
    source = "\n".join(p.read_text() for p in PACKAGE.rglob("*.py"))
    names = set()
    for t in _tokens():
        if _is_path(t):
            continue
        # A dotted name is checked by its last part (``PackOracle.relation``: ``relation``).
        m = re.fullmatch(r"@?([A-Za-z_][\w.]*)(\(.*\))?", t)
        if m and (re.search(r"[A-Z_]", m.group(1)) or "." in m.group(1)):
            names.add(m.group(1).split(".")[-1])
    names -= {"nesytamp"}
    assert len(names) >= 10, names
    undefined = sorted(
        n
        for n in names
        # Defined (a def, a class, an assignment) or a registered name (a string literal).
        if not re.search(rf"^\s*(def|class) {n}\b|^\s*{n}\s*[:=]|\"{n}\"", source, re.M)
    )
    assert not undefined, f"docs/architecture.md names code that is not defined: {undefined}"
