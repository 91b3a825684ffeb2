"""End to end on the twin (issue 5 item 7): one continual-learning update lowers n̄.

The loop runs a dozen tasks under a vision bias it cannot see coming (the wrist camera displaced
2.1 mm / 1.05° from the first task, as the default scenario has it from task 15), with the
shipped pretrained models (the session's ``pretrained``: a full seed-0 pretraining), in the
paper's mode. The backward flow turns those tasks into
samples (the paper's cross-modal rule: the force pose that finally worked labels the frames vision
estimated from); one update of vision_pose on them is made; the same tasks (same seed, same
twin, same disturbances) then run again on the updated model. Nothing here reads the oracles.

Only vision_pose is updated: the vision classifiers are pretrained not to depend on the camera
mounting, so target_aim already refuses Inserts at vision's biased alignments and accepts the
force-verified ones; what the bias costs is the replan, and correcting the pose estimator is
what removes it. (Fine-tuned on a dozen tasks' labels, nearly all "not aimed" at hover
height, target_aim itself became more hesitant and n̄ rose: 1.58 → 2.25 with replay, → 9.25
without, measured with the improved mode's geometric labels.)
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import math
from pathlib import Path

import pytest

from nesytamp.experiments.closed_loop import ClosedLoopRun, RunConfig
from nesytamp.learning.training.updater import perception_updater
from nesytamp.sim.disturbances import DisturbanceConfig

TASKS = 12
UPDATED = ("vision_pose",)
# The default scenario's camera displacement, from the first task, with its coarse-pose noise.
BIAS = DisturbanceConfig(
    coarse_sigma_mm=3.0,
    coarse_sigma_deg=1.0,
    hex_angles_per_task=True,
    camera_shift_mm=2.1,
    camera_rotation_deg=1.05,
    camera_onset_task=0,
)


def _run(pretrained: Path, out: Path, learning: bool) -> ClosedLoopRun:
    config = RunConfig(
        seed=0,
        scenario="e2e_bias",
        disturbance=BIAS,
        max_tasks=TASKS,
        threshold=10_000,  # no update during the run: the one update is made below
        learning=learning,
        mode="paper",
        pretrained=str(pretrained),
    )
    run = ClosedLoopRun(config, out)
    try:
        for i in range(TASKS):
            run.run_task(i)
    finally:
        run.twin.close()
    return run


def _nbar(run: ClosedLoopRun) -> float:
    return sum(r.replans for r in run.records) / len(run.records)


@pytest.mark.slow
def test_one_update_lowers_mean_replans(pretrained: Path, tmp_path: Path) -> None:
    before = _run(pretrained, tmp_path / "before", learning=True)
    counts = {m: before.buffer.count_pending(m) for m in UPDATED}
    assert min(counts.values()) >= 5, f"too few samples from {TASKS} tasks: {counts}"
    for model in UPDATED:
        updater = perception_updater(
            before.buffer,
            before.registry,
            before.store,
            threshold=counts[model],
            gate=False,
            seed=0,
            models=(model,),
        )
        updater.on_task_end()
        assert updater.wait_idle(timeout=300)
        updater.close()
        assert before.registry.current_version(model) == "v0002"

    after = _run(tmp_path / "before", tmp_path / "after", learning=False)
    assert all({r.served[m] for r in after.records} == {"v0002"} for m in UPDATED)
    n0, n1 = _nbar(before), _nbar(after)
    ok0 = sum(r.status == "success" for r in before.records)
    ok1 = sum(r.status == "success" for r in after.records)
    assert n1 < n0, f"n̄ {n0:.2f} -> {n1:.2f} (successes {ok0} -> {ok1}, samples {counts})"
    assert ok1 >= ok0 - 1
    assert math.isfinite(n1)
