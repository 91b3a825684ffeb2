"""Shared set-up of the experiment tests: one tiny pretraining per session, tiny runs on it."""

from __future__ import annotations

import os

# MuJoCo picks its GL backend when first imported: EGL (headless) before any test imports it.
os.environ.setdefault("MUJOCO_GL", "egl")
os.environ["RAY_USAGE_STATS_ENABLED"] = "0"

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def tiny_pretrained(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real pretraining at 5 % of the default data (seconds, not minutes): weak models, so
    tasks fail and replan often — which is what the harness tests need to see."""
    from nesytamp.pretraining.config import PretrainConfig
    from nesytamp.pretraining.pretrain import pretrain

    out = tmp_path_factory.mktemp("pretrain")
    pretrain(out, PretrainConfig(workers=1).scaled(0.05), seed=0, overwrite=True)
    return out


@pytest.fixture(scope="session")
def tiny_run(tiny_pretrained: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A finished run of 2 short tasks (n_th = 3) under coarse-pose noise, for report tests."""
    from nesytamp.experiments.closed_loop import ClosedLoopRun, RunConfig

    out = tmp_path_factory.mktemp("runs") / "tiny"
    config = RunConfig(
        seed=1, scenario="coarse", max_tasks=2, n_th=3, pretrained=str(tiny_pretrained)
    )
    ClosedLoopRun(config, out).run()
    return out
