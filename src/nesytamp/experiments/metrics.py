"""The paper's metrics (§IV-C): SUS and n̄ per iteration.

A task succeeds when the goal is reached with n < n_th replans: I(n) = 1 if n < n_th else 0.
A failed task counts n = n_th. SUS = mean of I(n_k); n̄ = mean of n_k, over the tasks of one
iteration. The iteration of a task is the number of model updates that had been applied
(promoted) when the task started.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any


@dataclass(frozen=True)
class TaskOutcome:
    """What the metrics need of one task. ``faulted`` tasks (sensor/simulator fault) are
    counted as failures with n = n_th, never as successes."""

    iteration: int
    replans: int
    success: bool
    faulted: bool = False


@dataclass(frozen=True)
class IterationRow:
    iteration: int
    tasks: int
    sus: float  # fraction in [0, 1]
    mean_replans: float
    faulted: int = 0


# Table IV of the paper: (iteration, task count, SUS %, n̄).
PAPER_TABLE_IV: tuple[tuple[int, int, float, float], ...] = (
    (0, 131, 81.68, 3.389),
    (1, 162, 89.51, 2.648),
    (2, 62, 100.00, 1.984),
    (3, 39, 100.00, 1.128),
)


def success_indicator(n: int, n_th: int) -> int:
    """The paper's I(n): 1 if n < n_th (task success), else 0."""
    return 1 if n < n_th else 0


def per_iteration(outcomes: Iterable[TaskOutcome], n_th: int) -> list[IterationRow]:
    """SUS and n̄ per iteration, in iteration order; iterations without tasks are omitted."""
    groups: dict[int, list[TaskOutcome]] = {}
    for o in outcomes:
        if o.replans < 0 or o.replans > n_th:
            raise ValueError(f"replans must be in [0, n_th={n_th}], got {o.replans}")
        if o.success and (o.faulted or o.replans >= n_th):
            raise ValueError(f"inconsistent outcome: success with n={o.replans}, {o}")
        groups.setdefault(o.iteration, []).append(o)
    rows = []
    for it in sorted(groups):
        g = groups[it]
        ns = [n_th if (o.faulted or not o.success) else o.replans for o in g]
        rows.append(
            IterationRow(
                iteration=it,
                tasks=len(g),
                sus=sum(1 for o in g if o.success) / len(g),
                mean_replans=sum(ns) / len(g),
                faulted=sum(1 for o in g if o.faulted),
            )
        )
    return rows


def table_footnote(config: Any, tasks: int, rows: Sequence[IterationRow]) -> str:
    """The settings that shape a run's Table IV, as a footnote line: the run's seed, scenario,
    learning mode and update threshold, n_th, and the task bound (``max_tasks``) where the run
    stopped at it before its last iteration ended."""
    learning = config.mode if config.learning else f"{config.mode}, frozen"
    notes = [
        f"seed {config.seed}",
        f"scenario {config.scenario}",
        f"{learning} mode",
        f"update threshold {config.threshold}",
        f"n_th {config.n_th}",
        f"last iteration {config.tasks_last_iteration} tasks",
    ]
    if config.finetune != "default":
        notes.append(f"fine-tuning {config.finetune}")
    reached = 1 + max((r.iteration for r in rows), default=-1)
    if tasks >= config.max_tasks and config.learning and reached < config.iterations:
        notes.append(
            f"stopped at the bound of {config.max_tasks} tasks in iteration {reached - 1} "
            f"(of {config.iterations} asked)"
        )
    elif tasks >= config.max_tasks:
        notes.append(f"bounded at {config.max_tasks} tasks")
    return "Settings: " + "; ".join(notes) + "."


def format_table(rows: Sequence[IterationRow], with_paper: bool = True) -> str:
    """Markdown table ``Iterations | Task Count | SUS | n̄``, beside the paper's figures."""
    paper = {r[0]: r for r in PAPER_TABLE_IV}
    head = "| Iterations | Task Count | SUS | n̄ |"
    sep = "|---|---|---|---|"
    if with_paper:
        head += " paper: Task Count | paper: SUS | paper: n̄ |"
        sep += "---|---|---|"
    lines = [head, sep]
    for r in rows:
        line = f"| {r.iteration} | {r.tasks} | {100 * r.sus:.2f}% | {r.mean_replans:.3f} |"
        if with_paper:
            p = paper.get(r.iteration)
            line += f" {p[1]} | {p[2]:.2f}% | {p[3]:.3f} |" if p else " – | – | – |"
        lines.append(line)
    return "\n".join(lines)
