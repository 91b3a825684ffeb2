"""The report's figures, drawn from a run's files with matplotlib (Agg, no display): each
function returns PNG bytes.

Figures use matplotlib's object API (``Figure`` + the Agg canvas) and never ``pyplot``, so they
neither need nor touch a global backend or a display.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import MaxNLocator

from nesytamp.experiments.metrics import PAPER_TABLE_IV

if TYPE_CHECKING:
    from nesytamp.experiments.summary import GroupSummary

_DPI = 100
_COLOURS = {"vision": "#1f77b4", "force": "#d62728", "symbolic": "#7f7f7f"}


def _png(fig: Figure) -> bytes:
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=_DPI)
    return buf.getvalue()


def _empty(ax: Any, text: str) -> None:
    ax.text(0.5, 0.5, text, ha="center", va="center", transform=ax.transAxes, color="#555")
    ax.set_xticks([])
    ax.set_yticks([])


def sus_and_replans(rows: Sequence[Mapping[str, Any]], label: str = "this run") -> bytes:
    """SUS (%) and n̄ per iteration, this run's beside the paper's Table IV."""
    fig = Figure(figsize=(8.0, 3.2), layout="constrained")
    ax_sus, ax_n = fig.subplots(1, 2)
    its = [int(r["iteration"]) for r in rows]
    paper = [(r[0], r[2], r[3]) for r in PAPER_TABLE_IV]
    ax_sus.plot([p[0] for p in paper], [p[1] for p in paper], "s--", color="#999", label="paper")
    ax_n.plot([p[0] for p in paper], [p[2] for p in paper], "s--", color="#999", label="paper")
    if rows:
        ax_sus.plot(its, [100 * r["sus"] for r in rows], "o-", color="#2a7", label=label)
        ax_n.plot(its, [r["mean_replans"] for r in rows], "o-", color="#2a7", label=label)
    _iteration_axes(ax_sus, ax_n, "")
    return _png(fig)


def _iteration_axes(ax_sus, ax_n, title_suffix: str) -> None:
    """Labels, limits, integer ticks, grid and legend of the SUS and n̄ per-iteration axes."""
    ax_sus.set(xlabel="iteration (model updates applied)", ylabel="SUS (%)", ylim=(-2, 102))
    ax_n.set(xlabel="iteration (model updates applied)", ylabel="n̄ (mean replans)")
    ax_n.set_ylim(bottom=0)
    for ax in (ax_sus, ax_n):
        ax.xaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    ax_sus.set_title(f"task success rate{title_suffix}")
    ax_n.set_title(f"mean replans per task{title_suffix}")


_MODE_COLOURS = ("#2a7", "#1f77b4", "#d62728", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2")


def across_seeds(groups: Sequence[GroupSummary], title: str = "") -> bytes:
    """SUS (%) and n̄ per iteration of each group (one line per mode): the mean over seeds,
    the 95 % interval as a shaded band, beside the paper's Table IV."""
    fig = Figure(figsize=(8.0, 3.4), layout="constrained")
    ax_sus, ax_n = fig.subplots(1, 2)
    paper = [(r[0], r[2], r[3]) for r in PAPER_TABLE_IV]
    # Not just "paper": that is also the name of a mode drawn beside it.
    tab = "paper's Table IV"
    ax_sus.plot([p[0] for p in paper], [p[1] for p in paper], "s--", color="#999", label=tab)
    ax_n.plot([p[0] for p in paper], [p[2] for p in paper], "s--", color="#999", label=tab)
    for k, g in enumerate(groups):
        colour = _MODE_COLOURS[k % len(_MODE_COLOURS)]
        label = f"{g.mode} ({len(g.seeds)} seeds)"
        its = [r.iteration for r in g.iterations]
        for ax, scale, get in (
            (ax_sus, 100.0, lambda r: r.sus),
            (ax_n, 1.0, lambda r: r.mean_replans),
        ):
            mean = [scale * get(r).mean for r in g.iterations]
            lo = [scale * get(r).lo for r in g.iterations]
            hi = [scale * get(r).hi for r in g.iterations]
            ax.fill_between(its, lo, hi, color=colour, alpha=0.2, linewidth=0)
            ax.plot(its, mean, "o-", color=colour, label=label)
    _iteration_axes(ax_sus, ax_n, ", mean over seeds")
    if title:
        fig.suptitle(title)
    return _png(fig)


def replans_histogram(tasks: Sequence[Mapping[str, Any]], n_th: int) -> bytes:
    """How many tasks needed n replans, n = 0..n_th (n_th = failed), stacked by iteration."""
    fig = Figure(figsize=(8.0, 3.0), layout="constrained")
    ax = fig.subplots()
    if not tasks:
        _empty(ax, "no tasks")
        return _png(fig)
    bins = np.arange(n_th + 1)
    its = sorted({int(t["iteration"]) for t in tasks})
    bottom = np.zeros(n_th + 1)
    cmap = ["#9ecae1", "#4292c6", "#08519c", "#08306b", "#6a51a3", "#807dba"]
    for k, it in enumerate(its):
        counts = np.bincount(
            [min(int(t["replans"]), n_th) for t in tasks if int(t["iteration"]) == it],
            minlength=n_th + 1,
        )
        ax.bar(bins, counts, bottom=bottom, color=cmap[k % len(cmap)], label=f"iteration {it}")
        bottom += counts
    ax.set_xticks(bins, [str(b) if b < n_th else f"{n_th}\n(failed)" for b in bins])
    ax.set(xlabel="replans n", ylabel="tasks", title="replans per task")
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))
    ax.legend(fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    return _png(fig)


def _task_number(task_id: str) -> int:
    digits = "".join(c for c in task_id if c.isdigit())
    return int(digits) if digits else -1


def pose_errors(errors: Sequence[Mapping[str, Any]]) -> bytes:
    """The error (mm) of every pose estimate against the oracle's screw pose, over tasks,
    per modality, with a running median (window 25 estimates) of each."""
    fig = Figure(figsize=(8.0, 3.0), layout="constrained")
    ax = fig.subplots()
    if not errors:
        _empty(ax, "no pose estimates")
        return _png(fig)
    for modality in sorted({str(e["modality"]) for e in errors}):
        pts = [e for e in errors if str(e["modality"]) == modality]
        x = np.array([_task_number(str(e["task_id"])) for e in pts], dtype=float)
        y = np.array([1e3 * float(e["error_m"]) for e in pts])
        colour = _COLOURS.get(modality, "#333")
        ax.scatter(x, y, s=6, alpha=0.35, color=colour, label=f"{modality} ({len(pts)})")
        if len(y) >= 5:
            w = min(25, len(y))
            med = np.array([np.median(y[max(0, i - w + 1) : i + 1]) for i in range(len(y))])
            ax.plot(x, med, color=colour, linewidth=1.5)
    ax.set(xlabel="task", ylabel="pose error (mm)", title="pose estimates vs the oracle")
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _png(fig)


def label_precision(precision: Mapping[str, Mapping[str, int]]) -> bytes:
    """Label precision (%) of each correction rule, graded by the oracles, with counts."""
    fig = Figure(figsize=(8.0, 3.0), layout="constrained")
    ax = fig.subplots()
    rules = [r for r in sorted(precision) if precision[r]["total"] > 0]
    if not rules:
        _empty(ax, "no labels were produced")
        return _png(fig)
    vals = [100 * precision[r]["correct"] / precision[r]["total"] for r in rules]
    bars = ax.barh(rules, vals, color="#6a9")
    for b, r in zip(bars, rules, strict=True):
        c, t = precision[r]["correct"], precision[r]["total"]
        ax.text(
            min(b.get_width(), 100) + 1,
            b.get_y() + b.get_height() / 2,
            f"{c}/{t}",
            va="center",
            fontsize=8,
        )
    ax.set(xlim=(0, 115), xlabel="label precision (%)", title="labels per rule (oracle-graded)")
    ax.grid(axis="x", alpha=0.3)
    return _png(fig)


__all__ = ["across_seeds", "label_precision", "pose_errors", "replans_histogram", "sus_and_replans"]
