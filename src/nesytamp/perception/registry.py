"""``ModelRegistry``: every version of every perception model, with lineage, and the one
version of each that is served.

Layout under the registry root::

    <model>/v0001/{weights.safetensors, card.json}    one immutable checkpoint per version
    <model>/v0002/...                                  (card.parent_version = its lineage)
    <model>/CURRENT.json                               {"version": "v0002", "promoted": ...}

``register`` writes a candidate as the next version (atomically, see ``checkpoint``);
``promote`` makes a version the served one: it first loads and verifies the whole checkpoint
into a new ``LoadedModel``, then, under a lock, writes ``CURRENT.json`` atomically (temp file,
fsync, ``os.replace``) and swaps the served reference in one assignment. Inference threads call
``current(name)`` once per inference and use the object they got: they see the old complete
model or the new complete model, never a mix. A restarted process reads ``CURRENT.json`` and
serves the last promoted version (which was complete before the pointer named it).

One process writes a registry (the task loop with its background updater thread); other
processes may read it.
"""

from __future__ import annotations

import json
import re
import threading
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from nesytamp.atomic import write_text_atomic
from nesytamp.errors import NesytampError
from nesytamp.perception.checkpoint import (
    CheckpointError,
    ModelCard,
    code_version,
    jsonable,
    load_checkpoint,
    save_checkpoint,
    utc_now,
)
from nesytamp.perception.specs import (
    MODEL_SPECS,
    ModelSpec,
    TaskType,
    UnknownModelError,
    probabilities,
)
from nesytamp.perception.threads import torch_threads

POINTER_FILE = "CURRENT.json"
_VERSION_RE = re.compile(r"^v(\d{4,})$")

# Batches up to SMALL_BATCH run on INFERENCE_THREADS intra-op threads (``LoadedModel.forward``).
SMALL_BATCH = 16
INFERENCE_THREADS = 1


class NoModelError(NesytampError, LookupError):
    """No version of a model has been promoted in this registry (run ``nesytamp pretrain``)."""

    def __str__(self) -> str:
        return str(self.args[0])


@dataclass(frozen=True, eq=False)
class LoadedModel:
    """One complete, verified model version in eval mode, ready for inference.

    Inference is a pure function of the weights (no dropout, no batch statistics) and runs
    under ``torch.inference_mode``, so many threads may use one LoadedModel at once.
    """

    spec: ModelSpec
    module: nn.Module
    card: ModelCard

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def version(self) -> str:
        return self.card.version

    def forward(self, x: np.ndarray | torch.Tensor) -> np.ndarray:
        """Raw outputs for a batch ``(B, *input_shape)`` (or one sample ``input_shape``, then
        the batch axis is dropped again).

        A batch of up to ``SMALL_BATCH`` (the task loop's: one crop, one probe) runs on one
        intra-op thread (``perception.threads``): splitting one crop's convolutions across
        threads costs more than it gains, most of all with the other core busy (beside a
        background update or another run), where a classifier's crop takes 0.49 ms on one
        thread and 1.57 ms on two. The outputs are the same bit for bit
        (tests/perception/test_registry.py)."""
        t = torch.as_tensor(x, dtype=torch.float32)
        single = tuple(t.shape) == self.spec.input_shape
        if single:
            t = t[None]
        if tuple(t.shape[1:]) != self.spec.input_shape:
            raise ValueError(
                f"{self.name}: input shape {tuple(t.shape)}, expected (B, *{self.spec.input_shape})"
            )
        threads = INFERENCE_THREADS if len(t) <= SMALL_BATCH else None
        with torch.inference_mode(), torch_threads(threads):
            out = self.module(t).double().numpy()
        return out[0] if single else out

    def proba(self, x: np.ndarray | torch.Tensor) -> np.ndarray:
        """A classifier's [p0, p1] (float64) for one sample or a batch."""
        if self.spec.task is not TaskType.CLASSIFIER:
            raise TypeError(f"{self.name} is a {self.spec.task.value} model, not a classifier")
        return probabilities(torch.from_numpy(np.asarray(self.forward(x)))).numpy()


@dataclass(frozen=True, eq=False)
class Candidate:
    """Trained weights not yet registered: what ``training.finetune`` returns.

    ``parent_version`` is the version it was trained from (``None`` for a model trained from
    scratch); ``training_data_hash`` identifies its training data; ``metrics`` and
    ``train_config`` go into its card.
    """

    model: str
    parent_version: str | None
    state: Mapping[str, torch.Tensor]
    training_data_hash: str
    metrics: Mapping[str, float] = field(default_factory=dict)
    train_config: Mapping[str, Any] = field(default_factory=dict)

    def loaded(self, spec: ModelSpec) -> LoadedModel:
        """An unregistered LoadedModel of these weights (version ``"candidate"``), e.g. to
        score it on held-out samples before deciding to register and promote it."""
        card = ModelCard(
            model=self.model,
            version="candidate",
            parent_version=self.parent_version,
            created=utc_now(),
            training_data_hash=self.training_data_hash,
            metrics=dict(self.metrics),
            spec=spec.card_info(),
            train_config=dict(self.train_config),
            code_version=code_version(),
        )
        state = {k: v.detach().clone() for k, v in self.state.items()}
        return LoadedModel(spec, spec.from_state(state), card)


def _atomic_write_json(path: Path, data: Mapping[str, Any]) -> None:
    write_text_atomic(path, json.dumps(dict(data), sort_keys=True))


class ModelRegistry:
    """Versions and the served model of each perception model, under ``root``."""

    def __init__(self, root: Path | str, specs: Mapping[str, ModelSpec] = MODEL_SPECS) -> None:
        self.root = Path(root)
        self.specs = specs
        self._lock = threading.RLock()
        self._served: dict[str, LoadedModel] = {}

    # --------------------------------------------------------------------------- lookup

    def spec(self, name: str) -> ModelSpec:
        try:
            return self.specs[name]
        except KeyError:
            raise UnknownModelError("perception model", name, sorted(self.specs)) from None

    def versions(self, name: str) -> list[str]:
        """The complete versions of ``name``, oldest first."""
        self.spec(name)
        d = self.root / name
        if not d.is_dir():
            return []
        found = [p.name for p in d.iterdir() if p.is_dir() and _VERSION_RE.match(p.name)]
        return sorted(found, key=lambda v: int(v[1:]))

    def card(self, name: str, version: str) -> ModelCard:
        path = self.root / name / version / "card.json"
        try:
            return ModelCard.from_json(path, path.read_text())
        except OSError as exc:
            raise CheckpointError(path, f"cannot read card: {exc}") from None

    def current_version(self, name: str) -> str | None:
        """The promoted version of ``name`` (from memory, else from CURRENT.json), or None."""
        served = self._served.get(name)
        if served is not None:
            return served.version
        pointer = self.root / self.spec(name).name / POINTER_FILE
        if not pointer.exists():
            return None
        try:
            version = json.loads(pointer.read_text())["version"]
        except (OSError, ValueError, KeyError, TypeError, RecursionError) as exc:
            raise CheckpointError(pointer, f"unreadable pointer file: {exc!r}") from None
        if not isinstance(version, str) or not _VERSION_RE.match(version):
            raise CheckpointError(pointer, f"pointer names an invalid version {version!r}")
        return version

    # --------------------------------------------------------------------------- serving

    def load(self, name: str, version: str) -> LoadedModel:
        """Load and verify one version (CheckpointError if it is not a sound checkpoint)."""
        spec = self.spec(name)
        state, card = load_checkpoint(self.root / name / version, spec)
        if card.version != version:
            raise CheckpointError(
                self.root / name / version, f"card says version {card.version!r}, not {version!r}"
            )
        return LoadedModel(spec, spec.from_state(state), card)

    def current(self, name: str) -> LoadedModel:
        """The served model of ``name``: one complete version, fixed for as long as the caller
        holds it. Loads the promoted version on first use; NoModelError if there is none."""
        served = self._served.get(name)
        if served is not None:
            return served
        with self._lock:
            served = self._served.get(name)
            if served is None:
                version = self.current_version(name)
                if version is None:
                    raise NoModelError(
                        f"no promoted version of {name!r} in the model registry {self.root} "
                        "(run `nesytamp pretrain` first)"
                    )
                served = self.load(name, version)
                self._served[name] = served
            return served

    def promote(self, name: str, version: str) -> LoadedModel:
        """Serve ``version`` of ``name`` from now on (and after a restart). The new model is
        fully loaded and verified before anything changes; a bad checkpoint raises
        CheckpointError and leaves the served model as it was."""
        loaded = self.load(name, version)
        with self._lock:
            _atomic_write_json(
                self.root / name / POINTER_FILE, {"version": version, "promoted": utc_now()}
            )
            self._served[name] = loaded
        return loaded

    # --------------------------------------------------------------------------- versions

    def register(self, candidate: Candidate, lineage: Mapping[str, Any] | None = None) -> str:
        """Write ``candidate`` as the next version of its model; returns the version name.
        Its parent must be a version of this registry (or None). ``lineage`` (JSON-able: e.g.
        the continual updater's sample ids, rule mix, gate decision) goes into the card."""
        spec = self.spec(candidate.model)
        with self._lock:
            existing = self.versions(spec.name)
            if candidate.parent_version is not None and candidate.parent_version not in existing:
                raise CheckpointError(
                    self.root / spec.name,
                    f"candidate's parent {candidate.parent_version!r} is not a version here",
                )
            version = f"v{(int(existing[-1][1:]) + 1) if existing else 1:04d}"
            card = ModelCard(
                model=spec.name,
                version=version,
                parent_version=candidate.parent_version,
                created=utc_now(),
                training_data_hash=candidate.training_data_hash,
                metrics=jsonable({k: float(v) for k, v in candidate.metrics.items()}),
                spec=spec.card_info(),
                train_config=jsonable(candidate.train_config),
                code_version=code_version(),
                lineage=jsonable(lineage or {}),
            )
            save_checkpoint(self.root / spec.name / version, candidate.state, card)
        return version

    def history(self, name: str, version: str | None = None) -> list[ModelCard]:
        """The lineage of ``version`` (default: the served one): its card, its parent's, ...
        back to the version trained from scratch."""
        v = version if version is not None else self.current_version(name)
        chain: list[ModelCard] = []
        seen: set[str] = set()
        while v is not None:
            if v in seen:
                raise CheckpointError(self.root / name / v, "lineage loops back on itself")
            seen.add(v)
            card = self.card(name, v)
            chain.append(card)
            v = card.parent_version
        return chain

    def describe(self) -> dict[str, Any]:
        """name -> {served, versions, metrics of the served version}: for CLI reports."""
        out: dict[str, Any] = {}
        for name in sorted(self.specs):
            cur = self.current_version(name)
            out[name] = {
                "served": cur,
                "versions": self.versions(name),
                "metrics": asdict(self.card(name, cur))["metrics"] if cur else {},
            }
        return out
