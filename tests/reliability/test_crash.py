"""Crash durability: real children killed with SIGKILL (fast subset: ``KILLS`` kills a family;
``make reliability``: 100)."""

from __future__ import annotations

import pytest

from tests.reliability import crash
from tests.reliability.common import KILLS


def test_sigkill_during_buffer_appends_loses_no_acknowledged_sample() -> None:
    result = crash.crash_buffer(seed=1)
    assert result.clean and result.samples_lost == 0, result.summary()
    assert result.cases == KILLS


def test_sigkill_during_retention_sweeps_loses_no_acknowledged_sample() -> None:
    result = crash.crash_retention(seed=1)
    assert result.clean and result.samples_lost == 0, result.summary()
    assert result.cases == KILLS
    assert "records dropped" in result.notes[0] and " 0 records dropped" not in result.notes[0]


def test_sigkill_during_checkpoint_saves_never_leaves_a_loadable_half_checkpoint() -> None:
    result = crash.crash_checkpoints(seed=1)
    assert result.clean, result.summary()
    assert result.cases == KILLS


@pytest.mark.slow
def test_sigkill_during_model_updates_keeps_the_last_promoted_model() -> None:
    result = crash.crash_updates(seed=1)
    assert result.clean and result.samples_lost == 0, result.summary()
    assert result.cases == KILLS
    assert "promotions acknowledged" in result.notes[0]
