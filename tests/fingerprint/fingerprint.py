"""The behaviour fingerprint: a short fixed closed-loop run per mode, reduced to what a change
of structure must not change.

The shipped models (with their pretraining data regenerated, which the improved mode reads),
then the same fixed run in paper and in improved mode with ``sync_updates`` on
(bit-reproducible whatever the machine's load): the default scenario with its camera knock from
the first task, so that tasks replan and updates fire within a few tasks. The
fingerprint keeps, per mode: each task's status, replans, plans, served versions, sample count
and removal; each abnormal-state recovery (its retractions and overrides, read by a spy on the
real handler); the buffer's samples in order (model, sensor ref, label, rule, task) and label
counts; and the model updates (version, parent, status). Wall times are left out, robot time
is kept to the microsecond.

Regenerate the reference (after a deliberate change of behaviour, on the machine that runs
the tests) with::

    .venv/bin/python -m tests.fingerprint.regenerate
"""

from __future__ import annotations

import collections
import dataclasses
import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

os.environ.setdefault("MUJOCO_GL", "egl")

REFERENCE = Path(__file__).with_name("reference.json")
MODES = ("paper", "improved")
SEED = 3
TASKS = 16
THRESHOLD = 4  # samples per buffer that start an update: promoted updates in both modes


def install_pretrained(out: Path) -> Path:
    """The shipped models with their pretraining data regenerated beside them (the improved
    mode's replay and anchor read it)."""
    from nesytamp.perception.shipped import install_shipped, shipped_seed
    from nesytamp.pretraining.config import PretrainConfig
    from nesytamp.pretraining.pretrain import regenerate_data

    install_shipped(out)
    regenerate_data(out, PretrainConfig(), shipped_seed())
    return out


@contextmanager
def _recoveries() -> Iterator[list[dict[str, Any]]]:
    """Record every S0' the real abnormal-state handler builds during the block."""
    import nesytamp.forward_flow as ff

    seen: list[dict[str, Any]] = []
    real = ff.recover

    def spy(*args: Any, **kwargs: Any) -> Any:
        r = real(*args, **kwargs)
        seen.append(
            {
                "retracted": [list(p) for p in r.retracted],
                "overridden": list(r.overridden),
                "plan": list(r.plan.steps) if r.state is not None else None,
            }
        )
        return r

    ff.recover = spy
    try:
        yield seen
    finally:
        ff.recover = real


def run_mode(mode: str, pretrained: Path, out: Path) -> dict[str, Any]:
    """Run the fixed configuration in ``mode`` into ``out``; its fingerprint."""
    from nesytamp.experiments.closed_loop import ClosedLoopRun, RunConfig
    from nesytamp.sim.disturbances import preset

    config = RunConfig(
        seed=SEED,
        scenario="fingerprint",
        disturbance=dataclasses.replace(preset("all"), camera_onset_task=0),
        max_tasks=TASKS,
        threshold=THRESHOLD,
        mode=mode,
        sync_updates=True,
        pretrained=str(pretrained),
        retention_tasks=1,
        retention_ancestors=0,
    )
    with _recoveries() as recoveries:
        run = ClosedLoopRun(config, out)
        run.run()
    if not run.store.dropped():
        raise RuntimeError(f"fingerprint run ({mode}): the retention policy dropped nothing")
    tasks = [json.loads(line) for line in (out / "tasks.jsonl").read_text().splitlines()]
    keep = ("index", "iteration", "status", "replans", "removed", "plans", "served", "samples")
    rows = [{k: t[k] for k in keep} | {"sim_s": round(t["sim_s"], 6)} for t in tasks]
    b = run.buffer
    stored = sorted((s for m in b.models for s in b.all(m)), key=lambda s: s.id)
    samples = [
        [s.sample.model, s.sample.input_ref, s.sample.label, s.sample.source_rule, s.sample.task_id]
        for s in stored
    ]
    updates = [[u.model, u.version, u.parent_version, u.status] for u in b.updates()]
    b.close()
    # A class label ([0.0] or [1.0]) counts as its class; a pose label only as "pose".
    counts = collections.Counter(
        f"{m}={int(lab[0]) if len(lab) == 1 else 'pose'}" for m, _, lab, _, _ in samples
    )
    return {
        "recoveries": recoveries,
        "tasks": rows,
        "samples": samples,
        "label_counts": dict(sorted(counts.items())),
        "updates": updates,
    }


def fingerprint(workdir: Path) -> dict[str, Any]:
    """The fingerprint of both modes, run under ``workdir``."""
    pretrained = install_pretrained(workdir / "pretrain")
    return {mode: run_mode(mode, pretrained, workdir / mode) for mode in MODES}


def load_reference() -> dict[str, Any]:
    return json.loads(REFERENCE.read_text())


def dumps(fp: dict[str, Any]) -> str:
    return json.dumps(fp, indent=1, sort_keys=True, default=str) + "\n"
