"""Faults through the forward flow (fast subset: one task per fault kind)."""

from __future__ import annotations

import pytest

from tests.reliability import flow_faults
from tests.reliability.common import FLOW_CASES


def test_every_injected_fault_ends_the_task_faulted_and_named() -> None:
    if not flow_faults.PRETRAINED.is_dir():
        pytest.skip(f"no pretrained models at {flow_faults.PRETRAINED} (nesytamp pretrain)")
    result = flow_faults.flow_fault_family(FLOW_CASES, seed=1)
    assert result.clean, result.summary()
    assert result.cases == FLOW_CASES
    assert result.faults >= FLOW_CASES - 1, result.summary()  # nearly every fault struck
    struck = {k.split(":")[0] for k in result.outcomes if "ended before" not in k}
    assert len(struck) >= len(flow_faults.KINDS) - 1, result.outcomes
