"""NeuralPerception on force records (vision needs a backend: see test_neural_twin.py)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from nesytamp.execution.context import TaskContext, TaskSpec
from nesytamp.perception.neural import NeuralPerception, PerceptionInputError
from nesytamp.perception.registry import ModelRegistry, NoModelError
from nesytamp.perception.specs import MODEL_SPECS
from nesytamp.perception.store import SensorStore
from nesytamp.perception.training import ArrayDataset, TrainConfig, candidate_from_training
from nesytamp.values import Modality
from tests.perception import synth


def _serve_fresh(reg: ModelRegistry, name: str, seed: int = 0) -> str:
    """Register and promote a freshly initialised model (its outputs are arbitrary but
    deterministic: enough to check plumbing)."""
    torch.manual_seed(seed)
    spec = MODEL_SPECS[name]
    module = spec.build()
    data = ArrayDataset(np.zeros((1, *spec.input_shape), np.float32), np.zeros(1))
    v = reg.register(candidate_from_training(name, module, data, {}, TrainConfig(), seed))
    reg.promote(name, v)
    return v


@pytest.fixture
def perception(tmp_path, domain):
    reg = ModelRegistry(tmp_path / "models")
    for name in sorted(MODEL_SPECS):
        _serve_fresh(reg, name)
    return NeuralPerception(reg, SensorStore(tmp_path / "sensors.sqlite"), domain)


def _ctx() -> TaskContext:
    # backend=None: force perception must read ctx.logs only, never the robot.
    task = TaskSpec("task-7", "s3", (0.3, 0.0, 0.02, 0.0))
    return TaskContext(task, backend=None, perception=None, rng=np.random.default_rng(0))


def test_force_predicates_read_the_primitive_logs(perception):
    ctx = _ctx()
    assert perception.evaluate("socketed", ctx) is None  # Insert has not run: nothing to say
    rec = synth.insert_record(np.random.default_rng(0))
    ctx.logs.records["Insert"] = rec
    pv = perception.evaluate("socketed", ctx)
    assert pv.name == "socketed" and pv.modality is Modality.FORCE
    assert 0.0 <= pv.p_true <= 1.0 and pv.model_version == "v0001"
    stored = perception.store.get(pv.input_ref)
    assert stored.kind == "insert" and stored.meta["task_id"] == "task-7"
    # The stored input reproduces the value: learning relabels exactly what was seen.
    spec = MODEL_SPECS["socketed"]
    p = perception.registry.current("socketed").proba(spec.featurise(stored.arrays, stored.meta))
    assert p[1] == pytest.approx(pv.p_true)
    ctx.logs.records["Disassemble"] = synth.unscrew_record(np.random.default_rng(1))
    assert perception.evaluate("disassembled", ctx).input_ref.startswith("unscrew:")


def test_wrong_record_type_and_non_neural_predicate_are_errors(perception):
    ctx = _ctx()
    ctx.logs.records["Insert"] = synth.unscrew_record(np.random.default_rng(0))
    with pytest.raises(PerceptionInputError, match="UnscrewRecord, expected InsertRecord"):
        perception.evaluate("socketed", ctx)
    with pytest.raises(ValueError, match="not a neural predicate"):
        perception.evaluate("near_screw", ctx)


def test_force_pose_estimate_is_in_the_world_frame(perception):
    probe = synth.force_probe(np.random.default_rng(2))
    est = perception.estimate_pose_force(probe, _ctx())
    assert est.modality is Modality.FORCE and est.model_version == "v0001"
    stored = perception.store.get(est.input_ref)
    spec = MODEL_SPECS["force_pose"]
    out = perception.registry.current("force_pose").forward(
        spec.featurise(stored.arrays, stored.meta)
    )
    # Relative to the probe's reference: the centre's x, y and the top touch's stop height.
    assert probe.reference[:2] == probe.center[:2] and probe.reference[2] != probe.center[2]
    np.testing.assert_allclose(est.pose[:3], np.array(probe.reference[:3]) + out / 1000.0)
    assert est.theta == probe.center[3]
    with pytest.raises(PerceptionInputError, match="needs a ForceProbe"):
        perception.estimate_pose_force(synth.insert_record(np.random.default_rng(0)), _ctx())


def test_a_missing_model_is_an_error_at_start_up(tmp_path, domain):
    reg = ModelRegistry(tmp_path / "models")
    _serve_fresh(reg, "socketed")
    with pytest.raises(NoModelError, match="above_screw"):
        NeuralPerception(reg, SensorStore(tmp_path / "s.sqlite"), domain)
