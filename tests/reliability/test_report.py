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
    assert "\n\n\n" not in again  # the old re-run line went with its blank line


def test_splice_keeps_hand_written_sections_after_the_last_entry() -> None:
    page = render_markdown([_family("alpha", 10), _family("gamma", 5)], "a machine, run on then")
    page += "\n## Why gamma was slow\n\nA paragraph a person wrote.\n"
    spliced = splice_markdown(page, [_family("gamma", 6, note="re-measured")], "gamma on now")
    assert "  re-measured" in spliced and "  5 cases" not in spliced
    assert spliced.endswith("\n\n## Why gamma was slow\n\nA paragraph a person wrote.\n")


def test_rows_saved_as_json_splice_into_the_page(tmp_path, monkeypatch) -> None:
    import json
    from dataclasses import asdict

    from tests.reliability import __main__ as cli

    (tmp_path / "docs").mkdir()
    page = tmp_path / "docs" / "reliability.md"
    page.write_text(render_markdown([_family("alpha", 10)], "a machine, run on then"))
    saved = _family("long run", 2000, note="RSS flat")
    saved.samples_lost = 0
    (tmp_path / "rows.json").write_text(
        json.dumps({"seed": 0, "fast": False, "wall_s": 1.0, "results": [asdict(saved)]})
    )
    monkeypatch.setattr(cli, "ROOT", tmp_path)
    assert cli.main(["--splice-json", str(tmp_path / "rows.json")]) == 0
    text = page.read_text()
    assert "| long run | 2000 | 0 | 0 | 0 | 0 | — |" in text and "  RSS flat" in text
    assert "| alpha | 10 |" in text
