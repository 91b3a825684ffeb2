"""``nesytamp sim demo`` writes a video of a removal and wrist RGB-D frames."""

from __future__ import annotations

import imageio.v3 as iio
import numpy as np
from typer.testing import CliRunner

from nesytamp.cli import app


def test_demo_writes_video_and_wrist_frames(tmp_path):
    out = tmp_path / "demo"
    result = CliRunner().invoke(app, ["sim", "demo", "--out", str(out), "--fps", "2"])
    assert result.exit_code == 0, result.output
    assert "removed s1" in result.output
    videos = list(out.glob("removal.*"))
    assert len(videos) == 1
    frames = iio.imread(videos[0], index=None)
    assert frames.shape[0] >= 15  # ~9 s of robot time at 2 fps
    assert frames.shape[1:3] == (360, 480)
    # The arm moves: first and last frames differ.
    assert not np.array_equal(frames[0], frames[len(frames) // 2])
    for stage in ("above", "after"):
        rgb = iio.imread(out / f"wrist_{stage}_rgb.png")
        depth = iio.imread(out / f"wrist_{stage}_depth.png")
        assert rgb.shape[:2] == depth.shape[:2] == (384, 384)
    assert "removed=True" in (out / "summary.txt").read_text()


def test_demo_rejects_an_unknown_preset(tmp_path):
    result = CliRunner().invoke(app, ["sim", "demo", "--out", str(tmp_path), "--disturbance", "x"])
    assert result.exit_code == 2
    assert "unknown disturbance preset" in result.output
