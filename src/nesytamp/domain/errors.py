"""The one error type of the domain package."""

from __future__ import annotations

from nesytamp.errors import NesytampError


class DomainError(NesytampError, ValueError):
    """A domain file, its metadata, or a state/goal given against the domain is invalid.

    The message names the file (and line or field where known) and the cause."""
