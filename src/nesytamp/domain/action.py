"""One grounded PDDL action: its preconditions and effects, and STRIPS application."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass


@dataclass(frozen=True)
class ActionSchema:
    """One grounded, parameter-free PDDL action (a primitive of the paper's Table III).

    ``name`` is spelled as in the PDDL file (``Mate_vision``). Preconditions are a conjunction of
    literals: every atom of ``pre_true`` must hold and every atom of ``pre_false`` must not.
    ``add`` / ``delete`` are the atoms the action makes true / false.
    """

    name: str
    pre_true: frozenset[str]
    pre_false: frozenset[str]
    add: frozenset[str]
    delete: frozenset[str]

    @property
    def preconditions(self) -> dict[str, bool]:
        """Atom -> the truth value the action requires of it."""
        req = dict.fromkeys(sorted(self.pre_true), True)
        req.update(dict.fromkeys(sorted(self.pre_false), False))
        return req

    @property
    def effects(self) -> dict[str, bool]:
        """Atom -> its truth value after the action (add wins over delete, as in ``apply``)."""
        out = dict.fromkeys(sorted(self.delete), False)
        out.update(dict.fromkeys(sorted(self.add), True))
        return out

    def applicable(self, truth: Mapping[str, bool]) -> bool:
        """True iff every precondition literal holds in ``truth`` (which must give a value for
        every atom the preconditions mention; a missing one is a ``KeyError`` naming it)."""
        return all(_value(truth, a) for a in self.pre_true) and not any(
            _value(truth, a) for a in self.pre_false
        )

    def apply(self, truth: Mapping[str, bool]) -> dict[str, bool]:
        """The successor state under STRIPS semantics: a copy of ``truth`` with ``delete`` made
        false, then ``add`` made true. An atom in both ``add`` and ``delete`` is therefore true
        afterwards (PDDL's rule: add wins). Preconditions are not checked here: call
        ``applicable`` first; the result is what the action's effects alone would leave."""
        out = dict(truth)
        for atom in self.delete:
            out[atom] = False
        for atom in self.add:
            out[atom] = True
        return out


def _value(truth: Mapping[str, bool], atom: str) -> bool:
    try:
        return bool(truth[atom])
    except KeyError:
        raise KeyError(f"state gives no value for {atom!r}") from None
