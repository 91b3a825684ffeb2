"""``nesytamp eval-perception`` at a tiny scale: fresh twin data per scenario scored by the served
models, the figures agree with the models' own outputs, and the report states each accuracy
with its interval."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from nesytamp.perception.registry import ModelRegistry
from nesytamp.perception.specs import MODEL_SPECS
from nesytamp.perception.store import SensorStore
from nesytamp.pretraining.evaluate import (
    SCENARIOS,
    EvalConfig,
    evaluate_perception,
    markdown_report,
    wilson_interval,
)
from nesytamp.pretraining.jobs import model_rows
from nesytamp.pretraining.pretrain import pretrain
from tests.perception.test_pretrain import TINY

TINY_EVAL = EvalConfig(n_vision=12, n_probe=2, n_insert=3, n_unscrew=1, workers=1)


@pytest.fixture(scope="module")
def evaluated(tmp_path_factory: pytest.TempPathFactory):
    root = tmp_path_factory.mktemp("eval")
    pretrain(root / "pre", replace(TINY, n_unscrew=2), seed=0, overwrite=True)
    registry = ModelRegistry(root / "pre" / "models")
    results = evaluate_perception(
        registry, root / "work", TINY_EVAL, seed=0, scenarios=SCENARIOS[:1]
    )
    return registry, root / "work", results


def test_every_model_is_scored_on_fresh_data(evaluated) -> None:
    _, _, results = evaluated
    nominal = results["nominal"]
    assert sorted(k for k in nominal if not k.startswith("_")) == sorted(MODEL_SPECS)
    for name in ("above_screw", "target_aim"):
        assert nominal[name]["n"] == TINY_EVAL.n_vision
        assert 0.0 <= nominal[name]["accuracy"] <= 1.0
        assert 0.0 <= nominal[name]["ece"] <= 1.0
    assert nominal["force_pose"]["n"] == TINY_EVAL.n_probe
    assert np.isfinite(nominal["vision_pose"]["err_xy_mm_median"])
    assert results["_versions"]["target_aim"]["version"] == "v0001"


def test_accuracy_is_the_share_of_frames_the_model_gets_right(evaluated) -> None:
    registry, work, results = evaluated
    rows = [json.loads(line) for line in (work / "nominal" / "labels.jsonl").open()]
    model = registry.current("target_aim")
    right = []
    with SensorStore(work / "nominal" / "sensors.sqlite") as store:
        for r in model_rows("target_aim", [{**r, "split": "test"} for r in rows], "test"):
            st = store.get(r["ref"])
            p1 = model.proba(model.spec.featurise(st.arrays, st.meta))[1]
            right.append((p1 >= 0.5) == (r["labels"]["target_aim"][0] >= 0.5))
    assert results["nominal"]["target_aim"]["accuracy"] == pytest.approx(np.mean(right))


def test_report_gives_each_accuracy_with_its_interval(evaluated) -> None:
    _, _, results = evaluated
    text = markdown_report(results, None, seed=0)
    acc = results["nominal"]["above_screw"]["accuracy"]
    lo, hi = wilson_interval(acc, TINY_EVAL.n_vision)
    row = next(line for line in text.splitlines() if line.startswith("| nominal | above_screw |"))
    assert f"{100 * acc:.1f} %" in row and f"{100 * lo:.1f}-{100 * hi:.1f} %" in row


def test_wilson_interval() -> None:
    lo, hi = wilson_interval(0.98, 1800)
    assert lo == pytest.approx(0.97244, abs=1e-5) and hi == pytest.approx(0.98552, abs=1e-5)
    lo_small, hi_small = wilson_interval(0.98, 600)
    assert lo_small < lo and hi_small > hi  # fewer samples, wider interval
    assert wilson_interval(1.0, 50)[1] == 1.0 and wilson_interval(1.0, 50)[0] < 1.0
    with pytest.raises(ValueError, match="n must be > 0"):
        wilson_interval(0.5, 0)
    with pytest.raises(ValueError, match="accuracy must be in"):
        wilson_interval(1.5, 10)
