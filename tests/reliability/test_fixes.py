"""Regression tests for the untyped exceptions and unsafe outcomes the fuzzers found: each case
is the smallest input that escaped its entry point's documented errors before the fix."""

from __future__ import annotations

import pytest

from nesytamp.domain import DomainError, load_domain
from nesytamp.domain import metadata as domain_metadata


@pytest.fixture(scope="module")
def domain():
    return load_domain()


def test_deeply_nested_metadata_json_is_a_domain_error(domain) -> None:
    text = '{"goal": ' + "[" * 100_000 + "}"
    with pytest.raises(DomainError, match="nested too deeply"):
        domain_metadata.validate(
            "disassembly.json", text, "disassembly.pddl", domain.predicates, domain.actions
        )


@pytest.mark.parametrize(
    "atoms",
    [[1, "x"], [None, b""], [(1,), "socketed", 2.5], [[1]], {1: True, "x": True}],
)
def test_state_from_non_string_or_unhashable_names_is_a_domain_error(domain, atoms) -> None:
    with pytest.raises(DomainError, match=r"unknown predicate|collection of names"):
        domain.state(atoms)


@pytest.mark.parametrize(
    "fields",
    [
        {"coarse_sigma_mm": (1.0, 2.0)},  # a pair where a number belongs
        {"light_switch_intensity": 1.0},  # a number where the pair belongs
        {"light_switch_intensity": (0.5,)},
        {"light_switch_intensity": (0.5, 1.0, 2.0)},
        {"light_switch_direction_deg": ()},
    ],
)
def test_disturbance_config_shape_errors_are_typed(fields) -> None:
    from nesytamp.sim.disturbances import DisturbanceConfig, DisturbanceConfigError

    with pytest.raises(DisturbanceConfigError, match=next(iter(fields))):
        DisturbanceConfig(**fields)
