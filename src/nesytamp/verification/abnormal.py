"""The abnormal-state handler: from a mismatch to the new start state S0'.

When a perceived precondition does not hold, or a verified effect did not happen, the flow's
belief is wrong somewhere. The handler builds S0' by the smallest retraction that leaves a plan:

1. the belief with the observed values written in (what was just perceived wins) and, after a
   primitive whose expected effect did not happen, its positive neural preconditions retracted:
   the paper's backward reading of a failure ("the system backtracks through its preconditions
   to identify and correct unreliable neural predicates") — they were what the action relied on;
2. if no plan reaches the goal from there, walk back through the executed steps, most recent
   first, and retract each step's positive neural effects (set them false: "that outcome is no
   longer trusted"), observed values still winning; stop at the first state with a plan;
3. if none, repeat the walk-back letting the retractions override the observations too: the
   observation is then the suspect. The overridden atoms are reported, and the flow holds them
   at their retracted value until the next motion (sensing again without moving would only
   repeat the suspect observation); the next primitive moves and re-senses;
4. if still none, retract a perceived positive neural atom that no executed step produced (the
   walk-back cannot reach it), least confident first, held until the next motion as in step 3:
   e.g. target_aim seen right after Move and then ¬above_screw, where neither Mate applies
   and Insert cannot run (without this step such a task fails at once: 5 tasks in ~4,000
   measured runs, in both modes);
5. if still none, there is no S0' and the task fails.

For the paper's worked case this gives exactly its S0' at step 1: after Insert, force observes
¬socketed; Insert relied on target_aim and above_screw, which are retracted, leaving
pattern ∧ near_screw ∧ ¬above_screw ∧ ¬target_aim, from which the plan is
[Mate_force, Insert, Disassemble]. After a Disassemble that did not free the screw, socketed is
retracted; the alignment behind it then has no plan either, so step 2 retracts it too and the
tool re-aligns with the other modality (rather than turning a socket that may not hold the head
again and again).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

from nesytamp.domain.model import Domain
from nesytamp.planning.result import Planner, PlanResult
from nesytamp.values import PredicateValue, SymbolicState


@dataclass(frozen=True)
class Recovery:
    """S0' and its plan; ``retracted`` lists (step primitive, atom) pairs that were retracted
    (``("perceived", atom)`` for an observation retracted at step 4). ``state`` is None (and
    ``plan`` unsolved) when no retraction leaves a plan."""

    state: SymbolicState | None
    plan: PlanResult
    retracted: tuple[tuple[str, str], ...]
    overridden: tuple[str, ...] = ()  # observed atoms the retraction overrode (steps 3, 4)


def recover(
    domain: Domain,
    planner: Planner,
    belief: SymbolicState,
    observed: Mapping[str, PredicateValue],
    executed: Sequence[str],
    suspects: Sequence[str] = (),
) -> Recovery:
    """Build S0' from ``belief`` and the mismatching ``observed`` values.

    ``executed`` are the primitives run so far in this task, in order; ``suspects`` the atoms
    to retract at step 1 (the failed primitive's positive neural preconditions).
    """
    start = belief.with_values({a: False for a in suspects if a not in observed})
    start = start.with_values(dict(observed))
    result = planner.plan(start, domain.goal)
    if result.solved:
        return Recovery(start, result, ())
    last = result
    for observations_win in (True, False):
        state = start
        retracted: list[tuple[str, str]] = []
        for primitive in reversed(executed):
            action = domain.actions[primitive]
            undo = {
                atom: False
                for atom in sorted(action.add)
                if domain.is_neural(atom) and not (observations_win and atom in observed)
            }
            retracted += [(primitive, atom) for atom in undo if state[atom]]
            state = state.with_values(undo)
            result = planner.plan(state, domain.goal)
            last = result
            if result.solved:
                overridden = sorted({a for _, a in retracted if a in observed})
                return Recovery(state, result, tuple(retracted), tuple(overridden))
    # Step 4: a perceived positive neural atom that no executed step produced (so the walk-back
    # never retracts it) can leave every state a dead end, e.g. target_aim seen right after
    # Move, then ¬above_screw: neither Mate applies and Insert cannot run. The observation is
    # then the suspect: retract it, least confident first, and hold it until the next motion.
    perceived = [a for a, v in observed.items() if v.value and domain.is_neural(a)]
    for atom in sorted(perceived, key=lambda a: (observed[a].confidence, a)):
        state = start.with_values({atom: False})
        result = planner.plan(state, domain.goal)
        last = result
        if result.solved:
            return Recovery(state, result, (("perceived", atom),), (atom,))
    return Recovery(None, last, ())
