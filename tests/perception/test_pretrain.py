"""``pretrain`` end to end at a tiny scale: data on disk in the documented format, every model
registered and served, and the same seed gives the same data and the same weights, with one
worker or two."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest
import torch

from nesytamp.perception.registry import ModelRegistry
from nesytamp.perception.specs import MODEL_SPECS
from nesytamp.perception.training import TrainConfig
from nesytamp.pretraining.config import PretrainConfig, PretrainError
from nesytamp.pretraining.pretrain import pretrain

TINY = PretrainConfig(
    n_vision=16,
    n_probe=2,
    n_insert=2,
    n_unscrew=1,
    n_vision_mount=8,
    chunk={"vision": 8, "probe": 1, "insert": 1, "unscrew": 1, "vision_mount": 8},
    test_every=2,
    workers=1,
    train={n: TrainConfig(epochs=2, batch_size=8) for n in MODEL_SPECS},
)


@pytest.mark.slow
def test_tiny_pretrain_is_complete_and_deterministic(tmp_path):
    a = pretrain(tmp_path / "a", TINY, seed=3)
    # Two workers run the jobs in another order (training overlaps the contact data): the
    # same seed must still give the same data and the same weights.
    pretrain(tmp_path / "b", replace(TINY, workers=2), seed=3)
    rows = [
        json.loads(line) for line in (tmp_path / "a/data/labels.jsonl").read_text().splitlines()
    ]
    assert {r["kind"] for r in rows} == {"rgbd", "force_probe", "insert", "unscrew"}
    assert {r["split"] for r in rows} == {"train", "test"}
    assert all(set(r) >= {"ref", "kind", "job", "split", "labels", "truth"} for r in rows)
    rows_b = (tmp_path / "b/data/labels.jsonl").read_text()
    assert rows_b == (tmp_path / "a/data/labels.jsonl").read_text()  # same data, same refs
    manifest = json.loads((tmp_path / "a/data/manifest.json").read_text())
    # rgbd train: one of the two vision chunks (the other is held out) + the mounting chunk.
    assert manifest["seed"] == 3 and manifest["counts"]["rgbd"]["train"] == 16
    mount = [r for r in rows if r["job"].startswith("vision_mount-")]
    assert len(mount) == 8 and not any("vision_pose" in r["labels"] for r in mount)
    # The geometry classifiers were fitted to the frames' oracle geometry too.
    report = json.loads((tmp_path / "a/report.json").read_text())
    for name in ("target_aim", "above_screw"):
        assert "train_err_uv_mm_median" in report[name]["train"], name
    assert "train_err_uv_mm_median" not in report["socketed"]["train"]
    reg_a, reg_b = ModelRegistry(tmp_path / "a/models"), ModelRegistry(tmp_path / "b/models")
    for name in MODEL_SPECS:
        assert a.versions[name] == "v0001"
        sa = reg_a.current(name).module.state_dict()
        sb = reg_b.current(name).module.state_dict()
        assert all(torch.equal(v, sb[k]) for k, v in sa.items()), name
    with pytest.raises(PretrainError, match="exists"):
        pretrain(tmp_path / "a", TINY, seed=3)
