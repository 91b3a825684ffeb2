"""Forgetting: what a run's adapted models lost on the nominal condition (the return to nominal).

The paper cites catastrophic forgetting as the core risk of continual learning and never
measures it. After a run has adapted its models to a disturbance, the conditions return to
nominal (the pretraining condition: coarse-pose noise only, nominal lighting, camera and tool)
and the run's **final** models ("after") are compared with its **pretrained** models
("before") there, two ways:

1. **perception** — every model scored on the pretraining run's held-out ``test`` split
   (oracle-labelled nominal data; never trained on: pretraining trains on ``train``, and
   replay draws from ``train`` only): classifier accuracy, pose error median (mm);
2. **loop** — ``tasks`` screw removals on the nominal twin (preset ``coarse``) with the models
   frozen, once with each set of versions, on the same tasks (task indices from
   ``FIRST_TASK`` on, disjoint from the run's, same seeds): SUS, n̄ and the online accuracy of
   each neural predicate, graded by the oracles as in the run.

Forgetting, in points, is before − after (SUS and accuracies in percentage points; n̄ and pose
errors as after − before, so a positive figure is always a loss). Paired on the same tasks and
the same frames, so the difference is the models', not the draws'.

Written to ``<run>/forgetting.json``; the two frozen loop runs keep their records under
``<run>/return_nominal/{before,after}/`` (the harness's usual files).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from nesytamp.errors import NesytampError
from nesytamp.experiments.closed_loop import ClosedLoopRun, RunConfig
from nesytamp.perception.registry import ModelRegistry
from nesytamp.perception.specs import MODEL_SPECS, TaskType
from nesytamp.perception.store import SensorStore
from nesytamp.pretraining.evaluate import score_model
from nesytamp.pretraining.jobs import model_rows

FIRST_TASK = 100_000
"""Index of the first return-to-nominal task: far past any run's own tasks, so the twin's
per-task draws (pack offset, hex angles) are new ones."""
NOMINAL_SCENARIO = "coarse"
"""The pretraining condition: coarse-pose noise only (``nesytamp.sim.disturbances``)."""
FORGETTING_FILE = "forgetting.json"


class ForgettingError(NesytampError, RuntimeError):
    """The return to nominal cannot be measured (no pretraining data, no models)."""


def perception_scores(
    models_dir: Path, pretrained: Path, names: tuple[str, ...] = tuple(sorted(MODEL_SPECS))
) -> dict[str, dict[str, Any]]:
    """model -> {version, figures} of the versions ``models_dir`` serves, on the pretraining
    run's held-out test split (``pretrained/data``)."""
    labels = pretrained / "data" / "labels.jsonl"
    store_path = pretrained / "data" / "sensors.sqlite"
    if not labels.is_file() or not store_path.is_file():
        raise ForgettingError(
            f"no pretraining data at {pretrained / 'data'} (labels.jsonl, sensors.sqlite): "
            "the return to nominal is scored on its test split"
        )
    rows = [json.loads(line) for line in labels.read_text().splitlines() if line.strip()]
    registry = ModelRegistry(models_dir)
    out: dict[str, dict[str, Any]] = {}
    with SensorStore(store_path) as store:
        for name in names:
            model = registry.current(name)
            test = model_rows(name, rows, "test")
            if not test:
                raise ForgettingError(f"{labels}: no test rows for {name!r}")
            out[name] = {"version": model.version, **score_model(model, test, store)}
    return out


def loop_scores(run_dir: Path) -> dict[str, Any]:
    """SUS, n̄, task count and online accuracy of a finished frozen run (its metrics.json)."""
    metrics = json.loads((run_dir / "metrics.json").read_text())
    (row,) = metrics["iterations"]  # frozen: one iteration
    return {
        "tasks": row["tasks"],
        "sus": row["sus"],
        "mean_replans": row["mean_replans"],
        "online_accuracy": metrics["online_accuracy"],
    }


def frozen_nominal_run(
    config: RunConfig, pretrained: Path, out: Path, tasks: int
) -> dict[str, Any]:
    """``tasks`` nominal tasks with the models of ``pretrained/models`` frozen (``config``: the
    adapted run's ``RunConfig``; its mode, sensing, seed and n_th are kept)."""
    cfg = dataclasses.replace(
        config,
        scenario=NOMINAL_SCENARIO,
        disturbance=None,
        learning=False,
        max_tasks=tasks,
        pretrained=str(pretrained),
        return_nominal=0,
    )
    ClosedLoopRun(cfg, out, overwrite=True).run(start=FIRST_TASK)
    return loop_scores(out)


def points(before: Mapping[str, Any], after: Mapping[str, Any]) -> dict[str, float]:
    """The losses (positive = worse after): SUS and accuracy in points, n̄ in replans, pose
    error in mm."""
    out: dict[str, float] = {
        "sus_points": 100.0 * (before["loop"]["sus"] - after["loop"]["sus"]),
        "mean_replans": after["loop"]["mean_replans"] - before["loop"]["mean_replans"],
    }
    for name, b in before["perception"].items():
        a = after["perception"][name]
        if MODEL_SPECS[name].task is TaskType.CLASSIFIER:
            out[f"accuracy_points:{name}"] = 100.0 * (b["accuracy"] - a["accuracy"])
        else:
            out[f"error_mm:{name}"] = a["err_xy_mm_median"] - b["err_xy_mm_median"]
    for name, b in before["loop"]["online_accuracy"].items():
        a = after["loop"]["online_accuracy"].get(name)
        if a is not None:
            out[f"online_accuracy_points:{name}"] = 100.0 * (b - a)
    return out


def measure_forgetting(config: RunConfig, run_dir: Path) -> dict[str, Any]:
    """Score the pretrained and the final models of the finished run in ``run_dir`` on the
    return to nominal (module docstring); writes and returns ``forgetting.json``'s content."""
    pretrained = Path(config.pretrained)
    tasks = config.return_nominal
    sides: dict[str, dict[str, Any]] = {}
    for side, source in (("before", pretrained), ("after", run_dir)):
        sides[side] = {
            "perception": perception_scores(source / "models", pretrained),
            "loop": frozen_nominal_run(config, source, run_dir / "return_nominal" / side, tasks),
        }
    result = {
        "scenario": NOMINAL_SCENARIO,
        "tasks": tasks,
        "first_task": FIRST_TASK,
        **sides,
        "forgetting": points(sides["before"], sides["after"]),
    }
    tmp = run_dir / f".{FORGETTING_FILE}.tmp"
    tmp.write_text(json.dumps(result, indent=2))
    tmp.replace(run_dir / FORGETTING_FILE)
    return result
