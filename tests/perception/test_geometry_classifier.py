"""The vision classifiers' geometry: the rule from regressed tip geometry to the class, its
thresholds against the label definitions, the geometry target, and training with and without
it (pretraining fits it, fine-tuning on relabelled predicates cannot)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from nesytamp.perception import features as fx
from nesytamp.perception import specs
from nesytamp.perception.models import GeometryClassifierNet
from nesytamp.perception.specs import MODEL_SPECS
from nesytamp.perception.training import ArrayDataset, TrainConfig, TrainingError, evaluate, train
from tests.perception import synth


def test_thresholds_are_the_label_definitions():
    from nesytamp.cad import socket_for
    from nesytamp.domain.predicates import get_predicate
    from nesytamp.sim.pack import PackLayout

    tol = socket_for(PackLayout().screw).capture_tolerance
    assert tol * 1e3 == pytest.approx(specs.CAPTURE_TOLERANCE_MM)
    assert [tol * 1e3] == pytest.approx(MODEL_SPECS["target_aim"].architecture["tau"])
    above = get_predicate("above_screw").region
    assert above is not None and above.radius_m is not None and above.height_m is not None
    above_m = (above.radius_m, *above.height_m)
    np.testing.assert_allclose(
        np.array(above_m) * 1e3, MODEL_SPECS["above_screw"].architecture["tau"]
    )


def _fixed(rule: str, tau: tuple[float, ...], g: tuple[float, float, float]):
    """A net whose head outputs the geometry ``g`` for any input."""
    torch.manual_seed(0)
    net = GeometryClassifierNet(fx.VISION_CHANNELS, 16, rule, tau).eval()
    last = net.head[-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.tensor(g))
    return net


def test_radius_rule_is_a_logistic_in_the_offset():
    x = torch.zeros(1, fx.VISION_CHANNELS, 16, 16)
    for u, v, want in ((0.3, 0.4, True), (0.9, 0.0, True), (0.8, 0.8, False), (-3.0, 0.5, False)):
        net = _fixed("radius", (1.0,), (u, v, 40.0))
        logits, g = net.geometry(x)
        p1 = torch.softmax(logits, dim=1)[0, 1].item()
        r = math.sqrt(u * u + v * v + 1e-4)
        assert p1 == pytest.approx(1 / (1 + math.exp(-4.0 * (1.0 - r))), rel=1e-5)
        assert (p1 > 0.5) is want
        torch.testing.assert_close(g[0], torch.tensor([u, v, 40.0]))
        torch.testing.assert_close(net(x), logits)


@pytest.mark.parametrize(
    ("g", "want"),
    [
        ((1.0, 1.0, 30.0), True),
        ((4.0, -3.5, 30.0), False),  # outside the 5 mm radius (5.3 mm)
        ((0.0, 0.0, 4.0), False),  # too low
        ((0.0, 0.0, 75.0), False),  # too high
        ((0.0, 0.0, 12.0), True),
    ],
)
def test_box_rule_needs_every_condition(g, want):
    net = _fixed("box", (5.0, 8.0, 60.0), g)
    p1 = torch.softmax(net(torch.zeros(2, fx.VISION_CHANNELS, 16, 16)), dim=1)[:, 1]
    assert bool((p1 > 0.5).all()) is want and bool((p1 > 0.5).any()) is want


def test_bad_rule_or_thresholds_are_errors():
    with pytest.raises(ValueError, match="rule must be one of"):
        GeometryClassifierNet(5, 16, "disc", (1.0,))
    with pytest.raises(ValueError, match="takes 3 thresholds"):
        GeometryClassifierNet(5, 16, "box", (1.0,))


def test_geometry_target_is_in_the_tool_frame():
    rec = synth.vision_capture(np.random.default_rng(0))
    _, meta = rec.to_arrays()
    yaw = meta["tcp"][3]
    truth = {
        "tip_dx_m": 0.001 * math.cos(yaw),
        "tip_dy_m": 0.001 * math.sin(yaw),
        "tip_height_m": 0.025,
    }
    # 1 mm along the tool's x axis, 25 mm above the head.
    np.testing.assert_allclose(fx.tip_geometry_target(truth, meta), [1.0, 0.0, 25.0], atol=1e-5)
    with pytest.raises(fx.FeatureError, match="tip_height_m"):
        fx.tip_geometry_target({"tip_dx_m": 0.0, "tip_dy_m": 0.0}, meta)


def _aim_data(n: int, seed: int, geometry: bool) -> ArrayDataset:
    """Synthetic frames with a random lateral geometry (aimed when within 1 mm) at a fixed
    height of 30 mm."""
    rng = np.random.default_rng(seed)
    spec = MODEL_SPECS["target_aim"]
    xs, ys, gs = [], [], []
    for _ in range(n):
        rec = synth.vision_capture(rng)
        arrays, meta = rec.to_arrays()
        xs.append(spec.featurise(arrays, meta))
        u, v = rng.uniform(-3, 3, 2)
        gs.append([u, v, 30.0])
        ys.append(int(math.hypot(u, v) <= 1.0))
    return ArrayDataset(
        np.stack(xs), np.array(ys, np.int64), np.array(gs, np.float32) if geometry else None
    )


def test_training_fits_the_geometry_when_given_and_classifies_without_it():
    spec = MODEL_SPECS["target_aim"]
    data = _aim_data(16, seed=1, geometry=True)
    cfg = TrainConfig(epochs=8, batch_size=8, lr=1e-2, warmup_epochs=1)
    module, m = train("target_aim", data, cfg, seed=0)
    assert "train_err_uv_mm_median" in m and "train_err_h_mm_median" in m
    # The same data without geometry (a fine-tune's relabelled samples): class loss only.
    plain = ArrayDataset(data.x, data.y)
    module2, m2 = train("target_aim", plain, cfg, seed=0)
    assert "train_err_uv_mm_median" not in m2
    assert m2["loss_final"] < m2["loss_initial"]
    # The synthetic offsets are not in the frames (nothing to learn there in a few steps); the
    # height is one value (30 mm), which only the geometry loss pulls the regression towards
    # (the radius rule does not read it).
    with_geometry = evaluate(spec, module, data)["err_h_mm_median"]
    without = evaluate(spec, module2, data)["err_h_mm_median"]
    assert with_geometry < without - 2.0


def test_geometry_targets_are_checked():
    data = _aim_data(4, seed=2, geometry=True)
    with pytest.raises(TrainingError, match="regresses none"):
        train("socketed", ArrayDataset(np.zeros((4, 76), np.float32), data.y, data.aux),
              TrainConfig(epochs=1), seed=0)  # fmt: skip
    with pytest.raises(TrainingError, match="geometry targets are"):
        train("target_aim", ArrayDataset(data.x, data.y, data.aux[:, :2]), TrainConfig(epochs=1),
              seed=0)  # fmt: skip
    with pytest.raises(TrainingError, match="NaN"):
        ArrayDataset(data.x, data.y, np.full_like(data.aux, np.nan))
    with pytest.raises(TrainingError, match="some parts have geometry"):
        ArrayDataset.concat([data, ArrayDataset(data.x, data.y)])
    both = ArrayDataset.concat([data, data])
    assert both.aux is not None and len(both.aux) == 8
    assert ArrayDataset.concat([ArrayDataset(data.x, data.y)] * 2).aux is None
    # The geometry enters the training data hash.
    assert data.digest() != ArrayDataset(data.x, data.y).digest()


def test_warmup_must_end_before_training_does():
    with pytest.raises(ValueError, match="warmup_epochs"):
        TrainConfig(epochs=2, warmup_epochs=2)
