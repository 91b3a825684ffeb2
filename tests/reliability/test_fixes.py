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
