"""UPPlanner: the paper's worked case, cache, goals, errors, threads."""

from __future__ import annotations

import threading

import pytest

from nesytamp.domain import DomainError
from nesytamp.errors import UnknownNameError
from nesytamp.planning.cache import PlanCache
from nesytamp.planning.planner import ENGINES, UPPlanner, make_planner
from nesytamp.planning.result import PlanStatus

from .conftest import all_states

# Paper §III-C: S0 = ¬pattern ∧ have_coarse_pose ∧ ¬near_screw (all else false);
# after Insert fails, S0' = pattern ∧ near_screw ∧ ¬above_screw ∧ ¬target_aim.
S0 = {"have_coarse_pose"}
S0_PRIME = {"pattern", "near_screw"}


@pytest.fixture(scope="module")
def planner(domain):
    return UPPlanner(domain, cache=False)


@pytest.mark.parametrize("engine", ENGINES)
def test_paper_worked_case(domain, engine):
    planner = make_planner(domain, engine)
    first = planner.plan(domain.state(S0))
    assert first.status is PlanStatus.SOLVED and first.solved
    assert first.steps == ("Move", "Mate_vision", "Insert", "Disassemble")
    assert first.engine == engine and first.seconds > 0 and not first.cached
    replan = planner.plan(domain.state(S0_PRIME), {"disassembled": True})
    assert replan.steps == ("Mate_force", "Insert", "Disassemble")


def test_unsolvable_is_a_status(domain, planner):
    # No coarse pose and not near the screw: nothing is applicable.
    result = planner.plan(domain.state(set()))
    assert result.status is PlanStatus.UNSOLVABLE and result.steps == () and not result.solved


def test_goal_already_true_is_the_empty_plan(domain, planner):
    result = planner.plan(domain.state({"disassembled"}))
    assert result.status is PlanStatus.SOLVED and result.steps == ()


def test_other_goals(domain, planner):
    to_socket = planner.plan(domain.state(S0), {"socketed": True, "above_screw": False})
    assert to_socket.steps == ("Move", "Mate_vision", "Insert")
    # Nothing ever makes target_aim false again, so force alignment after a vision one is
    # impossible: a negative goal literal the domain cannot reach.
    assert planner.plan(domain.state(S0), {"pattern": False, "socketed": True}).status is (
        PlanStatus.UNSOLVABLE
    )
    assert planner.plan(domain.state(S0), {"near_screw": True}).steps == ("Move",)


def test_cache_hit_returns_the_same_plan(domain):
    planner = UPPlanner(domain)
    assert planner.cache_info() == {"hits": 0, "misses": 0, "size": 0}
    first = planner.plan(domain.state(S0))
    second = planner.plan(domain.state(S0))
    assert not first.cached and second.cached
    assert second.steps == first.steps and second.status is first.status
    assert planner.cache_info() == {"hits": 1, "misses": 1, "size": 1}
    # Another goal or state is another key.
    planner.plan(domain.state(S0), {"socketed": True})
    planner.plan(domain.state(S0_PRIME))
    assert planner.cache_info() == {"hits": 1, "misses": 3, "size": 3}
    # Unsolvable answers are definite, so they are cached too.
    planner.plan(domain.state(set()))
    assert planner.plan(domain.state(set())).cached


def test_shared_cache_keeps_engines_apart(domain):
    cache = PlanCache()
    py = UPPlanner(domain, "pyperplan", cache=cache)
    fd = UPPlanner(domain, "fast-downward", cache=cache)
    py.plan(domain.state(S0))
    result = fd.plan(domain.state(S0))
    assert not result.cached and result.engine == "fast-downward"
    assert cache.info()["size"] == 2


def test_no_cache(domain, planner):
    planner.plan(domain.state(S0))
    assert not planner.plan(domain.state(S0)).cached
    assert planner.cache_info() == {"hits": 0, "misses": 0, "size": 0}


def test_timeout_is_a_status_and_not_cached(domain):
    planner = UPPlanner(domain, "fast-downward", timeout_s=1e-4)
    result = planner.plan(domain.state(S0))
    assert result.status is PlanStatus.TIMEOUT and result.steps == ()
    assert "1e-04 s" in result.message or "0.0001 s" in result.message
    assert planner.cache_info()["size"] == 0


def test_lru_eviction():
    cache = PlanCache(maxsize=2)
    from nesytamp.planning.result import PlanResult

    r = PlanResult(PlanStatus.SOLVED, (), "x", 0.0)
    cache.put("a", r)
    cache.put("b", r)
    assert cache.get("a") is r  # a is now the most recent
    cache.put("c", r)
    assert cache.get("b") is None and cache.get("a") is r and cache.get("c") is r
    with pytest.raises(ValueError, match="maxsize"):
        PlanCache(0)


def test_bad_arguments(domain, planner):
    with pytest.raises(UnknownNameError, match=r"unknown planning engine 'lama'.*'fast-downward'"):
        UPPlanner(domain, "lama")
    with pytest.raises(ValueError, match="timeout_s"):
        UPPlanner(domain, timeout_s=0)
    with pytest.raises(DomainError, match="unknown predicate 'nearscrew'"):
        planner.plan({"nearscrew": True})
    with pytest.raises(DomainError, match="unknown predicate 'done'"):
        planner.plan(domain.state(S0), {"done": True})
    with pytest.raises(DomainError, match="must be a bool"):
        planner.plan(domain.state(S0), {"disassembled": "yes"})


def test_threads_agree_with_sequential(domain, planner):
    states = list(all_states(domain))
    expected = [planner.plan(s) for s in states]
    shared = UPPlanner(domain)
    results: dict[int, list] = {}

    def worker(k: int) -> None:
        # Each thread walks the states in its own order so calls interleave.
        order = states[k * 32 :] + states[: k * 32]
        results[k] = [(tuple(sorted(s.items())), shared.plan(s)) for s in order]

    threads = [threading.Thread(target=worker, args=(k,)) for k in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    by_state = {tuple(sorted(s.items())): r for s, r in zip(states, expected, strict=True)}
    for rows in results.values():
        for key, result in rows:
            assert (result.status, result.steps) == (by_state[key].status, by_state[key].steps)


def test_steps_use_the_files_spelling(domain, tmp_path):
    from nesytamp.domain import load_domain

    pddl = domain.path.read_text().replace("(:action Mate_vision", "(:action MATE_Vision")
    (tmp_path / "disassembly.pddl").write_text(pddl)
    (tmp_path / "disassembly.json").write_text(domain.metadata_path.read_text())
    respelt = load_domain(tmp_path / "disassembly.pddl")
    steps = UPPlanner(respelt).plan(respelt.state(S0)).steps
    assert steps == ("Move", "MATE_Vision", "Insert", "Disassemble")
