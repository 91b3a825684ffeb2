"""Task planning through unified-planning: (state, goal) -> PlanResult over the loaded domain.

Engines, by the name a user passes:

- ``"pyperplan"`` (default): up-pyperplan's optimal configuration (A* with the LM-cut
  heuristic), in process. Pyperplan handles only positive STRIPS, so the domain's negative
  preconditions are compiled away once per goal by unified-planning's
  ``NEGATIVE_CONDITIONS_REMOVING`` compiler (each negated atom ``x`` gains a twin fluent
  ``not_x``); a call then only sets the initial values of the compiled problem and solves.
- ``"fast-downward"``: up-fast-downward's optimal configuration (A* with LM-cut). It reads
  negative preconditions natively and runs as a subprocess (~0.1 s a call).

Both are optimal, so a plan is always a shortest one. Results are cached (see ``cache.py``).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from unified_planning.engines import CompilationKind, PlanGenerationResultStatus
from unified_planning.model import Problem
from unified_planning.shortcuts import Compiler, OneshotPlanner, get_environment

from nesytamp.domain import Domain
from nesytamp.errors import NesytampError, UnknownNameError
from nesytamp.planning.cache import PlanCache, plan_key
from nesytamp.planning.result import PlanResult, PlanStatus

ENGINES = ("pyperplan", "fast-downward")


class PlannerError(NesytampError, RuntimeError):
    """The planner could not be set up (engine missing, compilation failed); says why."""


@dataclass(frozen=True)
class _EngineSpec:
    up_name: str  # the engine's name in unified-planning's factory
    compile_negative: bool  # needs NEGATIVE_CONDITIONS_REMOVING first
    takes_timeout: bool  # honours solve(timeout=...); in-process pyperplan cannot be stopped
    # The search is complete (A* over a finite state space), so ending without a plan proves
    # there is none. up-pyperplan 1.1.0 reports UNSOLVABLE_INCOMPLETELY even then (it compares
    # the search function with the search's name), so we cannot take its word for it.
    complete: bool


_SPECS = {
    "pyperplan": _EngineSpec(
        "pyperplan-opt", compile_negative=True, takes_timeout=False, complete=True
    ),
    "fast-downward": _EngineSpec(
        "fast-downward-opt", compile_negative=False, takes_timeout=True, complete=True
    ),
}

_SOLVED = {
    PlanGenerationResultStatus.SOLVED_SATISFICING,
    PlanGenerationResultStatus.SOLVED_OPTIMALLY,
}


class _FixedKindProblem(Problem):
    """A Problem whose ``kind`` is computed once.

    ``Problem.kind`` re-walks every expression on each access, and ``OneshotPlanner.solve``
    reads it on every call: about 0.8 ms here, two thirds of a replan. Between our calls only the
    boolean initial values change, and those cannot change the kind (it depends on the actions,
    the goal and on numeric/undefined initial values, none of which we touch).
    """

    _fixed_kind: Any

    @property
    def kind(self) -> Any:
        return self._fixed_kind


def _freeze_kind(problem: Problem) -> Problem:
    kind = problem.kind
    problem.__class__ = _FixedKindProblem
    problem._fixed_kind = kind  # type: ignore[attr-defined]
    return problem


@dataclass
class _Prepared:
    """The problem one engine solves for one goal, plus how to load a state into it."""

    problem: Problem
    setters: tuple[tuple[Any, Any | None], ...]  # per predicate (file order): fluent, its not_
    map_back: Callable[[Any], Any] | None  # compiled action instance -> original one


class UPPlanner:
    """A unified-planning engine bound to one domain; satisfies ``planning.result.Planner``.

    ``plan(state, goal)`` takes a closed-world state (atoms not given are false; an unknown name
    is a DomainError) and a goal (``None``: the domain's goal) and returns a ``PlanResult``
    whose steps are the file's spelling of the primitives. An unsolvable state is
    ``status=UNSOLVABLE`` with no steps; an engine failure is ``status=ERROR`` with a message.
    ``timeout_s`` is passed to engines that honour it (Fast Downward); in-process pyperplan
    cannot be interrupted. ``cache``: True for a private ``PlanCache``, False for none, or a
    ``PlanCache`` to share between planners (keys include domain digest and engine). Safe to
    call from several threads: solving is serialised per planner, cache hits are not.
    """

    def __init__(
        self,
        domain: Domain,
        engine: str = "pyperplan",
        cache: bool | PlanCache = True,
        timeout_s: float = 10.0,
    ) -> None:
        if engine not in _SPECS:
            raise UnknownNameError("planning engine", engine, ENGINES)
        if not timeout_s > 0:
            raise ValueError(f"timeout_s must be > 0, got {timeout_s}")
        get_environment().credits_stream = None  # UP prints a credits banner per engine
        self.domain = domain
        self.engine = engine
        self.timeout_s = float(timeout_s)
        self._spec = _SPECS[engine]
        if isinstance(cache, PlanCache):
            self._cache: PlanCache | None = cache
        else:
            self._cache = PlanCache() if cache else None
        self._lock = threading.Lock()
        self._prepared: dict[frozenset[tuple[str, bool]], _Prepared] = {}
        try:
            self._engine = OneshotPlanner(name=self._spec.up_name)
        except Exception as exc:
            raise PlannerError(
                f"cannot start engine {engine!r} (unified-planning {self._spec.up_name!r}): "
                f"{type(exc).__name__}: {exc}"
            ) from exc
        # Compile for the domain's goal now, so the first replan pays no compilation.
        self._prepare(frozenset(domain.goal.items()))

    def plan(self, state: Mapping[str, bool], goal: Mapping[str, bool] | None = None) -> PlanResult:
        t0 = time.perf_counter()
        truth = self.domain.truth(state)
        goal_items = frozenset(
            self.domain.literals(self.domain.goal if goal is None else goal).items()
        )
        true_atoms = frozenset(name for name, value in truth.items() if value)
        key = plan_key(self.domain.digest, true_atoms, goal_items, self.engine)
        if self._cache is not None:
            hit = self._cache.get(key)
            if hit is not None:
                return PlanResult(
                    hit.status,
                    hit.steps,
                    hit.engine,
                    time.perf_counter() - t0,
                    hit.message,
                    cached=True,
                )
        result = self._solve(truth, goal_items, t0)
        if self._cache is not None and result.status in (PlanStatus.SOLVED, PlanStatus.UNSOLVABLE):
            self._cache.put(key, result)
        return result

    def cache_info(self) -> dict[str, int]:
        """``hits``, ``misses``, ``size`` of this planner's cache (all zero without one)."""
        if self._cache is None:
            return {"hits": 0, "misses": 0, "size": 0}
        return self._cache.info()

    # -- internals ---------------------------------------------------------------------------

    def _solve(
        self, truth: Mapping[str, bool], goal_items: frozenset[tuple[str, bool]], t0: float
    ) -> PlanResult:
        def finish(
            status: PlanStatus, steps: tuple[str, ...] = (), message: str = ""
        ) -> PlanResult:
            return PlanResult(status, steps, self.engine, time.perf_counter() - t0, message)

        try:
            with self._lock:
                prepared = self._prepare(goal_items)
                em = prepared.problem.environment.expression_manager
                true_, false_ = em.TRUE(), em.FALSE()
                for (fluent, negated), name in zip(
                    prepared.setters, self.domain.predicates, strict=True
                ):
                    value = truth[name]
                    prepared.problem.set_initial_value(fluent, true_ if value else false_)
                    if negated is not None:
                        prepared.problem.set_initial_value(negated, false_ if value else true_)
                if self._spec.takes_timeout:
                    answer = self._engine.solve(prepared.problem, timeout=self.timeout_s)
                else:
                    answer = self._engine.solve(prepared.problem)
                map_back = prepared.map_back
        except PlannerError as exc:
            return finish(PlanStatus.ERROR, message=str(exc))
        except Exception as exc:  # an engine crash is an outcome to report, not to propagate
            return finish(PlanStatus.ERROR, message=f"{type(exc).__name__}: {exc}")

        status = answer.status
        if status in _SOLVED:
            names = self.domain.up_action_names
            instances = answer.plan.actions
            if map_back is not None:
                instances = [map_back(ai) for ai in instances]
            return finish(PlanStatus.SOLVED, tuple(names[ai.action.name] for ai in instances))
        if status is PlanGenerationResultStatus.UNSOLVABLE_PROVEN or (
            status is PlanGenerationResultStatus.UNSOLVABLE_INCOMPLETELY and self._spec.complete
        ):
            return finish(PlanStatus.UNSOLVABLE)
        if status is PlanGenerationResultStatus.TIMEOUT:
            return finish(PlanStatus.TIMEOUT, message=f"no answer within {self.timeout_s} s")
        logs = [m.message for m in answer.log_messages or () if m.message.strip()]
        detail = logs[-1].strip().splitlines()[-1] if logs else "no log"
        return finish(PlanStatus.ERROR, message=f"engine status {status.name}: {detail}")

    def _prepare(self, goal_items: frozenset[tuple[str, bool]]) -> _Prepared:
        """The problem for this goal, built (and compiled) on first use."""
        prepared = self._prepared.get(goal_items)
        if prepared is not None:
            return prepared
        domain = self.domain
        problem = domain.up_problem.clone()
        em = problem.environment.expression_manager
        for name, value in sorted(goal_items):
            atom = em.FluentExp(problem.fluent(domain.up_fluent_names[name]))
            problem.add_goal(atom if value else em.Not(atom))
        map_back = None
        if self._spec.compile_negative:
            kind = CompilationKind.NEGATIVE_CONDITIONS_REMOVING
            try:
                with Compiler(name="up_negative_conditions_remover") as compiler:
                    compiled = compiler.compile(problem, kind)
            except Exception as exc:
                raise PlannerError(
                    f"{domain.path.name}: negative-condition compilation failed: {exc}"
                ) from exc
            problem, map_back = compiled.problem, compiled.map_back_action_instance
        setters = []
        known = set()
        for name in domain.predicates:
            up_name = domain.up_fluent_names[name]
            twin = f"not_{up_name}"
            fluent = em.FluentExp(problem.fluent(up_name))
            negated = em.FluentExp(problem.fluent(twin)) if problem.has_fluent(twin) else None
            setters.append((fluent, negated))
            known.update({up_name, twin})
        unexplained = [f.name for f in problem.fluents if f.name not in known]
        if unexplained:
            # The compiler names a twin "not_<x>" unless that name is taken; if it was, we
            # would not know which atom it negates, so refuse rather than plan wrongly.
            raise PlannerError(
                f"{domain.path.name}: compiled problem has fluents {unexplained} that are not "
                "'not_<predicate>' twins (rename the predicates that start with 'not_')"
            )
        prepared = _Prepared(_freeze_kind(problem), tuple(setters), map_back)
        self._prepared[goal_items] = prepared
        return prepared


def make_planner(domain: Domain, engine: str = "pyperplan", **kw: Any) -> UPPlanner:
    """A ``UPPlanner`` for ``domain`` with the named engine (one of ``ENGINES``)."""
    return UPPlanner(domain, engine, **kw)
