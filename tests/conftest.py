"""Fixtures shared across test folders."""

from __future__ import annotations

import os

# MuJoCo picks its GL backend when first imported: EGL (headless) before any test imports it.
os.environ.setdefault("MUJOCO_GL", "egl")

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def small_pretrained(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real pretraining at three quarters of the default vision data and a third to two
    thirds of the contact data (about 2.5 minutes on two cores): models good enough for tasks
    on the twin to run their course, for the tests that need real tasks (the e2e learning
    test, the faults through the forward flow). Built once per session, only when a test asks
    for it. (With 1,500 frames, one vision_pose update did not lower n̄ in the e2e test:
    3.00 → 3.17 over its 12 tasks, 2.45 → 3.00 over 20; with 3,000: 1.83 → 1.58, and 1.50 →
    1.30 over 20.)"""
    from nesytamp.perception.pretrain import PretrainConfig, pretrain

    out = tmp_path_factory.mktemp("pretrain_small")
    cfg = PretrainConfig(
        n_vision=3000, n_probe=40, n_insert=60, n_unscrew=15, n_vision_mount=600, workers=2
    )
    pretrain(out, cfg, seed=0, overwrite=True)
    return out
