from __future__ import annotations

import pytest

from nesytamp.domain import DomainError
from nesytamp.domain.literals import parse_literals


def test_syntaxes():
    assert parse_literals("have_coarse_pose,!pattern,!near_screw") == {
        "have_coarse_pose": True,
        "pattern": False,
        "near_screw": False,
    }
    assert parse_literals("a ∧ ¬b ∧ not c & ~d & NOT e") == {
        "a": True,
        "b": False,
        "c": False,
        "d": False,
        "e": False,
    }
    assert parse_literals("") == {} and parse_literals("  ") == {}
    assert parse_literals("a, a") == {"a": True}
    assert parse_literals("notable") == {"notable": True}  # 'not' needs a space after it


@pytest.mark.parametrize(
    ("text", "cause"),
    [
        ("a,,b", "empty literal"),
        ("a,!a", "both true and false"),
        ("!", "not a literal"),
        ("x y", "not a literal"),
    ],
)
def test_errors(text, cause):
    with pytest.raises(DomainError, match=cause):
        parse_literals(text)
