"""Shared set-up of the reliability tests (fast subsets; ``make reliability`` runs them full)."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")  # before anything imports mujoco


@pytest.fixture(scope="session")
def twin():
    from nesytamp.sim.twin import Twin

    t = Twin.create(seed=0)
    yield t
    t.close()
