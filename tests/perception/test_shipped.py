"""The pretrained models shipped in the package: they load against the current specs (a spec
change without ``make shipped-models`` fails here), they are what a seed-0 pretraining records,
and installing them is all or nothing."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from nesytamp.perception.checkpoint import CheckpointError
from nesytamp.perception.registry import ModelRegistry
from nesytamp.perception.shipped import (
    INSTALLED_MANIFEST,
    SHIPPED_DIR,
    ShippedModelsError,
    install_shipped,
    shipped_available,
    shipped_manifest,
    shipped_seed,
    verify_shipped,
)
from nesytamp.perception.specs import MODEL_SPECS
from nesytamp.pretraining.config import PretrainConfig, PretrainError
from nesytamp.pretraining.pretrain import pretrain, regenerate_data
from tests.perception.test_pretrain import TINY


def test_every_model_is_shipped_and_loads_against_the_current_spec() -> None:
    assert shipped_available()
    versions = verify_shipped()
    assert sorted(versions) == sorted(MODEL_SPECS)
    manifest = shipped_manifest()
    assert shipped_seed() == manifest["seed"] == 0
    # The manifest is the pretraining run's: it served exactly these versions, trained with
    # the default configuration's sample counts.
    assert manifest["versions"] == versions
    default = PretrainConfig()
    assert manifest["config"]["n_vision"] == default.n_vision
    assert manifest["config"]["n_probe"] == default.n_probe
    registry = ModelRegistry(SHIPPED_DIR / "models")
    report = json.loads((SHIPPED_DIR / "report.json").read_text())
    for name, version in versions.items():
        card = registry.card(name, version)
        assert card.lineage == {"source": "pretrain", "seed": 0}, name
        assert card.parent_version is None
        assert report[name]["version"] == version


def test_install_copies_the_models_and_refuses_an_existing_registry(tmp_path: Path) -> None:
    versions = install_shipped(tmp_path / "pre")
    shipped, installed = (
        ModelRegistry(SHIPPED_DIR / "models"),
        ModelRegistry(tmp_path / "pre/models"),
    )
    for name, version in versions.items():
        a = shipped.current(name).module.state_dict()
        b = installed.current(name).module.state_dict()
        assert installed.current_version(name) == version
        assert all(torch.equal(v, b[k]) for k, v in a.items()), name
    assert json.loads((tmp_path / "pre" / INSTALLED_MANIFEST).read_text())["seed"] == 0
    assert (tmp_path / "pre/report.json").is_file()
    assert [p.name for p in (tmp_path / "pre").iterdir() if p.name.startswith(".")] == []
    with pytest.raises(ShippedModelsError, match="exists"):
        install_shipped(tmp_path / "pre")


def test_a_corrupt_shipped_set_installs_nothing(tmp_path: Path) -> None:
    root = tmp_path / "shipped"
    shutil.copytree(SHIPPED_DIR, root)
    weights = root / "models/socketed/v0001/weights.safetensors"
    raw = bytearray(weights.read_bytes())
    raw[-3] ^= 0xFF  # one flipped byte in a tensor: the card's hash no longer matches
    weights.write_bytes(bytes(raw))
    with pytest.raises(CheckpointError, match="socketed"):
        install_shipped(tmp_path / "pre", root)
    assert not (tmp_path / "pre" / "models").exists()
    raw[-3] ^= 0xFF
    weights.write_bytes(bytes(raw))
    shutil.rmtree(root / "models/vision_pose")
    with pytest.raises(ShippedModelsError, match="vision_pose"):
        verify_shipped(root)


@pytest.mark.slow
def test_regenerated_data_is_the_data_the_models_were_trained_on(tmp_path: Path) -> None:
    pretrain(tmp_path, TINY, seed=5)
    labels = (tmp_path / "data/labels.jsonl").read_text()
    with pytest.raises(PretrainError, match="exists"):
        regenerate_data(tmp_path, TINY, seed=5)
    shutil.rmtree(tmp_path / "data")
    assert regenerate_data(tmp_path, TINY, seed=5) == dict.fromkeys(sorted(MODEL_SPECS), True)
    assert (tmp_path / "data/labels.jsonl").read_text() == labels
    manifest = json.loads((tmp_path / "data/manifest.json").read_text())
    assert manifest["seed"] == 5 and manifest["versions"]["socketed"] == "v0001"
    # Another seed draws other data: the check says so, model by model.
    shutil.rmtree(tmp_path / "data")
    match = regenerate_data(tmp_path, replace(TINY), seed=6)
    assert not any(match.values())
    assert not (tmp_path / ".data-partial").exists()
