"""The base of every error nesytamp raises on purpose, and the one error of every registry.

``except NesytampError`` catches what the project raises about its own inputs, state and
hardware (a bad scenario file, a corrupt checkpoint, a sensor fault, a plan that cannot be
found) and lets programming errors through. Each error keeps the builtin base its callers
already rely on (``ValueError`` for bad input, ``RuntimeError`` for a failed operation,
``KeyError`` for a missing entry) beside this one.
"""

from __future__ import annotations

from collections.abc import Iterable


class NesytampError(Exception):
    """Base of every error nesytamp raises on purpose."""


class UnknownNameError(NesytampError, KeyError):
    """A name that a registry (planning engines, presets, modes, rule sets, ablations, models,
    …) has no entry for; the message says what was looked up and lists what exists."""

    def __init__(self, what: str, name: object, known: Iterable[object], hint: str = "") -> None:
        self.what = what
        self.name = name
        self.known = list(known)
        message = f"unknown {what} {name!r}; known: {self.known}"
        super().__init__(message + (f" ({hint})" if hint else ""))

    def __str__(self) -> str:  # KeyError would quote the message
        return str(self.args[0])
