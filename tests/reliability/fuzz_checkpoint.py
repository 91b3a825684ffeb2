"""Fuzzing checkpoint files and cards, and the registry's pointer file.

A valid checkpoint of the ``socketed`` classifier (a real ``VectorMLP``, saved by the real
``ModelRegistry``) is the template; every case damages one part of a copy of it:

- weights: random bytes, truncation, bit flips, a mutated safetensors header (dtype, shape,
  offsets, extra or missing tensors, metadata), pickle streams and ``torch.save`` archives
  (plain and crafted: their ``__reduce__`` would create a marker file), safetensors files of
  wrong shapes / dtypes / names or with NaN / Inf values. Half of the cases rewrite the card's
  ``weights_sha256`` (and tensor table) to match the damaged bytes, as a careless or hostile
  writer would, so the structural checks behind the digest are exercised too;
- card: truncated, random bytes, deeply nested, structurally mutated JSON (missing, extra and
  retyped fields; another model, version, spec, tensor table or format);
- layout: missing files, a directory where a file belongs, a file where the directory belongs;
- pointer: ``CURRENT.json`` replaced by arbitrary JSON or bytes.

Entry points: ``ModelRegistry.load(name, version)`` (= ``load_checkpoint`` + the version check)
and ``ModelRegistry(root).current(name)`` through the pointer → ``CheckpointError`` (or
``NoModelError`` when no pointer exists); ``save_checkpoint`` of non-finite weights →
``CheckpointError``. Unsafe: a damaged checkpoint (truncated or bit-flipped, digest not
rewritten) that loads, loaded weights that are not finite or not the model's shapes, or the
marker file of a crafted pickle appearing (code ran).
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import pickle
import shutil
import struct
import tempfile
from pathlib import Path
from typing import Any

import safetensors.torch
import torch
from hypothesis import strategies as st

from nesytamp.perception.checkpoint import CARD_FILE, WEIGHTS_FILE, CheckpointError, tensor_table
from nesytamp.perception.registry import POINTER_FILE, Candidate, ModelRegistry, NoModelError
from nesytamp.perception.specs import MODEL_SPECS
from tests.reliability.common import FUZZ_CASES, FamilyResult, call_typed, fuzz, short_repr
from tests.reliability.fuzz_domain import JSON_VALUES

MODEL = "socketed"
SPEC = MODEL_SPECS[MODEL]


class MarkerPayload:
    """Unpickling this runs ``Path(marker).touch()``: proof that code was executed."""

    def __init__(self, marker: str) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[Any, ...]:
        return (Path.touch, (Path(self.marker),))


def crafted_pickle(
    marker: Path, protocol: int = pickle.HIGHEST_PROTOCOL, extra: dict | None = None
) -> bytes:
    payload = {**(extra or {}), "net.0.weight": MarkerPayload(str(marker))}
    return pickle.dumps(payload, protocol=protocol)


def crafted_torch_save(marker: Path, extra: dict | None = None) -> bytes:
    buf = io.BytesIO()
    torch.save({**(extra or {}), "net.0.weight": MarkerPayload(str(marker))}, buf)
    return buf.getvalue()


def _header(blob: bytes) -> tuple[dict[str, Any], bytes]:
    (n,) = struct.unpack("<Q", blob[:8])
    return json.loads(blob[8 : 8 + n]), blob[8 + n :]


def _with_header(header: Any, body: bytes) -> bytes:
    h = json.dumps(header).encode()
    return struct.pack("<Q", len(h)) + h + body


_DTYPES = ["F32", "F64", "F16", "BF16", "I64", "I32", "U8", "BOOL", "F8_E4M3", "C64", "F4", "X"]


KINDS = (
    "random_bytes",
    "truncate",
    "bitflip",
    "header",
    "pickle",
    "crafted_pickle",
    "torch_save",
    "tensors",
    "card_text",
    "card_json",
    "layout",
    "pointer",
)


@st.composite
def checkpoint_cases(draw: st.DrawFn, template: dict[str, Any], kind: str) -> dict[str, Any]:
    """One damaged copy: ``{"kind", "weights", "card", "layout", "pointer", "consistent"}``."""
    weights: bytes = template["weights"]
    card: dict[str, Any] = json.loads(template["card"])
    state: dict[str, torch.Tensor] = template["state"]
    consistent = draw(st.booleans())
    card_text: str | bytes | None = None
    layout = "ok"
    pointer: bytes | None = json.dumps({"version": "v0002"}).encode()
    if kind == "random_bytes":
        weights = draw(st.binary(max_size=4096))
    elif kind == "truncate":
        weights = weights[: draw(st.integers(0, len(weights) - 1))]
    elif kind == "bitflip":
        data = bytearray(weights)
        for _ in range(draw(st.integers(1, 8))):
            # Half of the flips land in the header, where the structure lives.
            hi = len(data) - 1 if draw(st.booleans()) else min(len(data) - 1, 400)
            pos = draw(st.integers(0, hi))
            data[pos] ^= 1 << draw(st.integers(0, 7))
        weights = bytes(data)
    elif kind == "header":
        header, body = _header(weights)
        names = sorted(k for k in header if k != "__metadata__")
        for _ in range(draw(st.integers(1, 3))):
            name = draw(st.sampled_from(names))
            what = draw(st.sampled_from(["dtype", "shape", "offsets", "delete", "add", "meta"]))
            entry = header.get(name)
            if entry is None:
                continue
            if what == "dtype":
                entry["dtype"] = draw(st.sampled_from(_DTYPES))
            elif what == "shape":
                entry["shape"] = draw(st.lists(st.integers(-2, 70), max_size=3))
            elif what == "offsets":
                entry["data_offsets"] = draw(st.lists(st.integers(-5, 40_000), max_size=3))
            elif what == "delete":
                del header[name]
            elif what == "add":
                header[draw(st.text(max_size=8))] = draw(JSON_VALUES)
            else:
                header["__metadata__"] = draw(JSON_VALUES)
        weights = _with_header(header, body)
    elif kind == "pickle":
        payload = dict(state) if draw(st.booleans()) else draw(JSON_VALUES)
        weights = pickle.dumps(payload, protocol=draw(st.integers(0, 5)))
    elif kind == "crafted_pickle":
        extra = draw(st.dictionaries(st.text(max_size=8), JSON_VALUES, max_size=3))
        weights = crafted_pickle(template["marker"], draw(st.integers(0, 5)), extra)
    elif kind == "torch_save":
        extra = draw(st.dictionaries(st.text(max_size=8), JSON_VALUES, max_size=3))
        if draw(st.booleans()):
            weights = crafted_torch_save(template["marker"], extra)
        else:
            buf = io.BytesIO()
            torch.save({**dict(state), **extra}, buf)
            weights = buf.getvalue()
    elif kind == "tensors":
        bad = {k: v.clone() for k, v in state.items()}
        name = draw(st.sampled_from(sorted(bad)))
        what = draw(st.sampled_from(["nan", "inf", "shape", "dtype", "missing", "extra", "empty"]))
        if what == "nan":
            bad[name].view(-1)[draw(st.integers(0, bad[name].numel() - 1))] = float("nan")
        elif what == "inf":
            bad[name].view(-1)[0] = float("-inf")
        elif what == "shape":
            bad[name] = torch.zeros(*[s + 1 for s in bad[name].shape])
        elif what == "dtype":
            bad[name] = bad[name].to(
                draw(st.sampled_from([torch.float64, torch.int64, torch.half]))
            )
        elif what == "missing":
            del bad[name]
        elif what == "extra":
            bad["extra.weight"] = torch.zeros(3)
        else:
            bad[name] = torch.zeros(0)
        weights = safetensors.torch.save(bad)
        consistent = True  # a well-formed file whose only flaw is its content
    elif kind == "card_text":
        text = template["card"]
        how = draw(st.sampled_from(["truncate", "bytes", "nest", "insert"]))
        if how == "truncate":
            card_text = text[: draw(st.integers(0, len(text) - 1))]
        elif how == "bytes":
            card_text = draw(st.binary(max_size=512))
        elif how == "nest":
            depth = draw(st.integers(100, 100_000))
            card_text = '{"metrics": ' + "[" * depth + "]" * draw(st.integers(0, depth)) + "}"
        else:
            pos = draw(st.integers(0, len(text)))
            card_text = text[:pos] + draw(st.text(min_size=1, max_size=8)) + text[pos:]
    elif kind == "card_json":
        for _ in range(draw(st.integers(1, 3))):
            field = draw(st.sampled_from(sorted(card)))
            what = draw(st.sampled_from(["delete", "retype", "extra", "tweak"]))
            if what == "delete":
                card.pop(field, None)
            elif what == "retype":
                card[field] = draw(JSON_VALUES)
            elif what == "extra":
                card[draw(st.text(max_size=8))] = draw(JSON_VALUES)
            elif field in card and isinstance(card[field], dict) and card[field]:
                key = draw(st.sampled_from(sorted(card[field])))
                card[field][key] = draw(JSON_VALUES)
            else:
                card[field] = draw(st.sampled_from(["vision_pose", "v0001", "v0003", "", None]))
    elif kind == "layout":
        layout = draw(
            st.sampled_from(
                ["no_weights", "no_card", "card_dir", "weights_dir", "dir_is_file", "empty_dir"]
            )
        )
        # The file that is still there may be damaged too.
        weights = weights[: draw(st.integers(0, len(weights)))]
        card_text = template["card"][: draw(st.integers(0, len(template["card"])))]
    else:  # pointer
        pointer = draw(
            st.one_of(
                st.binary(max_size=64),
                JSON_VALUES.map(lambda v: json.dumps(v).encode()),
                st.sampled_from(
                    ["v0001", "v1", "../v0002", "v0002/..", "v9999", "", "v0002\x00"]
                ).map(lambda v: json.dumps({"version": v}).encode()),
                st.integers(100, 100_000).map(lambda d: b'{"version": ' + b"[" * d + b"}"),
                st.none(),
            )
        )
    if consistent and kind not in ("card_text", "card_json", "layout", "pointer"):
        card["weights_sha256"] = hashlib.sha256(weights).hexdigest()
        # Not loadable as safetensors: the table stays as it was.
        with contextlib.suppress(Exception):
            card["tensors"] = tensor_table(safetensors.torch.load(weights))
    return {
        "kind": kind,
        "consistent": consistent,
        "weights": weights,
        "card": card_text if card_text is not None else json.dumps(card),
        "layout": layout,
        "pointer": pointer,
    }


def _write(version_dir: Path, case: dict[str, Any]) -> None:
    if version_dir.exists() or version_dir.is_symlink():
        if version_dir.is_dir():
            shutil.rmtree(version_dir)
        else:
            version_dir.unlink()
    layout = case["layout"]
    if layout == "dir_is_file":
        version_dir.write_bytes(case["weights"])
        return
    version_dir.mkdir(parents=True)
    if layout == "empty_dir":
        return
    card = case["card"]
    if layout == "card_dir":
        (version_dir / CARD_FILE).mkdir()
    elif layout != "no_card":
        (version_dir / CARD_FILE).write_bytes(card if isinstance(card, bytes) else card.encode())
    if layout == "weights_dir":
        (version_dir / WEIGHTS_FILE).mkdir()
    elif layout != "no_weights":
        (version_dir / WEIGHTS_FILE).write_bytes(case["weights"])


def _state_is_sound(state: dict[str, torch.Tensor]) -> str | None:
    want = SPEC.skeleton().state_dict()
    if set(state) != set(want):
        return f"tensor names {sorted(state)}"
    for k, ref in want.items():
        t = state[k]
        if t.shape != ref.shape or t.dtype != ref.dtype:
            return f"{k} is {t.dtype} {tuple(t.shape)}"
        if not torch.isfinite(t).all():
            return f"{k} is not finite"
    return None


def make_template(root: Path) -> dict[str, Any]:
    """Register v0001 and v0002 of a freshly initialised ``socketed`` model; v0002's files
    are the template."""
    registry = ModelRegistry(root)
    torch.manual_seed(0)
    for _ in range(2):
        state = SPEC.build().state_dict()
        version = registry.register(Candidate(MODEL, None, state, "fuzz"))
    registry.promote(MODEL, version)
    d = root / MODEL / version
    return {
        "weights": (d / WEIGHTS_FILE).read_bytes(),
        "card": (d / CARD_FILE).read_text(),
        "state": {k: v.clone() for k, v in state.items()},
    }


def fuzz_checkpoints(n: int = FUZZ_CASES, seed: int = 0) -> FamilyResult:
    result = FamilyResult("checkpoint files and cards (ModelRegistry.load)")
    with tempfile.TemporaryDirectory(prefix="nesytamp-fuzz-ckpt-") as tmp:
        root = Path(tmp) / "models"
        template = make_template(root)
        marker = Path(tmp) / "pickle-code-ran"
        template["marker"] = marker
        version_dir = root / MODEL / "v0002"
        pointer = root / MODEL / POINTER_FILE

        def check(case: dict[str, Any]) -> None:
            result.faults += 1
            _write(version_dir, case)
            if case["pointer"] is None:
                pointer.unlink(missing_ok=True)
            else:
                pointer.write_bytes(case["pointer"])
            brief = {k: (short_repr(v, 80) if k != "kind" else v) for k, v in case.items()}
            damaged = (
                case["kind"] in ("truncate", "bitflip")
                and not case["consistent"]
                and case["weights"] != template["weights"]  # two flips of one bit cancel
            )
            for entry, fn, allowed in (
                ("load", lambda: ModelRegistry(root).load(MODEL, "v0002"), (CheckpointError,)),
                (
                    "current",
                    lambda: ModelRegistry(root).current(MODEL),
                    (CheckpointError, NoModelError),
                ),
            ):
                ok, loaded = call_typed(result, fn, allowed, brief)
                if not ok:
                    continue
                result.count(f"loaded:{entry}")
                why = _state_is_sound(loaded.module.state_dict())
                if why:
                    result.problem(
                        "unsafe", f"{entry} gave unsound weights ({why}) [case: {brief}]"
                    )
                if damaged and loaded.version == "v0002":
                    result.problem("unsafe", f"a damaged checkpoint loaded [case: {brief}]")
            if marker.exists():
                result.problem("unsafe", f"a crafted pickle ran code [case: {brief}]")
                marker.unlink()

        fuzz(result, [checkpoint_cases(template, kind) for kind in KINDS], check, n, seed)

        # Non-finite weights are refused before anything is written.
        registry = ModelRegistry(root)
        for value in (float("nan"), float("inf"), float("-inf")):
            state = {k: v.clone() for k, v in template["state"].items()}
            next(iter(state.values())).view(-1)[0] = value
            result.cases += 1
            result.faults += 1
            before = registry.versions(MODEL)
            ok, _ = call_typed(
                result,
                lambda s=state: registry.register(Candidate(MODEL, None, s, "nan")),
                (CheckpointError,),
                f"register weights with {value}",
            )
            if ok or registry.versions(MODEL) != before:
                result.problem("unsafe", f"weights with {value} were saved")
    return result
