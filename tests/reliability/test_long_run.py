"""The long run (fast subset: a few tasks with an update threshold low enough to learn)."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from tests.reliability import long_run


def test_rss_is_read_from_proc_and_the_slope_is_per_1000_tasks() -> None:
    assert 1.0 < long_run.rss_mb() <= long_run.peak_rss_mb()
    assert long_run.slope_per_1000([(0, 100.0), (500, 105.0), (1000, 110.0)]) == pytest.approx(10.0)
    assert long_run.slope_per_1000([(10, 50.0)]) == 0.0


@pytest.mark.slow
def test_a_short_run_learns_and_loses_no_sample(pretrained: Path, tmp_path: Path) -> None:
    # The session's real pretraining (shared with the forward-flow faults test); threshold 3
    # and the paper's worked case (camera_up: each task replans once, giving a cross-modal
    # sample) so that updates run within the few tasks. (Under `all` the first 15 tasks have
    # no camera displacement and good models replan in none of the first four.)
    log = tmp_path / "progress.log"
    result = long_run.long_run_family(
        4,
        seed=0,
        pretrained=pretrained,
        out=tmp_path / "run",
        log=log,
        threshold=3,
        mode="paper",
        scenario="camera_up",
    )
    assert result.clean, result.summary()
    f = result.figures
    assert result.cases == f["tasks"] == 4
    assert f["updates"] >= 1, result.notes
    assert f["samples_acknowledged"] == f["samples_in_buffer"] > 0
    assert f["rss_end_mb"] > 0 and f["gap_max_s"] >= f["task_wall_max_s"] > 0
    lines = [ln.split(" ", 1)[1] for ln in log.read_text().splitlines()]  # without the time
    assert lines[0].startswith("start: 4 tasks") and lines[-1].startswith("end: ")
    assert [ln.split()[1] for ln in lines if ln.startswith("tasks ")] == [
        f"{k}/4" for k in (1, 2, 3, 4)
    ]
    saved = json.loads((tmp_path / "run" / "long_run.json").read_text())
    # The disk curve: one sample per task here, the store's size and records held/dropped.
    assert [row[0] for row in saved["disk"]] == [1, 2, 3, 4]
    assert all(row[1] > 0 and row[2] > 0 for row in saved["disk"])
    assert f["records_held"] == saved["disk"][-1][2] and f["disk_sensors_peak_mb"] > 0
    assert any("sensor store under the retention policy" in n for n in result.notes)
