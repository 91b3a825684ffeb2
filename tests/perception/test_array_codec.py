"""The sensor store's array encoding: every array reads back bit for bit, a store of ``.npy``
blobs (written before the encoding) stays readable, a damaged blob is a StoreError, and a real
wrist capture shrinks."""

from __future__ import annotations

import io
import sqlite3

import numpy as np
import pytest

from nesytamp.perception import array_codec
from nesytamp.perception.store import SensorStore, StoreError

RNG = np.random.default_rng(0)
ARRAYS = [
    RNG.integers(0, 255, (64, 48, 3), dtype=np.uint8),  # an RGB image: WebP lossless
    RNG.random((32, 32)).astype(np.float32),
    RNG.random((50, 6)),
    np.array(3.0),
    np.zeros((0, 6)),
    np.array([True, False, True]),
    np.array(["ab", "c"]),
    np.arange(5, dtype=">i4"),
    RNG.random((4, 5, 6))[:, ::2],  # not contiguous
    np.array([np.nan, np.inf, -0.0]),
]


@pytest.mark.parametrize("arr", ARRAYS, ids=lambda a: f"{a.dtype}{a.shape}")
def test_every_array_reads_back_bit_for_bit(arr: np.ndarray) -> None:
    out = array_codec.decode(array_codec.encode(arr))
    assert out.dtype == arr.dtype and out.shape == arr.shape
    assert out.tobytes() == np.ascontiguousarray(arr).tobytes()


# --- arrays of 1 kB or more: byte planes, each its own zlib stream -----------------------

_T = np.linspace(0.0, 1.0, 400)[:, None]
SMOOTH = 0.5 + 0.02 * np.sin(3 * _T + np.arange(4)) + RNG.normal(0, 1e-6, (400, 4))  # a TCP log
EDGES = RNG.random((300, 4))
EDGES[::7] = [np.nan, np.inf, -np.inf, -0.0]
EDGES[5] = [np.finfo(float).max, np.finfo(float).tiny, 5e-324, -np.finfo(float).max]
LARGE = [
    SMOOTH,  # float64 time series: second differences
    EDGES,  # every awkward bit pattern through the wrapping differences
    RNG.random((64, 64)).astype(np.float32),  # a depth window: raster differences
    np.array([[0.0, -0.0, np.nan, np.inf, -np.inf, 1e-45, 3e38, -3e38] * 4] * 9, np.float32),
    RNG.random((6, 400)),  # float64, more columns than rows: no differences
    RNG.integers(-(2**62), 2**62, (500, 3)),  # int64
    RNG.integers(0, 255, (40, 40), dtype=np.uint8),  # not an RGB image
    np.array(["abc", "de"] * 200),  # strings: 12-byte elements
    np.arange(1000, dtype=">f8").reshape(250, 4),  # big-endian
    RNG.random((300, 8))[:, ::2],  # not contiguous
    RNG.random((20, 10, 6)),
]


@pytest.mark.parametrize("arr", LARGE, ids=lambda a: f"{a.dtype}{a.shape}")
def test_a_large_array_is_kept_in_planes_bit_for_bit(arr: np.ndarray) -> None:
    blob = array_codec.encode(arr)
    assert blob[len(array_codec.MAGIC)] == array_codec.PLANES
    out = array_codec.decode(blob)
    assert out.dtype == arr.dtype and out.shape == arr.shape
    assert out.tobytes() == np.ascontiguousarray(arr).tobytes()


def test_a_small_array_stays_one_stream() -> None:
    blob = array_codec.encode(RNG.random((10, 6)))  # 480 bytes
    assert blob[len(array_codec.MAGIC)] == array_codec.SHUFFLE_ZLIB


def test_a_float32_rounded_time_series_in_planes_reads_back_as_its_rounding() -> None:
    blob = array_codec.encode(SMOOTH, float32=True)
    assert blob[len(array_codec.MAGIC)] == array_codec.PLANES
    out = array_codec.decode(blob)
    assert out.dtype == np.float64
    assert np.array_equal(out, SMOOTH.astype(np.float32).astype(np.float64))


def test_second_differences_shrink_a_smooth_trajectory() -> None:
    with_differences = len(array_codec._planes(SMOOTH, 2)[1])
    assert with_differences < 0.9 * len(array_codec._planes(SMOOTH, 0)[1])


def _depth_window(rng: np.random.Generator) -> np.ndarray:
    """A wrist depth window as the twin renders it: a tilted plane 8 cm away with the
    camera's noise (σ = 0.01 / m · Z², 0.064 mm), no-return pixels at a corner, float32."""
    plane = 0.08 + 2e-4 * np.arange(64)[None, :] + 1e-4 * np.arange(64)[:, None]
    depth = (plane + 0.01 * plane**2 * rng.standard_normal((64, 64))).astype(np.float32)
    depth[:5, :9] = 0.0
    return depth


def test_raster_differences_shrink_a_depth_window() -> None:
    depth = _depth_window(np.random.default_rng(3))
    blob = array_codec.encode(depth)
    assert array_codec.decode(blob).tobytes() == depth.tobytes()
    assert array_codec._order(depth) == (1, "raster")
    assert len(array_codec._planes(depth, 1, "raster")[1]) < 0.97 * len(
        array_codec._planes(depth, 0)[1]
    )


def test_a_planes_blob_without_along_reads_down_the_rows() -> None:
    # The headers of the blobs written before raster differences had no "along".
    import json
    import struct

    blob = array_codec.encode(SMOOTH)
    start = len(array_codec.MAGIC) + 5
    (n,) = struct.unpack("<I", blob[start - 4 : start])
    header = json.loads(blob[start : start + n])
    assert header.pop("along") == "rows"
    text = json.dumps(header).encode()
    old = blob[: start - 4] + struct.pack("<I", len(text)) + text + blob[start + n :]
    assert array_codec.decode(old).tobytes() == SMOOTH.tobytes()
    header.update(order=2, along="raster")  # a transform the encoder never writes
    text = json.dumps(header).encode()
    bad = blob[: start - 4] + struct.pack("<I", len(text)) + text + blob[start + n :]
    with pytest.raises(array_codec.ArrayCodecError, match="does not fit"):
        array_codec.decode(bad)


def _old_blob(codec: int, arr: np.ndarray, itemsize: int, payload_of: np.ndarray) -> bytes:
    import json
    import struct

    header = json.dumps({"dtype": arr.dtype.str, "shape": list(arr.shape)}).encode()
    payload = array_codec._shuffled(payload_of.tobytes(), itemsize)
    return array_codec.MAGIC + bytes([codec]) + struct.pack("<I", len(header)) + header + payload


def test_large_arrays_the_store_wrote_in_one_stream_stay_readable() -> None:
    old = _old_blob(array_codec.SHUFFLE_ZLIB, SMOOTH, 8, SMOOTH)
    assert array_codec.decode(old).tobytes() == SMOOTH.tobytes()
    old32 = _old_blob(array_codec.FLOAT32, SMOOTH, 4, SMOOTH.astype(np.float32))
    assert np.array_equal(array_codec.decode(old32), SMOOTH.astype(np.float32).astype(float))


def test_a_damaged_planes_blob_is_named() -> None:
    blob = bytearray(array_codec.encode(SMOOTH))
    blob[-5] ^= 0xFF  # inside the last plane's zlib stream
    with pytest.raises(array_codec.ArrayCodecError, match="damaged zlib plane"):
        array_codec.decode(bytes(blob))
    with pytest.raises(array_codec.ArrayCodecError, match="does not fit"):
        array_codec.decode(array_codec.encode(SMOOTH)[:-3])


def test_a_store_of_npy_blobs_stays_readable_and_a_damaged_blob_is_named(tmp_path) -> None:
    path = tmp_path / "s.sqlite"
    with SensorStore(path) as store:
        ref = store.put("rgbd", {"depth": ARRAYS[1], "rgb": ARRAYS[0]}, {"task_id": "task00000"})
    buf = io.BytesIO()
    np.save(buf, ARRAYS[1], allow_pickle=False)
    with sqlite3.connect(path) as db:  # the depth blob as a store before the encoding held it
        db.execute("UPDATE arrays SET data = ? WHERE name = 'depth'", (buf.getvalue(),))
    with SensorStore(path) as store:
        got = store.get(ref)
        assert np.array_equal(got.arrays["depth"], ARRAYS[1])
        assert np.array_equal(got.arrays["rgb"], ARRAYS[0])
    with sqlite3.connect(path) as db:
        db.execute("UPDATE arrays SET data = ? WHERE name = 'rgb'", (b"NZA1\x01garbage",))
    with SensorStore(path) as store, pytest.raises(StoreError, match="array 'rgb' cannot be read"):
        store.get(ref)


def test_the_same_input_keeps_its_ref(tmp_path) -> None:
    # The ref hashes the .npy bytes of the arrays, not their encoding: a record stored by this
    # encoding and one stored before it share a ref (buffers and traces keep pointing right).
    import hashlib
    import json

    arrays, meta = {"depth": ARRAYS[1]}, {"task_id": "task00001"}
    h = hashlib.sha256(b"rgbd")
    buf = io.BytesIO()
    np.save(buf, ARRAYS[1], allow_pickle=False)
    h.update(b"\0depth\0" + buf.getvalue())
    h.update(b"\0meta\0" + json.dumps(meta, sort_keys=True).encode())
    with SensorStore(tmp_path / "s.sqlite") as store:
        assert store.put("rgbd", arrays, meta) == f"rgbd:{h.hexdigest()[:24]}"


@pytest.mark.slow
def test_a_wrist_capture_takes_less_room() -> None:
    from nesytamp.execution.records import VisionCapture
    from nesytamp.sim.twin import Twin

    twin = Twin.create(seed=1)
    try:
        twin.new_task(0)
        capture = VisionCapture(twin.backend.capture_rgbd(), twin.backend.tcp_pose())
    finally:
        twin.close()
    arrays, _ = capture.to_arrays()
    raw = enc = 0
    for arr in arrays.values():
        buf = io.BytesIO()
        np.save(buf, arr, allow_pickle=False)
        raw += len(buf.getvalue())
        enc += len(array_codec.encode(arr))
    assert enc < 0.75 * raw, (enc, raw)


# --- the quantized depth (the task loop's store) ------------------------------------------

QUANTUM = 1e-5


def test_a_quantized_depth_reads_back_within_half_a_quantum() -> None:
    # a tilted plane 15 cm away with the camera's noise (σ 0.1 mm), as the wrist camera sees
    plane = 0.15 + 1e-3 * np.arange(30)[None, :] + 5e-4 * np.arange(40)[:, None]
    depth = (plane + RNG.normal(0.0, 1e-4, (40, 30))).astype(np.float32)
    depth[:4, :6] = 0.0  # no return
    blob = array_codec.encode(depth, QUANTUM)
    assert blob[len(array_codec.MAGIC)] == array_codec.DEPTH_QUANTUM
    out = array_codec.decode(blob)
    assert out.dtype == depth.dtype and out.shape == depth.shape
    assert np.abs(out.astype(np.float64) - depth).max() <= QUANTUM / 2 + 1e-7
    assert (out[:4, :6] == 0).all() and (out[4:] > 0).all()
    assert len(blob) < 0.6 * len(array_codec.encode(depth))


@pytest.mark.parametrize(
    "arr",
    [
        np.full((3, 3), 0.7, np.float32),  # beyond 65535 quanta (0.655 m)
        np.array([[0.1, -0.01]], np.float32),  # negative
        np.array([[0.1, np.nan]], np.float32),  # not finite
        RNG.random(10),  # not an image
        RNG.integers(0, 9, (4, 4)),  # not float
    ],
    ids=["far", "negative", "nan", "1-d", "int"],
)
def test_what_does_not_fit_the_quantum_stays_lossless(arr: np.ndarray) -> None:
    blob = array_codec.encode(arr, QUANTUM)
    assert blob[len(array_codec.MAGIC)] != array_codec.DEPTH_QUANTUM
    assert array_codec.decode(blob).tobytes() == arr.tobytes()


def test_only_an_rgbd_depth_is_quantized_and_the_ref_is_the_sensed_inputs(tmp_path) -> None:
    depth = (0.1 + 0.2 * RNG.random((16, 16))).astype(np.float32)
    arrays, meta = {"depth": depth, "rgb": ARRAYS[0][:16, :16]}, {"task_id": "task00002"}
    with SensorStore(tmp_path / "lossless.sqlite") as lossless:
        ref = lossless.put("rgbd", arrays, meta)
        assert np.array_equal(lossless.get(ref).arrays["depth"], depth)
    with SensorStore(tmp_path / "loop.sqlite", depth_quantum_m=QUANTUM) as loop:
        assert loop.put("rgbd", arrays, meta) == ref  # the ref names the input as sensed
        got = loop.get(ref).arrays
        assert 0 < np.abs(got["depth"] - depth).max() <= QUANTUM / 2 + 1e-7
        assert np.array_equal(got["rgb"], arrays["rgb"])
        other = loop.put("other", {"depth": depth}, meta)  # not an rgbd record: lossless
        assert np.array_equal(loop.get(other).arrays["depth"], depth)
    with pytest.raises(StoreError, match="depth_quantum_m"):
        SensorStore(tmp_path / "bad.sqlite", depth_quantum_m=0.01)
