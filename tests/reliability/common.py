"""What every reliability family shares: run sizes, the result row, and the fuzz runner.

Sizes. ``NESYTAMP_RELIABILITY=full`` selects the full run of ``make reliability`` (≥ 1,000
fuzzed cases per family, ≥ 100 SIGKILLs per crash family, 50 + 50 gate candidates, 1,000
hot swaps); anything else (the default, what ``make test`` runs) selects the fast subset.
The matching Hypothesis profiles are registered as ``nesytamp-fast`` / ``nesytamp-full``.

Counting. A family returns one ``FamilyResult``: how many cases it tried, how many of them
injected a fault (an input invalid by construction, a SIGKILL, a bad candidate, ...), and what
went wrong: ``untyped`` exceptions (anything outside the entry point's documented error set),
``unsafe`` outcomes (accepted but wrong: a NaN output, a command that reached the actuators, a
half-written checkpoint that loaded), ``samples_lost`` (acknowledged samples missing after a
crash) and ``bad_promotions``. A family never stops at the first problem: it counts them all and
keeps the first few as examples, so the table says how many there were.
"""

from __future__ import annotations

import os
import traceback
import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import seed as hypothesis_seed
from hypothesis import strategies as st

ENV = "NESYTAMP_RELIABILITY"
FULL = os.environ.get(ENV, "fast").strip().lower() == "full"

# cases per fuzz family / SIGKILLs per crash family / bad (and good) gate candidates / swaps
FUZZ_CASES = 1000 if FULL else 100
KILLS = 100 if FULL else 10
SIM_CASES = 60 if FULL else 15  # injected simulator faults / motions into contact
FLOW_CASES = 50 if FULL else 5  # tasks through the forward flow, one fault each
GATE_CANDIDATES = 50 if FULL else 6
SWAPS = 1000 if FULL else 100

MAX_EXAMPLES_KEPT = 5

for _name, _n in (("nesytamp-fast", 100), ("nesytamp-full", 1000)):
    settings.register_profile(
        _name,
        max_examples=_n,
        deadline=None,
        database=None,  # no .hypothesis directory: a run depends on its seed only
        phases=[Phase.generate],  # failures are counted, not shrunk (see fuzz())
        suppress_health_check=list(HealthCheck),
    )
PROFILE = "nesytamp-full" if FULL else "nesytamp-fast"


@dataclass
class FamilyResult:
    """One row of the reliability table (see the module docstring). ``None`` in a column means
    the quantity does not apply to the family (no samples are involved, nothing is promoted)."""

    family: str
    cases: int = 0
    faults: int = 0
    untyped: int = 0
    unsafe: int = 0
    samples_lost: int | None = None
    bad_promotions: int | None = None
    outcomes: dict[str, int] = field(default_factory=dict)
    examples: list[str] = field(default_factory=list)
    signatures: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    figures: dict[str, float] = field(default_factory=dict)  # family-specific measurements
    # Set when the family measures a known, open problem (its counts are reported, and do not
    # fail `make reliability`): says what is open and where it is tracked.
    open_issue: str | None = None
    seconds: float = 0.0

    def count(self, outcome: str) -> None:
        self.outcomes[outcome] = self.outcomes.get(outcome, 0) + 1

    def problem(self, kind: str, what: str) -> None:
        """Record an untyped exception (``kind="untyped"``) or an unsafe outcome. Examples are
        kept once per signature (the text before any ``[case: ...]``), the first few only."""
        if kind == "untyped":
            self.untyped += 1
        else:
            self.unsafe += 1
        sig = f"{kind}: {what.split(' [case: ')[0]}"
        self.signatures[sig] = self.signatures.get(sig, 0) + 1
        if self.signatures[sig] == 1 and len(self.examples) < MAX_EXAMPLES_KEPT:
            self.examples.append(f"{kind}: {what}")

    @property
    def clean(self) -> bool:
        return (
            self.untyped == 0
            and self.unsafe == 0
            and not self.samples_lost
            and not self.bad_promotions
        )

    def summary(self) -> str:
        """One line for assertion messages."""
        return (
            f"{self.family}: {self.cases} cases, {self.faults} faults, {self.untyped} untyped, "
            f"{self.unsafe} unsafe, lost {self.samples_lost}, bad promoted "
            f"{self.bad_promotions}; outcomes {self.outcomes}; examples {self.examples}"
        )


def describe_exception(exc: BaseException, case: Any = None) -> str:
    """``Type: message @ file:line`` of the innermost frame, and the case (shortened)."""
    tb = traceback.extract_tb(exc.__traceback__)
    where = f" @ {os.path.basename(tb[-1].filename)}:{tb[-1].lineno}" if tb else ""
    text = f"{type(exc).__name__}: {str(exc)[:200]}{where}"
    if case is not None:
        text += f" [case: {short_repr(case)}]"
    return text


def short_repr(obj: Any, limit: int = 240) -> str:
    r = repr(obj)
    return r if len(r) <= limit else r[: limit - 3] + "..."


def call_typed(
    result: FamilyResult,
    fn: Callable[[], Any],
    allowed: tuple[type[BaseException], ...],
    case: Any,
) -> tuple[bool, Any]:
    """Call ``fn``: ``(True, value)`` when it returned, ``(False, exc)`` when it raised one of
    ``allowed`` (counted as outcome ``typed:<Name>``); an exception outside ``allowed`` is
    counted as untyped and gives ``(False, exc)`` too."""
    try:
        return True, fn()
    except allowed as exc:
        result.count(f"typed:{type(exc).__name__}")
        return False, exc
    except Exception as exc:  # the point: anything else is what we count
        result.problem("untyped", describe_exception(exc, case))
        return False, exc


def fuzz(
    result: FamilyResult,
    strategy: st.SearchStrategy[Any] | Sequence[st.SearchStrategy[Any]],
    check: Callable[[Any], None],
    n: int = FUZZ_CASES,
    seed: int = 0,
) -> FamilyResult:
    """Run ``check(case)`` on ``n`` cases drawn by Hypothesis from ``strategy`` with ``seed``
    (same seed, same cases). ``check`` classifies each case into ``result``; it must not raise
    (an exception escaping it is counted as untyped all the same).

    ``strategy`` may be a sequence of strategies, one per kind of damage: each then gets its
    share of the ``n`` cases (rounded up), because Hypothesis favours some branches of
    ``one_of`` / ``sampled_from`` heavily and a family must cover every kind."""
    parts = [strategy] if isinstance(strategy, st.SearchStrategy) else list(strategy)
    start = result.cases
    live = list(range(len(parts)))  # parts whose space Hypothesis has not exhausted
    # Damaged inputs make numpy warn (overflow in a cast, complex discarded): expected here,
    # and what matters is what the entry point then does, not the warning.
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore")
        for rnd in range(4):  # a part with a small space ends early: the others make it up
            missing = n - (result.cases - start)
            if missing <= 0 or not live:
                break
            share = -(-missing // len(live))
            for k in list(live):
                before = result.cases
                _run_part(result, parts[k], check, share, seed * 1009 + k + 7919 * rnd)
                if result.cases - before < share:
                    live.remove(k)
    return result


def _run_part(
    result: FamilyResult,
    part: st.SearchStrategy[Any],
    check: Callable[[Any], None],
    n: int,
    seed: int,
) -> None:
    @hypothesis_seed(seed)
    @settings(settings.get_profile(PROFILE), max_examples=n)
    @given(part)
    def run(case: Any) -> None:
        result.cases += 1
        try:
            check(case)
        except Exception as exc:
            result.problem("untyped", "escaped the check: " + describe_exception(exc, case))

    run()
