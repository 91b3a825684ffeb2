"""Faults through the forward flow (fast subset: one task per fault kind)."""

from __future__ import annotations

from pathlib import Path

import pytest

from tests.reliability import flow_faults
from tests.reliability.common import FLOW_CASES


@pytest.mark.slow
def test_every_injected_fault_ends_the_task_faulted_and_named(pretrained: Path) -> None:
    # The session's own real pretraining, so the test runs on a fresh clone too (the full
    # family in `make reliability` uses runs/pretrain).
    result = flow_faults.flow_fault_family(FLOW_CASES, seed=1, models=pretrained / "models")
    assert result.clean, result.summary()
    assert result.cases == FLOW_CASES
    assert result.faults >= FLOW_CASES - 1, result.summary()  # nearly every fault struck
    struck = {k.split(":")[0] for k in result.outcomes if "ended before" not in k}
    assert len(struck) >= len(flow_faults.KINDS) - 1, result.outcomes
