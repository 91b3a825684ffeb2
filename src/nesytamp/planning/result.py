"""Typed planner outcomes. An unsolvable state is an ordinary status, never an exception."""

from __future__ import annotations

import enum
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Protocol


class PlanStatus(enum.StrEnum):
    SOLVED = "solved"
    UNSOLVABLE = "unsolvable"  # the planner proved no plan reaches the goal from this state
    TIMEOUT = "timeout"
    ERROR = "error"  # the engine failed (crash, missing binary); ``message`` says why


@dataclass(frozen=True)
class PlanResult:
    """``steps`` are primitive names exactly as the PDDL file spells them (e.g. ``Mate_vision``);
    ``seconds`` is wall time spent (near zero on a cache hit); ``engine`` names who answered."""

    status: PlanStatus
    steps: tuple[str, ...]
    engine: str
    seconds: float
    message: str = ""
    cached: bool = False

    @property
    def solved(self) -> bool:
        return self.status is PlanStatus.SOLVED


class Planner(Protocol):
    """Anything that turns (state, goal) into a PlanResult over the loaded domain."""

    def plan(self, state: Mapping[str, bool], goal: Mapping[str, bool]) -> PlanResult: ...
