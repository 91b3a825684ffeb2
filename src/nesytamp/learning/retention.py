"""The sensor store's retention policy: what a long deployment may delete, and when.

Every input perception reads is stored (``perception.store.SensorStore``), several hundred kB
per task, so a store that never deletes grows without bound. The policy keeps every record some
component still refers to and drops the rest once it is older than ``keep_tasks`` tasks:

- kept, whatever their age: the inputs of the buffer samples the updates may still read
  (``TrainingData``: every pending sample, every held-out sample when the gate is on, the
  training samples of each model's served version and of its ``keep_ancestors`` nearest
  ancestors, and those of updates rejected since), the replay reservoir and its pretraining
  slice, the nominal anchor's copies (those components' ``input_refs``), and anything sensed
  in the last ``keep_tasks`` tasks;
- dropped once older than ``keep_tasks`` tasks: everything else. That includes the training
  samples of ancestors further back (no update reads them again: replay keeps its own picks,
  and the model cards keep their buffer ids and rule mix, not the inputs), and what is read
  only within the task that sensed it: the geometric and improved rules' reads (the TCP at
  capture, the engaged Insert's record), the trust check's, and the transition priors'
  evidence, all drawn from the trace of the task just finished.

A sweep runs after every ``every_tasks`` tasks; each drops in one transaction (all or nothing)
and remembers what it dropped, so asking for a dropped record raises
``perception.store.RecordDroppedError`` naming this policy. The default keeps 200 tasks and 3
ancestors: enough for any rule to look back over the iteration in progress, for a person to
inspect recent failures and to retrain the served version or any of its three nearest
ancestors from its own samples; with learning off, every buffer sample's input is kept.
Measured: the store stays bounded over a 2,000-task run (docs/reliability.md, the long run)
and its size per task is in docs/benchmarks.md ("Sensor storage").
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Protocol

from nesytamp.learning.buffer import SampleBuffer
from nesytamp.perception.store import SensorStore


class RecordHolder(Protocol):
    """A component that refers to stored records and must keep them."""

    def input_refs(self) -> set[str]: ...


@dataclass(frozen=True)
class RetentionPolicy:
    """Drop loop records older than ``keep_tasks`` tasks that nothing refers to, sweeping
    after every ``every_tasks`` tasks (so a record lives at most ``keep_tasks + every_tasks``
    tasks); ``keep_tasks = 0`` keeps everything. ``keep_ancestors``: how many ancestors of a
    served version keep their training samples' inputs (``TrainingData``)."""

    keep_tasks: int = 200
    every_tasks: int | None = None  # None: an eighth of keep_tasks (25 for the default)
    keep_ancestors: int = 3

    def __post_init__(self) -> None:
        if self.every_tasks is None:
            object.__setattr__(self, "every_tasks", max(1, self.keep_tasks // 8))
        for name, least in (("keep_tasks", 0), ("every_tasks", 1), ("keep_ancestors", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < least:
                raise ValueError(f"RetentionPolicy.{name}: an int >= {least}, got {v!r}")

    @property
    def active(self) -> bool:
        return self.keep_tasks > 0

    def describe(self) -> str:
        return (
            f"keep the last {self.keep_tasks} tasks' records, the training samples of each served "
            f"version and its {self.keep_ancestors} nearest ancestors, and every record pending "
            "samples, hold-outs, replay or anchor refer to (RetentionPolicy, swept every "
            f"{self.every_tasks} tasks)"
        )

    def due(self, tasks_done: int) -> bool:
        """Whether a sweep runs after ``tasks_done`` tasks."""
        assert self.every_tasks is not None
        return self.active and tasks_done % self.every_tasks == 0

    def sweep(self, store: SensorStore, holders: Iterable[RecordHolder], tasks_done: int) -> int:
        """Drop what the policy allows after ``tasks_done`` tasks (indices 0 ..
        ``tasks_done - 1``); returns how many records were dropped."""
        if not self.active:
            return 0
        keep: set[str] = set()
        for holder in holders:
            keep |= holder.input_refs()
        return store.drop_task_records(tasks_done - self.keep_tasks, keep, self.describe())


class TrainingData:
    """The buffer as a ``RecordHolder`` while updates run: the inputs they may still read
    (``SampleBuffer.training_refs``). ``holdout_every``: the updater's, when its gate is on
    (it validates on every held-out sample); None otherwise."""

    def __init__(self, buffer: SampleBuffer, ancestors: int, holdout_every: int | None) -> None:
        self.buffer = buffer
        self.ancestors = ancestors
        self.holdout_every = holdout_every

    def input_refs(self) -> set[str]:
        return self.buffer.training_refs(self.ancestors, self.holdout_every)


__all__ = ["RecordHolder", "RetentionPolicy", "TrainingData"]
