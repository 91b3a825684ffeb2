"""The F/T-noise disturbance and the "both" preset (vision and force disturbed at once)."""

from __future__ import annotations

import numpy as np
import pytest

from nesytamp.sim.disturbances import (
    DisturbanceConfig,
    DisturbanceConfigError,
    DisturbanceSchedule,
    preset,
)


def test_both_preset_disturbs_vision_and_force_at_the_same_onset() -> None:
    both = preset("both")
    assert both.light_switch_prob > 0 and both.light_intensity_jitter > 0  # vision: lighting
    assert both.camera_shift_mm > 0  # vision: camera displacement
    assert both.ft_noise_gain > 0  # force: noisier F/T sensor
    assert both.ft_noise_onset_task == both.camera_onset_task
    sched = DisturbanceSchedule(both, seed=4)
    before, after = sched.at(both.ft_noise_onset_task - 1), sched.at(both.ft_noise_onset_task)
    assert before.ft_noise_scale == 1.0 and before.camera_shift == (0.0, 0.0, 0.0)
    assert after.ft_noise_scale == pytest.approx(1.0 + both.ft_noise_gain)
    assert after.camera_shift != (0.0, 0.0, 0.0)
    # The other presets keep the nominal F/T noise.
    assert DisturbanceSchedule(preset("all"), seed=4).at(500).ft_noise_scale == 1.0


@pytest.mark.parametrize(
    "fields",
    [
        {"ft_noise_gain": -0.5},
        {"ft_noise_gain": 11.0},
        {"ft_noise_gain": float("nan")},
        {"ft_noise_onset_task": -1},
        {"ft_noise_onset_task": 2.5},
        {"ft_noise_onset_task": True},
    ],
)
def test_bad_ft_noise_fields_are_named(fields: dict) -> None:
    with pytest.raises(DisturbanceConfigError, match="ft_noise"):
        DisturbanceConfig(**fields)


def _rest_readings(twin, n: int = 400) -> np.ndarray:
    return np.array([twin.backend.read_wrench() for _ in range(n)])


def test_twin_applies_the_noise_scale_per_task() -> None:
    from nesytamp.sim.twin import Twin

    cfg = DisturbanceConfig(ft_noise_gain=3.0, ft_noise_onset_task=1)
    noisy = Twin.create(seed=5, disturbance=cfg)
    plain = Twin.create(seed=5)
    try:
        noisy.new_task(0)
        plain.new_task(0)
        # Before the onset the disturbed twin reads exactly the nominal stream.
        np.testing.assert_array_equal(_rest_readings(noisy), _rest_readings(plain))
        noisy.new_task(1)
        plain.new_task(1)
        a, b = _rest_readings(noisy), _rest_readings(plain)
        # At rest in free space the reading is noise about a constant: its spread is 4x.
        ratio = a[:, :3].std(axis=0) / b[:, :3].std(axis=0)
        np.testing.assert_allclose(ratio, 4.0, rtol=0.02)
    finally:
        noisy.close()
        plain.close()
