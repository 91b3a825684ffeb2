"""Precondition checks before a primitive and effect checks (cross-validation) after it.

Non-neural predicates are taken from the flow's belief (the paper assumes them reliable);
neural predicates are perceived at the moment of the check. After a primitive, only the effects
the domain marks as *verified* are re-perceived — after Insert, ``socketed`` by the force
modality: this is the paper's vision-force cross-validation (vision aimed, force confirms).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from nesytamp.domain.model import Domain
from nesytamp.execution.context import Perception, TaskContext
from nesytamp.trace import EffectCheck
from nesytamp.values import PredicateValue, SymbolicState


@dataclass(frozen=True)
class PreconditionCheck:
    """Values used to decide whether a primitive may run, and which requirements failed."""

    values: dict[str, PredicateValue]
    failed: tuple[str, ...]

    @property
    def ok(self) -> bool:
        return not self.failed


def perceive(
    domain: Domain,
    name: str,
    belief: SymbolicState,
    perception: Perception,
    ctx: TaskContext,
    fresh: Mapping[str, PredicateValue],
) -> PredicateValue:
    """The value of one atom for a check.

    Neural atoms are perceived now, unless a value perceived since the last motion is in
    ``fresh`` (nothing moved, so sensing again would only repeat it). When perception has nothing
    to observe the atom from, or the atom is non-neural, the belief is used.
    """
    if domain.is_neural(name):
        if name in fresh:
            return fresh[name]
        value = perception.evaluate(name, ctx)
        if value is not None:
            if value.name != name:
                raise ValueError(f"perception answered {value.name!r} when asked for {name!r}")
            return value
    return PredicateValue.symbolic(name, belief[name])


def check_preconditions(
    domain: Domain,
    primitive: str,
    belief: SymbolicState,
    perception: Perception,
    ctx: TaskContext,
    fresh: Mapping[str, PredicateValue],
) -> PreconditionCheck:
    """Evaluate every precondition of ``primitive``; a requirement fails when the value used
    for it differs from the required truth (positive or negative precondition)."""
    required = domain.actions[primitive].preconditions
    values = {n: perceive(domain, n, belief, perception, ctx, fresh) for n in required}
    failed = tuple(n for n, req in required.items() if values[n].value != req)
    return PreconditionCheck(values, failed)


def check_effects(
    domain: Domain,
    primitive: str,
    expected: SymbolicState,
    perception: Perception,
    ctx: TaskContext,
) -> EffectCheck:
    """Re-perceive the verified effects of ``primitive`` (always freshly: the primitive moved)
    and compare them with the state its PDDL effects predict."""
    names = domain.verified_effects.get(primitive, ())
    observed = {n: perceive(domain, n, expected, perception, ctx, {}) for n in names}
    want = {n: expected[n] for n in names}
    ok = all(observed[n].value == want[n] for n in names)
    return EffectCheck(expected=want, observed=observed, ok=ok)
