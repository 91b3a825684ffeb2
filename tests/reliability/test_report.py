"""The reliability page: a partial run splices its families into the page a full run wrote."""

from __future__ import annotations

from tests.reliability.common import FamilyResult
from tests.reliability.report import render_markdown, splice_markdown


def _family(name: str, cases: int, unsafe: int = 0, note: str = "") -> FamilyResult:
    r = FamilyResult(name, cases=cases, unsafe=unsafe)
    r.notes.append(note or f"{cases} cases")
    return r


def test_splice_replaces_and_adds_rows_and_entries_and_keeps_the_rest() -> None:
    old = [_family("alpha", 10), _family("force cap: beta", 60, unsafe=3), _family("gamma", 5)]
    old[1].open_issue = "open (issue 8)"
    page = render_markdown(old, "a machine, run on then")
    new = [_family("force cap: beta", 60, note="fixed"), _family("faults through delta", 7)]
    spliced = splice_markdown(page, new, "force cap: beta, faults through delta on now")
    lines = spliced.splitlines()
    table = [ln for ln in lines if ln.startswith("| ") and not ln.startswith("| case family")]
    assert [ln.split(" | ")[0] for ln in table] == [
        "| alpha",
        "| force cap: beta",
        "| gamma",
        "| faults through delta",
    ]
    assert "[open]" not in spliced and "open (issue 8)" not in spliced
    assert "  fixed" in lines and "  7 cases" in lines and "  10 cases" in lines
    assert "*Re-run: force cap: beta, faults through delta on now.*" in lines
    assert "run on then" in spliced  # the full run's header stays
    again = splice_markdown(spliced, new, "later")
    assert again.count("*Re-run: ") == 1 and again.count("- **force cap: beta**") == 1
