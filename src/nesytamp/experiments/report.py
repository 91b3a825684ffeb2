"""``nesytamp report RUN_DIR [RUN_DIR ...]``: a Markdown report and a self-contained HTML page
of finished runs, regenerated from their files alone.

For each run: its configuration; the table ``Iterations | Task Count | SUS | n̄`` beside the
paper's Table IV; the oracle-graded removal rate (and the false successes: the flow reported
success, the screw was still in); figures (SUS and n̄ per iteration, the replans histogram,
the pose error of every estimate over tasks, the label precision of each correction rule); the
online accuracy of each neural predicate; the update log; and, for the first run, a film of a
task with a replan, re-simulated from the run (``nesytamp.experiments.episode``; kept in
``report_assets/`` with ``episode.json`` and reused by later reports of the same run) and,
when asked, Rerun recordings of tasks of the first run written from its stored records
(``recordings_section``: the episode's task and any task index; ``nesytamp.viewer``), linked.

With several runs (e.g. paper vs improved mode on one seed and scenario) a comparison table
comes first: per run the scenario, mode, sensing and learning, tasks, SUS over all tasks, SUS
and n̄ of the last iteration,
tasks until SUS first reached 100 % within an iteration (the tasks run before the first
iteration whose SUS is 100 %), the removal rate, every rule's label precision, every
predicate's online accuracy, the updates promoted / rejected, for runs that measured the
return to nominal the forgetting figures (``forgetting_section``), and for a mode with
transition priors the decisions they turned (oracle-graded) out of the values they were fused
into.

When some scenario and mode hold runs of two seeds or more, "Across seeds" follows
(``nesytamp.experiments.summary``): per scenario a figure of SUS and n̄ per iteration per mode,
the mean over seeds with its 95 % interval as a band; per (scenario, mode) the table of task
count, SUS and n̄ per iteration with their intervals beside the paper's, the share of seeds that
collapse and the n̄ of the last 40 tasks; and every seed's own row.

Files: ``report.md`` (figures as files under ``report_assets/``) and ``report.html`` (the same
content, every image embedded as a base64 data URI: no external asset, opens anywhere).
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from nesytamp.experiments import plots
from nesytamp.experiments.document import (
    Block,
    Heading,
    Image,
    Link,
    Para,
    Table,
    to_html,
    to_markdown,
)
from nesytamp.experiments.metrics import IterationRow, format_table, table_footnote
from nesytamp.experiments.results import RunResults
from nesytamp.experiments.summary import SummaryError, has_seed_groups, summarise
from nesytamp.experiments.summary_tables import (
    ITERATION_HEADER,
    group_note,
    group_title,
    iteration_rows,
    safe_name,
    seed_table,
)
from nesytamp.sim.disturbances import DisturbanceConfig

ASSETS = "report_assets"


# --------------------------------------------------------------------------- document blocks


def tasks_until_full_sus(rows: Sequence[dict[str, Any]]) -> int | None:
    """Tasks run before the first iteration whose SUS is 100 % (None: never reached)."""
    before = 0
    for r in rows:
        if r["sus"] >= 1.0:
            return before
        before += int(r["tasks"])
    return None


def removal(tasks: Sequence[dict[str, Any]]) -> tuple[float | None, int]:
    """(share of tasks whose screw the oracle found removed, false successes)."""
    if not tasks:
        return None, 0
    removed = sum(bool(t["removed"]) for t in tasks)
    false = sum(t["status"] == "success" and not t["removed"] for t in tasks)
    return removed / len(tasks), false


def _pct(x: float | None) -> str:
    return "–" if x is None else f"{100 * x:.1f}%"


def _disturbance_summary(d: dict[str, Any]) -> str:
    """The disturbance fields that differ from the nominal twin, ``name=value``."""

    def plain(v: Any) -> Any:
        return list(v) if isinstance(v, tuple | list) else v

    defaults = asdict(DisturbanceConfig())
    changed = [f"{k}={v}" for k, v in d.items() if k in defaults and plain(v) != plain(defaults[k])]
    return ", ".join(changed) if changed else "none (nominal twin)"


# --------------------------------------------------------------------------- sections


def _config_table(r: RunResults) -> Table:
    c = r.config
    tasks = r.tasks
    rows = [
        ("directory", f"`{r.path}`"),
        ("seed", str(c.get("seed"))),
        ("scenario", str(c.get("scenario"))),
        ("disturbances", _disturbance_summary(c.get("disturbance") or {})),
        ("learning mode", str(c.get("mode"))),
        ("sensing", str(c.get("sensing", "both"))),
        ("continual learning", "on" if c.get("learning", True) else "off (models frozen)"),
        ("n_th / update threshold", f"{c.get('n_th')} / {c.get('threshold')}"),
        (
            "tasks",
            f"{len(tasks)} ({r.metrics.get('sim_s', 0):.0f} s robot time, "
            f"{r.metrics.get('wall_s', 0):.0f} s wall)",
        ),
        ("code version", str(r.code_version)),
    ]
    return Table(("setting", "value"), tuple(rows))


def _update_table(updates: Sequence[dict[str, Any]]) -> Table:
    rows = []
    for e in updates:
        mix = ", ".join(f"{k}: {v}" for k, v in sorted((e.get("rule_mix") or {}).items()))
        rows.append(
            (
                str(e.get("iteration")),
                str(e.get("model")),
                str(e.get("status")),
                f"{e.get('parent_version')} → {e.get('version')}",
                str(len(e.get("train_ids") or ())),
                str(len(e.get("holdout_ids") or ())),
                mix or "–",
                f"{e.get('duration_s') or 0:.1f} s",
                str(e.get("reason") or ""),
            )
        )
    header = (
        "iteration after",
        "model",
        "status",
        "versions",
        "train samples",
        "held out",
        "rules",
        "duration",
        "reason",
    )
    return Table(header, tuple(rows))


def _asset(out: Path, name: str, data: bytes) -> str:
    d = out / ASSETS
    d.mkdir(parents=True, exist_ok=True)
    (d / name).write_bytes(data)
    return f"{ASSETS}/{name}"


def run_section(r: RunResults, out: Path, prefix: str, heading: bool) -> list[Block]:
    """The blocks of one run; its figures are written under ``out/report_assets``."""
    m = r.metrics
    n_th = int(r.config.get("n_th", 10))
    rows = [IterationRow(**row) for row in m["iterations"]]
    blocks: list[Block] = []
    if heading:
        blocks.append(Heading(f"Run {r.label}"))
    blocks.append(_config_table(r))
    blocks.append(Heading("Iterations beside the paper (Table IV)", 3))
    table = format_table(rows).splitlines()
    head = tuple(c.strip() for c in table[0].strip("|").split("|"))
    body = tuple(tuple(c.strip() for c in line.strip("|").split("|")) for line in table[2:])
    blocks.append(Table(head, body))
    blocks.append(Para(table_footnote(r.run_config(), len(r.tasks), rows)))
    rate, false = removal(r.tasks)
    per_it = ", ".join(
        f"iteration {k}: {_pct(v)}" for k, v in sorted(m.get("removed_rate", {}).items())
    )
    faulted = sum(t["status"] == "faulted" for t in r.tasks)
    blocks.append(
        Para(
            f"**Oracle-graded removal rate**: {_pct(rate)} of {len(r.tasks)} tasks ({per_it}); "
            f"false successes (flow reported success, screw still in): {false}; "
            f"faulted tasks: {faulted}."
        )
    )
    figs = [
        (
            "sus",
            plots.sus_and_replans(m["iterations"], r.label),
            "SUS and n̄ per iteration",
            "SUS and n̄ per iteration (green) beside the paper's Table IV (grey).",
        ),
        (
            "replans",
            plots.replans_histogram(r.tasks, n_th),
            "replans histogram",
            f"Replans per task, stacked by iteration; n = {n_th} is a failed task.",
        ),
        (
            "pose",
            plots.pose_errors(m.get("pose_errors", [])),
            "pose error over tasks",
            "Error of every Mate pose estimate against the oracle's screw pose, with running "
            "medians.",
        ),
        (
            "precision",
            plots.label_precision(m.get("label_precision", {})),
            "label precision per rule",
            "Labels produced by each backward-flow rule, graded by the oracles after the fact.",
        ),
    ]
    blocks.append(Heading("Figures", 3))
    for name, data, alt, caption in figs:
        rel = _asset(out, f"{prefix}{name}.png", data)
        blocks.append(Image(rel, data, "image/png", alt, caption))
    acc = m.get("online_accuracy", {})
    if acc:
        blocks.append(Heading("Online accuracy of the neural predicates (oracle-graded)", 3))
        blocks.append(
            Table(("predicate", "accuracy"), tuple((k, _pct(v)) for k, v in sorted(acc.items())))
        )
    prec = m.get("label_precision", {})
    if prec:
        blocks.append(Heading("Label precision per rule", 3))
        blocks.append(
            Table(
                ("rule", "correct", "total", "precision"),
                tuple(
                    (
                        k,
                        str(v["correct"]),
                        str(v["total"]),
                        _pct(v["correct"] / v["total"] if v["total"] else None),
                    )
                    for k, v in sorted(prec.items())
                ),
            )
        )
    tp = m.get("transition_priors")
    if tp is not None:
        blocks.append(
            Para(
                f"**Transition priors** (`learning/training/priors.py`): fused into "
                f"{tp['fused']} vision values; they turned {tp['turned']} decisions, "
                f"{tp['turned_right']} of the {tp['turned_graded']} graded ones right "
                "(oracle-graded after the fact)."
            )
        )
    if r.forgetting is not None:
        blocks += forgetting_section(r.forgetting)
    blocks.append(Heading("Update log", 3))
    if r.updates:
        blocks.append(_update_table(r.updates))
    else:
        blocks.append(Para("No model update ran in this run."))
    return blocks


def forgetting_section(f: dict[str, Any]) -> list[Block]:
    """The return to nominal: pretrained ("before") vs final ("after") models."""
    b, a, loss = f["before"], f["after"], f["forgetting"]
    rows: list[tuple[str, ...]] = [
        ("SUS", _pct(b["loop"]["sus"]), _pct(a["loop"]["sus"]), f"{loss['sus_points']:+.1f}"),
        (
            "n̄",
            f"{b['loop']['mean_replans']:.3f}",
            f"{a['loop']['mean_replans']:.3f}",
            f"{loss['mean_replans']:+.3f}",
        ),
    ]
    for name in sorted(b["perception"]):
        pb, pa = b["perception"][name], a["perception"][name]
        label = f"{name} ({pb['version']} → {pa['version']})"
        if "accuracy" in pb:
            key = f"accuracy_points:{name}"
            rows.append((f"{label}: accuracy", _pct(pb["accuracy"]), _pct(pa["accuracy"]),
                         f"{loss[key]:+.1f}"))  # fmt: skip
        else:
            key = f"error_mm:{name}"
            rows.append((f"{label}: error median (mm)", f"{pb['err_xy_mm_median']:.2f}",
                         f"{pa['err_xy_mm_median']:.2f}", f"{loss[key]:+.2f}"))  # fmt: skip
    note = (
        f"After the run the conditions return to nominal (preset `{f['scenario']}`): the "
        f"pretrained and the final models, frozen, each run the same {f['tasks']} tasks (from "
        f"task index {f['first_task']}) and are scored on the pretraining's held-out nominal "
        "test split. Forgetting = before − after (points; n̄ and errors after − before): "
        "positive is a loss."
    )
    return [
        Heading("Return to nominal: forgetting", 3),
        Para(note),
        Table(("figure", "before (pretrained)", "after (final)", "forgetting"), tuple(rows)),
    ]


def episode_section(r: RunResults, out: Path, prefix: str, refilm: bool) -> list[Block]:
    """Film (or reuse the film of) a task with a replan (``episode.film_episode``)."""
    from nesytamp.experiments.episode import film_episode, pick_episode

    gif = out / ASSETS / f"{prefix}episode.gif"
    meta_path = out / ASSETS / f"{prefix}episode.json"
    want = pick_episode(r.tasks) if r.tasks else None
    if want is None:
        return [Heading("Episode", 3), Para("The run has no task to film.")]
    meta = None
    if not refilm and gif.exists() and meta_path.exists():
        meta = json.loads(meta_path.read_text())
        if meta.get("run") != str(r.path.resolve()) or meta.get("task_index") != want:
            meta = None
    if meta is None:
        film = film_episode(r.path, gif, task_index=want)
        meta = {k: (str(v) if isinstance(v, Path) else v) for k, v in asdict(film).items()}
        meta["run"] = str(r.path.resolve())
        meta_path.parent.mkdir(parents=True, exist_ok=True)
        meta_path.write_text(json.dumps(meta, indent=2))
    rec = meta["recorded"]
    agree = (
        "the replay matches the recorded task (status, replans, plans, oracle removal)"
        if meta["matches"]
        else f"the replay differs from the recorded task: replayed {meta['replayed']['status']}"
        f" with n={meta['replayed']['replans']} (run made by {meta['code_version_run']}, "
        f"replayed by {meta['code_version_replay']})"
    )
    plans = " ⟶ ".join("[" + " → ".join(p) + "]" for p in rec["plans"])
    caption = (
        f"Task {meta['task_index']} ({meta['task_id']}): {rec['status']} with n={rec['replans']}"
        f" replans; plans {plans}. Re-simulated from the run (same seed, the model versions "
        f"served then; {meta['replay_tasks']} task(s) replayed), external camera; {agree}."
    )
    rel = f"{ASSETS}/{prefix}episode.gif"
    return [
        Heading("Episode", 3),
        Image(rel, gif.read_bytes(), "image/gif", "episode film", caption),
    ]


def recordings_section(
    r: RunResults, out: Path, prefix: str, tasks: Sequence[int | str]
) -> list[Block]:
    """Write each asked task of the run as a Rerun recording under ``report_assets/``
    (``"episode"``: the task the episode films) and link it; a task whose records the
    retention policy dropped, or that cannot be viewed, is named with the reason instead."""
    from nesytamp.experiments.episode import pick_episode
    from nesytamp.perception.store import RecordDroppedError
    from nesytamp.viewer.rerun_log import write_task_recording
    from nesytamp.viewer.task_view import ViewError, load_task_view

    indices: list[int] = []
    for t in tasks:
        i = pick_episode(r.tasks) if t == "episode" else int(t)
        if i not in indices:
            indices.append(i)
    blocks: list[Block] = [
        Heading("Rerun recordings", 3),
        Para(
            "Each task on one timeline of robot time: wrist RGB and depth, the F/T wrench, the "
            "TCP and the screw-pose estimates, every predicate value with its confidence, plans, "
            "steps and replans; the oracle's truth under `grading/`. Open one with "
            "`rerun FILE.rrd`."
        ),
    ]
    for i in indices:
        rel = f"{ASSETS}/{prefix}task{i:05d}.rrd"
        try:
            summary = write_task_recording(load_task_view(r.path, i), out / rel)
        except (ViewError, RecordDroppedError) as exc:
            blocks.append(Para(f"Task {i}: no recording: {exc}"))
            continue
        caption = (
            f"task {i} ({summary.task_id}), {sum(summary.rows.values())} rows over "
            f"{len(summary.rows)} entities"
        )
        blocks.append(Link(rel, f"{prefix}task{i:05d}.rrd", caption))
    return blocks


def _forget_label(key: str) -> str:
    """A ``forgetting.json`` loss key as a table label."""
    if key == "sus_points":
        return "SUS (points)"
    if key == "mean_replans":
        return "n̄ (replans)"
    kind, _, name = key.partition(":")
    unit = {"accuracy_points": "accuracy (points)", "error_mm": "error (mm)",
            "online_accuracy_points": "online accuracy (points)"}[kind]  # fmt: skip
    return f"{name} {unit}"


def _forget_value(key: str, value: float | None) -> str:
    if value is None:
        return "–"
    return (
        f"{value:+.2f}"
        if key.startswith("error_mm") or key == "mean_replans"
        else (f"{value:+.1f}")
    )


def _prior_cell(f: dict[str, Any] | None) -> str:
    """The transition priors' figures of one run (``closed_loop``): "–" for a mode without."""
    if f is None:
        return "–"
    return f"{f['turned']} ({f['turned_right']} of {f['turned_graded']} graded) / {f['fused']}"


def comparison_section(runs: Sequence[RunResults]) -> list[Block]:
    """One column per run, one row per figure (module docstring)."""
    rules = sorted({k for r in runs for k in r.metrics.get("label_precision", {})})
    preds = sorted({k for r in runs for k in r.metrics.get("online_accuracy", {})})
    forget_keys = sorted({k for r in runs if r.forgetting for k in r.forgetting["forgetting"]})
    priors = any("transition_priors" in r.metrics for r in runs)
    header = (
        "run",
        "scenario",
        "mode",
        "sensing",
        "learning",
        "tasks",
        "iterations",
        "SUS (all tasks)",
        "SUS (last)",
        "n̄ (last)",
        "tasks until SUS 100 %",
        "removed (oracle)",
        "false successes",
        *(f"precision: {k}" for k in rules),
        *(f"accuracy: {k}" for k in preds),
        "updates promoted / rejected",
        *(f"forgetting: {_forget_label(k)}" for k in forget_keys),
        *(("transition priors: decisions turned (right) / fused",) if priors else ()),
    )
    rows = []
    for r in runs:
        its = r.metrics["iterations"]
        last = its[-1] if its else None
        until = tasks_until_full_sus(its)
        rate, false = removal(r.tasks)
        prec = r.metrics.get("label_precision", {})
        acc = r.metrics.get("online_accuracy", {})
        status = [str(e.get("status")) for e in r.updates]
        loss = r.forgetting["forgetting"] if r.forgetting else {}
        sus_all = sum(t["status"] == "success" for t in r.tasks) / max(1, len(r.tasks))
        rows.append(
            (
                r.label,
                str(r.config.get("scenario")),
                str(r.config.get("mode")),
                str(r.config.get("sensing", "both")),
                "on" if r.config.get("learning", True) else "off",
                str(len(r.tasks)),
                str(len(its)),
                _pct(sus_all),
                _pct(last["sus"]) if last else "–",
                f"{last['mean_replans']:.3f}" if last else "–",
                "not reached" if until is None else str(until),
                _pct(rate),
                str(false),
                *(
                    f"{_pct(prec[k]['correct'] / prec[k]['total'])} ({prec[k]['total']})"
                    if k in prec and prec[k]["total"]
                    else "–"
                    for k in rules
                ),
                *(_pct(acc[k]) if k in acc else "–" for k in preds),
                f"{status.count('promoted')} / {status.count('rejected')}",
                *(_forget_value(k, loss.get(k)) for k in forget_keys),
                *((_prior_cell(r.metrics.get("transition_priors")),) if priors else ()),
            )
        )
    same = {(r.config.get("seed"), r.config.get("scenario")) for r in runs}
    note = (
        "All runs share the seed and scenario."
        if len(same) == 1
        else "The runs differ in (seed, scenario): " + ", ".join(map(str, sorted(same, key=str)))
    )
    # Transposed: one column per run, one row per figure (runs are few, figures many).
    columns = tuple(zip(*rows, strict=True))
    pairs = zip(header[1:], columns[1:], strict=True)
    table = Table(("", *columns[0]), tuple((h, *c) for h, c in pairs))
    return [Heading("Comparison"), Para(note), table]


def seeds_section(runs: Sequence[RunResults], out: Path) -> list[Block]:
    """ "Across seeds" (``nesytamp.experiments.summary``): per scenario a figure of SUS and n̄
    per iteration per mode (mean over seeds, 95 % band); per group its table beside the
    paper's; every seed's own row. Empty when no (scenario, mode) has two seeds or more."""
    if not has_seed_groups(runs):
        return []
    blocks: list[Block] = [Heading("Across seeds")]
    try:
        summary = summarise(runs)
    except SummaryError as exc:  # e.g. one seed twice in a group: no figure is better than one
        return [*blocks, Para(f"Not summarised: {exc}.")]
    blocks.append(
        Para(
            "Runs grouped by scenario and mode; per iteration the mean over the seeds with "
            f"tasks in it and its {100 * summary.level:g} % interval ({summary.method}). A run "
            f"**collapses** when SUS falls below {100 * summary.collapse_threshold:g} % over "
            f"{summary.collapse_window} consecutive tasks starting at or after the disturbance "
            f"onset; the last {summary.last_tasks} tasks are each run's last by index."
        )
    )
    for scenario in sorted({g.scenario for g in summary.groups}):
        groups = [g for g in summary.groups if g.scenario == scenario]
        data = plots.across_seeds(groups, f"scenario {scenario}")
        rel = _asset(out, f"across_seeds_{safe_name(scenario)}.png", data)
        caption = (
            f"Scenario {scenario}: SUS and n̄ per iteration, mean over seeds (line) with the "
            f"{100 * summary.level:g} % interval (band), beside the paper's Table IV (grey)."
        )
        blocks.append(Image(rel, data, "image/png", f"across seeds: {scenario}", caption))
    for g in summary.groups:
        blocks.append(Heading(group_title(g), 3))
        blocks.append(Table(ITERATION_HEADER, iteration_rows(g)))
        blocks.append(Para(group_note(g, summary)))
    header, rows = seed_table(summary)
    blocks += [Heading("Every seed", 3), Table(header, rows)]
    return blocks


@dataclass
class ReportFiles:
    markdown: Path
    html: Path
    assets: list[Path] = field(default_factory=list)


def default_out(run_dirs: Sequence[Path]) -> Path:
    """Where a report goes by default: the run directory, or the runs' common directory."""
    if len(run_dirs) == 1:
        return Path(run_dirs[0])
    return Path(os.path.commonpath([str(Path(d).resolve()) for d in run_dirs]))


def write_report(
    run_dirs: Sequence[Path | str],
    out: Path | str | None = None,
    episode: bool = True,
    refilm: bool = False,
    title: str | None = None,
    recordings: Sequence[int | str] = (),
) -> ReportFiles:
    """Write ``report.md`` and ``report.html`` for ``run_dirs`` into ``out`` (module doc);
    ``recordings``: tasks of the first run to write as Rerun recordings (``"episode"`` for the
    episode's task)."""
    if not run_dirs:
        raise ValueError("give at least one run directory")
    runs = [RunResults.load(d) for d in run_dirs]
    labels = [r.label for r in runs]
    if len(set(labels)) != len(labels):  # runs from different batches (or none), same key
        # Name each by its path below the runs' common directory (all_then_nominal/paper/seed0).
        common = default_out([r.path for r in runs])
        for r in runs:
            rel = Path(r.path).resolve().relative_to(common)
            r.complete = {**(r.complete or {}), "key": str(rel) if rel.parts else str(r.path)}
    out = Path(out) if out is not None else default_out([r.path for r in runs])
    out.mkdir(parents=True, exist_ok=True)
    blocks: list[Block] = []
    if len(runs) > 1:
        blocks += comparison_section(runs)
        blocks += seeds_section(runs, out)
    for i, r in enumerate(runs):
        prefix = "" if len(runs) == 1 else f"run{i}_"
        blocks += run_section(r, out, prefix, heading=len(runs) > 1)
        if episode and i == 0:
            blocks += episode_section(r, out, prefix, refilm)
        if recordings and i == 0:
            blocks += recordings_section(r, out, prefix, recordings)
    if title is None:
        title = "nesytamp run report" if len(runs) == 1 else f"nesytamp report: {len(runs)} runs"
    md, page = out / "report.md", out / "report.html"
    md.write_text(to_markdown(title, blocks))
    page.write_text(to_html(title, blocks))
    assets = sorted((out / ASSETS).glob("*")) if (out / ASSETS).is_dir() else []
    return ReportFiles(md, page, assets)


__all__ = ["ReportFiles", "default_out", "seeds_section", "tasks_until_full_sus", "write_report"]
