"""The pretrained models shipped with the package, so that a fresh clone need not pretrain.

``nesytamp pretrain`` (seed 0, the default ``PretrainConfig``) is deterministic: the same data
and the same weights for the same seed, with any number of workers, and across machines of
one floating-point path (the cards' ``training_data_hash`` and every tensor agreed between the
AVX2 EPYCs of 2026-12-19 and 2026-12-20; a machine with other floating-point paths made other
models). Shipping one set makes every clone start from the same models, in seconds instead
of minutes. They are what the current pretraining makes: ``make shipped-models`` re-makes them,
and a test fails when a model spec or the pretraining data changes without that.

The models (1.4 MB of safetensors) are shipped in ``nesytamp/perception/pretrained/``, laid out
as a pretraining run without its 600 MB of data::

    pretrained/models/        ModelRegistry: <model>/v0001/{card.json, weights.safetensors}
    pretrained/report.json    per model: training and held-out test metrics
    pretrained/manifest.json  the pretraining run's seed, configuration, counts, timings, code

``install_shipped(out)`` copies them into a pretraining directory (``runs/pretrain``) after
loading every one against the current model specs: a spec changed since they were made is a
``CheckpointError`` naming the model and the difference (re-make them with
``make shipped-models``). Runs that read the pretraining *data* too (replay, the nominal
anchor, the forgetting measurement) regenerate it with ``pretrain.regenerate_data``, which
checks each model's train split against the card's hash.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

from nesytamp.errors import NesytampError
from nesytamp.perception.registry import ModelRegistry
from nesytamp.perception.specs import MODEL_SPECS

SHIPPED_DIR = Path(__file__).with_name("pretrained")
# Where an installed copy keeps the shipped manifest (a pretraining run's own manifest is
# data/manifest.json, written with the data).
INSTALLED_MANIFEST = "shipped-manifest.json"


class ShippedModelsError(NesytampError, RuntimeError):
    """The shipped models are missing, incomplete or cannot be installed; names the cause."""


def shipped_manifest(root: Path = SHIPPED_DIR) -> dict[str, Any]:
    """The shipped pretraining run's manifest (seed, configuration, code version...)."""
    path = root / "manifest.json"
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise ShippedModelsError(f"{path}: missing (no shipped models)") from None
    except (OSError, ValueError) as exc:
        raise ShippedModelsError(f"{path}: unreadable: {exc}") from None


def shipped_available(root: Path = SHIPPED_DIR) -> bool:
    """Whether a shipped set (models directory and manifest) is there."""
    return (root / "models").is_dir() and (root / "manifest.json").is_file()


def shipped_seed(root: Path = SHIPPED_DIR) -> int:
    """The seed the shipped models were pretrained with."""
    seed = shipped_manifest(root).get("seed")
    if not isinstance(seed, int):
        raise ShippedModelsError(f"{root / 'manifest.json'}: no integer 'seed'")
    return seed


def verify_shipped(root: Path = SHIPPED_DIR) -> dict[str, str]:
    """Load every shipped model's served version against the current specs; returns
    ``{model: version}``. Raises ``ShippedModelsError`` for a missing model and lets the
    registry's ``CheckpointError`` (spec changed, weights corrupt) name any other cause."""
    registry = ModelRegistry(root / "models")
    versions = {}
    for name in sorted(MODEL_SPECS):
        if registry.current_version(name) is None:
            raise ShippedModelsError(f"{root / 'models'}: no served version of {name}")
        versions[name] = registry.current(name).version
    return versions


def install_shipped(out: Path | str, root: Path = SHIPPED_DIR) -> dict[str, str]:
    """Copy the shipped models and their report into ``out`` (the manifest as
    ``shipped-manifest.json``) as a pretraining run without data, after ``verify_shipped``;
    returns ``{model: version}``.

    ``out/models`` must not exist. The copy is built beside it and renamed into place, so an
    interrupted install leaves no partial registry behind."""
    out = Path(out)
    if (out / "models").exists():
        raise ShippedModelsError(f"{out / 'models'} exists: not overwriting a registry")
    versions = verify_shipped(root)
    out.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".shipped-", dir=out))
    try:
        shutil.copytree(root / "models", tmp / "models")
        shutil.copy2(root / "report.json", tmp / "report.json")
        shutil.copy2(root / "manifest.json", tmp / INSTALLED_MANIFEST)
        for f in ("report.json", INSTALLED_MANIFEST):
            os.replace(tmp / f, out / f)
        os.replace(tmp / "models", out / "models")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return versions


__all__ = [
    "INSTALLED_MANIFEST",
    "SHIPPED_DIR",
    "ShippedModelsError",
    "install_shipped",
    "shipped_available",
    "shipped_manifest",
    "shipped_seed",
    "verify_shipped",
]
