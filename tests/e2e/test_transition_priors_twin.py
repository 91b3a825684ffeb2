"""Transition priors on the twin: the improved mode learns them from its own verified tasks,
fuses them into its vision preconditions, records both parts in the trace, and does so the same
way for the same seed.

A dozen and a half tasks under coarse-pose noise with the shipped models, learning frozen (no
model update can interfere): every successful task gives geometry's verdicts; once a key has
``min_evidence`` of them its prior is used.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import json
from pathlib import Path

import pytest

from nesytamp.experiments.closed_loop import ClosedLoopRun, RunConfig
from nesytamp.learning.training.priors import TransitionPriors

TASKS = 16


def _run(pretrained: Path, out: Path, mode: str = "improved") -> ClosedLoopRun:
    config = RunConfig(
        seed=3,
        scenario="coarse",
        max_tasks=TASKS,
        learning=False,
        mode=mode,
        pretrained=str(pretrained),
    )
    run = ClosedLoopRun(config, out)
    run.run()
    return run


def _fused(out: Path) -> list[dict]:
    values = []
    for line in (out / "traces.jsonl").read_text().splitlines():
        for step in json.loads(line)["steps"]:
            values += [v for v in step["preconditions"].values() if "prior" in v]
    return values


@pytest.mark.slow
def test_the_improved_mode_learns_and_fuses_transition_priors(
    pretrained: Path, tmp_path: Path
) -> None:
    run = _run(pretrained, tmp_path / "a")
    priors = TransitionPriors.load(tmp_path / "a" / "priors.json")
    table = {(r["predicate"], r["after"], r["pose_modality"]): r for r in priors.table()}
    # Every task aligns by Mate_vision and verifies its Insert: the aim after Mate_vision is
    # judged once per successful task whose verified pose the disagreement check trusts (it
    # distrusts a vision pose whose height is > 2 mm off the layout's: 3 of 16 here), and on
    # the nominal camera it mostly held (11 of 13 here: the coarse pose's height and tilt error
    # make a vision aim miss now and then).
    assert all(r.status == "success" for r in run.records)
    after_mate = table[("target_aim", "Mate_vision", "vision")]
    assert after_mate["n"] >= TASKS // 2 and after_mate["used"]
    assert after_mate["prior"] > 0.7
    # Over the coarse pose (3 mm sigma), an aim is rare.
    assert table[("target_aim", "Move", "symbolic")]["prior"] < 0.3

    fused = _fused(tmp_path / "a")
    assert fused, "no value was fused although a key reached min_evidence"
    for v in fused:
        assert 0.05 <= v["prior"] <= 0.95 and 0.0 <= v["p_true"] <= 1.0
        assert v["value"] == (v["p_true"] >= 0.5)  # the formula: unit tests
    # The run's figures count each fused input once (a value reused without motion appears at
    # several steps of the trace), and the decisions the prior turned, graded by the oracle.
    unique = {(v["input_ref"], v["name"]): v for v in fused}
    figures = json.loads((tmp_path / "a" / "metrics.json").read_text())["transition_priors"]
    assert figures["fused"] == len(unique)
    turned = [v for v in unique.values() if v["value"] != (v["p_model"] >= 0.5)]
    assert figures["turned"] == figures["turned_graded"] == len(turned)
    assert 0 <= figures["turned_right"] <= figures["turned"]

    # Same seed, same tasks, same priors, same decisions.
    _run(pretrained, tmp_path / "b")
    assert (tmp_path / "b" / "priors.json").read_text() == (
        tmp_path / "a" / "priors.json"
    ).read_text()
    for a, b in zip(
        (tmp_path / "a" / "tasks.jsonl").read_text().splitlines(),
        (tmp_path / "b" / "tasks.jsonl").read_text().splitlines(),
        strict=True,
    ):
        ra, rb = json.loads(a), json.loads(b)
        for timing in ("wall_s", "wall_perception_s"):  # wall time is the machine's
            ra.pop(timing), rb.pop(timing)
        assert ra == rb

    # The paper mode keeps the classifier's own values.
    _run(pretrained, tmp_path / "paper", mode="paper")
    assert _fused(tmp_path / "paper") == []
    assert not (tmp_path / "paper" / "priors.json").exists()
