"""What a conformance check returns: a verdict and why, never a print."""

from __future__ import annotations

import enum
from dataclasses import dataclass

from nesytamp.errors import NesytampError


class Verdict(enum.StrEnum):
    PASSED = "passed"
    FAILED = "FAILED"
    SKIPPED = "skipped"


@dataclass(frozen=True)
class CheckResult:
    """One check's verdict. ``reason``: what was found (passed), what broke the clause
    (FAILED), or why the check did not run (skipped)."""

    name: str
    clause: str
    verdict: Verdict
    reason: str

    def line(self) -> str:
        return f"{self.verdict.value:<7} {self.name}: {self.reason}"


@dataclass(frozen=True)
class ConformanceReport:
    """Every check's result, in the order they ran."""

    results: tuple[CheckResult, ...]

    def named(self, verdict: Verdict) -> set[str]:
        return {r.name for r in self.results if r.verdict is verdict}

    @property
    def failed(self) -> set[str]:
        return self.named(Verdict.FAILED)

    @property
    def ok(self) -> bool:
        """No check failed (skipped ones do not count as passed: see ``named``)."""
        return not self.failed

    def summary(self) -> str:
        counts = {v: len(self.named(v)) for v in Verdict}
        return (
            f"{counts[Verdict.PASSED]} passed, {counts[Verdict.FAILED]} failed, "
            f"{counts[Verdict.SKIPPED]} skipped"
        )


class CheckFailed(NesytampError, AssertionError):
    """Raised inside a check: the backend broke the check's clause (the message says how)."""


class CheckSkipped(NesytampError):
    """Raised inside a check: it cannot run under these options or capabilities (why)."""


def expect(condition: bool, reason: str) -> None:
    """``CheckFailed(reason)`` unless ``condition``."""
    if not condition:
        raise CheckFailed(reason)
