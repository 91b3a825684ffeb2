"""NeuralPerception on the twin's task backend: vision predicates capture, store and classify;
pose estimates come back in the world frame, consistent with what was stored."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nesytamp.execution.backend import TcpPose
from nesytamp.execution.context import TaskContext
from nesytamp.perception.neural import NeuralPerception
from nesytamp.perception.registry import Candidate, ModelRegistry
from nesytamp.perception.specs import MODEL_SPECS
from nesytamp.perception.store import SensorStore
from nesytamp.pretraining import datagen
from nesytamp.values import Modality


@pytest.fixture
def perception(tmp_path, domain):
    reg = ModelRegistry(tmp_path / "models")
    for i, name in enumerate(sorted(MODEL_SPECS)):
        torch.manual_seed(i)
        reg.promote(
            name, reg.register(Candidate(name, None, MODEL_SPECS[name].build().state_dict(), "t"))
        )
    return NeuralPerception(reg, SensorStore(tmp_path / "sensors.sqlite"), domain)


def test_vision_predicates_and_pose_on_the_twin(twin, perception):
    task = twin.new_task(5)
    sp = twin.oracle.screw_pose(task.screw_id)
    datagen.place_tool(twin, TcpPose(sp[0] + 0.002, sp[1], sp[2] + 0.03, 0.2))
    ctx = TaskContext(task, twin.task_backend, perception, np.random.default_rng(0))
    for name in ("above_screw", "target_aim"):
        pv = perception.evaluate(name, ctx)
        assert pv.modality is Modality.VISION and 0.0 <= pv.p_true <= 1.0
        stored = perception.store.get(pv.input_ref)
        assert stored.kind == "rgbd" and stored.arrays["rgb"].shape == (128, 128, 3)
        tcp = twin.task_backend.tcp_pose()
        np.testing.assert_allclose(stored.meta["tcp"], [tcp.x, tcp.y, tcp.z, tcp.yaw], atol=1e-9)
        assert stored.meta["task_id"] == task.task_id
    frame = twin.task_backend.capture_rgbd()
    est = perception.estimate_pose_vision(frame, ctx)
    stored = perception.store.get(est.input_ref)
    spec = MODEL_SPECS["vision_pose"]
    model = perception.registry.current("vision_pose")
    again = spec.decode(model.forward(spec.featurise(stored.arrays, stored.meta)), stored.meta)
    np.testing.assert_allclose(est.pose, again, atol=1e-9)
    assert est.model_version == "v0001" and est.modality is Modality.VISION
    # Force predicates have nothing to read before their primitives ran.
    assert perception.evaluate("socketed", ctx) is None
