"""Regression tests for the untyped exceptions and unsafe outcomes the fuzzers found: each case
is the smallest input that escaped its entry point's documented errors before the fix."""

from __future__ import annotations

import numpy as np
import pytest

from nesytamp.domain import DomainError, load_domain
from nesytamp.domain import metadata as domain_metadata


@pytest.fixture(scope="module")
def domain():
    return load_domain()


def test_deeply_nested_metadata_json_is_a_domain_error(domain) -> None:
    text = '{"goal": ' + "[" * 100_000 + "}"
    with pytest.raises(DomainError, match="nested too deeply"):
        domain_metadata.validate(
            "disassembly.json", text, "disassembly.pddl", domain.predicates, domain.actions
        )


@pytest.mark.parametrize(
    "atoms",
    [[1, "x"], [None, b""], [(1,), "socketed", 2.5], [[1]], {1: True, "x": True}],
)
def test_state_from_non_string_or_unhashable_names_is_a_domain_error(domain, atoms) -> None:
    with pytest.raises(DomainError, match=r"unknown predicate|collection of names"):
        domain.state(atoms)


@pytest.mark.parametrize(
    "fields",
    [
        {"coarse_sigma_mm": (1.0, 2.0)},  # a pair where a number belongs
        {"light_switch_intensity": 1.0},  # a number where the pair belongs
        {"light_switch_intensity": (0.5,)},
        {"light_switch_intensity": (0.5, 1.0, 2.0)},
        {"light_switch_direction_deg": ()},
    ],
)
def test_disturbance_config_shape_errors_are_typed(fields) -> None:
    from nesytamp.sim.disturbances import DisturbanceConfig, DisturbanceConfigError

    with pytest.raises(DisturbanceConfigError, match=next(iter(fields))):
        DisturbanceConfig(**fields)


def _registry_with_one_version(root):
    import torch

    from nesytamp.perception.registry import Candidate, ModelRegistry
    from nesytamp.perception.specs import MODEL_SPECS

    registry = ModelRegistry(root)
    torch.manual_seed(0)
    state = MODEL_SPECS["socketed"].build().state_dict()
    version = registry.register(Candidate("socketed", None, state, "test"))
    registry.promote("socketed", version)
    return registry, root / "socketed" / version


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("weights_sha256", {"a": 1}),
        ("spec", 5),
        ("tensors", [["x", 1]]),
        ("tensors", {"net.0.weight": "F32"}),
        ("metrics", {"loss": "low"}),
        ("parent_version", 3),
        ("format", "1"),
    ],
)
def test_card_fields_of_the_wrong_type_are_checkpoint_errors(tmp_path, field, value) -> None:
    import json

    from nesytamp.perception.checkpoint import CheckpointError, load_checkpoint
    from nesytamp.perception.specs import MODEL_SPECS

    _, d = _registry_with_one_version(tmp_path)
    card = json.loads((d / "card.json").read_text())
    card[field] = value
    (d / "card.json").write_text(json.dumps(card))
    with pytest.raises(CheckpointError, match=field.rstrip("s")):
        load_checkpoint(d, MODEL_SPECS["socketed"])


def test_deeply_nested_card_and_pointer_are_checkpoint_errors(tmp_path) -> None:
    from nesytamp.perception.checkpoint import CheckpointError, load_checkpoint
    from nesytamp.perception.registry import ModelRegistry
    from nesytamp.perception.specs import MODEL_SPECS

    _, d = _registry_with_one_version(tmp_path)
    (d.parent / "CURRENT.json").write_text('{"version": ' + "[" * 100_000 + "}")
    with pytest.raises(CheckpointError, match="pointer"):
        ModelRegistry(tmp_path).current("socketed")
    (d / "card.json").write_text('{"metrics": ' + "[" * 100_000 + "}")
    with pytest.raises(CheckpointError, match="nested too deeply"):
        load_checkpoint(d, MODEL_SPECS["socketed"])


def test_a_safetensors_dtype_torch_lacks_is_a_checkpoint_error(tmp_path) -> None:
    import hashlib
    import json
    import struct

    from nesytamp.perception.checkpoint import CheckpointError, load_checkpoint
    from nesytamp.perception.specs import MODEL_SPECS

    _, d = _registry_with_one_version(tmp_path)
    header = json.dumps({"net.0.weight": {"dtype": "F4", "shape": [80], "data_offsets": [0, 40]}})
    blob = struct.pack("<Q", len(header)) + header.encode() + bytes(40)
    (d / "weights.safetensors").write_bytes(blob)
    card = json.loads((d / "card.json").read_text())
    card["weights_sha256"] = hashlib.sha256(blob).hexdigest()  # a consistent, hostile card
    (d / "card.json").write_text(json.dumps(card))
    with pytest.raises(CheckpointError, match="invalid safetensors content: KeyError"):
        load_checkpoint(d, MODEL_SPECS["socketed"])


@pytest.mark.parametrize("p_true", ["0.7", None, 1 + 2j, [0.5], {"p": 0.5}, b"1"])
def test_predicate_value_with_a_non_number_is_a_value_error(p_true) -> None:
    from nesytamp.values import Modality, PredicateValue

    with pytest.raises(ValueError, match="p_true must be a number"):
        PredicateValue("socketed", True, p_true, Modality.FORCE)


def test_predicate_value_keeps_a_plain_float() -> None:
    import numpy as np

    from nesytamp.values import Modality, PredicateValue

    pv = PredicateValue("socketed", True, np.float32(0.75), Modality.FORCE)
    assert type(pv.p_true) is float and pv.p_true == 0.75


@pytest.mark.parametrize("seq", [None, 3.0, "1234", [1.0, None, 2.0, 3.0], {"x": 1}, 1 + 2j])
def test_pose_and_label_from_a_non_sequence_are_value_errors(seq) -> None:
    from nesytamp.learning.samples import Sample
    from nesytamp.values import Modality, PoseEstimate

    with pytest.raises(ValueError, match="pose estimate must be"):
        PoseEstimate(seq, Modality.VISION)
    with pytest.raises(ValueError, match="label must be"):
        Sample("socketed", "insert:x", seq, "rule", "t0")


def test_after_an_ft_dropout_the_reset_twin_moves_again(twin) -> None:
    """The controller kept the NaN reading of a dropped F/T sample across reset: the next
    spindle turn's axial admittance then commanded NaN (MuJoCo's BADCTRL warning, a FAULT)."""
    from nesytamp.execution.backend import MotionStatus
    from nesytamp.sim.dropouts import DroppingForceTorque

    twin.reset()
    backend, ctl = twin.backend, twin.backend.controller
    sensor = DroppingForceTorque(ctl.ft)
    sensor.dropped = True
    ctl.ft = backend.ft = sensor
    try:
        res = backend.rotate_spindle(1.0, 3.0, 2.0)
    finally:
        ctl.ft = backend.ft = sensor._real
    assert res.status is MotionStatus.FAULT and "non-finite" in res.message
    twin.reset()
    again = backend.rotate_spindle(1.0, 3.0, 2.0)
    assert again.status is MotionStatus.REACHED, (again.status, again.message)
    assert twin.scene.warnings() == {}


@pytest.mark.parametrize(
    ("kind", "damage"),
    [
        ("rgbd", lambda a, m: a.__setitem__("depth", a["depth"].astype(float) * 1e300)),
        ("rgbd", lambda a, m: a.__setitem__("rgb", [[1, 2], [3]])),  # ragged
        ("insert", lambda a, m: a.__setitem__("push_reached", a["push_reached"][None])),
        ("insert", lambda a, m: m.__setitem__("push", [1, 2])),
        ("unscrew", lambda a, m: a.__setitem__("angle", np.full(a["angle"].shape, "x"))),
        ("force_probe", lambda a, m: a.__setitem__(sorted(a)[0], {"x": 1})),
    ],
)
def test_any_damaged_record_is_a_feature_error_and_never_a_non_finite_input(kind, damage) -> None:
    """Featurisers used to raise IndexError / TypeError / numpy's ValueError on records of the
    wrong layout, and to return inf (float32 overflow) for finite float64 values beyond it."""
    import numpy as np

    from nesytamp.perception.features import FeatureError
    from nesytamp.perception.specs import MODEL_SPECS
    from tests.perception import synth

    spec = next(s for s in MODEL_SPECS.values() if s.record_kind == kind)
    arrays, meta = synth.RECORDS[kind](np.random.default_rng(0)).to_arrays()
    arrays = {k: np.array(v) for k, v in arrays.items()}
    meta = dict(meta)
    damage(arrays, meta)
    with pytest.raises(FeatureError, match=spec.name):
        spec.featurise(arrays, meta)


@pytest.mark.parametrize(
    ("kind", "field", "value"),
    [
        ("rgbd", ("frame", "fx"), None),
        ("rgbd", ("frame", "stamp_s"), np.array([1.0, 2.0])),
        ("rgbd", ("frame", "depth"), np.full((128, 128), "x")),
        ("force_probe", ("force_threshold_n",), "4"),
        ("insert", ("spin_rad",), [1.0]),
        ("insert", ("push", "distance_m"), None),
        ("insert", ("push", "statuses"), 3),
        ("unscrew", ("statuses",), None),
    ],
)
def test_a_record_field_that_is_not_a_number_is_a_value_error(kind, field, value) -> None:
    """Record validators called math.isfinite / np.isfinite / iterated on the raw field, so a
    None, a string or an array raised TypeError instead of the documented ValueError."""
    import dataclasses

    from tests.perception import synth

    record = synth.RECORDS[kind](np.random.default_rng(0))

    def replaced(obj, path):
        if len(path) == 1:
            return dataclasses.replace(obj, **{path[0]: value})
        return dataclasses.replace(obj, **{path[0]: replaced(getattr(obj, path[0]), path[1:])})

    with pytest.raises(ValueError, match=field[-1]):
        replaced(record, field)
