"""Fixtures shared across test folders."""

from __future__ import annotations

import os

# MuJoCo picks its GL backend when first imported: EGL (headless) before any test imports it.
os.environ.setdefault("MUJOCO_GL", "egl")

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def pretrained(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The shipped pretrained models (``nesytamp.perception.shipped``: a full seed-0
    pretraining, bit for bit) installed into a session directory, without the pretraining
    data: for the tests that need real tasks on the twin (the e2e learning test, the long
    run's and the faults through the forward flow), in modes that do not read the data. It
    replaced a reduced pretraining run per session (665 s on two slow cores)."""
    from nesytamp.perception.shipped import install_shipped

    out = tmp_path_factory.mktemp("pretrained")
    install_shipped(out)
    return out
