"""Fixtures shared across test folders."""

from __future__ import annotations

import os

# MuJoCo picks its GL backend when first imported: EGL (headless) before any test imports it.
os.environ.setdefault("MUJOCO_GL", "egl")

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def small_pretrained(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real pretraining with the default vision data (4,000 frames + 1,500 off the camera's
    mounting) and a third to two thirds of the contact data (665 s on two cores of the slow
    AVX2-only EPYC of 2026-12-19, where the full pretraining took 893 s): models good enough
    for tasks on the twin to run their course, for the tests that need real tasks (the e2e
    learning test, the long run's and the faults through the forward flow). Built once per
    session, only when a test asks for it. Less vision data leaves models whose margin
    depends on the CPU's floating-point paths: with 3,000 + 600 frames one vision_pose update
    lowered n̄ in the e2e test on one machine (1.83 → 1.58), and on the AVX2 machine
    target_aim refused force's correct alignments under the camera displacement, so 10 of its
    12 tasks failed at n_th and gave no labels; with 4,000 + 1,500 there, n̄ 4.92 → 0.58 after
    the update."""
    from nesytamp.perception.pretrain import PretrainConfig, pretrain

    out = tmp_path_factory.mktemp("pretrain_small")
    cfg = PretrainConfig(
        n_vision=4000, n_probe=40, n_insert=60, n_unscrew=15, n_vision_mount=1500, workers=2
    )
    pretrain(out, cfg, seed=0, overwrite=True)
    return out
