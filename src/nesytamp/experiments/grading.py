"""Grading instrumentation: the oracles' truth for every sensed input, recorded as it is sensed.

``GradingHook`` is evaluation instrumentation hung on the forward flow. The flow hands it the
values it perceived; the hook looks up the twin's oracle *at that moment* (right after a
precondition check, before anything moves; right after an effect check) and writes the truth
for each value's ``input_ref`` into a ``TruthLog``. Nothing in the loop reads the log: the
backward flow and the updater never see it; only the grading of label precision after the fact
does (``nesytamp.learning.grading.precision``). The oracle is held by this hook alone.

Truth definitions are those of the pretraining labels: each neural predicate's definition
(``nesytamp.domain.predicates``) judging the oracle's ``ScrewRelation``; poses = the true screw
pose.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

from nesytamp.domain.predicates import get_predicate
from nesytamp.learning.grading import TruthLog
from nesytamp.sim.oracles import PackOracle
from nesytamp.trace import StepRecord, Trace
from nesytamp.values import PredicateValue


def predicate_truth(oracle: PackOracle, screw_id: str, name: str) -> bool:
    """The truth of neural predicate ``name`` for ``screw_id`` in the twin's current state."""
    return get_predicate(name).holds(oracle.relation(screw_id))


class GradingHook:
    """A ``FlowHook`` writing the oracle's truth for every perceived input into ``truth``.

    Also counts, per predicate, how often the perceived value matched the truth (the online
    accuracy the report shows), and keeps the true screw pose of each task for pose grading.
    """

    def __init__(self, oracle: PackOracle, truth: TruthLog | None = None) -> None:
        self._oracle = oracle
        self.truth = truth if truth is not None else TruthLog()
        self.hits: dict[str, list[int]] = {}  # predicate -> [correct, total]
        self.pose_errors: list[dict[str, Any]] = []  # per pose estimate: modality, error (m)

    def _grade(self, values: Mapping[str, PredicateValue], screw_id: str) -> None:
        for name, v in values.items():
            if v.input_ref is None:  # non-neural, or a belief the flow held: nothing sensed
                continue
            true = predicate_truth(self._oracle, screw_id, name)
            self.truth.record_predicate(v.input_ref, name, true)
            hit = self.hits.setdefault(name, [0, 0])
            hit[0] += int(v.value == true)
            hit[1] += 1

    def after_preconditions(self, primitive: str, values, ctx) -> None:
        self._grade(values, ctx.task.screw_id)

    def after_step(self, record: StepRecord, ctx) -> None:
        if record.effect_check is not None:
            self._grade(record.effect_check.observed, ctx.task.screw_id)
        if record.outcome is None or not record.primitive.startswith("Mate"):
            return
        # Every look of a refined Mate_vision: the screw has not moved between them.
        for est in record.outcome.all_estimates():
            if est.input_ref is None:
                continue
            pose = self._oracle.screw_pose(ctx.task.screw_id)
            self.truth.record_pose(est.input_ref, pose)
            err = math.dist(est.pose[:3], pose[:3])
            self.pose_errors.append(
                {"task_id": ctx.task.task_id, "modality": str(est.modality), "error_m": err}
            )

    def after_task(self, trace: Trace, ctx) -> None:
        """Nothing more: the task's removal is graded by the harness from the oracle."""
