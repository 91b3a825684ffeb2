"""``LearningHook``: the backward learning flow hung off the forward flow's task loop.

After every task (``FlowHook.after_task``) it runs the chosen rule set on the finished trace,
submits the corrected samples to the updater (durable append, then the threshold check that may
start a background update) and keeps each task's ``Corrections`` for reports (labels and
withheld labels per rule). It never sees the twin's oracles: only the trace.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol

from nesytamp.learning.backward import BackwardFlow, Corrections
from nesytamp.learning.samples import Sample
from nesytamp.trace import StepRecord, Trace


class SampleSink(Protocol):
    """Where a task's samples go: ``ContinualUpdater.submit`` (durable append + trigger)."""

    def submit(self, samples: Sequence[Sample]) -> list[int]: ...


class LearningHook:
    """A ``nesytamp.forward_flow.FlowHook``. ``updater`` is normally the ``ContinualUpdater``;
    ``None`` collects corrections only (e.g. a run with learning frozen that still reports what
    would have been labelled)."""

    def __init__(self, flow: BackwardFlow, updater: SampleSink | None) -> None:
        self.flow = flow
        self.updater = updater
        self.corrections: list[Corrections] = []

    def after_preconditions(self, primitive: str, values: Any, ctx: Any) -> None:
        """Nothing per check: the backward flow needs the whole trace."""

    def after_step(self, record: StepRecord, ctx: Any) -> None:
        """Nothing per step: the backward flow needs the whole trace."""

    def after_task(self, trace: Trace, ctx: Any) -> None:
        corrections = self.flow.process(trace)
        self.corrections.append(corrections)
        if self.updater is not None:
            # Appends (acknowledged on disk), then may start a background update; raises
            # UpdateFailedError if an earlier background update failed.
            self.updater.submit(corrections.samples)
