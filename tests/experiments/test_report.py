"""The report of a real (tiny) run: regenerated from the run's files alone, self-contained
HTML, the episode film re-simulated from the run, checked in headless Chromium."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest

from nesytamp.experiments.episode import MAX_GIF_BYTES, pick_episode
from nesytamp.experiments.report import tasks_until_full_sus, write_report

CHROMIUM = Path("/usr/bin/chromium")
# What a report needs of a run: no buffer, no sensor store, no truth log.
REPORT_INPUTS = ("config.json", "tasks.jsonl", "traces.jsonl", "metrics.json", "updates.json")


@pytest.fixture(scope="module")
def reported(tiny_run: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A copy of the tiny run holding only what a report reads, and its report."""
    d = tmp_path_factory.mktemp("reported") / "run"
    d.mkdir()
    for name in REPORT_INPUTS:
        shutil.copy(tiny_run / name, d / name)
    shutil.copytree(tiny_run / "models", d / "models")  # the episode replays these versions
    write_report([d])
    return d


def test_report_is_written_from_the_files_alone(reported: Path):
    md = (reported / "report.md").read_text()
    assert "| Iterations | Task Count | SUS | n̄ | paper: Task Count | paper: SUS | paper: n̄ |" in md
    assert "| 0 | 2 |" in md and "| 131 | 81.68% | 3.389 |" in md
    assert "Oracle-graded removal rate" in md and "Update log" in md
    assert "Settings: seed " in md and "update threshold" in md  # the table's footnote
    for name in ("sus", "replans", "pose", "precision"):
        png = reported / "report_assets" / f"{name}.png"
        assert f"(report_assets/{name}.png)" in md
        img = iio.imread(png)
        assert img.shape[0] > 200 and img.shape[1] > 600 and img.std() > 5  # a drawn figure


def test_episode_is_the_recorded_task_re_simulated(reported: Path):
    meta = json.loads((reported / "report_assets" / "episode.json").read_text())
    tasks = [json.loads(x) for x in (reported / "tasks.jsonl").read_text().splitlines()]
    assert meta["task_index"] == pick_episode(tasks)
    assert meta["matches"], meta  # same seed, same served versions → the same task
    assert meta["replayed"] == meta["recorded"]
    assert meta["recorded"]["replans"] > 0
    gif = reported / "report_assets" / "episode.gif"
    assert gif.stat().st_size <= MAX_GIF_BYTES
    frames = iio.imread(gif, index=None)
    assert frames.shape[0] == meta["frames"] >= 8
    assert frames[0].std() > 5 and not np.array_equal(frames[0], frames[-1])  # the robot moved


def test_html_is_self_contained(reported: Path):
    page = (reported / "report.html").read_text()
    srcs = re.findall(r'src="([^"]*)"', page)
    assert len(srcs) == 5  # four figures and the film
    assert all(s.startswith(("data:image/png;base64,", "data:image/gif;base64,")) for s in srcs)
    assert "<link" not in page and "<script" not in page
    assert not re.search(r"(?:href|src)=\"(?:https?:|file:|//)", page)
    assert "<td>81.68%</td>" in page


def test_report_reuses_its_film_and_compares_runs(reported: Path, tiny_run: Path, tmp_path: Path):
    gif = reported / "report_assets" / "episode.gif"
    before = gif.stat().st_mtime_ns
    write_report([reported])  # regenerated: the film of the same task is kept, not re-shot
    assert gif.stat().st_mtime_ns == before
    files = write_report([tiny_run, reported], out=tmp_path, episode=False)
    md = files.markdown.read_text()
    assert md.startswith("# nesytamp report: 2 runs") and "## Comparison" in md
    assert "| tasks until SUS 100 % |" in md and "| n̄ (last) |" in md
    assert f"|  | {tiny_run.name} | {reported.name} |" in md  # one column per run
    assert md.count("## Run ") == 2


def test_runs_with_the_same_name_are_named_by_their_path_below_the_common_directory(
    tiny_run: Path, tmp_path: Path
):
    import shutil

    a, b = tmp_path / "lighting" / "paper" / "seed0", tmp_path / "camera" / "paper" / "seed0"
    for d in (a, b):
        shutil.copytree(tiny_run, d)
    md = write_report([a, b], out=tmp_path / "out", episode=False).markdown.read_text()
    assert "|  | lighting/paper/seed0 | camera/paper/seed0 |" in md


def test_tasks_until_full_sus_counts_the_tasks_before_the_first_perfect_iteration():
    rows = [{"tasks": 5, "sus": 0.8}, {"tasks": 7, "sus": 1.0}, {"tasks": 3, "sus": 1.0}]
    assert tasks_until_full_sus(rows) == 5
    assert tasks_until_full_sus(rows[:1]) is None


def _chromium(*args: str, tmp: Path) -> subprocess.CompletedProcess:
    flags = [
        "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync",
        f"--user-data-dir={tmp / 'profile'}",
    ]  # fmt: skip
    return subprocess.run(
        [str(CHROMIUM), *flags, *args], capture_output=True, text=True, timeout=120, check=True
    )


def test_report_renders_in_headless_chromium(reported: Path, tmp_path: Path):
    assert CHROMIUM.exists(), "Debian's chromium is missing: `make chromium` installs it"
    page = (reported / "report.html").resolve().as_uri()
    shot = tmp_path / "report.png"
    _chromium(f"--screenshot={shot}", "--window-size=1280,2000", page, tmp=tmp_path)
    img = iio.imread(shot)
    assert img.shape[:2] == (2000, 1280)
    assert img.std() > 20  # not blank: text, tables and figures
    assert (img[..., :3] < 80).all(axis=-1).mean() > 0.01  # dark pixels: text is drawn
    dom = _chromium("--dump-dom", page, tmp=tmp_path).stdout
    assert "Task Count" in dom and "81.68%" in dom and "data:image/gif;base64," in dom


def test_a_mode_with_transition_priors_reports_what_they_turned(
    tiny_pretrained: Path, tiny_run: Path, tmp_path: Path
):
    from nesytamp.experiments.closed_loop import ClosedLoopRun, RunConfig

    improved = tmp_path / "improved"
    config = RunConfig(
        seed=1,
        scenario="coarse",
        max_tasks=2,
        n_th=3,
        mode="improved",
        learning=False,
        pretrained=str(tiny_pretrained),
    )
    ClosedLoopRun(config, improved).run()
    figures = json.loads((improved / "metrics.json").read_text())["transition_priors"]
    assert set(figures) == {"fused", "turned", "turned_graded", "turned_right"}
    assert (improved / "priors.json").exists()
    md = write_report([tiny_run, improved], out=tmp_path / "out", episode=False).markdown
    text = md.read_text()
    cell = (
        f"{figures['turned']} ({figures['turned_right']} of {figures['turned_graded']} graded)"
        f" / {figures['fused']}"
    )
    # The paper run has no priors: "–"; the improved run its measured figures.
    assert f"| transition priors: decisions turned (right) / fused | – | {cell} |" in text
    assert "**Transition priors**" in text
