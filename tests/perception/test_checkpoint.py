"""Checkpoints: exact round trips; everything that is not a sound checkpoint is refused."""

from __future__ import annotations

import hashlib
import json
import os
import pickle
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import safetensors.torch
import torch

from nesytamp.perception.checkpoint import (
    CARD_FILE,
    WEIGHTS_FILE,
    CheckpointError,
    ModelCard,
    load_checkpoint,
    save_checkpoint,
    tensor_table,
)
from nesytamp.perception.specs import MODEL_SPECS
from tests.perception import synth


def _card(name: str, version: str = "v0001") -> ModelCard:
    return ModelCard(
        model=name,
        version=version,
        parent_version=None,
        created="2026-01-01T00:00:00+00:00",
        training_data_hash="0" * 64,
        metrics={"loss": 0.5},
        spec=MODEL_SPECS[name].card_info(),
        train_config={"kind": "test"},
        code_version="test",
    )


def _saved(tmp_path: Path, name: str = "socketed", seed: int = 0) -> tuple[Path, dict]:
    torch.manual_seed(seed)
    state = MODEL_SPECS[name].build().state_dict()
    return save_checkpoint(tmp_path / name / "v0001", state, _card(name)), state


def _rewrite_weights(d: Path, blob: bytes, tensors: dict | None = None) -> None:
    """Replace the weights and make the card agree with them (sha256, tensor table), so only
    the content itself can give the file away."""
    (d / WEIGHTS_FILE).write_bytes(blob)
    card = json.loads((d / CARD_FILE).read_text())
    card["weights_sha256"] = hashlib.sha256(blob).hexdigest()
    if tensors is not None:
        card["tensors"] = tensors
    (d / CARD_FILE).write_text(json.dumps(card))


@pytest.mark.parametrize("name", sorted(MODEL_SPECS))
def test_round_trip_gives_identical_outputs(tmp_path, name):
    spec = MODEL_SPECS[name]
    d, state = _saved(tmp_path, name, seed=3)
    loaded, card = load_checkpoint(d, spec)
    assert card.model == name and card.weights_sha256
    rng = np.random.default_rng(0)
    x = torch.from_numpy(
        np.stack(
            [spec.featurise(*synth.RECORDS[spec.record_kind](rng).to_arrays()) for _ in range(3)]
        )
    )
    original = spec.from_state(state)
    restored = spec.from_state(loaded)
    with torch.inference_mode():
        assert torch.equal(original(x), restored(x))
    assert not [p for p in d.parent.iterdir() if p.name.startswith(".tmp")]


def test_truncated_weights_are_refused(tmp_path):
    d, _ = _saved(tmp_path)
    blob = (d / WEIGHTS_FILE).read_bytes()
    for cut in (4, 40, len(blob) // 2, len(blob) - 1):
        (d / WEIGHTS_FILE).write_bytes(blob[:cut])
        with pytest.raises(CheckpointError) as err:
            load_checkpoint(d, MODEL_SPECS["socketed"])
        assert err.value.path == d / WEIGHTS_FILE


def test_corrupted_weights_are_refused(tmp_path):
    d, _ = _saved(tmp_path)
    blob = bytearray((d / WEIGHTS_FILE).read_bytes())
    blob[-10] ^= 0xFF
    (d / WEIGHTS_FILE).write_bytes(bytes(blob))
    with pytest.raises(CheckpointError, match="does not match the card"):
        load_checkpoint(d, MODEL_SPECS["socketed"])


def test_corrupted_header_is_refused_even_with_a_matching_card(tmp_path):
    d, _ = _saved(tmp_path)
    blob = bytearray((d / WEIGHTS_FILE).read_bytes())
    blob[12:20] = b"\xff" * 8  # inside the JSON header
    _rewrite_weights(d, bytes(blob))
    with pytest.raises(CheckpointError, match="invalid safetensors content"):
        load_checkpoint(d, MODEL_SPECS["socketed"])


class _Marker:
    """Unpickling this creates ``path``: proof that code ran."""

    def __init__(self, path: Path) -> None:
        self.path = str(path)

    def __reduce__(self):
        return (open, (self.path, "w"))


def test_a_pickle_is_refused_without_running_it(tmp_path):
    d, _ = _saved(tmp_path)
    marker = tmp_path / "pwned"
    _rewrite_weights(d, pickle.dumps({"w": _Marker(marker)}))
    with pytest.raises(CheckpointError, match="pickle stream"):
        load_checkpoint(d, MODEL_SPECS["socketed"])
    assert not marker.exists()


def test_a_torch_save_file_is_refused_without_running_it(tmp_path):
    d, state = _saved(tmp_path)
    marker = tmp_path / "pwned"
    path = tmp_path / "evil.pt"
    torch.save({"state": state, "payload": _Marker(marker)}, path)
    assert not marker.exists()
    _rewrite_weights(d, path.read_bytes())
    with pytest.raises(CheckpointError, match="zip archive"):
        load_checkpoint(d, MODEL_SPECS["socketed"])
    assert not marker.exists()


def test_wrong_shapes_and_nan_are_refused_even_with_a_matching_card(tmp_path):
    d, state = _saved(tmp_path)
    spec = MODEL_SPECS["socketed"]
    key = "net.0.weight"
    bad = dict(state)
    bad[key] = torch.zeros(3, 3)
    _rewrite_weights(d, safetensors.torch.save(bad), tensor_table(bad))
    with pytest.raises(CheckpointError, match=r"'net\.0\.weight'.*needs"):
        load_checkpoint(d, spec)
    nan = dict(state)
    nan[key] = state[key].clone()
    nan[key][0, 0] = float("nan")
    _rewrite_weights(d, safetensors.torch.save(nan), tensor_table(nan))
    with pytest.raises(CheckpointError, match="NaN"):
        load_checkpoint(d, spec)
    missing = {k: v for k, v in state.items() if k != key}
    _rewrite_weights(d, safetensors.torch.save(missing), tensor_table(missing))
    with pytest.raises(CheckpointError, match="missing"):
        load_checkpoint(d, spec)


def test_card_problems_are_refused(tmp_path):
    d, _ = _saved(tmp_path)
    spec = MODEL_SPECS["socketed"]
    card_path = d / CARD_FILE
    good = card_path.read_text()
    card_path.write_text("{not json")
    with pytest.raises(CheckpointError, match="not valid JSON") as err:
        load_checkpoint(d, spec)
    assert err.value.path == card_path
    card_path.write_text(json.dumps({**json.loads(good), "extra": 1}))
    with pytest.raises(CheckpointError, match=r"unknown \['extra'\]"):
        load_checkpoint(d, spec)
    card_path.write_text(good)
    with pytest.raises(CheckpointError, match="is for model 'socketed', not 'disassembled'"):
        load_checkpoint(d, MODEL_SPECS["disassembled"])
    changed = json.loads(good)
    changed["spec"]["featuriser"] = "insert_vector_v0"
    card_path.write_text(json.dumps(changed))
    with pytest.raises(CheckpointError, match=r"spec differs .* \['featuriser'\]"):
        load_checkpoint(d, spec)
    card_path.unlink()
    with pytest.raises(CheckpointError, match="cannot read card"):
        load_checkpoint(d, spec)
    with pytest.raises(CheckpointError, match="no checkpoint directory"):
        load_checkpoint(tmp_path / "nowhere", spec)


def test_save_refuses_overwrite_and_nan(tmp_path):
    d, state = _saved(tmp_path)
    with pytest.raises(CheckpointError, match="immutable"):
        save_checkpoint(d, state, _card("socketed"))
    nan = {k: v.clone() for k, v in state.items()}
    nan["net.0.bias"][0] = float("inf")
    target = tmp_path / "socketed" / "v0002"
    with pytest.raises(CheckpointError, match="NaN/Inf"):
        save_checkpoint(target, nan, replace(_card("socketed"), version="v0002"))
    assert not target.exists()


def test_a_failed_save_leaves_nothing_behind(tmp_path, monkeypatch):
    torch.manual_seed(0)
    state = MODEL_SPECS["socketed"].build().state_dict()
    target = tmp_path / "socketed" / "v0001"

    def crash(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "rename", crash)
    with pytest.raises(OSError, match="disk full"):
        save_checkpoint(target, state, _card("socketed"))
    monkeypatch.undo()
    assert not target.exists()
    assert list(target.parent.iterdir()) == []
