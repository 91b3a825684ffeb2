"""The learning-mode table the experiment harness reads."""

from __future__ import annotations

from pathlib import Path

import pytest

from nesytamp.domain import load_domain
from nesytamp.experiments.modes import (
    MODES,
    capture_tolerance,
    learning_mode,
    make_mode_anchor,
    make_replay,
    primitive_config,
    rule_options,
)
from nesytamp.learning.backward import BackwardFlow
from nesytamp.learning.buffer import SampleBuffer
from nesytamp.learning.samples import model_kinds
from nesytamp.perception.registry import ModelRegistry
from nesytamp.perception.store import SensorStore
from tests.learning.test_replay import _pretrain_run

DOMAIN = load_domain()


def test_paper_and_improved_rows() -> None:
    paper, improved = learning_mode("paper"), learning_mode("improved")
    assert (paper.rules, paper.gate, paper.replay, paper.explore_after_failed_alignments) == (
        "paper", False, False, 0,
    )  # fmt: skip
    assert (improved.rules, improved.gate, improved.replay) == ("improved", True, True)
    assert improved.explore_after_failed_alignments >= 1
    assert improved.trust_exploration and not paper.trust_exploration
    assert improved.anchor_per_model > 0 and paper.anchor_per_model == 0
    with pytest.raises(KeyError, match="known"):
        learning_mode("better")


def test_every_mode_builds_its_backward_flow(tmp_path: Path) -> None:
    from nesytamp.sim.pack import PackLayout

    tol = capture_tolerance(PackLayout())
    assert tol == pytest.approx(0.001)  # the M6 socket: 0.15 mm clearance + 0.85 mm chamfer
    with SensorStore(tmp_path / "s.sqlite") as store:
        for mode in MODES.values():
            flow = BackwardFlow(
                DOMAIN, mode.rules, **rule_options(mode, store=store, capture_tolerance_m=tol)
            )
            assert flow.name == mode.rules
            cfg = primitive_config(mode)
            assert cfg.explore_after_failed_alignments == mode.explore_after_failed_alignments
            assert cfg.insert_floor_from_coarse == mode.insert_floor_from_coarse
            assert cfg.vision_refinements == mode.vision_refinements
    assert learning_mode("improved").insert_floor_from_coarse
    assert not learning_mode("paper").insert_floor_from_coarse
    assert learning_mode("improved").vision_refinements == 1
    assert learning_mode("paper").vision_refinements == 0  # the paper's single look


def test_make_replay_copies_the_pretraining_slice_into_the_run_store(tmp_path: Path) -> None:
    refs = _pretrain_run(tmp_path / "pre")
    kinds = {"socketed": model_kinds(DOMAIN.neural())["socketed"]}
    buf = SampleBuffer(tmp_path / "b.sqlite", kinds)
    try:
        with SensorStore(tmp_path / "run.sqlite") as store:
            assert make_replay(learning_mode("paper"), buf, store, tmp_path / "pre", 0) is None
            res = make_replay(learning_mode("improved"), buf, store, tmp_path / "pre", 0)
            assert res is not None and res.holdout_every == 5 and res.capacity == 75
            replayed = res("socketed")
            assert len(replayed) == len(refs) - 1  # all train rows (fewer than 75)
            assert all(s.input_ref in store for s in replayed)
    finally:
        buf.close()


def test_make_mode_anchor_draws_apart_from_the_replay_slice(tmp_path: Path) -> None:
    _pretrain_run(tmp_path / "pre", n=100)
    kinds = {"socketed": model_kinds(DOMAIN.neural())["socketed"]}
    buf = SampleBuffer(tmp_path / "b.sqlite", kinds)
    registry = ModelRegistry(tmp_path / "models")
    try:
        with SensorStore(tmp_path / "run.sqlite") as store:
            paper, improved = learning_mode("paper"), learning_mode("improved")
            assert make_mode_anchor(paper, registry, buf, store, tmp_path / "pre", 0) is None
            replay = make_replay(improved, buf, store, tmp_path / "pre", 0)
            assert replay is not None
            anchor = make_mode_anchor(improved, registry, buf, store, tmp_path / "pre", 0, replay)
            assert anchor is not None and anchor.tolerance_points == 1.0
            replayed = {s.input_ref for s in replay.pretrain["socketed"]}
            anchored = {s.input_ref for s in anchor.samples["socketed"]}
            # 99 train rows: 75 replayed, the other 24 (fewer than the 300 asked) anchor.
            assert len(replayed) == 75 and len(anchored) == 24 and not replayed & anchored
            assert all(ref in store for ref in anchored)
    finally:
        buf.close()
