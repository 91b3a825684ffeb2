"""A whole run as the experiments make it: the closed loop's tasks, then, when its config asks
for it (``return_nominal``), the return to nominal that measures forgetting."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from nesytamp.experiments.closed_loop import ClosedLoopRun, TaskRecord
from nesytamp.experiments.forgetting import measure_forgetting


def run_protocol(
    run: ClosedLoopRun, progress: Callable[[TaskRecord], None] | None = None
) -> dict[str, Any]:
    """Run ``run`` to its end (``ClosedLoopRun.run``), then measure forgetting if its config
    asks; the run's summary."""
    summary = run.run(progress)
    if run.config.return_nominal > 0:
        measure_forgetting(run.config, run.out)
    return summary
