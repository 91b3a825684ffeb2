"""End to end on the twin (issue 5 item 7): one continual-learning update lowers n̄.

The loop runs a dozen tasks under a vision bias it cannot see coming (the wrist camera displaced
2.1 mm / 1.05° from the first task, as the default scenario has it from task 15), with the
models of a real pretraining at half the default vision data (the session's
``small_pretrained``). The backward flow turns those tasks into samples; one update of every
vision model that received samples (vision_pose and target_aim) is made; the same tasks (same
seed, same twin, same disturbances) then run again on the updated models. Nothing here reads
the oracles.

The rule set is the improved mode's: since Insert seats by force, updating vision_pose alone
(the paper's cross-modal rule) made this run worse (n̄ 2.08 → 2.83, measured with classifiers
pretrained without camera-mounting offsets): the corrected
alignments look off-centre through the displaced camera, and target_aim, which the paper's
flips only ever label "not aimed" after a failed Insert, rejects them. Both models must move
together, which the geometric relabelling gives (target_aim labelled from the verified pose),
and the update replays pretraining data beside the new samples, as the improved mode does.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import math
from pathlib import Path

import pytest

from nesytamp.experiments.closed_loop import ClosedLoopRun, RunConfig
from nesytamp.learning.modes import learning_mode, make_replay
from nesytamp.learning.updater import perception_updater
from nesytamp.sim.disturbances import DisturbanceConfig

TASKS = 12
UPDATED = ("vision_pose", "target_aim")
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
        mode="improved",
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
def test_one_update_lowers_mean_replans(small_pretrained: Path, tmp_path: Path) -> None:
    before = _run(small_pretrained, tmp_path / "before", learning=True)
    counts = {m: before.buffer.count_pending(m) for m in UPDATED}
    assert min(counts.values()) >= 5, f"too few samples from {TASKS} tasks: {counts}"
    # The improved mode's replay (a slice of the pretraining data beside the new samples), as
    # its runs have it: a dozen tasks label target_aim "not aimed" at hover height and "aimed"
    # only on the head, and fine-tuned on those alone it learnt to reject every hover frame.
    improved = learning_mode("improved")
    replay = make_replay(improved, before.buffer, before.store, small_pretrained, 0)
    for model in UPDATED:
        updater = perception_updater(
            before.buffer,
            before.registry,
            before.store,
            threshold=counts[model],
            gate=False,
            seed=0,
            models=(model,),
            replay=replay,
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
