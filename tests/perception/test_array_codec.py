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
