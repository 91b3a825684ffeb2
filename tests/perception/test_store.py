"""Sensor store: exact round trips, durability across reopening and a killed writer."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from nesytamp.execution.records import VisionCapture
from nesytamp.perception.store import SensorStore, StoreError
from tests.perception import synth


def test_round_trip_and_reopen(tmp_path):
    rec = synth.vision_capture(np.random.default_rng(0))
    path = tmp_path / "s.sqlite"
    with SensorStore(path) as store:
        ref = store.put_record(rec, task_id="t1")
        got = store.get(ref)
        assert got.kind == "rgbd" and got.meta["task_id"] == "t1"
        assert got.meta["tcp"] == [rec.tcp.x, rec.tcp.y, rec.tcp.z, rec.tcp.yaw]
        assert "camera_pose" in got.meta
        np.testing.assert_array_equal(got.arrays["rgb"], rec.frame.rgb)
        assert got.arrays["rgb"].dtype == np.uint8
    with SensorStore(path) as again:  # a new connection: what was put is on disk
        got = again.get(ref)
        np.testing.assert_array_equal(got.arrays["depth"], rec.frame.depth)
        back = VisionCapture.from_arrays(got.arrays, got.meta)
        assert back.tcp == rec.tcp
        assert again.refs("rgbd") == [ref] and len(again) == 1


def test_refs_are_content_addressed(tmp_path):
    store = SensorStore(tmp_path / "s.sqlite")
    a = store.put("x", {"v": np.arange(3.0)}, {"k": 1})
    assert store.put("x", {"v": np.arange(3.0)}, {"k": 1}) == a  # same content, same ref
    assert store.put("x", {"v": np.arange(3.0)}, {"k": 2}) != a
    assert store.put("x", {"v": np.arange(4.0)}, {"k": 1}) != a
    assert len(store) == 3 and a.startswith("x:")


def test_missing_ref_is_a_key_error_naming_it(tmp_path):
    store = SensorStore(tmp_path / "s.sqlite")
    with pytest.raises(KeyError, match="rgbd:deadbeef"):
        store.get("rgbd:deadbeef")
    assert "rgbd:deadbeef" not in store


def test_refuses_object_arrays_and_non_json_meta(tmp_path):
    store = SensorStore(tmp_path / "s.sqlite")
    with pytest.raises(StoreError, match="object arrays"):
        store.put("x", {"bad": np.array([{"a": 1}], dtype=object)}, {})
    with pytest.raises(StoreError, match="not plain finite JSON"):
        store.put("x", {}, {"nan": float("nan")})
    with pytest.raises(StoreError, match="would overwrite"):
        store.put_record(synth.force_probe(np.random.default_rng(0)), center=1)
    assert len(store) == 0


def test_acknowledged_samples_survive_a_killed_writer(tmp_path):
    """A child process prints each ref once put() returned, then is SIGKILLed mid-stream:
    every ref it acknowledged must be readable afterwards."""
    path = tmp_path / "s.sqlite"
    code = textwrap.dedent(
        f"""
        import sys, numpy as np
        from nesytamp.perception.store import SensorStore
        store = SensorStore({str(path)!r})
        i = 0
        while True:
            ref = store.put("x", {{"v": np.full(2000, float(i))}}, {{"i": i}})
            print(ref, i, flush=True)
            i += 1
        """
    )
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    acked = []
    try:
        for line in proc.stdout:
            acked.append(line.split())
            if len(acked) == 30:
                break
    finally:
        os.kill(proc.pid, signal.SIGKILL)
        proc.wait()
    assert len(acked) == 30
    with SensorStore(path) as store:
        for ref, i in acked:
            got = store.get(ref)
            assert got.meta["i"] == int(i) and got.arrays["v"][0] == float(i)
