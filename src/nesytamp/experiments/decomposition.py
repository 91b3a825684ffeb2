"""The improved mode's gain taken apart: paper mode, the improved mode and the four
decomposition ablations on the same seeds and tasks, side by side.

    nesytamp decompose runs/reproduce --out docs/results/decomposition

Per configuration, the mean over the seeds every configuration has finished (a 95 %
percentile-bootstrap interval) of SUS and n̄ over all of a run's tasks, over iteration 0 and
over the last 40 tasks, and the promoted updates per seed; then the differences in n̄ between
configurations that differ by one mechanism, each as a share of the gain from paper mode to
the improved mode. The differences are measured, not assumed to add up: the mechanisms
interact (the improved learning on the paper's primitives is not the improved learning on the
improved primitives). n̄ follows ``nesytamp.experiments.metrics``: a failed task counts n_th.

Then the vision veto before Insert, graded (``veto_figures``): per task, how often each
configuration checked ``target_aim`` before Insert, refused Insert on it, refused although the
tool was aimed, let Insert go although it was not (by the run's truth log: grading only), and
how often force then found the socket off (the cross-validation mismatch after Insert). This
is where the transition priors' cost shows.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from nesytamp.errors import NesytampError
from nesytamp.experiments.summary import bootstrap_interval

CONFIGURATIONS: tuple[tuple[str, str], ...] = (
    ("paper", "the paper's primitives and learning"),
    ("improved_primitives_frozen", "improved primitives, no learning"),
    ("improved_primitives_priors_frozen", "improved primitives + transition priors, frozen"),
    ("improved_primitives", "improved primitives, the paper's learning"),
    ("improved_learning", "the paper's primitives, the improved learning (priors included)"),
    ("improved", "improved primitives and learning: the improved mode"),
)
# (what changes, from, to): configurations that differ by one mechanism.
STEPS: tuple[tuple[str, str, str], ...] = (
    ("the improved primitives, under the paper's learning", "paper", "improved_primitives"),
    ("the improved learning, on the paper's primitives", "paper", "improved_learning"),
    ("the improved learning, on the improved primitives", "improved_primitives", "improved"),
    ("the improved primitives, under the improved learning", "improved_learning", "improved"),
    ("the paper's learning, on the improved primitives", "improved_primitives_frozen",
     "improved_primitives"),
    ("the transition priors, frozen models", "improved_primitives_frozen",
     "improved_primitives_priors_frozen"),
)  # fmt: skip
LAST = 40


class DecompositionError(NesytampError, ValueError):
    """No seed that every configuration finished, or an unreadable run."""


@dataclass(frozen=True)
class SeedFigures:
    tasks: int
    sus: float
    nbar: float
    sus0: float
    nbar0: float
    last_nbar: float
    promoted: int


def seed_figures(run: Path, n_th: int) -> SeedFigures:
    """A finished run's figures (its ``tasks.jsonl`` and ``updates.json``)."""
    tasks = [json.loads(x) for x in (run / "tasks.jsonl").read_text().splitlines() if x.strip()]
    if not tasks:
        raise DecompositionError(f"{run}: no tasks")
    ok = [t["status"] == "success" for t in tasks]
    n = [t["replans"] if good else n_th for t, good in zip(tasks, ok, strict=True)]
    first = [i for i, t in enumerate(tasks) if t["iteration"] == 0]
    updates = run / "updates.json"
    events = json.loads(updates.read_text()) if updates.exists() else []
    return SeedFigures(
        tasks=len(tasks),
        sus=sum(ok) / len(ok),
        nbar=sum(n) / len(n),
        sus0=sum(ok[i] for i in first) / len(first),
        nbar0=sum(n[i] for i in first) / len(first),
        last_nbar=sum(n[-LAST:]) / len(n[-LAST:]),
        promoted=sum(1 for e in events if e.get("status") == "promoted"),
    )


@dataclass(frozen=True)
class VetoFigures:
    """Per task: ``checks`` of target_aim before Insert (perceived, not reused), ``refused``
    (judged false: Insert not run), ``refused_aimed`` (refused, the truth log says aimed),
    ``passed_unaimed`` (judged true, the truth log says not aimed), ``mismatches`` (Insert ran,
    force did not confirm socketed)."""

    checks: float
    refused: float
    refused_aimed: float
    passed_unaimed: float
    mismatches: float


def veto_figures(run: Path) -> VetoFigures | None:
    """A finished run's ``VetoFigures`` from its ``traces.jsonl`` and ``truth.json``; None
    when it has neither."""
    traces, truth_path = run / "traces.jsonl", run / "truth.json"
    if not (traces.exists() and truth_path.exists()):
        return None
    truth = {(r, n): v for r, n, v in json.loads(truth_path.read_text())["predicates"]}
    tasks = checks = refused = refused_aimed = passed_unaimed = mismatches = 0
    for line in traces.read_text().splitlines():
        if not line.strip():
            continue
        tasks += 1
        for step in json.loads(line)["steps"]:
            if step["primitive"] != "Insert":
                continue
            check = step["effect_check"]
            if check is not None and check["observed"] and not check["ok"]:
                mismatches += 1
            v = step["preconditions"].get("target_aim")
            if not v or not v.get("input_ref"):
                continue
            checks += 1
            aimed = truth.get((v["input_ref"], "target_aim"))
            if not v["value"]:
                refused += 1
                refused_aimed += aimed is True
            elif aimed is False:
                passed_unaimed += 1
    if tasks == 0:
        return None
    return VetoFigures(
        *(x / tasks for x in (checks, refused, refused_aimed, passed_unaimed, mismatches))
    )


def _veto_table(root: Path, scenario: str, seeds: list[int]) -> list[str]:
    rows = []
    for name, _ in CONFIGURATIONS:
        figs = [veto_figures(root / scenario / name / f"seed{s}") for s in seeds]
        if any(f is None for f in figs):
            return []
        mean = {
            k: sum(getattr(f, k) for f in figs) / len(figs) for k in VetoFigures.__annotations__
        }
        rows.append(
            f"| `{name}` | {mean['checks']:.3f} | {mean['refused']:.3f} | "
            f"{mean['refused_aimed']:.3f} | {mean['passed_unaimed']:.3f} | "
            f"{mean['mismatches']:.3f} |"
        )
    return [
        "",
        "The vision veto before Insert, per task (mean over the same seeds; aimed / not aimed "
        "by the run's truth log, grading only):",
        "",
        "| configuration | target_aim checks | Insert refused | refused, tool aimed | let go, "
        "tool not aimed | socketed mismatch after Insert |",
        "|---|---|---|---|---|---|",
        *rows,
    ]


def decompose(root: Path, scenario: str = "all") -> str:
    """The Markdown decomposition of the runs under ``root/<scenario>/<configuration>/seed<k>``
    (a batch's layout)."""
    figures: dict[str, dict[int, SeedFigures]] = {}
    for name, _ in CONFIGURATIONS:
        figures[name] = {}
        for d in sorted((root / scenario / name).glob("seed*")):
            if (d / "complete.json").exists():
                n_th = json.loads((d / "config.json").read_text())["config"]["n_th"]
                figures[name][int(d.name.removeprefix("seed"))] = seed_figures(d, n_th)
    seeds = sorted(set.intersection(*(set(f) for f in figures.values())))
    if not seeds:
        raise DecompositionError(
            f"{root / scenario}: no seed has a finished run of every configuration "
            f"({[c for c, _ in CONFIGURATIONS]})"
        )

    def cell(name: str, key: str, pct: bool = False) -> str:
        m, lo, hi = bootstrap_interval([getattr(figures[name][s], key) for s in seeds])
        if pct:
            return f"{100 * m:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]"
        return f"{m:.3f} [{lo:.2f}, {hi:.2f}]"

    tasks = sorted({figures[c][s].tasks for c, _ in CONFIGURATIONS for s in seeds})
    lines = [
        f"Scenario `{scenario}`, seeds {', '.join(map(str, seeds))} (every configuration "
        f"finished), {'/'.join(map(str, tasks))} tasks per run; mean over seeds [95 % "
        "percentile-bootstrap interval]; n̄ counts a failed task as n_th.",
        "",
        "| configuration | what it is | SUS, all tasks | n̄, all tasks | SUS, iteration 0 "
        "| n̄, iteration 0 | n̄, last 40 | promoted updates per seed |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for name, what in CONFIGURATIONS:
        p = [figures[name][s].promoted for s in seeds]
        lines.append(
            f"| `{name}` | {what} | {cell(name, 'sus', True)} | {cell(name, 'nbar')} | "
            f"{cell(name, 'sus0', True)} | {cell(name, 'nbar0')} | {cell(name, 'last_nbar')} | "
            f"{sum(p) / len(p):.1f} ({min(p)}–{max(p)}) |"
        )
    mean = {c: sum(figures[c][s].nbar for s in seeds) / len(seeds) for c, _ in CONFIGURATIONS}
    gain = mean["paper"] - mean["improved"]
    lines += [
        "",
        f"n̄ over all tasks, paper mode → improved mode: {mean['paper']:.3f} → "
        f"{mean['improved']:.3f} (gain {gain:.3f}). What one mechanism changes (mean n̄ "
        "before − after, over the same seeds; positive: fewer replans):",
        "",
    ]
    for what, a, b in STEPS:
        d = mean[a] - mean[b]
        share = f" ({100 * d / gain:.0f} % of the gain)" if gain else ""
        lines.append(f"- {what} (`{a}` → `{b}`): {d:+.3f}{share}")
    lines += [
        "",
        "n̄ over all tasks, per seed:",
        "",
        "| seed | " + " | ".join(f"`{c}`" for c, _ in CONFIGURATIONS) + " |",
        "|---|" + "---|" * len(CONFIGURATIONS),
    ]
    for s in seeds:
        row = " | ".join(f"{figures[c][s].nbar:.3f}" for c, _ in CONFIGURATIONS)
        lines.append(f"| {s} | {row} |")
    lines += _veto_table(root, scenario, seeds)
    return "\n".join(lines) + "\n"


__all__ = [
    "CONFIGURATIONS",
    "STEPS",
    "DecompositionError",
    "VetoFigures",
    "decompose",
    "seed_figures",
    "veto_figures",
]
