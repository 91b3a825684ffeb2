"""How the sensor store keeps one array on disk: losslessly compressed, read back bit for bit.

- ``uint8`` images of shape (H, W, 3) (the wrist camera's RGB): WebP lossless (Pillow), about
  half the bytes of the raw pixels at WebP's fastest setting;
- every other numeric array (depth in metres, F/T and TCP logs, flags): its bytes shuffled by
  significance (all first bytes of the elements, then all second bytes, ...), then zlib at its
  fastest level. Shuffling puts the slowly varying high bytes of floats side by side, which
  zlib then finds; depth keeps about 0.58 of its bytes, noisy F/T logs about 0.9.

A blob is ``MAGIC`` + one codec byte + a 4-byte little-endian header length + a JSON header
(``dtype``, ``shape``) + the payload. A blob that starts with NumPy's ``.npy`` magic instead is
a store written before this encoding (every array as ``np.save`` bytes) and is read as such:
old stores stay readable. Nothing is ever unpickled.
"""

from __future__ import annotations

import io
import json
import struct
import zlib

import numpy as np

from nesytamp.errors import NesytampError

MAGIC = b"NZA1"
NPY_MAGIC = b"\x93NUMPY"
WEBP, SHUFFLE_ZLIB = 1, 2


class ArrayCodecError(NesytampError, ValueError):
    """A blob that is neither an encoded array nor an ``.npy`` one (named by the caller)."""


def _is_rgb(arr: np.ndarray) -> bool:
    return arr.dtype == np.uint8 and arr.ndim == 3 and arr.shape[2] == 3 and arr.size > 0


def encode(arr: np.ndarray) -> bytes:
    """``arr`` (numeric, no objects) as a blob that ``decode`` turns back into it exactly."""
    arr = np.asarray(arr)
    if not arr.flags.c_contiguous:
        arr = arr.copy(order="C")
    header = json.dumps({"dtype": arr.dtype.str, "shape": list(arr.shape)}).encode()
    if _is_rgb(arr):
        from PIL import Image

        out = io.BytesIO()
        Image.fromarray(arr, "RGB").save(out, format="WEBP", lossless=True, method=0, quality=0)
        codec, payload = WEBP, out.getvalue()
    else:
        raw = np.frombuffer(arr.tobytes(), np.uint8).reshape(-1, arr.itemsize)
        codec, payload = SHUFFLE_ZLIB, zlib.compress(np.ascontiguousarray(raw.T).tobytes(), 1)
    return MAGIC + bytes([codec]) + struct.pack("<I", len(header)) + header + payload


def decode(blob: bytes) -> np.ndarray:
    """The array of a blob ``encode`` wrote, or of an ``.npy`` blob; ArrayCodecError else."""
    if blob.startswith(NPY_MAGIC):
        return np.load(io.BytesIO(blob), allow_pickle=False)
    if not blob.startswith(MAGIC) or len(blob) < len(MAGIC) + 5:
        raise ArrayCodecError("neither an encoded array nor an .npy array")
    codec = blob[len(MAGIC)]
    (n,) = struct.unpack("<I", blob[len(MAGIC) + 1 : len(MAGIC) + 5])
    start = len(MAGIC) + 5
    try:
        header = json.loads(blob[start : start + n])
        dtype, shape = np.dtype(header["dtype"]), tuple(int(v) for v in header["shape"])
    except (ValueError, KeyError, TypeError) as exc:
        raise ArrayCodecError(f"unreadable header: {exc}") from None
    if dtype.hasobject:
        raise ArrayCodecError("object arrays are never stored")
    payload = blob[start + n :]
    if codec == WEBP:
        from PIL import Image

        try:
            arr = np.asarray(Image.open(io.BytesIO(payload)).convert("RGB"), dtype=np.uint8)
        except Exception as exc:  # Pillow raises many types for a damaged image
            raise ArrayCodecError(f"damaged WebP payload: {type(exc).__name__}: {exc}") from None
    elif codec == SHUFFLE_ZLIB:
        try:
            raw = zlib.decompress(payload)
        except zlib.error as exc:
            raise ArrayCodecError(f"damaged zlib payload: {exc}") from None
        count = int(np.prod(shape))
        if len(raw) != count * dtype.itemsize:
            raise ArrayCodecError(f"payload of {len(raw)} bytes for {count} x {dtype}")
        planes = np.frombuffer(raw, np.uint8).reshape(dtype.itemsize, count)
        arr = np.ascontiguousarray(planes.T).view(dtype).reshape(shape)
    else:
        raise ArrayCodecError(f"unknown codec {codec}")
    if arr.shape != shape:
        raise ArrayCodecError(f"decoded shape {arr.shape}, header says {shape}")
    return arr
