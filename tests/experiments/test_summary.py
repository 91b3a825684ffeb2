"""Headline figures over seeds (``nesytamp.experiments.summary``): the bootstrap interval's
coverage and determinism, collapse detection, ``summary.json`` of synthetic run directories
(written by hand in the formats ``ClosedLoopRun`` and ``run_batch`` write), the CLI's summary
and the report's "Across seeds" section. No simulation runs."""

from __future__ import annotations

import json
from dataclasses import asdict
from pathlib import Path
from typing import Any

import imageio.v3 as iio
import numpy as np
import pytest

from nesytamp.experiments.batch import RunOutcome
from nesytamp.experiments.cli import summarise_batch
from nesytamp.experiments.metrics import TaskOutcome, per_iteration
from nesytamp.experiments.report import seeds_section, write_report
from nesytamp.experiments.results import RunResults
from nesytamp.experiments.summary import (
    Interval,
    bootstrap_interval,
    detect_collapse,
    disturbance_onset,
    mode_label,
    write_summary,
)
from nesytamp.experiments.summary_tables import fmt_pct, format_summary
from nesytamp.sim.disturbances import DisturbanceConfig

N_TH = 10

# --------------------------------------------------------------------------- bootstrap


def test_bootstrap_interval_covers_a_known_mean_about_as_often_as_it_should():
    rng = np.random.default_rng(12345)
    mu, reps = 3.0, 1000
    hits = 0
    for k in range(reps):
        draws = rng.normal(mu, 2.0, size=10)
        mean, lo, hi = bootstrap_interval(draws, n_boot=2000, seed=k)
        assert lo <= mean <= hi and mean == pytest.approx(draws.mean())
        hits += lo <= mu <= hi
    # The percentile bootstrap under-covers at n = 10 (it is a z interval on the plug-in
    # standard error, ~90 % here). A 50 % or 80 % interval covers far less; an interval of
    # ± 1.96 standard deviations (not standard errors) nearly always.
    assert 0.87 <= hits / reps <= 0.97, hits / reps


def test_bootstrap_interval_is_deterministic_given_its_seed():
    values = [0.81, 0.86, 0.9, 0.77, 0.95]
    assert bootstrap_interval(values, seed=7) == bootstrap_interval(values, seed=7)
    # Another seed, other resamples (few of them, so the quantiles move).
    assert bootstrap_interval(values, n_boot=50, seed=7) != bootstrap_interval(
        values, n_boot=50, seed=8
    )
    # A narrower level, a narrower interval, about the same mean.
    m95, lo95, hi95 = bootstrap_interval(values)
    m50, lo50, hi50 = bootstrap_interval(values, level=0.5)
    assert m95 == m50 and lo95 < lo50 < hi50 < hi95


def test_bootstrap_interval_of_one_value_and_bad_input():
    assert bootstrap_interval([0.42]) == (0.42, 0.42, 0.42)
    with pytest.raises(ValueError, match="at least one value"):
        bootstrap_interval([])
    with pytest.raises(ValueError, match="non-finite"):
        bootstrap_interval([0.5, float("nan")])
    with pytest.raises(ValueError, match="non-finite"):
        bootstrap_interval([float("inf"), 1.0])
    with pytest.raises(ValueError, match="level"):
        bootstrap_interval([1.0, 2.0], level=95)


def test_percentages_are_formatted_as_mean_and_interval():
    assert fmt_pct(Interval(0.8667, 0.812, 0.901)) == "86.67% [81.2, 90.1]"


# --------------------------------------------------------------------------- collapse


def _tasks(statuses: list[str]) -> list[dict[str, Any]]:
    return [{"index": i, "status": s} for i, s in enumerate(statuses)]


def _dip(n: int, fail: range) -> list[str]:
    return ["failed" if i in fail else "success" for i in range(n)]


def test_a_dip_after_the_onset_collapses_the_same_dip_before_does_not():
    after = detect_collapse(_tasks(_dip(100, range(60, 90))), onset=50)
    assert after.collapsed and after.worst_sus == 10 / 40
    assert after.worst_start == 50  # every window from 50 to 60 holds all 30 failures: earliest
    assert after.windows == 100 - 50 - 40 + 1
    before = detect_collapse(_tasks(_dip(100, range(0, 30))), onset=50)
    assert not before.collapsed and before.worst_sus == 1.0
    # Straddling the onset: only its part after the onset counts (10 failures of 40).
    across = detect_collapse(_tasks(_dip(100, range(30, 60))), onset=50)
    assert not across.collapsed and across.worst_sus == 0.75 and across.worst_start == 50


def test_collapse_threshold_is_strict_window_and_order_handled():
    half = detect_collapse(_tasks(_dip(60, range(0, 20))), onset=0)  # exactly 50 %: not below
    assert not half.collapsed and half.worst_sus == 0.5 and half.worst_start == 0
    shuffled = _tasks(_dip(60, range(10, 35)))[::-1]  # records in any order: by index
    c = detect_collapse(shuffled, onset=0, window=20, threshold=0.3)
    assert c.collapsed and c.worst_sus == 0.0 and c.worst_start == 10
    short = detect_collapse(_tasks(["failed"] * 30), onset=0)  # no full window of 40
    assert not short.collapsed and short.windows == 0 and short.worst_sus is None


def test_the_onset_is_the_earliest_switched_on_disturbance():
    d = asdict
    assert disturbance_onset(d(DisturbanceConfig())) == 0
    assert disturbance_onset(d(DisturbanceConfig(camera_shift_mm=3.0, camera_onset_task=60))) == 60
    both = DisturbanceConfig(
        camera_rotation_deg=1.0, camera_onset_task=60, ft_noise_gain=2.0, ft_noise_onset_task=30
    )
    assert disturbance_onset(d(both)) == 30
    # An onset of a disturbance that is off does not count.
    off = DisturbanceConfig(camera_onset_task=5, ft_noise_gain=1.0, ft_noise_onset_task=80)
    assert disturbance_onset(d(off)) == 80
    assert (
        disturbance_onset(d(DisturbanceConfig(tool_wear_mm_per_task=0.1, tool_wear_max_mm=3))) == 0
    )


# --------------------------------------------------------------------------- synthetic runs

DISTURBANCE = DisturbanceConfig(camera_shift_mm=3.0, camera_onset_task=10)


def _config(seed: int, mode: str, scenario: str = "all") -> dict[str, Any]:
    """``config.json``'s ``config`` entry as ``ClosedLoopRun`` writes it."""
    return {
        "seed": seed,
        "scenario": scenario,
        "disturbance": asdict(DISTURBANCE),
        "iterations": 2,
        "tasks_last_iteration": 30,
        "max_tasks": 600,
        "n_th": N_TH,
        "threshold": 75,
        "mode": mode,
        "learning": True,
        "pretrained": "runs/pretrain",
        "sensing": "both",
        "sync_updates": True,
        "return_nominal": 0,
    }


def _event(status: str, iteration: int) -> dict[str, Any]:
    """One ``updates.json`` entry (``closed_loop._event`` of an ``UpdateEvent``)."""
    return {
        "model": "target_aim",
        "status": status,
        "reason": "gate off (paper mode): promoted" if status == "promoted" else "worse",
        "started": 1.0,
        "ended": 2.0,
        "duration_s": 1.0,
        "parent_version": "v0",
        "version": "v1",
        "train_ids": [1, 2, 3],
        "holdout_ids": [4],
        "rule_mix": {"R1": 3},
        "metrics": {"holdout_loss": 0.1},
        "iteration": iteration,
        "failure": None,
    }


def write_run(
    d: Path,
    seed: int,
    mode: str,
    tasks: list[tuple[int, str, int]],
    updates: list[dict[str, Any]] | None,
    scenario: str = "all",
) -> Path:
    """A finished run directory: ``tasks`` are (iteration, status, replans) by task index."""
    d.mkdir(parents=True)
    cfg = _config(seed, mode, scenario)
    (d / "config.json").write_text(json.dumps({"config": cfg, "code_version": "test"}))
    records = [
        {
            "index": i,
            "task_id": f"task{i:04d}",
            "screw_id": f"screw{i % 4}",
            "iteration": it,
            "status": status,
            "replans": n,
            "removed": status == "success",
            "plans": [["Move", "Mate_vision", "Insert", "Disassemble"]],
            "served": {"target_aim": f"v{it}"},  # iteration k runs on the k-th version
            "samples": 1,
            "sim_s": 1.0,
            "wall_s": 0.5,
            "wall_perception_s": 0.1,
            "message": "",
            "verdicts": {},
        }
        for i, (it, status, n) in enumerate(tasks)
    ]
    (d / "tasks.jsonl").write_text("".join(json.dumps(r) + "\n" for r in records))
    outcomes = [
        TaskOutcome(it, n, status == "success", faulted=status == "faulted")
        for it, status, n in tasks
    ]
    its = sorted({t[0] for t in tasks})
    metrics = {
        "iterations": [asdict(r) for r in per_iteration(outcomes, N_TH)],
        "removed_rate": {
            str(k): sum(r["removed"] for r in records if r["iteration"] == k)
            / sum(r["iteration"] == k for r in records)
            for k in its
        },
        "label_precision": {},
        "online_accuracy": {},
        "pose_errors": [],
        "tasks": len(records),
        "wall_s": 0.5 * len(records),
        "sim_s": 1.0 * len(records),
    }
    (d / "metrics.json").write_text(json.dumps(metrics))
    if updates is not None:
        (d / "updates.json").write_text(json.dumps(updates))
    key = f"{scenario}/{mode}/seed{seed}"
    (d / "complete.json").write_text(json.dumps({"key": key, "config": cfg, "attempt": 1}))
    return d


def _run(n: int, iteration_of, fail: dict[int, tuple[str, int]]) -> list[tuple[int, str, int]]:
    """n tasks, replans 1 on success; ``fail``: index → (status, replans) of the others."""
    return [(iteration_of(i), *fail.get(i, ("success", 1))) for i in range(n)]


def _two_its(i: int) -> int:
    return 0 if i < 30 else 1


@pytest.fixture
def batch(tmp_path: Path) -> Path:
    """A batch's ``--out``: scenario ``all``, mode ``paper`` on seeds 0-2, ``improved`` on 0.

    seed 0: 60 tasks, failures 10-35 (after the onset at 10: collapses, 14/40 in 10-49);
    seed 1: 60 tasks, failures 0-4 (before the onset: does not collapse);
    seed 2: 50 tasks all in iteration 0, failures 20-29 (one with fewer replans than n_th, one
    faulted: both count n = n_th), worst window 30/40: no collapse; no updates.json."""
    root = tmp_path / "batch"
    fail = ("failed", N_TH)
    s0 = _run(60, _two_its, dict.fromkeys(range(10, 36), fail))
    s1 = _run(60, _two_its, dict.fromkeys(range(5), fail))
    s2 = _run(50, lambda i: 0, dict.fromkeys(range(20, 30), fail) | {20: ("failed", 2),
              21: ("faulted", 0)})  # fmt: skip
    write_run(
        root / "all/paper/seed0", 0, "paper", s0, [_event("promoted", 1), _event("rejected", 1)]
    )
    write_run(root / "all/paper/seed1", 1, "paper", s1, [_event("promoted", 1)] * 2)
    write_run(root / "all/paper/seed2", 2, "paper", s2, None)
    write_run(root / "all/improved/seed0", 0, "improved", _run(45, lambda i: 0, {}), [])
    return root


def test_write_summary_holds_means_intervals_and_every_seeds_rows(batch: Path, tmp_path: Path):
    out = tmp_path / "summary.json"
    summary = write_summary(batch, out)
    data = json.loads(out.read_text())
    assert data["interval"]["method"] == "percentile bootstrap over seeds, 10,000 resamples"
    assert data["interval"]["level"] == 0.95
    assert [(g["scenario"], g["mode"]) for g in data["groups"]] == [
        ("all", "improved"),
        ("all", "paper"),
    ]
    improved, paper = data["groups"]
    assert improved["seeds"] == [0] and paper["seeds"] == [0, 1, 2]

    it0, it1 = paper["iterations"]
    assert (it0["iteration"], it0["seeds"], it1["iteration"], it1["seeds"]) == (0, 3, 1, 2)
    assert it0["tasks"]["mean"] == pytest.approx((30 + 30 + 50) / 3)
    sus0 = [10 / 30, 25 / 30, 40 / 50]
    assert it0["sus"]["mean"] == pytest.approx(np.mean(sus0))
    assert min(sus0) <= it0["sus"]["lo"] < it0["sus"]["mean"] < it0["sus"]["hi"] <= max(sus0)
    nbar0 = [(10 + 20 * N_TH) / 30, (25 + 5 * N_TH) / 30, (40 + 10 * N_TH) / 50]
    assert it0["mean_replans"]["mean"] == pytest.approx(np.mean(nbar0))
    assert it1["sus"]["mean"] == pytest.approx((24 / 30 + 1.0) / 2)
    assert it1["tasks"] == {"mean": 30.0, "lo": 30.0, "hi": 30.0}

    # Collapse: seed 0 only.
    assert (paper["collapsed"], paper["runs_total"]) == (1, 3)
    assert paper["collapse_share"] == pytest.approx(1 / 3)
    runs = {r["seed"]: r for r in paper["runs"]}
    c0 = runs[0]["collapse"]
    assert c0["collapsed"] and c0["onset"] == 10 and c0["worst_sus"] == 14 / 40
    assert c0["worst_start"] == 10
    assert not runs[1]["collapse"]["collapsed"] and runs[1]["collapse"]["worst_sus"] == 1.0
    assert not runs[2]["collapse"]["collapsed"] and runs[2]["collapse"]["worst_sus"] == 30 / 40

    # The last 40 tasks by index, whatever their iteration; a failure counts n = n_th.
    last = {0: (24 / 40, (24 + 16 * N_TH) / 40), 1: (1.0, 1.0), 2: (30 / 40, (30 + 10 * N_TH) / 40)}
    for seed, (sus, nbar) in last.items():
        assert runs[seed]["last_tasks"] == 40
        assert runs[seed]["last_sus"] == pytest.approx(sus)
        assert runs[seed]["last_mean_replans"] == pytest.approx(nbar)
    assert paper["last_mean_replans"]["mean"] == pytest.approx(
        np.mean([v[1] for v in last.values()])
    )

    # Each seed's own rows are its metrics.json's; promoted updates from updates.json.
    assert [(r["iteration"], r["tasks"]) for r in runs[0]["iterations"]] == [(0, 30), (1, 30)]
    assert runs[0]["iterations"][1]["sus"] == pytest.approx(24 / 30)
    assert [runs[s]["promoted_updates"] for s in (0, 1, 2)] == [1, 2, None]
    # Seed 0's collapse window starts before its first update (task 30), and from there on
    # fewer than 40 tasks ran: the dip is the pretrained models', so its learning completes.
    assert [runs[s]["fate"] for s in (0, 1, 2)] == ["completes", "completes", "never starts"]
    assert runs[0]["run"] == str(batch / "all/paper/seed0")

    # One seed: its interval has zero width.
    only = improved["iterations"][0]["sus"]
    assert only == {"mean": 1.0, "lo": 1.0, "hi": 1.0}
    # Deterministic: the same runs give the same file.
    text = out.read_text()
    write_summary([batch / "all/paper", batch / "all/improved"], out)
    assert out.read_text() == text
    assert summary.multi_seed()


def test_format_summary_has_one_table_per_group_beside_the_paper(batch: Path, tmp_path: Path):
    text = format_summary(write_summary(batch, tmp_path / "s.json"))
    header = (
        "| Iterations | seeds | Task Count (mean [95% CI]) | SUS | n̄ | paper: Task Count "
        "| paper: SUS | paper: n̄ |"
    )
    assert text.count(header) == 2
    assert "**all / paper: seeds 0, 1, 2**" in text
    row0 = next(line for line in text.splitlines() if line.startswith("| 0 | 3/3 |"))
    assert row0.endswith("| 131 | 81.68% | 3.389 |")
    assert "| 36.7 [" in row0 and f"| {100 * np.mean([10 / 30, 25 / 30, 0.8]):.2f}% [" in row0
    assert "collapsed: 1/3 seeds" in text and "last 40 tasks: n̄ 2.950 [" in text


def test_mode_is_the_ablation_the_config_is():
    assert mode_label(_config(0, "paper")) == "paper"
    assert mode_label(_config(0, "improved")) == "improved"
    assert mode_label(_config(0, "paper") | {"learning": False}) == "no_learning"
    assert mode_label(_config(0, "paper") | {"sensing": "vision_only"}) == "vision_only"
    assert mode_label(_config(0, "improved") | {"learning": False}) == "improved+frozen"


def test_a_seed_twice_in_a_group_is_an_error_naming_both_runs(tmp_path: Path):
    from nesytamp.experiments.summary import SummaryError

    tasks = _run(5, lambda i: 0, {})
    a = write_run(tmp_path / "a", 3, "paper", tasks, [])
    b = write_run(tmp_path / "b", 3, "paper", tasks, [])
    with pytest.raises(SummaryError, match=f"seed 3 appears twice.*{a}.*{b}"):
        write_summary([a, b], tmp_path / "s.json")


# --------------------------------------------------------------------------- CLI and report


def _outcomes(root: Path) -> list[RunOutcome]:
    dirs = sorted(p.parent for p in root.rglob("metrics.json"))
    return [RunOutcome(str(d.relative_to(root)), str(d), "done") for d in dirs]


def test_cli_writes_and_prints_the_summary_for_several_seeds_only(
    batch: Path, capsys: pytest.CaptureFixture[str]
):
    outcomes = _outcomes(batch)
    failed = RunOutcome("all/paper/seed9", str(batch / "missing"), "failed", error="boom")
    path = summarise_batch([*outcomes, failed], batch)
    assert path == batch / "summary.json"
    data = json.loads(path.read_text())
    assert [g["seeds"] for g in data["groups"]] == [[0], [0, 1, 2]]  # the failed run left out
    printed = capsys.readouterr().out
    assert "Task Count (mean [95% CI])" in printed and "collapsed: 1/3 seeds" in printed
    table = [line for line in printed.splitlines() if line.startswith("|")]
    assert len(table) == 2 * 2 + 3 and all(line.endswith("|") for line in table)  # unwrapped
    single = [o for o in outcomes if o.key.endswith("seed0")]
    path.unlink()
    assert summarise_batch(single, batch) is None  # one seed per group: nothing written
    assert not path.exists() and capsys.readouterr().out == ""


def test_report_has_an_across_seeds_section_for_several_seeds(batch: Path, tmp_path: Path):
    dirs = sorted(p.parent for p in batch.rglob("metrics.json"))
    files = write_report(dirs, out=tmp_path / "report", episode=False)
    md = files.markdown.read_text()
    assert "## Across seeds" in md and "percentile bootstrap over seeds, 10,000 resamples" in md
    assert md.index("## Comparison") < md.index("## Across seeds") < md.index("## Run ")
    assert "### all / paper: seeds 0, 1, 2" in md and "### Every seed" in md
    assert "| Iterations | seeds | Task Count (mean [95% CI]) | SUS | n̄ |" in md
    # Every seed's row: seed, iterations, tasks, per-iteration figures, last 40, collapsed,
    # promoted updates, fate.
    assert "| all / paper | 0 | 2 | 60 | 30 / 30 | 33.3% / 80.0% |" in md
    assert "| yes (35.0% from task 10) | 1 | completes |" in md
    assert (
        "| all / paper | 2 | 1 | 50 | 50 | 80.0% |" in md
        and "| no (75.0% from task 10) | – | never starts |" in md
    )
    png = tmp_path / "report" / "report_assets" / "across_seeds_all.png"
    assert "(report_assets/across_seeds_all.png)" in md
    img = iio.imread(png)
    assert img.shape[1] > 600 and img.std() > 5  # a drawn figure
    page = files.html.read_text()
    assert "<h2>Across seeds</h2>" in page and 'alt="across seeds: all"' in page
    assert "report_assets/" not in page.split("<h2>Across seeds</h2>")[1].split("<h2>")[0]

    # One seed per (scenario, mode): no such section.
    single = [RunResults.load(batch / "all" / m / "seed0") for m in ("paper", "improved")]
    assert seeds_section(single, tmp_path / "one") == []


def test_a_runs_fate_is_read_in_order_frozen_collapse_no_update_iterations():
    from nesytamp.experiments.summary import run_fate

    assert run_fate(False, 4, 1, None, True) == "frozen"
    assert run_fate(True, 4, 4, 3, True) == "collapses"  # a collapse outweighs the rest
    assert run_fate(True, 4, 1, 0, False) == "never starts"
    assert run_fate(True, 4, 1, None, False) == "never starts"  # no updates.json
    assert run_fate(True, 4, 4, 3, False) == "completes"
    assert run_fate(True, 4, 3, 2, False) == "starves"


def test_a_collapse_after_the_first_update_is_the_learners():
    from nesytamp.experiments.summary import first_updated_task

    def task(i: int, ok: bool, version: str) -> dict:
        return {"index": i, "status": "success" if ok else "failed", "served": {"m": version}}

    tasks = [task(i, True, "v1") for i in range(20)] + [task(i, False, "v2") for i in range(20, 70)]
    assert first_updated_task(tasks) == 20
    assert first_updated_task(tasks[:20]) is None
    assert first_updated_task([]) is None


def test_a_run_that_fails_after_its_update_collapses(tmp_path: Path):
    from nesytamp.experiments.summary import seed_summary

    # Onset at task 10 (the fixture's config); the update serves from task 30 (iteration 1),
    # after which 45 tasks fail in a row.
    tasks = [(0, "success", 0)] * 30 + [(1, "failed", N_TH)] * 45
    d = write_run(tmp_path / "run", 0, "paper", tasks, [_event("promoted", 1)])
    s = seed_summary(RunResults.load(d))
    assert s.collapse.collapsed and s.fate == "collapses"


def test_summarize_writes_the_headline_table_into_a_file_between_its_markers(
    batch: Path, tmp_path: Path
):
    import datetime as dt

    from typer.testing import CliRunner

    from nesytamp.cli import app
    from nesytamp.experiments.summary_tables import HEADLINE_END, HEADLINE_START

    readme = tmp_path / "README.md"
    readme.write_text(f"# title\n\nbefore\n{HEADLINE_START}\nold table\n{HEADLINE_END}\nafter\n")
    r = CliRunner().invoke(
        app,
        ["summarize", str(batch), "--headline", str(readme), "--command", "make reproduce"],
    )
    assert r.exit_code == 0, r.output
    text = readme.read_text()
    assert "old table" not in text
    assert text.startswith("# title\n\nbefore\n") and text.endswith(f"{HEADLINE_END}\nafter\n")
    today = dt.datetime.now(dt.UTC).date().isoformat()
    caption = f"*`make reproduce`, {today}; code test; seeds 0, 1, 2.*"
    assert caption in text and "**all / paper: seeds 0, 1, 2**" in text
    assert (batch / "summary.json").is_file() and caption in (batch / "summary.md").read_text()
    # A second run replaces the block, it does not stack it.
    assert (
        CliRunner().invoke(app, ["summarize", str(batch), "--headline", str(readme)]).exit_code == 0
    )
    assert readme.read_text().count(HEADLINE_START) == 1 and caption not in readme.read_text()

    bare = tmp_path / "bare.md"
    bare.write_text("no markers here\n")
    r = CliRunner().invoke(app, ["summarize", str(batch), "--headline", str(bare)])
    assert r.exit_code != 0 and "headline markers" not in r.output
    assert "needs the lines" in r.output and bare.read_text() == "no markers here\n"
