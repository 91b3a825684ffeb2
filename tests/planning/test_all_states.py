"""Over all 2^7 states: plans are valid under unified-planning's validator, shortest, and the
unsolvable states are exactly those brute force finds no path from."""

from __future__ import annotations

import pytest
from unified_planning.engines import ValidationResultStatus
from unified_planning.plans import ActionInstance, SequentialPlan
from unified_planning.shortcuts import PlanValidator

from nesytamp.planning.planner import UPPlanner
from nesytamp.planning.result import PlanStatus

from .conftest import all_states, bfs_shortest


def check_every_state(domain, engine):
    planner = UPPlanner(domain, engine, cache=False)
    goal = dict(domain.goal)
    up_name = {spelt: up for up, spelt in domain.up_action_names.items()}
    solved = unsolvable = 0
    with PlanValidator(name="sequential_plan_validator") as validator:
        for state in all_states(domain):
            result = planner.plan(state)
            shortest = bfs_shortest(domain, state, goal)
            if shortest is None:
                assert result.status is PlanStatus.UNSOLVABLE, (state, result)
                assert result.steps == ()
                unsolvable += 1
                continue
            assert result.status is PlanStatus.SOLVED, (state, result)
            assert len(result.steps) == shortest, (state, result.steps)
            # Validate on the original problem (negative preconditions and all).
            problem = domain.up_problem.clone()
            em = problem.environment.expression_manager
            for name, value in state.items():
                problem.set_initial_value(
                    problem.fluent(domain.up_fluent_names[name]), em.Bool(value)
                )
            for name, value in goal.items():
                atom = problem.fluent(domain.up_fluent_names[name])()
                problem.add_goal(atom if value else em.Not(atom))
            plan = SequentialPlan(
                [ActionInstance(problem.action(up_name[s])) for s in result.steps]
            )
            verdict = validator.validate(problem, plan)
            assert verdict.status is ValidationResultStatus.VALID, (state, result.steps, verdict)
            solved += 1
    # Both outcomes occur, so neither branch above is vacuous.
    assert solved > 0 and unsolvable > 0 and solved + unsolvable == 2 ** len(domain.predicates)
    return solved


def test_every_state_pyperplan(domain):
    check_every_state(domain, "pyperplan")


@pytest.mark.slow
def test_every_state_fast_downward(domain):
    check_every_state(domain, "fast-downward")
