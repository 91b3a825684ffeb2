"""Reading a conjunction of literals typed by a person, e.g. ``have_coarse_pose,!pattern``.

Literals are separated by commas (or ``∧`` / ``&``); a negated one is written ``!x``, ``not x``,
``¬x`` or ``~x``. Used by the CLI for ``--state`` and ``--goal``.
"""

from __future__ import annotations

import re

from nesytamp.domain.errors import DomainError

_NEGATION = re.compile(r"^(?:!|¬|~|not\s+)\s*", re.IGNORECASE)


def parse_literals(text: str) -> dict[str, bool]:
    """``"a, !b, not c"`` -> ``{"a": True, "b": False, "c": False}``; an empty text -> ``{}``.

    Names are not checked against a domain here (``Domain.literals`` / ``Domain.state`` do);
    an atom given both true and false, or an empty literal, is a DomainError."""
    out: dict[str, bool] = {}
    for raw in re.split(r"[,∧&]", text):
        lit = raw.strip()
        if not lit:
            if text.strip():
                raise DomainError(f"empty literal in {text!r} (two separators in a row?)")
            continue
        value = True
        negation = _NEGATION.match(lit)
        if negation:
            value, lit = False, lit[negation.end() :].strip()
        if not re.fullmatch(r"[A-Za-z][\w-]*", lit):
            raise DomainError(f"{raw.strip()!r} is not a literal (write name, !name or not name)")
        if out.get(lit, value) != value:
            raise DomainError(f"{lit!r} is given both true and false in {text!r}")
        out[lit] = value
    return out
