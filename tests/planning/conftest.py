from __future__ import annotations

import itertools
from collections import deque

import pytest

from nesytamp.domain import load_domain


@pytest.fixture(scope="session")
def domain():
    return load_domain()


def all_states(domain):
    """Every one of the 2^7 complete states, as dicts in file order."""
    for bits in itertools.product((False, True), repeat=len(domain.predicates)):
        yield dict(zip(domain.predicates, bits, strict=True))


def bfs_shortest(domain, state, goal):
    """Length of the shortest plan by brute-force search with ActionSchema.apply, or None.

    This is the independent check of the planner, not a planner used by the project."""
    start = tuple(state[p] for p in domain.predicates)
    seen = {start: 0}
    queue = deque([start])
    while queue:
        node = queue.popleft()
        truth = dict(zip(domain.predicates, node, strict=True))
        if all(truth[a] == v for a, v in goal.items()):
            return seen[node]
        for action in domain.actions.values():
            if action.applicable(truth):
                nxt = action.apply(truth)
                key = tuple(nxt[p] for p in domain.predicates)
                if key not in seen:
                    seen[key] = seen[node] + 1
                    queue.append(key)
    return None
