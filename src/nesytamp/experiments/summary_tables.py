"""The summary over seeds as text: the per-iteration table beside the paper's, the per-seed
table, the group titles and notes, the headline block pasted into README.md
(``nesytamp summarize --headline``), and ``summary.md``. The figures come from
``nesytamp.experiments.summary``."""

from __future__ import annotations

import re
from collections.abc import Iterable
from pathlib import Path

from nesytamp.atomic import write_text_atomic
from nesytamp.experiments.metrics import PAPER_TABLE_IV
from nesytamp.experiments.summary import (
    FATES,
    GroupSummary,
    Interval,
    Summary,
    SummaryError,
)


def fmt_pct(i: Interval) -> str:
    """``86.67% [81.2, 90.1]`` (a SUS interval, fractions shown as percentages)."""
    return f"{100 * i.mean:.2f}% [{100 * i.lo:.1f}, {100 * i.hi:.1f}]"


def fmt_replans(i: Interval) -> str:
    return f"{i.mean:.3f} [{i.lo:.2f}, {i.hi:.2f}]"


def fmt_count(i: Interval) -> str:
    return f"{i.mean:.1f} [{i.lo:.1f}, {i.hi:.1f}]"


ITERATION_HEADER = (
    "Iterations",
    "seeds",
    "Task Count (mean [95% CI])",
    "SUS",
    "n̄",
    "paper: Task Count",
    "paper: SUS",
    "paper: n̄",
)


def iteration_rows(g: GroupSummary) -> tuple[tuple[str, ...], ...]:
    """The cells of ``ITERATION_HEADER``, one row per iteration, beside the paper's Table IV."""
    paper = {r[0]: r for r in PAPER_TABLE_IV}
    rows = []
    for it in g.iterations:
        p = paper.get(it.iteration)
        rows.append(
            (
                str(it.iteration),
                f"{it.seeds}/{len(g.seeds)}",
                fmt_count(it.tasks),
                fmt_pct(it.sus),
                fmt_replans(it.mean_replans),
                *((str(p[1]), f"{p[2]:.2f}%", f"{p[3]:.3f}") if p else ("–", "–", "–")),
            )
        )
    return tuple(rows)


def group_title(g: GroupSummary) -> str:
    return f"{g.scenario} / {g.mode}: seeds {', '.join(map(str, g.seeds))}"


def group_note(g: GroupSummary, s: Summary) -> str:
    """The collapse share, the runs' fates and the last-tasks figures of a group, in one line."""
    fates = [r.fate for r in g.runs]
    counted = ", ".join(f"{f} {fates.count(f)}" for f in FATES if f in fates)
    return (
        f"collapsed: {g.collapsed}/{len(g.seeds)} seeds (SUS < "
        f"{100 * s.collapse_threshold:g} % over {s.collapse_window} consecutive tasks from the "
        f"disturbance onset); last {s.last_tasks} tasks: n̄ {fmt_replans(g.last_mean_replans)}, "
        f"SUS {fmt_pct(g.last_sus)}; fates: {counted}"
    )


def format_summary(summary: Summary) -> str:
    """Markdown: per group a title line, the per-iteration table (``ITERATION_HEADER``) and
    the collapse / last-tasks line; the interval method last."""
    out: list[str] = []
    for g in summary.groups:
        out += [f"**{group_title(g)}**", ""]
        out.append("| " + " | ".join(ITERATION_HEADER) + " |")
        out.append("|" + "---|" * len(ITERATION_HEADER))
        out += ["| " + " | ".join(r) + " |" for r in iteration_rows(g)]
        out += ["", group_note(g, summary), ""]
    level = f"{100 * summary.level:g} %"
    out.append(f"Intervals: {level}, {summary.method}; seeds = runs with tasks in the iteration.")
    return "\n".join(out)


HEADLINE_START = "<!-- headline table: written by `nesytamp summarize --headline`; do not edit -->"
HEADLINE_END = "<!-- end of headline table -->"


def headline_markdown(
    summary: Summary, code_versions: Iterable[str], command: str, date: str
) -> str:
    """``format_summary`` under a caption naming the command that made the runs, the date and
    the code version(s) that ran them."""
    versions = sorted({str(v) for v in code_versions})
    seeds = sorted({s for g in summary.groups for s in g.seeds})
    caption = (
        f"*`{command}`, {date}; code {', '.join(versions)}; seeds {', '.join(map(str, seeds))}.*"
    )
    return f"{caption}\n\n{format_summary(summary)}\n"


def paste_headline(path: Path | str, block: str) -> Path:
    """Put ``block`` between ``HEADLINE_START`` and ``HEADLINE_END`` in the text file ``path``
    (its other text untouched), atomically. SummaryError naming the file when the markers are
    not there exactly once each, in order."""
    p = Path(path)
    text = p.read_text()
    i, j = text.find(HEADLINE_START), text.find(HEADLINE_END)
    if text.count(HEADLINE_START) != 1 or text.count(HEADLINE_END) != 1 or j < i:
        raise SummaryError(
            f"{p}: needs the lines {HEADLINE_START!r} and {HEADLINE_END!r}, once each and in "
            "that order, around the place for the headline table"
        )
    head, tail = text[: i + len(HEADLINE_START)], text[j:]
    write_text_atomic(p, f"{head}\n{block.rstrip()}\n{tail}")
    return p


def seed_table(summary: Summary) -> tuple[tuple[str, ...], tuple[tuple[str, ...], ...]]:
    """(header, rows): every run of every group, its own figures (per iteration, joined by
    `` / `` in iteration order)."""
    header = (
        "scenario / mode",
        "seed",
        "iterations reached",
        "tasks",
        "tasks per iteration",
        "SUS per iteration",
        "n̄ per iteration",
        f"last {summary.last_tasks}: n̄",
        f"last {summary.last_tasks}: SUS",
        "collapsed (worst window)",
        "promoted updates",
        "fate",
    )
    rows = []
    for g in summary.groups:
        for s in g.runs:
            c = s.collapse
            if c.worst_sus is None:
                worst = f"no (fewer than {c.window} tasks from task {c.onset})"
            else:
                worst = (
                    f"{'yes' if c.collapsed else 'no'} ({100 * c.worst_sus:.1f}% from task "
                    f"{c.worst_start})"
                )
            rows.append(
                (
                    f"{g.scenario} / {g.mode}",
                    str(s.seed),
                    str(len(s.iterations)),
                    str(s.tasks),
                    " / ".join(str(r.tasks) for r in s.iterations),
                    " / ".join(f"{100 * r.sus:.1f}%" for r in s.iterations),
                    " / ".join(f"{r.mean_replans:.2f}" for r in s.iterations),
                    f"{s.last_mean_replans:.3f}",
                    f"{100 * s.last_sus:.1f}%",
                    worst,
                    "–" if s.promoted_updates is None else str(s.promoted_updates),
                    s.fate,
                )
            )
    return header, tuple(rows)


def safe_name(text: str) -> str:
    """``text`` as a file-name part (letters, digits, ``_``, ``-``)."""
    return re.sub(r"[^A-Za-z0-9_-]+", "_", text).strip("_") or "x"


__all__ = [
    "HEADLINE_END",
    "HEADLINE_START",
    "ITERATION_HEADER",
    "fmt_count",
    "fmt_pct",
    "fmt_replans",
    "format_summary",
    "group_note",
    "group_title",
    "headline_markdown",
    "iteration_rows",
    "paste_headline",
    "safe_name",
    "seed_table",
]
