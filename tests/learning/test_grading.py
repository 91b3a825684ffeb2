"""Label precision per rule against truth recorded by the harness."""

from __future__ import annotations

import ast
import math
from pathlib import Path

import pytest

import nesytamp.learning as learning_pkg
from nesytamp.domain import load_domain
from nesytamp.learning.backward import BackwardFlow
from nesytamp.learning.grading import (
    MissingTruthError,
    Precision,
    TruthLog,
    hex_angle_error,
    is_correct,
    precision,
)
from nesytamp.learning.rules.paper import CROSS_MODAL, FLIP_LOWEST
from nesytamp.learning.samples import Sample

from .traces import FORCE_POSE, worked_case

DOMAIN = load_domain()


def test_pose_label_within_one_millimetre() -> None:
    truth = TruthLog()
    truth.record_pose("r/1", (0.1, 0.2, 0.05, 0.0))
    near = Sample("vision_pose", "r/1", (0.1006, 0.2006, 0.05, 1.0), "x", "t")  # 0.85 mm
    far = Sample("vision_pose", "r/1", (0.1008, 0.2008, 0.05, 0.0), "x", "t")  # 1.13 mm
    assert is_correct(near, truth)
    assert not is_correct(far, truth)
    assert is_correct(far, truth, pose_tol_m=2e-3)
    # θ only when asked, modulo the hex's 60°: 1.0 rad is 0.047 rad from 60°.
    assert not is_correct(near, truth, theta_tol_rad=math.radians(2))
    assert is_correct(near, truth, theta_tol_rad=math.radians(3))
    assert hex_angle_error(0.01, math.pi / 3 - 0.01) == pytest.approx(0.02)


def test_precision_per_rule_on_the_worked_case() -> None:
    corrections = BackwardFlow(DOMAIN).process(worked_case(DOMAIN, target_aim_p=0.62))
    truth = TruthLog()
    truth.record_pose("rgbd/1", (0.1003, 0.2004, 0.05, 0.0))  # 0.36 mm from the force pose
    truth.record_predicate("rgbd/2", "target_aim", True)  # the flip to 0 was wrong
    truth.record_predicate("rgbd/2", "above_screw", True)
    got = precision(corrections.samples, truth)
    assert got == {CROSS_MODAL: (1, 1), FLIP_LOWEST: (0, 1)}
    assert got[CROSS_MODAL].value == 1.0 and math.isnan(Precision(0, 0).value)


def test_missing_truth_is_an_error_unless_skipped(tmp_path: Path) -> None:
    s = Sample("socketed", "ft/9", (1.0,), FLIP_LOWEST, "t")
    p = Sample("force_pose", "ft/8", FORCE_POSE.pose, CROSS_MODAL, "t")
    truth = TruthLog()
    with pytest.raises(MissingTruthError, match=r"'socketed'.*'ft/9'"):
        precision([s], truth)
    with pytest.raises(MissingTruthError, match="true pose"):
        precision([p], truth)
    assert precision([s, p], truth, skip_missing=True) == {}
    truth.record_predicate("ft/9", "socketed", True)
    truth.record_pose("ft/8", FORCE_POSE.pose)
    truth.save(tmp_path / "truth.json")
    again = TruthLog.load(tmp_path / "truth.json")
    assert again == truth
    assert precision([s, p], again) == {CROSS_MODAL: (1, 1), FLIP_LOWEST: (1, 1)}
    with pytest.raises(ValueError, match="4 finite"):
        truth.record_pose("x", (0.0, math.nan, 0.0, 0.0))


def test_labelling_code_never_reads_truth_or_oracles() -> None:
    """backward.py and updater.py must not import the grading truth nor the twin."""
    pkg = Path(learning_pkg.__file__).parent
    for name in ("backward.py", "updater.py"):
        path = pkg / name
        if not path.exists():
            continue
        tree = ast.parse(path.read_text())
        imported = {
            n.module if isinstance(n, ast.ImportFrom) else a.name
            for n in ast.walk(tree)
            if isinstance(n, ast.Import | ast.ImportFrom)
            for a in (n.names if isinstance(n, ast.Import) else [n])
        }
        bad = {m for m in imported if m and ("grading" in m or m.startswith("nesytamp.sim"))}
        assert not bad, f"{name} imports {bad}"
