"""Checkpoints: safetensors weights + a JSON card, written atomically, loaded defensively.

On disk a checkpoint is one directory::

    <version>/weights.safetensors   the state dict (safetensors: a JSON header + raw tensors)
    <version>/card.json             ModelCard: model, version, parent, data hash, metrics, ...

``save_checkpoint`` builds the directory under a temporary name in the same parent, fsyncs both
files and the directory, then renames it into place in one step: a reader sees either no
checkpoint or a complete one, never a half-written file. Versions are immutable (saving onto an
existing one is an error).

``load_checkpoint`` refuses anything but exactly that: a pickle or ``torch.save`` file, a
truncated or corrupted safetensors file, weights whose sha256 differs from the card's, tensors
whose names or shapes differ from the card or from the model's architecture, a card for another
model or featuriser, non-finite weights. Every refusal is a ``CheckpointError`` naming the file
and the cause. ``torch.load`` is never called, so nothing is ever unpickled.
"""

from __future__ import annotations

import contextlib
import datetime as dt
import functools
import hashlib
import json
import math
import os
import struct
import uuid
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import safetensors
import safetensors.torch
import torch

import nesytamp
from nesytamp.errors import NesytampError
from nesytamp.perception.specs import ModelSpec

WEIGHTS_FILE = "weights.safetensors"
CARD_FILE = "card.json"
CARD_FORMAT = 1
_MAX_HEADER = 16 * 1024 * 1024  # a safetensors header beyond 16 MB is not one of ours


class CheckpointError(NesytampError):
    """A checkpoint that must not be loaded (or cannot be saved): ``path`` and ``cause``."""

    def __init__(self, path: Path | str, cause: str) -> None:
        self.path = Path(path)
        self.cause = cause
        super().__init__(f"{self.path}: {cause}")


@dataclass(frozen=True)
class ModelCard:
    """What is known about one model version.

    ``training_data_hash`` identifies the data it was trained on (sha256 over inputs and
    labels); ``metrics`` the figures measured at training time; ``spec`` the model spec's
    ``card_info()`` (task, modality, featuriser + config, architecture), checked on load;
    ``train_config`` the training hyper-parameters; ``code_version`` the package version (and
    git commit when run from a checkout); ``weights_sha256`` / ``tensors`` (name -> [dtype,
    shape]) bind the card to its weights file; ``lineage`` is what the continual updater
    records about how the version came to be (training/held-out sample ids, rule mix, gate
    decision); non-finite numbers in it are stored as null.
    """

    model: str
    version: str
    parent_version: str | None
    created: str
    training_data_hash: str
    metrics: Mapping[str, float]
    spec: Mapping[str, Any]
    train_config: Mapping[str, Any]
    code_version: str
    weights_sha256: str = ""
    tensors: Mapping[str, list[Any]] = field(default_factory=dict)
    lineage: Mapping[str, Any] = field(default_factory=dict)
    format: int = CARD_FORMAT

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=2, sort_keys=True, allow_nan=False)

    @classmethod
    def from_json(cls, path: Path, text: str) -> ModelCard:
        try:
            data = json.loads(text)
        except json.JSONDecodeError as exc:
            raise CheckpointError(path, f"card is not valid JSON: {exc}") from None
        except RecursionError:  # the decoder recurses once per nesting level
            raise CheckpointError(path, "card is not valid JSON: nested too deeply") from None
        if not isinstance(data, dict):
            raise CheckpointError(path, "card must be a JSON object")
        names = {f for f in cls.__dataclass_fields__}
        missing = sorted(names - set(data) - {"format"})
        extra = sorted(set(data) - names)
        if missing or extra:
            raise CheckpointError(path, f"card fields: missing {missing}, unknown {extra}")
        if data.get("format", CARD_FORMAT) != CARD_FORMAT:
            raise CheckpointError(path, f"card format {data['format']} (supported: {CARD_FORMAT})")
        _check_card_types(path, data)
        return cls(**data)


# JSON type of every card field (None allowed only where listed): a card whose fields have other
# types is refused here, before any check compares or slices them.
_CARD_TYPES: dict[str, tuple[type, ...]] = {
    "model": (str,),
    "version": (str,),
    "parent_version": (str, type(None)),
    "created": (str,),
    "training_data_hash": (str,),
    "metrics": (dict,),
    "spec": (dict,),
    "train_config": (dict,),
    "code_version": (str,),
    "weights_sha256": (str,),
    "tensors": (dict,),
    "lineage": (dict,),
    "format": (int,),
}


def _check_card_types(path: Path, data: Mapping[str, Any]) -> None:
    for name, types in _CARD_TYPES.items():
        if name in data and not isinstance(data[name], types):
            want = " or ".join("null" if t is type(None) else t.__name__ for t in types)
            raise CheckpointError(path, f"card field {name!r} must be {want}, got {data[name]!r}")
    for name, value in data["metrics"].items():
        if isinstance(value, bool) or not isinstance(value, int | float | type(None)):
            raise CheckpointError(path, f"card metric {name!r} must be a number, got {value!r}")
    for name, entry in data["tensors"].items():
        if not (
            isinstance(entry, list)
            and len(entry) == 2
            and isinstance(entry[0], str)
            and isinstance(entry[1], list)
            and all(isinstance(n, int) and not isinstance(n, bool) for n in entry[1])
        ):
            raise CheckpointError(
                path, f"card tensor {name!r} must be [dtype, shape], got {entry!r}"
            )


def jsonable(obj: Any) -> Any:
    """``obj`` as plain JSON data: tuples -> lists, numpy scalars -> Python numbers, NaN/Inf ->
    None (a card must stay valid JSON whatever a metric turned out to be)."""
    if isinstance(obj, Mapping):
        return {str(k): jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [jsonable(v) for v in obj]
    if hasattr(obj, "item") and callable(obj.item):  # numpy / torch scalars
        obj = obj.item()
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def code_version() -> str:
    """``nesytamp <version>`` plus ``+git.<commit12>`` when running from a git checkout (a
    clone, or a worktree of one)."""
    base = f"nesytamp {nesytamp.__version__}"
    commit = git_commit(Path(nesytamp.__file__).resolve().parents[2])
    return base if commit is None else f"{base}+git.{commit[:12]}"


def git_commit(checkout: Path) -> str | None:
    """The commit checked out at ``checkout`` (40 hex digits), read from its ``.git``, or None.
    A worktree's ``.git`` is a file naming its git directory (``gitdir: …``), whose branch refs
    live in the common directory its ``commondir`` names. Packed refs are not read."""
    git = checkout / ".git"
    with contextlib.suppress(OSError, IndexError, ValueError):
        if git.is_file():
            text = git.read_text().strip()
            if not text.startswith("gitdir: "):
                return None
            git = (checkout / text[len("gitdir: ") :]).resolve()
        head = (git / "HEAD").read_text().strip()
        if head.startswith("ref: "):
            ref = head[len("ref: ") :]
            common = git
            if (git / "commondir").is_file():
                common = (git / (git / "commondir").read_text().strip()).resolve()
            head = next((d / ref).read_text().strip() for d in (git, common) if (d / ref).is_file())
        if len(head) == 40 and all(c in "0123456789abcdef" for c in head):
            return head
    return None


@functools.cache
def source_digest() -> str:
    """SHA-256 (first 16 hex digits) of every file of the installed ``nesytamp`` package (its
    code, scenario files and shipped models, ``__pycache__`` left out): what a run's records
    depend on besides its config. Unlike ``code_version`` it changes with an uncommitted edit
    and not with a commit that touches only docs. Computed once per process."""
    root = Path(nesytamp.__file__).resolve().parent
    h = hashlib.sha256()
    for f in sorted(root.rglob("*")):
        if f.is_file() and "__pycache__" not in f.parts:
            h.update(str(f.relative_to(root)).encode() + b"\0")
            h.update(hashlib.sha256(f.read_bytes()).digest())
    return h.hexdigest()[:16]


def utc_now() -> str:
    return dt.datetime.now(dt.UTC).isoformat(timespec="seconds")


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write(path: Path, data: bytes) -> None:
    with open(path, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())


def tensor_table(state: Mapping[str, torch.Tensor]) -> dict[str, list[Any]]:
    return {
        k: [str(v.dtype).removeprefix("torch."), list(v.shape)] for k, v in sorted(state.items())
    }


def save_checkpoint(
    directory: Path | str, state: Mapping[str, torch.Tensor], card: ModelCard
) -> Path:
    """Write ``state`` + ``card`` as the checkpoint directory ``directory`` (must not exist).

    The card's ``weights_sha256`` and ``tensors`` are filled in from the bytes written. Returns
    the directory. Non-finite weights are refused before anything is written.
    """
    final = Path(directory)
    if final.exists():
        raise CheckpointError(final, "a checkpoint already exists here (versions are immutable)")
    tensors = {k: v.detach().to("cpu").contiguous().clone() for k, v in state.items()}
    for name, t in tensors.items():
        if t.is_floating_point() and not torch.isfinite(t).all():
            raise CheckpointError(final, f"tensor {name!r} has NaN/Inf: refusing to save it")
    blob = safetensors.torch.save(tensors, metadata={"model": card.model, "version": card.version})
    card = ModelCard(
        **{
            **asdict(card),
            "weights_sha256": hashlib.sha256(blob).hexdigest(),
            "tensors": tensor_table(tensors),
        }
    )
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.parent / f".tmp-{final.name}-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    try:
        _write(tmp / WEIGHTS_FILE, blob)
        _write(tmp / CARD_FILE, card.to_json().encode())
        _fsync_dir(tmp)
        # rename(2) of a directory fails if the target exists and is non-empty; the check above
        # guards the empty case. Either way no reader ever sees a partial version directory.
        os.rename(tmp, final)
    except BaseException:
        for p in (tmp / WEIGHTS_FILE, tmp / CARD_FILE):
            with contextlib.suppress(OSError):
                p.unlink()
        with contextlib.suppress(OSError):
            tmp.rmdir()
        raise
    _fsync_dir(final.parent)
    return final


def _sniff(path: Path, data: bytes) -> None:
    """Refuse anything that is not structurally a safetensors file, before parsing it."""
    if data[:2] == b"PK":
        raise CheckpointError(path, "is a zip archive (torch.save format), not safetensors")
    if data[:1] == b"\x80":
        raise CheckpointError(path, "is a pickle stream, not safetensors")
    if len(data) < 8:
        raise CheckpointError(path, f"truncated: {len(data)} bytes, no safetensors header")
    (n,) = struct.unpack("<Q", data[:8])
    if n > _MAX_HEADER or 8 + n > len(data):
        raise CheckpointError(
            path, f"not a safetensors file or truncated: header length {n}, file {len(data)} bytes"
        )
    if data[8:9] != b"{":
        raise CheckpointError(path, "not a safetensors file: header is not a JSON object")


def load_checkpoint(
    directory: Path | str, spec: ModelSpec
) -> tuple[dict[str, torch.Tensor], ModelCard]:
    """Read and verify the checkpoint ``directory`` for ``spec``: (state dict, card)."""
    d = Path(directory)
    card_path, weights_path = d / CARD_FILE, d / WEIGHTS_FILE
    if not d.is_dir():
        raise CheckpointError(d, "no checkpoint directory here")
    try:
        card_text = card_path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise CheckpointError(card_path, f"cannot read card: {exc}") from None
    card = ModelCard.from_json(card_path, card_text)
    if card.model != spec.name:
        raise CheckpointError(card_path, f"card is for model {card.model!r}, not {spec.name!r}")
    want_spec = spec.card_info()
    if dict(card.spec) != want_spec:
        missing = object()  # a key absent on one side differs even when the other holds None
        diff = sorted(
            k
            for k in set(want_spec) | set(card.spec)
            if card.spec.get(k, missing) != want_spec.get(k, missing)
        )
        raise CheckpointError(
            card_path, f"card's model spec differs from {spec.name}'s current spec in {diff}"
        )
    try:
        data = weights_path.read_bytes()
    except OSError as exc:
        raise CheckpointError(weights_path, f"cannot read weights: {exc}") from None
    _sniff(weights_path, data)
    digest = hashlib.sha256(data).hexdigest()
    if digest != card.weights_sha256:
        raise CheckpointError(
            weights_path,
            f"sha256 {digest[:12]}… does not match the card's {card.weights_sha256[:12]}… "
            "(corrupted, or weights and card from different versions)",
        )
    try:
        state = safetensors.torch.load(data)
    except Exception as exc:  # untrusted bytes: whatever the parser raises means "invalid"
        # (safetensors raises SafetensorError, but a dtype it lists and torch lacks, e.g.
        # "F4", surfaces as a KeyError of its dtype map)
        raise CheckpointError(
            weights_path, f"invalid safetensors content: {type(exc).__name__}: {exc}"
        ) from None
    if tensor_table(state) != dict(card.tensors):
        raise CheckpointError(weights_path, "tensor names/dtypes/shapes differ from the card's")
    expected = spec.skeleton().state_dict()
    missing = sorted(set(expected) - set(state))
    extra = sorted(set(state) - set(expected))
    if missing or extra:
        raise CheckpointError(
            weights_path, f"tensors do not fit {spec.name}: missing {missing}, unexpected {extra}"
        )
    for name, ref in expected.items():
        got = state[name]
        if got.shape != ref.shape or got.dtype != ref.dtype:
            raise CheckpointError(
                weights_path,
                f"tensor {name!r} is {got.dtype} {tuple(got.shape)}, "
                f"{spec.name} needs {ref.dtype} {tuple(ref.shape)}",
            )
        if got.is_floating_point() and not torch.isfinite(got).all():
            raise CheckpointError(weights_path, f"tensor {name!r} contains NaN/Inf")
    return state, card
