"""The return to nominal: pretrained vs final models on the same nominal tasks and frames."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from nesytamp.experiments.closed_loop import ClosedLoopRun, RunConfig
from nesytamp.experiments.forgetting import FIRST_TASK, ForgettingError, perception_scores
from nesytamp.experiments.protocol import run_protocol
from nesytamp.perception.registry import ModelRegistry
from nesytamp.perception.specs import MODEL_SPECS


@pytest.fixture(scope="module")
def pretrained(tiny_pretrained: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The tiny pretraining with every other row marked "test": it is one data chunk per
    generator, so it has no held-out split to score on (these tests check the mechanics of
    the measurement, not the models)."""
    out = tmp_path_factory.mktemp("scored") / "pretrain"
    shutil.copytree(tiny_pretrained, out)
    labels = out / "data" / "labels.jsonl"
    rows = [json.loads(line) for line in labels.read_text().splitlines()]
    rows = [{**r, "split": "test" if i % 2 else r["split"]} for i, r in enumerate(rows)]
    labels.write_text("".join(json.dumps(r) + "\n" for r in rows))
    return out


def test_frozen_run_forgets_nothing(pretrained: Path, tmp_path: Path) -> None:
    # Same models on both sides, same tasks, same seeds: every difference must be exactly 0.
    config = RunConfig(
        seed=2, scenario="camera", max_tasks=1, n_th=3, learning=False,
        pretrained=str(pretrained), return_nominal=2,
    )  # fmt: skip
    run_protocol(ClosedLoopRun(config, tmp_path / "run"))
    result = json.loads((tmp_path / "run" / "forgetting.json").read_text())
    assert result["tasks"] == 2 and result["first_task"] == FIRST_TASK
    assert result["before"]["loop"]["tasks"] == result["after"]["loop"]["tasks"] == 2
    assert set(result["before"]["perception"]) == set(MODEL_SPECS)
    assert all(v == 0.0 for v in result["forgetting"].values()), result["forgetting"]
    # The report shows it, and the frozen sub-runs are not taken for runs of their own.
    from nesytamp.experiments.cli import expand_run_dirs
    from nesytamp.experiments.report import write_report

    assert expand_run_dirs([tmp_path]) == [tmp_path / "run"]
    files = write_report([tmp_path / "run"], episode=False)
    text = files.markdown.read_text()
    assert "Return to nominal: forgetting" in text and "| SUS |" in text
    for side in ("before", "after"):
        tasks = [
            json.loads(line)
            for line in (tmp_path / "run" / "return_nominal" / side / "tasks.jsonl")
            .read_text()
            .splitlines()
        ]
        assert [t["index"] for t in tasks] == [FIRST_TASK, FIRST_TASK + 1]


def test_after_scores_the_final_versions(pretrained: Path, tmp_path: Path) -> None:
    config = RunConfig(
        seed=3, scenario="camera", max_tasks=4, n_th=3, threshold=1, sync_updates=True,
        pretrained=str(pretrained), return_nominal=1,
    )  # fmt: skip
    run_protocol(ClosedLoopRun(config, tmp_path / "run"))
    result = json.loads((tmp_path / "run" / "forgetting.json").read_text())
    final = ModelRegistry(tmp_path / "run" / "models")
    pre = ModelRegistry(pretrained / "models")
    for name in MODEL_SPECS:
        assert result["after"]["perception"][name]["version"] == final.current_version(name)
        assert result["before"]["perception"][name]["version"] == pre.current_version(name)
    # Whether the tiny models' 4 tasks yield samples (successes after a replan) depends on the
    # pretraining; the version checks above hold either way, the served check where updated.
    updated = [n for n in MODEL_SPECS if final.current_version(n) != pre.current_version(n)]
    # The "after" frozen run served the final versions.
    (task,) = [
        json.loads(line)
        for line in (tmp_path / "run" / "return_nominal" / "after" / "tasks.jsonl")
        .read_text()
        .splitlines()
    ]
    assert all(task["served"][n] == final.current_version(n) for n in updated)


def test_missing_pretraining_data_is_named(tmp_path: Path, tiny_pretrained: Path) -> None:
    with pytest.raises(ForgettingError, match="no pretraining data"):
        perception_scores(tiny_pretrained / "models", tmp_path)
    with pytest.raises(ForgettingError, match="no test rows"):
        perception_scores(tiny_pretrained / "models", tiny_pretrained)


def test_return_nominal_must_be_a_count() -> None:
    with pytest.raises(ValueError, match="return_nominal"):
        RunConfig(return_nominal=-1)
