"""How the sensor store keeps one array on disk: compressed, read back bit for bit unless the
caller asks for one of the two bounded encodings (float32, a depth quantum).

- ``uint8`` images of shape (H, W, 3) (the wrist camera's RGB): WebP lossless (Pillow, method
  2: smaller than its fastest method 0 and no slower on the wrist frames, 20.3 against 23.1 kB
  for a 128 x 128 frame, 6.2 against 7.8 ms);
- every other numeric array (depth in metres, F/T and TCP logs, flags) of 1 kB or more
  (``PLANES``): its bytes split into planes by significance (all first bytes of the elements,
  then all second bytes, ...), each plane compressed on its own by zlib (level 6). The high
  bytes of floats vary slowly and compress well; the low bytes of a noisy signal are noise
  that nothing removes, and in a plane of their own they do not spoil the others' codes (a
  wrist depth window takes 5 % less than all planes in one zlib stream at its fastest level).
  A float64 time series (rows = samples, more rows than columns: the TCP logs) is first
  replaced by the second differences of its bit patterns down the rows (wrapping integer
  arithmetic, zigzagged so that small steps of either sign have zero high bytes): a smooth
  trajectory's second differences are small (the TCP logs take 8-11 % less). A float image
  (2-D, at least ``IMAGE_MIN_COLUMNS`` columns: a depth frame) is replaced the same way by the
  first differences of its bit patterns in raster order (each pixel minus the one before it,
  the first of a row minus the last of the row above): its smooth surfaces leave the noise
  (a wrist depth window takes 4.8 % less, 8.7 against 9.2 kB). Arrays under
  1 kB, where each plane's own zlib header would cost more than it saves, are shuffled the
  same way into one zlib stream at its fastest level (``SHUFFLE_ZLIB``).
- a float64 array when the caller asks for ``float32``: its values rounded to float32 (relative
  error at most 2^-24, 6e-8: 3 µN at 50 N, 0.03 µm at 0.5 m), then kept as above (in planes;
  under 1 kB ``FLOAT32``: shuffled, one zlib stream); it reads back as float64. An array that
  float32 cannot hold (beyond its range) is kept lossless. The F/T traces of Insert, Unscrew
  and the probe are noise-filled float64 that shuffling barely shrinks (0.9 of their bytes);
  as float32 they take half (``perception.store`` asks for it for those traces only).
- a depth image (2-D float, metres, 0 = no return) when the caller gives a ``quantum_m``: as
  uint16 multiples of the quantum (``DEPTH_QUANTUM``), each the difference to its left
  neighbour, zigzagged, byte-shuffled, zlib. Every value comes back within half a
  quantum (plus float32 rounding) and a 0 stays 0. An image with a value below 0
  or beyond 65535 quanta, or not finite, is kept lossless instead. At 0.01 mm (a run's
  choice: ``perception.store``) a wrist depth frame takes 16.5 kB against 38.3 kB lossless: the
  twin's depth noise (σ 0.05-0.2 mm) fills the low bits of the float, which no lossless coder
  removes.

A blob is ``MAGIC`` + one codec byte + a 4-byte little-endian header length + a JSON header
(``dtype``, ``shape``; for ``PLANES`` also ``stored``, the dtype of the bytes kept,
``order``, the differences taken, ``along``, ``"rows"`` (down axis 0) or ``"raster"`` (the
flattened array; absent in blobs written before it: rows), and ``planes``, each plane's
compressed length) + the
payload. Blobs of the codecs that the store wrote before (``SHUFFLE_ZLIB`` and ``FLOAT32`` of
any size) read as they always did. A blob that starts with NumPy's ``.npy`` magic instead is a
store written before this encoding (every array as ``np.save`` bytes) and is read as such:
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
WEBP, SHUFFLE_ZLIB, DEPTH_QUANTUM, FLOAT32, PLANES = 1, 2, 3, 4, 5
_U16_MAX = 65535
PLANES_MIN_BYTES = 1024  # below it, one zlib stream (module docstring)
IMAGE_MIN_COLUMNS = 16  # a 2-D float array this wide is an image, not a few-channel series
_PLANE_LEVEL = 6
_UINT = {1: np.uint8, 2: np.uint16, 4: np.uint32, 8: np.uint64}
_INT = {1: np.int8, 2: np.int16, 4: np.int32, 8: np.int64}


class ArrayCodecError(NesytampError, ValueError):
    """A blob that is neither an encoded array nor an ``.npy`` one (named by the caller)."""


def _is_rgb(arr: np.ndarray) -> bool:
    return arr.dtype == np.uint8 and arr.ndim == 3 and arr.shape[2] == 3 and arr.size > 0


def _quantized(arr: np.ndarray, quantum_m: float | None) -> np.ndarray | None:
    """``arr`` as uint16 multiples of ``quantum_m``, or None when it is not a depth image
    that fits (module docstring)."""
    if quantum_m is None or arr.ndim != 2 or arr.dtype.kind != "f" or arr.size == 0:
        return None
    if not np.isfinite(arr).all() or arr.min() < 0:
        return None
    q = np.rint(arr.astype(np.float64) / quantum_m)
    if q.max() > _U16_MAX:
        return None
    return q.astype(np.uint16)


def _zigzag_rows(q: np.ndarray) -> np.ndarray:
    """Each value minus its left neighbour (the first of a row: itself), modulo 2^16, as an
    int16 folded to uint16 by zigzag (0, -1, 1, -2 ... -> 0, 1, 2, 3 ...): small steps of
    either sign become small numbers."""
    d = q.copy()
    d[:, 1:] -= q[:, :-1]  # uint16 arithmetic wraps modulo 2^16
    r = d.view(np.int16).astype(np.int32)
    return ((r << 1) ^ (r >> 15)).astype(np.uint16)


def _unzigzag_rows(z: np.ndarray) -> np.ndarray:
    zi = z.astype(np.int32)
    d = ((zi >> 1) ^ -(zi & 1)).astype(np.int16).view(np.uint16)
    return np.cumsum(d, axis=1, dtype=np.uint16)  # wraps back modulo 2^16


def _shuffled(raw: bytes, itemsize: int) -> bytes:
    planes = np.frombuffer(raw, np.uint8).reshape(-1, itemsize)
    return zlib.compress(np.ascontiguousarray(planes.T).tobytes(), 1)


def _unshuffled(payload: bytes, count: int, itemsize: int) -> np.ndarray:
    try:
        raw = zlib.decompress(payload)
    except zlib.error as exc:
        raise ArrayCodecError(f"damaged zlib payload: {exc}") from None
    if len(raw) != count * itemsize:
        raise ArrayCodecError(f"payload of {len(raw)} bytes for {count} x {itemsize} bytes")
    return np.ascontiguousarray(np.frombuffer(raw, np.uint8).reshape(itemsize, count).T)


def _order(arr: np.ndarray) -> tuple[int, str]:
    """The differences ``PLANES`` takes of ``arr`` and along what (module docstring): first
    differences in raster order for a float image, second differences down the rows for a
    float64 time series, none else."""
    if arr.dtype.kind == "f" and arr.ndim == 2 and arr.itemsize in _UINT:
        if arr.shape[1] >= IMAGE_MIN_COLUMNS:
            return 1, "raster"
        if arr.dtype == np.float64 and arr.shape[0] > arr.shape[1]:
            return 2, "rows"
    return 0, "rows"


def _differenced(arr: np.ndarray, order: int) -> np.ndarray:
    """The bit patterns of ``arr`` (as unsigned ints) differenced ``order`` times down axis 0,
    modulo 2^bits, zigzagged; ``arr`` itself when ``order`` is 0."""
    if order == 0:
        return arr
    u = arr.view(_UINT[arr.itemsize])
    for _ in range(order):
        d = u.copy()
        d[1:] -= u[:-1]  # unsigned arithmetic wraps
        u = d
    s = u.view(_INT[u.itemsize])
    return ((s << 1) ^ (s >> (8 * u.itemsize - 1))).view(u.dtype)


def _undifferenced(z: np.ndarray, order: int, dtype: np.dtype) -> np.ndarray:
    """``_differenced`` undone: the array of ``dtype`` whose differences ``z`` holds."""
    if order == 0:
        return z.view(dtype)
    u = z.view(_UINT[z.itemsize])
    signed = (u >> 1).view(_INT[u.itemsize]) ^ -(u & 1).view(_INT[u.itemsize])
    u = signed.view(u.dtype)
    for _ in range(order):
        u = np.cumsum(u, axis=0, dtype=u.dtype)  # wraps back modulo 2^bits
    return u.view(dtype)


def _planes(arr: np.ndarray, order: int, along: str = "rows") -> tuple[list[int], bytes]:
    """``arr`` (C-contiguous) as ``PLANES`` keeps it: the compressed length of each byte plane
    and the planes one after the other."""
    z = np.ascontiguousarray(_differenced(arr.reshape(-1) if along == "raster" else arr, order))
    planes = np.frombuffer(z.tobytes(), np.uint8).reshape(-1, z.itemsize).T
    parts = [zlib.compress(planes[i].tobytes(), _PLANE_LEVEL) for i in range(z.itemsize)]
    return [len(p) for p in parts], b"".join(parts)


def _from_planes(payload: bytes, header: dict, dtype: np.dtype, shape: tuple) -> np.ndarray:
    try:
        stored = np.dtype(header["stored"])
        order, lengths = int(header["order"]), [int(n) for n in header["planes"]]
        along = str(header.get("along", "rows"))
    except (KeyError, TypeError, ValueError) as exc:
        raise ArrayCodecError(f"bad planes header {header}: {exc}") from None
    count = int(np.prod(shape))
    fits = (order, along) in ((0, "rows"), (2, "rows"), (1, "raster"))
    if len(lengths) != stored.itemsize or sum(lengths) != len(payload) or not fits:
        raise ArrayCodecError(f"planes header {header} does not fit a {len(payload)}-byte payload")
    if order and stored.itemsize not in _UINT:
        raise ArrayCodecError(f"differences of a {stored} array")
    planes, at = [], 0
    for n in lengths:
        try:
            plane = zlib.decompress(payload[at : at + n])
        except zlib.error as exc:
            raise ArrayCodecError(f"damaged zlib plane: {exc}") from None
        if len(plane) != count:
            raise ArrayCodecError(f"a plane of {len(plane)} bytes for {count} elements")
        planes.append(np.frombuffer(plane, np.uint8))
        at += n
    raw = np.ascontiguousarray(np.stack(planes, axis=1)) if planes else np.zeros((0,), np.uint8)
    z = raw.view(stored).reshape(shape) if count else np.zeros(shape, stored)
    if along == "raster":
        return _undifferenced(z.reshape(-1), order, stored).reshape(shape).astype(dtype)
    return _undifferenced(z, order, stored).astype(dtype)


def _as_float32(arr: np.ndarray) -> np.ndarray | None:
    """``arr`` rounded to float32, or None when it is not float64 or float32 cannot hold it."""
    if arr.dtype != np.float64 or arr.size == 0:
        return None
    with np.errstate(over="ignore"):
        a32 = arr.astype(np.float32)
    if not np.array_equal(np.isfinite(a32), np.isfinite(arr)):
        return None  # a value beyond float32's range
    return a32


def encode(arr: np.ndarray, quantum_m: float | None = None, float32: bool = False) -> bytes:
    """``arr`` (numeric, no objects) as a blob that ``decode`` turns back into it exactly; a
    depth image within half of ``quantum_m`` when one is given, a float64 array rounded to
    float32 when ``float32`` (module docstring)."""
    arr = np.asarray(arr)
    if not arr.flags.c_contiguous:
        arr = arr.copy(order="C")
    meta: dict = {"dtype": arr.dtype.str, "shape": list(arr.shape)}
    a32 = _as_float32(arr) if float32 else None
    q = _quantized(arr, quantum_m) if a32 is None else None
    if q is not None:
        meta["quantum_m"] = float(quantum_m)  # type: ignore[arg-type]
        payload = _shuffled(_zigzag_rows(q).tobytes(), 2)
        header = json.dumps(meta).encode()
        return MAGIC + bytes([DEPTH_QUANTUM]) + struct.pack("<I", len(header)) + header + payload
    kept = a32 if a32 is not None else arr
    if _is_rgb(arr):
        from PIL import Image

        out = io.BytesIO()
        Image.fromarray(arr, "RGB").save(out, format="WEBP", lossless=True, method=2, quality=100)
        codec, payload = WEBP, out.getvalue()
    elif kept.nbytes >= PLANES_MIN_BYTES:
        order, along = _order(kept)
        lengths, payload = _planes(kept, order, along)
        meta.update(stored=kept.dtype.str, order=order, along=along, planes=lengths)
        codec = PLANES
    else:
        codec = FLOAT32 if a32 is not None else SHUFFLE_ZLIB
        payload = _shuffled(kept.tobytes(), kept.itemsize)
    header = json.dumps(meta).encode()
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
        count = int(np.prod(shape))
        arr = _unshuffled(payload, count, dtype.itemsize).view(dtype).reshape(shape)
    elif codec == FLOAT32:
        if dtype != np.float64:
            raise ArrayCodecError(f"float32-rounded payload for dtype {dtype}")
        count = int(np.prod(shape))
        arr = _unshuffled(payload, count, 4).view(np.float32).reshape(shape).astype(dtype)
    elif codec == PLANES:
        arr = _from_planes(payload, header, dtype, shape)
    elif codec == DEPTH_QUANTUM:
        quantum = header.get("quantum_m")
        if len(shape) != 2 or dtype.kind != "f" or not isinstance(quantum, float) or quantum <= 0:
            raise ArrayCodecError(f"bad quantized-depth header {header}")
        z = _unshuffled(payload, int(np.prod(shape)), 2).view(np.uint16).reshape(shape)
        arr = (_unzigzag_rows(z).astype(np.float64) * quantum).astype(dtype)
    else:
        raise ArrayCodecError(f"unknown codec {codec}")
    if arr.shape != shape:
        raise ArrayCodecError(f"decoded shape {arr.shape}, header says {shape}")
    return arr
