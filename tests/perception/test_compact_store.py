"""The compact sensor store (``RunConfig.compact_store``, the default): of a wrist frame it
keeps only the square the vision models read, and the F/T traces as float32.

On synthetic inputs: the cut frame keeps the input's ref and says where it was cut from, every
vision feature is the one of the whole frame bit for bit, a crop outside the kept square is
named, a cut frame's principal point moves with the cut, and the named float64 arrays come
back within float32 rounding (an array float32 cannot hold stays lossless, the rest as
sensed). On the records of real loop tasks (scenario ``all``, before and after its camera
knock, stored losslessly by the run): every model decides on the compact copy what it decided
on the record as sensed."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from nesytamp.execution.records import FT_ARRAYS, STORED_WINDOW, VisionCapture
from nesytamp.perception import array_codec
from nesytamp.perception.features import (
    FeatureError,
    VisionFeatureConfig,
    crop_box,
    rgbd_features,
    vision_window,
)
from nesytamp.perception.store import SensorStore, StoreError

RNG = np.random.default_rng(7)


def _frame(h: int = 128, w: int = 128) -> tuple[dict[str, np.ndarray], dict]:
    rgb = RNG.integers(0, 256, (h, w, 3), dtype=np.uint8)
    depth = (0.08 + 0.01 * RNG.random((h, w))).astype(np.float32)
    depth[5, 7] = 0.0  # a pixel with no return
    meta = {
        "tcp": [0.5, -0.1, 0.2, 0.3],
        "camera_pose": None,
        "intrinsics": [110.0, 110.0, w / 2, h / 2],
        "stamp_s": 1.5,
        "task_id": "task00003",
    }
    return {"rgb": rgb, "depth": depth}, meta


def test_a_cut_frame_keeps_its_ref_and_every_vision_feature(tmp_path: Path) -> None:
    arrays, meta = _frame()
    with (
        SensorStore(tmp_path / "whole.sqlite") as whole,
        SensorStore(tmp_path / "cut.sqlite", window=vision_window) as cut,
    ):
        ref = whole.put("rgbd", arrays, meta)
        assert cut.put("rgbd", arrays, meta) == ref  # the ref names the input as sensed
        stored = cut.get(ref)
    top, left, side = vision_window(128, 128)
    assert side == 64 and stored.arrays["rgb"].shape == (64, 64, 3)
    assert stored.meta[STORED_WINDOW] == [top, left, 128, 128]
    assert np.array_equal(stored.arrays["depth"], arrays["depth"][top : top + 64, left : left + 64])
    cfg = VisionFeatureConfig()
    assert np.array_equal(
        rgbd_features(stored.arrays, stored.meta, cfg), rgbd_features(arrays, meta, cfg)
    )


def test_a_crop_outside_the_kept_square_is_named() -> None:
    arrays, meta = _frame()
    top, left, side = crop_box(128, 128, VisionFeatureConfig())
    cut = {k: v[top : top + side, left + 4 : left + 4 + side] for k, v in arrays.items()}
    with pytest.raises(FeatureError, match="not inside the stored window"):
        rgbd_features(
            cut, {**meta, STORED_WINDOW: [top, left + 4, 128, 128]}, VisionFeatureConfig()
        )
    with pytest.raises(FeatureError, match="does not hold pixels"):
        rgbd_features(cut, {**meta, STORED_WINDOW: [top, 100, 128, 128]}, VisionFeatureConfig())


def test_a_cut_frame_is_the_same_camera_rays() -> None:
    arrays, meta = _frame()
    top, left, side = vision_window(128, 128)
    cut = {k: v[top : top + side, left : left + side] for k, v in arrays.items()}
    frame = VisionCapture.from_arrays(cut, {**meta, STORED_WINDOW: [top, left, 128, 128]}).frame
    assert (frame.cx, frame.cy) == (64.0 - left, 64.0 - top)
    assert frame.rgb.shape == (side, side, 3)


def test_a_window_outside_the_frame_is_refused(tmp_path: Path) -> None:
    arrays, meta = _frame()
    with SensorStore(tmp_path / "s.sqlite", window=lambda h, w: (h - 10, 0, 20)) as store:
        with pytest.raises(StoreError, match="not inside a 128 x 128 frame"):
            store.put("rgbd", arrays, meta)
        assert len(store) == 0  # nothing half-written


def test_the_named_float64_arrays_come_back_within_float32_rounding(tmp_path: Path) -> None:
    log = RNG.normal(0.0, 20.0, (500, 6))
    tcp = RNG.normal(0.3, 0.1, (500, 4))
    huge = np.array([1.0, 1e300])
    small = np.arange(6, dtype=np.int64)
    arrays = {"wrench_log": log, "tcp_log": tcp, "huge": huge, "steps": small}
    with SensorStore(
        tmp_path / "s.sqlite", float32_arrays={"wrench_log", "huge", "steps"}
    ) as store:
        got = store.get(store.put("insert", arrays, {})).arrays
    assert got["wrench_log"].dtype == np.float64
    assert np.array_equal(got["wrench_log"], log.astype(np.float32).astype(np.float64))
    assert np.abs(got["wrench_log"] - log).max() <= np.abs(log).max() * 2.0**-24
    assert np.array_equal(got["tcp_log"], tcp)  # not named: as sensed
    assert np.array_equal(got["huge"], huge)  # beyond float32's range: lossless
    assert np.array_equal(got["steps"], small)  # not float64: as sensed
    blob = array_codec.encode(log, float32=True)
    assert len(blob) < 0.6 * len(array_codec.encode(log))
    with pytest.raises(StoreError, match="array names"):
        SensorStore(tmp_path / "t.sqlite", float32_arrays="wrench_log")


TASKS = (0, 1, 2, 50, 51, 52)


@pytest.fixture(scope="module")
def sensed(pretrained: Path, tmp_path_factory: pytest.TempPathFactory):
    """The records of real loop tasks as sensed (the run's store losslessly) and its models."""
    from nesytamp.experiments.closed_loop import ClosedLoopRun, RunConfig

    out = tmp_path_factory.mktemp("loop")
    config = RunConfig(
        seed=0, scenario="all", learning=False, pretrained=str(pretrained), compact_store=False
    )
    run = ClosedLoopRun(config, out)
    try:
        for i in TASKS:
            run.run_task(i)
    finally:
        run.twin.close()
    return out / "sensors.sqlite", run.registry


@pytest.mark.slow
def test_every_model_decides_on_the_compact_copy_what_it_decided(sensed, tmp_path: Path) -> None:
    path, registry = sensed
    checked: dict[str, int] = {}
    worst = 0.0
    with (
        SensorStore(path) as source,
        SensorStore(
            tmp_path / "compact.sqlite", window=vision_window, float32_arrays=FT_ARRAYS
        ) as compact,
    ):
        for ref in source.refs():
            whole = source.get(ref)
            assert compact.put(whole.kind, dict(whole.arrays), dict(whole.meta)) == ref
            copy = compact.get(ref)
            for name in sorted(registry.specs):
                spec = registry.spec(name)
                if spec.record_kind != whole.kind:
                    continue
                model = registry.current(name)
                x = spec.featurise(whole.arrays, whole.meta)
                y = spec.featurise(copy.arrays, copy.meta)
                if whole.kind == "rgbd":
                    assert np.array_equal(x, y), name  # the window holds every pixel read
                worst = max(worst, float(np.abs(x - y).max()))
                if spec.task.value == "pose":
                    a = np.array(spec.decode(model.forward(x), whole.meta))
                    b = np.array(spec.decode(model.forward(y), copy.meta))
                    assert np.abs(a[:3] - b[:3]).max() < 1e-6, name  # metres: a micrometre
                else:
                    assert (model.proba(x)[1] >= 0.5) == (model.proba(y)[1] >= 0.5), name
                checked[name] = checked.get(name, 0) + 1
    assert worst < 1e-3
    kinds = {registry.spec(n).record_kind for n in checked}
    assert {"rgbd", "insert", "unscrew", "force_probe"} <= kinds, checked
