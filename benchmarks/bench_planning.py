"""Planning latency per replan call: default engine vs Fast Downward, uncached and cached.

A "call" is one ``UPPlanner.plan(state)`` for the domain goal, timed around the call (input
checks, cache lookup, setting the initial state, solving, mapping the plan back). The states are
all 2^7 complete states of the paper's domain, visited in order, several rounds.
"""

from __future__ import annotations

import itertools
import time

import numpy as np

from nesytamp.domain import load_domain
from nesytamp.planning.planner import UPPlanner

ROUNDS = 20  # in-process calls are sub-millisecond: many rounds for stable percentiles
FD_ROUNDS = 1  # a Fast Downward call is a subprocess (~0.1 s): one pass over the states


def _time_calls(planner: UPPlanner, states: list[dict[str, bool]], rounds: int) -> np.ndarray:
    seconds = []
    for _ in range(rounds):
        for state in states:
            t0 = time.perf_counter()
            planner.plan(state)
            seconds.append(time.perf_counter() - t0)
    return np.asarray(seconds)


def _row(engine: str, mode: str, s: np.ndarray, budget_ms: float | None) -> str:
    med, p95 = np.median(s) * 1e3, np.percentile(s, 95) * 1e3
    if budget_ms is None:
        budget, verdict = "none (subprocess)", "—"
    else:
        budget, verdict = f"≤ {budget_ms:g} ms", "yes" if med <= budget_ms else "**no**"
    return f"| {engine} | {mode} | {len(s)} | {med:.4f} | {p95:.4f} | {budget} | {verdict} |"


def run() -> str:
    domain = load_domain()
    states = [
        dict(zip(domain.predicates, bits, strict=True))
        for bits in itertools.product((False, True), repeat=len(domain.predicates))
    ]
    t0 = time.perf_counter()
    UPPlanner(domain, "pyperplan", cache=False)
    setup_ms = (time.perf_counter() - t0) * 1e3

    rows = []
    for engine, rounds, budgets in (
        ("pyperplan", ROUNDS, (2.0, 0.05)),
        ("fast-downward", FD_ROUNDS, (None, 0.05)),
    ):
        uncached = UPPlanner(domain, engine, cache=False)
        _time_calls(uncached, states[:8], 1)  # warm-up: imports, first subprocess
        # The first pass of a caching planner misses on every state: it is an uncached round
        # too (and fills the cache for the cached rounds, sparing Fast Downward a pass).
        cached = UPPlanner(domain, engine, cache=True)
        first = _time_calls(cached, states, 1)
        assert cached.cache_info()["hits"] == 0
        misses = np.concatenate([first, _time_calls(uncached, states, rounds - 1)])
        rows.append(_row(engine, "uncached", misses, budgets[0]))
        rows.append(_row(engine, "cached", _time_calls(cached, states, ROUNDS), budgets[1]))
    solvable = sum(UPPlanner(domain, cache=False).plan(s).solved for s in states)

    return "\n".join(
        [
            "## Planning latency per replan call",
            "",
            f"`UPPlanner.plan(state)` over all {len(states)} states of the paper's domain "
            f"({solvable} solvable, {len(states) - solvable} unsolvable), goal `disassembled`; "
            f"{ROUNDS} rounds for pyperplan and for cache hits, {FD_ROUNDS} for uncached Fast "
            "Downward. Times in milliseconds. pyperplan = up-pyperplan's A* with LM-cut on the "
            "problem compiled once by unified-planning's negative-condition remover; "
            "Fast Downward = up-fast-downward's A* with LM-cut, one subprocess per call.",
            "",
            "| engine | mode | calls | median (ms) | p95 (ms) | budget (median) | within |",
            "|---|---|---:|---:|---:|---|---|",
            *rows,
            "",
            f"One-off set-up of the default planner (engine start, compilation for the goal): "
            f"{setup_ms:.1f} ms.",
            "",
        ]
    )


if __name__ == "__main__":
    print(run())
