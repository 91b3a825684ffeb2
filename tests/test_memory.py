"""``nesytamp.memory``: the malloc arena cap the updater sets before its threads start."""

from __future__ import annotations

import pytest

from nesytamp.memory import limit_malloc_arenas


def test_the_cap_is_set_on_glibc(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("MALLOC_ARENA_MAX", raising=False)
    assert limit_malloc_arenas(2) is True
    assert limit_malloc_arenas(4) is True  # may be set again


def test_an_environment_setting_is_left_alone(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MALLOC_ARENA_MAX", "8")
    assert limit_malloc_arenas(2) is True


def test_a_cap_below_one_is_refused() -> None:
    with pytest.raises(ValueError, match="n must be >= 1"):
        limit_malloc_arenas(0)
