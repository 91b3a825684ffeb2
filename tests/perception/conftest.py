"""Shared fixtures for perception tests."""

from __future__ import annotations

import pytest

from nesytamp.domain import Domain, load_domain


@pytest.fixture(scope="session")
def domain() -> Domain:
    return load_domain()
