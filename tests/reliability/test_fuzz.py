"""Bad inputs, fuzzed (fast subset: ``FUZZ_CASES`` cases a family; ``make reliability``: 1,000).

Each family counts the cases whose entry point raised outside its documented errors (untyped)
or accepted a bad input wrongly (unsafe); both must be zero. Same seed, same cases.
"""

from __future__ import annotations

import pytest

from tests.reliability import fuzz_checkpoint, fuzz_config, fuzz_domain, fuzz_motion, fuzz_sensors
from tests.reliability.common import FUZZ_CASES, FamilyResult


def _assert_clean(result: FamilyResult, min_faults: float = 0.5) -> None:
    assert result.clean, result.summary()
    assert result.cases >= FUZZ_CASES, result.summary()  # the fuzzer really ran
    assert result.faults >= min_faults * result.cases, result.summary()  # mostly invalid input


@pytest.mark.parametrize(
    "family",
    [
        fuzz_domain.fuzz_pddl,
        fuzz_domain.fuzz_metadata,
        fuzz_domain.fuzz_literals,
        fuzz_checkpoint.fuzz_checkpoints,
        fuzz_sensors.fuzz_records,
        fuzz_sensors.fuzz_featurisers,
    ],
    ids=lambda f: f.__name__,
)
def test_fuzz_family(family) -> None:
    _assert_clean(family())


def test_fuzz_values() -> None:
    # About half the value cases are valid numbers (accepted): the point is the other half.
    _assert_clean(fuzz_sensors.fuzz_values(), min_faults=0.3)


def test_fuzz_scenario_config(twin) -> None:
    _assert_clean(fuzz_config.fuzz_disturbance_config(model=twin.scene.model))


def test_fuzz_motion_targets_never_reach_the_actuators(twin) -> None:
    result = fuzz_motion.fuzz_motion_targets(twin)
    _assert_clean(result, min_faults=1.0)
    assert result.outcomes.get("status:workspace", 0) > 0  # both endings were exercised
    assert result.outcomes.get("typed:ValueError", 0) > 0


def test_same_seed_same_cases() -> None:
    a = fuzz_domain.fuzz_literals(n=50, seed=3)
    b = fuzz_domain.fuzz_literals(n=50, seed=3)
    assert (a.cases, a.faults, a.outcomes) == (b.cases, b.faults, b.outcomes)


def test_an_untyped_exception_is_counted_not_hidden() -> None:
    """The runner itself: an entry point raising outside its documented set is counted."""
    from hypothesis import strategies as st

    from tests.reliability.common import call_typed, fuzz

    result = FamilyResult("self-test")

    def check(x: int) -> None:
        call_typed(result, lambda: 1 // (x % 3), (ValueError,), x)

    fuzz(result, st.integers(), check, n=60)
    assert result.untyped > 0 and result.examples[0].startswith("untyped: ZeroDivisionError")
