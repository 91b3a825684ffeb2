"""A thread-safe LRU cache of plan results.

Planning is a pure function of (domain, state, goal, engine): the same key always has the same
answer, so a replan from a state seen before costs a dictionary lookup. Only definite answers
(solved, unsolvable) are stored; an error or a timeout is retried on the next call.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from collections.abc import Hashable

from nesytamp.planning.result import PlanResult

PlanKey = tuple[str, frozenset[str], frozenset[tuple[str, bool]], str]


def plan_key(
    digest: str, true_atoms: frozenset[str], goal: frozenset[tuple[str, bool]], engine: str
) -> PlanKey:
    """(domain digest, the true atoms of the state, the goal literals, the engine name)."""
    return (digest, true_atoms, goal, engine)


class PlanCache:
    """LRU map from ``PlanKey`` to the ``PlanResult`` first computed for it.

    ``maxsize`` bounds memory (the least recently used entry goes first); the paper's domain has
    only 2^7 states, so the default never evicts there. All methods are safe to call from
    several threads at once.
    """

    def __init__(self, maxsize: int = 65536) -> None:
        if maxsize < 1:
            raise ValueError(f"PlanCache maxsize must be >= 1, got {maxsize}")
        self.maxsize = maxsize
        self._data: OrderedDict[Hashable, PlanResult] = OrderedDict()
        self._lock = threading.Lock()
        self._hits = 0
        self._misses = 0

    def get(self, key: Hashable) -> PlanResult | None:
        with self._lock:
            result = self._data.get(key)
            if result is None:
                self._misses += 1
                return None
            self._hits += 1
            self._data.move_to_end(key)
            return result

    def put(self, key: Hashable, result: PlanResult) -> None:
        with self._lock:
            self._data[key] = result
            self._data.move_to_end(key)
            while len(self._data) > self.maxsize:
                self._data.popitem(last=False)

    def clear(self) -> None:
        with self._lock:
            self._data.clear()
            self._hits = self._misses = 0

    def info(self) -> dict[str, int]:
        """``hits``, ``misses`` (lookups that found nothing) and ``size`` (entries stored)."""
        with self._lock:
            return {"hits": self._hits, "misses": self._misses, "size": len(self._data)}
