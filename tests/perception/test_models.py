"""Conformance of every registered perception model, its featuriser and its targets."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from nesytamp.perception import features as fx
from nesytamp.perception.specs import (
    MODEL_SPECS,
    PerceptionConfigError,
    TaskType,
    UnknownModelError,
    check_domain,
    get_spec,
    probabilities,
)
from tests.perception import synth

NAMES = sorted(MODEL_SPECS)


def _inputs(name: str, n: int, seed: int = 0) -> np.ndarray:
    spec = MODEL_SPECS[name]
    rng = np.random.default_rng(seed)
    return np.stack(
        [spec.featurise(*synth.RECORDS[spec.record_kind](rng).to_arrays()) for _ in range(n)]
    )


def test_registry_holds_the_six_models():
    assert set(NAMES) == {
        "vision_pose", "above_screw", "target_aim", "force_pose", "socketed", "disassembled",
    }  # fmt: skip


def test_unknown_model_is_an_error_listing_the_known_ones():
    with pytest.raises(UnknownModelError, match=r"'nope'; known: \['above_screw'"):
        get_spec("nope")


@pytest.mark.parametrize("name", NAMES)
def test_featuriser_shape_dtype_finite(name):
    x = _inputs(name, 3)
    spec = MODEL_SPECS[name]
    assert x.shape == (3, *spec.input_shape) and x.dtype == np.float32
    assert np.isfinite(x).all()


@pytest.mark.parametrize("name", NAMES)
def test_model_output_shape_dtype_finite(name):
    spec = MODEL_SPECS[name]
    torch.manual_seed(0)
    module = spec.build().eval()
    with torch.inference_mode():
        out = module(torch.from_numpy(_inputs(name, 4)))
    assert out.shape == (4, spec.output_dim) and out.dtype == torch.float32
    assert torch.isfinite(out).all()
    if spec.task is TaskType.CLASSIFIER:
        p = probabilities(out)
        assert ((p >= 0) & (p <= 1)).all()
        torch.testing.assert_close(p.sum(dim=1), torch.ones(4, dtype=torch.float64))


@pytest.mark.parametrize("name", [n for n in NAMES if MODEL_SPECS[n].task is TaskType.POSE])
def test_pose_target_decodes_back_to_the_world_label(name):
    spec = MODEL_SPECS[name]
    rng = np.random.default_rng(5)
    rec = synth.RECORDS[spec.record_kind](rng)
    _, meta = rec.to_arrays()
    label = (0.31, -0.004, 0.021, 0.2)
    if name == "force_pose":  # the force estimate keeps the probe centre's angle
        label = (*label[:3], meta["center"][3])
    back = spec.decode(spec.target(label, meta), meta)
    dth = (back[3] - label[3] + math.pi / 6) % (math.pi / 3) - math.pi / 6  # modulo 60°
    np.testing.assert_allclose(back[:3], label[:3], atol=1e-6)
    assert abs(dth) < 1e-5


def test_vision_target_is_in_the_tcp_frame():
    """A screw 2 mm along the TCP's own x axis gives dx = 2 mm whatever the TCP yaw."""
    for yaw in (0.0, 1.0, -2.5):
        meta = {"tcp": [0.3, 0.1, 0.05, yaw]}
        label = (0.3 + 0.002 * math.cos(yaw), 0.1 + 0.002 * math.sin(yaw), 0.02, yaw)
        t = fx.vision_pose_target(label, meta)
        np.testing.assert_allclose(t, [2.0, 0.0, -30.0, 1.0, 0.0], atol=1e-4)


def test_force_features_pad_and_mask():
    rec = synth.force_probe(np.random.default_rng(0), passes=1)
    x = fx.probe_features(*rec.to_arrays()).reshape(fx.PROBE_MAX_TOUCHES, -1)
    np.testing.assert_array_equal(x[:, -1], [1, 1, 1, 0, 0, 0, 0, 0])
    assert not x[3:].any()
    # The side pair brackets the head: the midpoint of its stops is the screw's x offset.
    stops_x = x[1:3, 7]
    target = fx.force_pose_target((0.3, 0.0, 0.02, 0.0), rec.to_arrays()[1])
    assert abs(stops_x.mean() - target[0]) < 0.05


def test_featuriser_refuses_missing_and_non_finite_input():
    arrays, meta = synth.insert_record(np.random.default_rng(0)).to_arrays()
    with pytest.raises(fx.FeatureError, match="no push test"):
        fx.insert_features(arrays, {**meta, "push": None})
    bad = dict(arrays)
    bad["wrench_log"] = np.array(arrays["wrench_log"])
    bad["wrench_log"][0, 0] = np.inf
    with pytest.raises(fx.FeatureError, match="'wrench_log' contains NaN or Inf"):
        fx.insert_features(bad, meta)
    rgbd_arrays, rgbd_meta = synth.vision_capture(np.random.default_rng(0)).to_arrays()
    with pytest.raises(fx.FeatureError, match="no array 'depth'"):
        fx.rgbd_features({"rgb": rgbd_arrays["rgb"]}, rgbd_meta, fx.VisionFeatureConfig())


def test_classifier_label_must_be_zero_or_one():
    with pytest.raises(fx.FeatureError, match=r"\(0.0,\) or \(1.0,\)"):
        fx.class_target((0.5,), {})


def test_classifiers_match_the_domain(domain):
    check_domain(domain)  # the packaged domain: every neural predicate has its classifier
    wrong = dict(MODEL_SPECS)
    del wrong["socketed"]
    with pytest.raises(PerceptionConfigError, match="'socketed' has no classifier"):
        check_domain(domain, wrong)
