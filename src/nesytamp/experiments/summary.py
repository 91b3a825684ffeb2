"""Headline figures as distributions over seeds: a batch's runs grouped by (scenario, mode),
each figure a mean over the group's seeds with a 95 % percentile-bootstrap interval.

    summary = write_summary(Path("runs/ablations"), Path("runs/ablations/summary.json"))
    print(format_summary(summary))  # nesytamp.experiments.summary_tables

A **group** is every run of one scenario and one mode. The mode is the ablation the run's
configuration is (``nesytamp.experiments.ablations``: the one whose overrides it matches, the
most specific if several do), so a batch's ``<scenario>/<ablation>/seed<k>`` runs and the same
runs found by path group alike; a configuration that is no ablation is named by its learning
mode, ``+frozen`` without continual learning and ``+<sensing>`` for another sensing variant.
A seed appears at most once in a group.

Per group and iteration k: the task count, SUS and n̄ of iteration k averaged over the seeds
whose run has tasks in iteration k (``seeds``), each with its interval; over the whole group:
how many seeds collapse (``detect_collapse``) and the SUS and n̄ of each run's last 40 tasks by
index, whatever their iteration (the state the run ended in), with their intervals. Every
seed's own rows are kept beside the aggregate.

n̄ follows ``nesytamp.experiments.metrics``: a task that did not succeed counts n = n_th.
Intervals: ``bootstrap_interval`` (percentile bootstrap of the mean over seeds), so with few
seeds they are rough, and with one seed they have zero width: a single run says nothing of the
spread.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from nesytamp.atomic import write_text_atomic
from nesytamp.errors import NesytampError
from nesytamp.experiments.ablations import ABLATIONS
from nesytamp.experiments.results import RunResults

LEVEL = 0.95
N_BOOT = 10_000
BOOT_SEED = 0
COLLAPSE_WINDOW = 40
COLLAPSE_THRESHOLD = 0.5
LAST_TASKS = 40


class SummaryError(NesytampError, ValueError):
    """The runs cannot be summarised (no runs, a seed twice in one group, a run without tasks);
    the message names the runs."""


# --------------------------------------------------------------------------- intervals


def bootstrap_interval(
    values: Iterable[float], level: float = LEVEL, n_boot: int = N_BOOT, seed: int = BOOT_SEED
) -> tuple[float, float, float]:
    """(mean, lo, hi): the mean of ``values`` (one per seed) and the central ``level``
    interval of the means of ``n_boot`` resamples with replacement (percentile bootstrap).

    Deterministic given ``seed`` (one ``numpy.random.Generator``). With one value lo = hi =
    mean. ValueError for no values, a non-finite value, ``level`` outside (0, 1) or
    ``n_boot`` < 1."""
    x = np.asarray(list(values), dtype=float)
    if x.ndim != 1 or x.size == 0:
        raise ValueError("bootstrap_interval needs at least one value (one per seed), got none")
    if not np.isfinite(x).all():
        raise ValueError(f"bootstrap_interval: non-finite value(s) in {x.tolist()}")
    if not 0.0 < level < 1.0:
        raise ValueError(f"bootstrap_interval: level must be in (0, 1), got {level!r}")
    if isinstance(n_boot, bool) or not isinstance(n_boot, int) or n_boot < 1:
        raise ValueError(f"bootstrap_interval: n_boot must be an int >= 1, got {n_boot!r}")
    mean = float(x.mean())
    if x.size == 1:
        return mean, mean, mean
    rng = np.random.default_rng(seed)
    means = x[rng.integers(0, x.size, size=(n_boot, x.size))].mean(axis=1)
    lo, hi = np.quantile(means, [(1.0 - level) / 2.0, (1.0 + level) / 2.0])
    return mean, float(lo), float(hi)


@dataclass(frozen=True)
class Interval:
    """A mean over seeds and its interval (``bootstrap_interval``)."""

    mean: float
    lo: float
    hi: float

    @classmethod
    def of(
        cls, values: Iterable[float], level: float = LEVEL, n_boot: int = N_BOOT, seed: int = 0
    ) -> Interval:
        return cls(*bootstrap_interval(values, level, n_boot, seed))


def interval_method(n_boot: int = N_BOOT) -> str:
    """How the intervals are made, in words (kept in ``summary.json`` and the report)."""
    return f"percentile bootstrap over seeds, {n_boot:,} resamples"


# --------------------------------------------------------------------------- collapse


def disturbance_onset(disturbance: Mapping[str, Any]) -> int:
    """The first task under a disturbance that appears at a task: the earliest of
    ``camera_onset_task`` (camera shifted or turned) and ``ft_noise_onset_task`` (F/T noise
    raised) among those switched on; 0 if neither is. Tool wear, coarse-pose noise and lighting
    have no onset (they act, growing or at random, from task 0), so they do not move it."""
    onsets = []
    if (
        float(disturbance.get("camera_shift_mm", 0.0)) > 0
        or float(disturbance.get("camera_rotation_deg", 0.0)) > 0
    ):
        onsets.append(int(disturbance.get("camera_onset_task", 0)))
    if float(disturbance.get("ft_noise_gain", 0.0)) > 0:
        onsets.append(int(disturbance.get("ft_noise_onset_task", 0)))
    return min(onsets, default=0)


@dataclass(frozen=True)
class Collapse:
    """Whether a run collapsed: some ``window`` consecutive tasks (by index) starting at or
    after ``onset`` had SUS below ``threshold``. ``worst_sus``/``worst_start``: the lowest SUS
    of such a window and the index of its first task (the earliest if several tie);
    ``windows``: how many windows there were (0, and worst None, when fewer than ``window``
    tasks ran from the onset: such a run cannot collapse)."""

    collapsed: bool
    onset: int
    window: int
    threshold: float
    windows: int
    worst_sus: float | None
    worst_start: int | None


def detect_collapse(
    tasks: Sequence[Mapping[str, Any]],
    onset: int,
    window: int = COLLAPSE_WINDOW,
    threshold: float = COLLAPSE_THRESHOLD,
) -> Collapse:
    """``Collapse`` of the tasks of one run (``tasks.jsonl`` records: ``index``, ``status``)."""
    if window < 1:
        raise ValueError(f"detect_collapse: window must be >= 1, got {window}")
    after = sorted((t for t in tasks if int(t["index"]) >= onset), key=lambda t: int(t["index"]))
    if len(after) < window:
        return Collapse(False, onset, window, threshold, 0, None, None)
    ok = np.array([t["status"] == "success" for t in after], dtype=float)
    csum = np.concatenate(([0.0], np.cumsum(ok)))
    sus = (csum[window:] - csum[:-window]) / window  # sus[i]: tasks after[i .. i + window - 1]
    i = int(np.argmin(sus))  # the first minimum: the earliest worst window
    worst = float(sus[i])
    return Collapse(
        worst < threshold, onset, window, threshold, len(sus), worst, int(after[i]["index"])
    )


# --------------------------------------------------------------------------- per-run figures


def mode_label(config: Mapping[str, Any]) -> str:
    """The mode of a run for grouping (module docstring): its ablation's name, else its
    learning mode with ``+frozen`` / ``+<sensing>``."""
    matches = [
        a for a in ABLATIONS.values() if all(config.get(k) == v for k, v in a.overrides.items())
    ]
    if matches:
        return max(matches, key=lambda a: len(a.overrides)).name  # the most specific
    label = str(config.get("mode"))
    if not config.get("learning", True):
        label += "+frozen"
    if config.get("sensing", "both") != "both":
        label += f"+{config.get('sensing')}"
    return label


@dataclass(frozen=True)
class SeedRow:
    """One iteration of one run, as its ``metrics.json`` has it (SUS a fraction)."""

    iteration: int
    tasks: int
    sus: float
    mean_replans: float

    @classmethod
    def of(cls, row: Mapping[str, Any]) -> SeedRow:
        """From a row of ``metrics.json``'s ``iterations``."""
        return cls(
            int(row["iteration"]), int(row["tasks"]), float(row["sus"]), float(row["mean_replans"])
        )


@dataclass(frozen=True)
class SeedSummary:
    """One run of a group. ``last_sus``/``last_mean_replans``: over its last ``last_tasks``
    tasks by index (all of them if it ran fewer); ``promoted_updates``: its updates with status
    ``promoted`` (``updates.json``; None if the run has no such file)."""

    seed: int
    run: str
    tasks: int
    iterations: tuple[SeedRow, ...]
    last_tasks: int
    last_sus: float
    last_mean_replans: float
    collapse: Collapse
    promoted_updates: int | None
    fate: str  # run_fate


# What became of a run's learning (``run_fate``), in the order the checks are made.
FATES = ("frozen", "collapses", "never starts", "completes", "starves")


def first_updated_task(tasks: Sequence[Mapping[str, Any]]) -> int | None:
    """The index of the first task served a model version other than the first task's (the
    first task after a promoted update), or None if every task ran on the same versions."""
    ordered = sorted(tasks, key=lambda t: int(t["index"]))
    if not ordered:
        return None
    first = ordered[0].get("served")
    return next((int(t["index"]) for t in ordered if t.get("served") != first), None)


def run_fate(
    learning: bool, asked: int, reached: int, promoted: int | None, collapsed: bool
) -> str:
    """What became of a run's learning: ``frozen`` (no continual learning), ``collapses`` (a
    window below the collapse threshold *after its first update*: ``collapsed`` is judged from
    the later of the disturbance's onset and the first task on an updated model, so a window
    the pretrained models ran below it is the scenario's, not the learner's), ``never
    starts`` (no update was ever promoted), ``completes`` (it reached all ``asked`` iterations)
    or ``starves`` (updates came, then none more before the task bound: fewer iterations
    reached than asked). ``promoted`` None (no updates.json) counts as none."""
    if not learning:
        return "frozen"
    if collapsed:
        return "collapses"
    if not promoted:
        return "never starts"
    return "completes" if reached >= asked else "starves"


def _replans(task: Mapping[str, Any], n_th: int) -> int:
    """n of one task as the metrics count it: n_th unless it succeeded."""
    return int(task["replans"]) if task["status"] == "success" else n_th


def seed_summary(
    r: RunResults,
    last: int = LAST_TASKS,
    window: int = COLLAPSE_WINDOW,
    threshold: float = COLLAPSE_THRESHOLD,
) -> SeedSummary:
    """The figures of one run (``SeedSummary``)."""
    if not r.tasks:
        raise SummaryError(f"{r.path}: the run has no tasks")
    n_th = int(r.config.get("n_th", 10))
    tail = sorted(r.tasks, key=lambda t: int(t["index"]))[-last:]
    has_updates = (r.path / "updates.json").exists()
    promoted = sum(e.get("status") == "promoted" for e in r.updates) if has_updates else None
    onset = disturbance_onset(r.config.get("disturbance") or {})
    collapse = detect_collapse(r.tasks, onset, window, threshold)
    updated = first_updated_task(r.tasks)
    after_update = (
        detect_collapse(r.tasks, max(onset, updated), window, threshold).collapsed
        if updated is not None
        else False
    )
    return SeedSummary(
        seed=int(r.config["seed"]),
        run=str(r.path),
        tasks=len(r.tasks),
        iterations=tuple(SeedRow.of(x) for x in r.metrics["iterations"]),
        last_tasks=len(tail),
        last_sus=sum(t["status"] == "success" for t in tail) / len(tail),
        last_mean_replans=sum(_replans(t, n_th) for t in tail) / len(tail),
        collapse=collapse,
        promoted_updates=promoted,
        fate=run_fate(
            bool(r.config.get("learning", True)),
            int(r.config.get("iterations", 4)),
            len(r.metrics["iterations"]),
            promoted,
            after_update,
        ),
    )


# --------------------------------------------------------------------------- groups


@dataclass(frozen=True)
class IterationSummary:
    """Iteration ``iteration`` over the ``seeds`` runs of a group that have tasks in it."""

    iteration: int
    seeds: int
    tasks: Interval
    sus: Interval
    mean_replans: Interval


@dataclass(frozen=True)
class GroupSummary:
    """One (scenario, mode) over its seeds (module docstring). ``collapsed``: how many of its
    ``len(seeds)`` runs collapse."""

    scenario: str
    mode: str
    seeds: tuple[int, ...]
    iterations: tuple[IterationSummary, ...]
    collapsed: int
    last_sus: Interval
    last_mean_replans: Interval
    runs: tuple[SeedSummary, ...]

    @property
    def collapse_share(self) -> float:
        return self.collapsed / len(self.seeds)


@dataclass(frozen=True)
class Summary:
    """Every group of a set of runs, and how the figures were made."""

    groups: tuple[GroupSummary, ...]
    level: float = LEVEL
    n_boot: int = N_BOOT
    boot_seed: int = BOOT_SEED
    collapse_window: int = COLLAPSE_WINDOW
    collapse_threshold: float = COLLAPSE_THRESHOLD
    last_tasks: int = LAST_TASKS

    @property
    def method(self) -> str:
        return interval_method(self.n_boot)

    def multi_seed(self) -> bool:
        """Whether some group has two seeds or more (a spread to speak of)."""
        return any(len(g.seeds) >= 2 for g in self.groups)

    def to_dict(self) -> dict[str, Any]:
        """The JSON form of ``summary.json`` (keys in field order, groups sorted)."""
        groups = []
        for g in self.groups:
            d = asdict(g)
            d["runs_total"] = len(g.seeds)
            d["collapse_share"] = g.collapse_share
            groups.append(d)
        return {
            "interval": {
                "method": self.method,
                "level": self.level,
                "resamples": self.n_boot,
                "seed": self.boot_seed,
            },
            "collapse": {
                "definition": (
                    f"SUS below {100 * self.collapse_threshold:g} % over some "
                    f"{self.collapse_window} consecutive tasks starting at or after the "
                    "disturbance onset"
                ),
                "window": self.collapse_window,
                "threshold": self.collapse_threshold,
            },
            "last_tasks": self.last_tasks,
            "groups": groups,
        }


def group_key(r: RunResults) -> tuple[str, str]:
    """(scenario, mode) of a run."""
    return str(r.config.get("scenario")), mode_label(r.config)


def has_seed_groups(runs: Sequence[RunResults]) -> bool:
    """Whether some (scenario, mode) holds runs of two different seeds or more."""
    seeds: dict[tuple[str, str], set[int]] = {}
    for r in runs:
        seeds.setdefault(group_key(r), set()).add(int(r.config["seed"]))
    return any(len(s) >= 2 for s in seeds.values())


def summarise(
    runs: Sequence[RunResults],
    level: float = LEVEL,
    n_boot: int = N_BOOT,
    boot_seed: int = BOOT_SEED,
    window: int = COLLAPSE_WINDOW,
    threshold: float = COLLAPSE_THRESHOLD,
    last: int = LAST_TASKS,
) -> Summary:
    """The ``Summary`` of finished runs (module docstring); SummaryError if a group holds a
    seed twice (two runs of one configuration: which one counts is not ours to pick)."""
    if not runs:
        raise SummaryError("no runs to summarise")
    by_group: dict[tuple[str, str], dict[int, RunResults]] = {}
    for r in runs:
        seed = int(r.config["seed"])
        group = by_group.setdefault(group_key(r), {})
        if seed in group:
            raise SummaryError(
                f"seed {seed} appears twice in scenario {group_key(r)[0]!r}, mode "
                f"{group_key(r)[1]!r}: {group[seed].path} and {r.path}"
            )
        group[seed] = r

    def iv(values: Iterable[float]) -> Interval:
        return Interval.of(values, level, n_boot, boot_seed)

    groups = []
    for (scenario, mode), members in sorted(by_group.items()):
        seeds = sorted(members)
        per_seed = tuple(seed_summary(members[s], last, window, threshold) for s in seeds)
        its = sorted({row.iteration for s in per_seed for row in s.iterations})
        rows = []
        for k in its:
            at = [row for s in per_seed for row in s.iterations if row.iteration == k]
            rows.append(
                IterationSummary(
                    k,
                    len(at),
                    iv(row.tasks for row in at),
                    iv(row.sus for row in at),
                    iv(row.mean_replans for row in at),
                )
            )
        groups.append(
            GroupSummary(
                scenario=scenario,
                mode=mode,
                seeds=tuple(seeds),
                iterations=tuple(rows),
                collapsed=sum(s.collapse.collapsed for s in per_seed),
                last_sus=iv(s.last_sus for s in per_seed),
                last_mean_replans=iv(s.last_mean_replans for s in per_seed),
                runs=per_seed,
            )
        )
    return Summary(tuple(groups), level, n_boot, boot_seed, window, threshold, last)


# --------------------------------------------------------------------------- files


def find_run_dirs(paths: Iterable[Path | str]) -> list[Path]:
    """Each path as a run directory (it holds ``config.json``), or, for a directory of runs
    (a batch's ``--out``), every finished run below it (it holds ``metrics.json``) in sorted
    order; a run's own sub-runs (``return_nominal/``) are not runs of their own here.
    SummaryError for a path that is neither."""
    found: list[Path] = []
    for p in map(Path, paths):
        if (p / "config.json").exists():
            found.append(p)
            continue
        runs = {c.parent for c in p.rglob("metrics.json") if (c.parent / "config.json").exists()}
        below = sorted(r for r in runs if not any(a in runs for a in r.parents))
        if not below:
            raise SummaryError(
                f"{p}: neither a run directory (no config.json) nor a directory of runs"
            )
        found += below
    return list(dict.fromkeys(found))


def write_summary(
    root_or_run_dirs: Path | str | Sequence[Path | str], out_path: Path | str
) -> Summary:
    """Summarise the runs (a batch's root, a run directory, or a list of either) and write
    ``summary.json`` (``Summary.to_dict``) to ``out_path``; returns the summary."""
    paths = (
        [root_or_run_dirs] if isinstance(root_or_run_dirs, str | Path) else list(root_or_run_dirs)
    )
    summary = summarise([RunResults.load(d) for d in find_run_dirs(paths)])
    save_summary(summary, out_path)
    return summary


def save_summary(summary: Summary, out_path: Path | str) -> Path:
    """Write ``summary`` as ``summary.json`` data to ``out_path`` (atomically)."""
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(out, json.dumps(summary.to_dict(), indent=2, allow_nan=False) + "\n")
    return out


__all__ = [
    "FATES",
    "Collapse",
    "GroupSummary",
    "Interval",
    "IterationSummary",
    "SeedRow",
    "SeedSummary",
    "Summary",
    "SummaryError",
    "bootstrap_interval",
    "detect_collapse",
    "disturbance_onset",
    "find_run_dirs",
    "first_updated_task",
    "has_seed_groups",
    "interval_method",
    "mode_label",
    "run_fate",
    "save_summary",
    "summarise",
    "write_summary",
]
