"""A run may store depth in 0.01 mm steps (``RunConfig.depth_quantum_m`` at
``perception.store.DEPTH_QUANTUM_M``): on the wrist frames of real loop tasks, every vision
model decides on the stored frame what it decided on the sensed one, and every feature moves by
less than 1e-3.

The frames: every frame the shipped models' perception captured in tasks of scenario ``all``
before and after its camera knock (task 50), kept as sensed by a backend wrapper."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from nesytamp.execution.records import VisionCapture
from nesytamp.perception import array_codec
from nesytamp.perception.store import DEPTH_QUANTUM_M
from nesytamp.values import Modality

TASKS = (0, 1, 2, 50, 51, 52)


class _KeepFrames:
    """A backend that passes every call on and keeps every camera frame with its TCP."""

    def __init__(self, backend) -> None:
        self.backend, self.captures = backend, []

    def __getattr__(self, name):
        return getattr(self.backend, name)

    def capture_rgbd(self):
        frame = self.backend.capture_rgbd()
        self.captures.append(VisionCapture(frame, self.backend.tcp_pose()))
        return frame


@pytest.fixture(scope="module")
def frames_and_models(pretrained: Path, tmp_path_factory: pytest.TempPathFactory):
    from nesytamp.experiments.closed_loop import ClosedLoopRun, RunConfig

    out = tmp_path_factory.mktemp("loop")
    config = RunConfig(seed=0, scenario="all", learning=False, pretrained=str(pretrained))
    run = ClosedLoopRun(config, out)
    keeper = _KeepFrames(run.telemetry.backend)
    run.telemetry.backend = keeper
    try:
        for i in TASKS:
            run.run_task(i)
    finally:
        run.twin.close()
    return keeper.captures, run.registry


@pytest.mark.slow
def test_every_vision_decision_survives_the_stored_depth(frames_and_models) -> None:
    captures, registry = frames_and_models
    assert len(captures) >= 30
    names = [n for n in sorted(registry.specs) if registry.spec(n).modality is Modality.VISION]
    assert "vision_pose" in names and "target_aim" in names
    worst_feature = worst_pose = 0.0
    for capture in captures:
        arrays, meta = capture.to_arrays()
        stored = dict(arrays, depth=array_codec.decode(
            array_codec.encode(arrays["depth"], DEPTH_QUANTUM_M)
        ))  # fmt: skip
        for name in names:
            model = registry.current(name)
            x, y = model.spec.featurise(arrays, meta), model.spec.featurise(stored, meta)
            worst_feature = max(worst_feature, float(np.abs(x - y).max()))
            if model.spec.task.value == "pose":
                a = np.array(model.spec.decode(model.forward(x), meta))
                b = np.array(model.spec.decode(model.forward(y), meta))
                worst_pose = max(worst_pose, float(np.abs(a[:3] - b[:3]).max()))
            else:
                assert (model.proba(x)[1] >= 0.5) == (model.proba(y)[1] >= 0.5), name
    assert worst_feature < 1e-3
    assert worst_pose < 1e-5  # metres: a hundredth of a millimetre
