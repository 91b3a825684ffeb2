"""Hot-swap under load (fast subset: ``SWAPS`` promotions; ``make reliability``: 1,000)."""

from __future__ import annotations

from tests.reliability import hotswap
from tests.reliability.common import SWAPS


def test_promotions_under_load_never_serve_a_half_loaded_model() -> None:
    result = hotswap.hotswap_family(seed=1)
    assert result.clean, result.summary()
    assert result.cases == SWAPS
    assert result.figures["inferences"] > SWAPS  # inference really ran during the swaps
    assert result.figures["reader_loads"] > 0
    assert result.figures["versions_seen_threads"] > 1  # the threads saw the swaps happen
