"""Shared fixtures for perception tests."""

from __future__ import annotations

import os

import pytest

# The twin renders offscreen through EGL; MuJoCo picks its GL backend at first import.
os.environ.setdefault("MUJOCO_GL", "egl")

from nesytamp.domain import Domain, load_domain


@pytest.fixture(scope="session")
def domain() -> Domain:
    return load_domain()


@pytest.fixture(scope="module")
def twin():
    """A twin under the pretraining condition (coarse-pose noise, nominal sensing)."""
    from nesytamp.sim.disturbances import preset
    from nesytamp.sim.twin import Twin

    t = Twin.create(seed=11, disturbance=preset("coarse"))
    yield t
    t.close()
