"""The one registry of perception models: model name -> ``ModelSpec``.

A model name is also the name of its learning buffer. There is one classifier per neural
predicate (``nesytamp.domain.predicates``), named after it and built by the factory its
definition names; the two pose estimators are ``vision_pose`` and ``force_pose``.
``check_domain`` verifies at start-up that every neural predicate of the domain has a
classifier of its modality and that no classifier names a predicate the domain does not mark
neural.
"""

from __future__ import annotations

import enum
import json
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
from torch import nn

from nesytamp.domain.predicates import NeuralPredicate, neural_predicates, registry_version
from nesytamp.errors import NesytampError, UnknownNameError
from nesytamp.execution.records import ForceProbe, InsertRecord, UnscrewRecord, VisionCapture
from nesytamp.perception import features as fx
from nesytamp.perception.models import GeometryClassifierNet, RGBDNet, VectorMLP
from nesytamp.values import Modality

if TYPE_CHECKING:
    from nesytamp.domain import Domain


class TaskType(enum.StrEnum):
    POSE = "pose"  # regresses a pose target (see nesytamp.perception.features)
    CLASSIFIER = "classifier"  # two logits -> [p0, p1] by softmax


class UnknownModelError(UnknownNameError):
    """A model name that is not registered; the message lists the registered ones."""


class PerceptionConfigError(NesytampError, ValueError):
    """The model registry and the domain disagree (a neural predicate with no classifier of
    its modality, or a classifier for a predicate that is not neural)."""


# Record classes by store kind: what a stored sample of that kind decodes into.
RECORD_TYPES: Mapping[str, type] = MappingProxyType(
    {
        VisionCapture.KIND: VisionCapture,
        ForceProbe.KIND: ForceProbe,
        InsertRecord.KIND: InsertRecord,
        UnscrewRecord.KIND: UnscrewRecord,
    }
)

Featurise = Callable[[Mapping[str, np.ndarray], Mapping[str, Any]], np.ndarray]
Target = Callable[[tuple[float, ...], Mapping[str, Any]], np.ndarray]
Decode = Callable[[np.ndarray, Mapping[str, Any]], tuple[float, ...]]
Geometry = Callable[[Mapping[str, Any], Mapping[str, Any]], np.ndarray]

# A vision classifier's geometry rule starts at its predicate's region (mm; learnt from
# there). A region bounded by the capture tolerance starts at the default pack's M6 socket's
# (a test checks it against ``cad.socket_for``).
CAPTURE_TOLERANCE_MM = 1.0


@dataclass(frozen=True)
class ModelSpec:
    """Everything needed to build, feed and read one perception model.

    ``record_kind`` is the sensor-store kind of its input; ``input_shape`` the featuriser's
    output for one sample (no batch axis); ``featuriser`` + ``featuriser_config`` identify the
    featurisation (stored in every checkpoint card and checked on load); ``log_key`` is the
    ``TaskContext.logs.records`` key a force predicate reads its record from (``None`` for vision,
    which captures a fresh frame). ``target_scale`` (pose models): per target component, the
    error that counts as one unit in the loss (the loss is the mean of ((output - target) /
    scale)^2), so millimetres of lateral error, centimetres of height and a few degrees of hex
    angle weigh alike instead of the largest-valued component drowning the rest.

    ``geometry_fn`` (a classifier whose module has ``geometry``, see
    ``models.GeometryClassifierNet``): the pretraining target of the geometry the class is
    computed from, from a labelled record's oracle ``truth`` and its metadata;
    ``geometry_scale`` weighs its components in the loss as ``target_scale`` does. Only
    pretraining has that truth; fine-tuning on relabelled predicates uses the class alone.
    """

    name: str
    task: TaskType
    modality: Modality
    record_kind: str
    input_shape: tuple[int, ...]
    output_dim: int
    featuriser: str
    featuriser_config: Mapping[str, Any]
    architecture: Mapping[str, Any]
    doc: str
    build_fn: Callable[[], nn.Module] = field(repr=False)
    featurise_fn: Featurise = field(repr=False)
    target_fn: Target = field(repr=False)
    decode_fn: Decode | None = field(default=None, repr=False)
    log_key: str | None = None
    target_scale: tuple[float, ...] | None = None
    geometry_fn: Geometry | None = field(default=None, repr=False)
    geometry_scale: tuple[float, ...] | None = None

    def build(self) -> nn.Module:
        """A freshly initialised module (uses torch's global RNG: seed it first)."""
        return self.build_fn()

    def skeleton(self) -> nn.Module:
        """The module on the ``meta`` device: shapes without storage, and without touching
        torch's RNG (so loading a checkpoint never perturbs a seeded run elsewhere). Fill it
        with ``load_state_dict(state, assign=True)``."""
        with torch.device("meta"):
            return self.build_fn()

    def from_state(self, state: Mapping[str, torch.Tensor]) -> nn.Module:
        """A CPU module in eval mode holding ``state`` (strict: every tensor must fit)."""
        module = self.skeleton()
        module.load_state_dict(dict(state), strict=True, assign=True)
        return module.eval()

    def featurise(self, arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any]) -> np.ndarray:
        """One sample's input, float32 of ``input_shape`` and finite; FeatureError if it cannot
        be made, whatever is wrong with the stored record (a missing field, a wrong shape or
        dtype, a value that is not a number, or one that overflows float32)."""
        try:
            x = self.featurise_fn(arrays, meta)
        except fx.FeatureError:
            raise
        except (TypeError, ValueError, IndexError, KeyError, AttributeError) as exc:
            # Featurisers index and convert stored arrays: a record without the layout they
            # expect surfaces as one of these.
            raise fx.FeatureError(
                f"{self.name}: cannot featurise this {self.record_kind!r} record: "
                f"{type(exc).__name__}: {exc}"
            ) from exc
        if x.shape != self.input_shape or x.dtype != np.float32:
            raise fx.FeatureError(
                f"{self.name}: featuriser gave {x.shape} {x.dtype}, expected "
                f"{self.input_shape} float32"
            )
        if not np.isfinite(x).all():
            raise fx.FeatureError(
                f"{self.name}: the featurised {self.record_kind!r} record is not finite "
                "(a value beyond float32's range?)"
            )
        return x

    def target(self, label: tuple[float, ...], meta: Mapping[str, Any]) -> np.ndarray:
        """The training target for ``label`` (world pose or (0.0,)/(1.0,)) of a stored input."""
        return self.target_fn(tuple(float(v) for v in label), meta)

    def geometry_target(self, truth: Mapping[str, Any], meta: Mapping[str, Any]) -> np.ndarray:
        """The pretraining geometry target of a record (oracle ``truth`` + its metadata)."""
        if self.geometry_fn is None:
            raise TypeError(f"{self.name} regresses no geometry")
        return self.geometry_fn(truth, meta)

    def decode(self, out: np.ndarray, meta: Mapping[str, Any]) -> tuple[float, ...]:
        """A pose model's output -> world pose [x, y, z, θ] (using the capture metadata)."""
        if self.decode_fn is None:
            raise TypeError(f"{self.name} is a {self.task.value}, it has no pose to decode")
        return self.decode_fn(out, meta)

    def record_type(self) -> type:
        return RECORD_TYPES[self.record_kind]

    def card_info(self) -> dict[str, Any]:
        """What a checkpoint card records about this spec (and what loading checks), in its
        JSON form (tuples become lists) so it compares equal after a round trip."""
        info = {
            "task": self.task.value,
            "modality": self.modality.value,
            "record_kind": self.record_kind,
            "input_shape": list(self.input_shape),
            "output_dim": self.output_dim,
            "featuriser": self.featuriser,
            "featuriser_config": dict(self.featuriser_config),
            "architecture": dict(self.architecture),
            "target_scale": None if self.target_scale is None else list(self.target_scale),
        }
        if self.geometry_scale is not None:
            info["geometry_scale"] = list(self.geometry_scale)
        return json.loads(json.dumps(info))


def _vision(
    name: str,
    task: TaskType,
    out_dim: int,
    doc: str,
    rule: str | None = None,
    tau: tuple[float, ...] = (),
) -> ModelSpec:
    """A vision model over the RGB-D crop: the pose estimator (``RGBDNet``) or a classifier
    computed from regressed tip geometry by ``rule`` (``GeometryClassifierNet``)."""
    cfg = fx.VisionFeatureConfig()
    pose = task is TaskType.POSE
    base = {"in_channels": fx.VISION_CHANNELS, "size": cfg.size, "width": 16}
    if pose:
        arch: dict[str, Any] = {"class": "RGBDNet", **base, "out_dim": out_dim}

        def build() -> nn.Module:
            return RGBDNet(fx.VISION_CHANNELS, cfg.size, out_dim, width=16)

    else:
        if rule is None:
            raise ValueError(f"{name}: a vision classifier needs a geometry rule")
        arch = {
            "class": "GeometryClassifierNet",
            **base,
            "hidden": 64,
            "rule": rule,
            "tau": list(tau),
            "out_dim": out_dim,
        }

        def build() -> nn.Module:
            return GeometryClassifierNet(
                fx.VISION_CHANNELS, cfg.size, rule, tau, width=16, hidden=64
            )

    return ModelSpec(
        name=name,
        task=task,
        modality=Modality.VISION,
        record_kind=VisionCapture.KIND,
        input_shape=(fx.VISION_CHANNELS, cfg.size, cfg.size),
        output_dim=out_dim,
        featuriser="rgbd_crop_v1",
        featuriser_config=MappingProxyType(cfg.to_dict()),
        architecture=MappingProxyType(arch),
        doc=doc,
        build_fn=build,
        featurise_fn=lambda a, m: fx.rgbd_features(a, m, cfg),
        target_fn=fx.vision_pose_target if pose else fx.class_target,
        decode_fn=fx.vision_pose_decode if pose else None,
        # 1 mm lateral ~ 10 mm height ~ 0.2 of the angle code (about 2° of hex angle).
        target_scale=(1.0, 1.0, 10.0, 0.2, 0.2) if pose else None,
        geometry_fn=None if pose else fx.tip_geometry_target,
        # 1 mm of lateral tip offset weighs as 10 mm of height (the lateral boundaries are
        # 1 and 5 mm, the height ones 8 and 60 mm).
        geometry_scale=None if pose else (1.0, 1.0, 10.0),
    )


def _vector(name: str, kind: str, dim: int, featurise: Featurise, log_key: str, doc: str):
    return ModelSpec(
        name=name,
        task=TaskType.CLASSIFIER,
        modality=Modality.FORCE,
        record_kind=kind,
        input_shape=(dim,),
        output_dim=2,
        featuriser=f"{kind}_vector_v2",
        featuriser_config=MappingProxyType({}),
        architecture=MappingProxyType(
            {"class": "VectorMLP", "in_dim": dim, "hidden": 64, "out_dim": 2}
        ),
        doc=doc,
        build_fn=lambda: VectorMLP(dim, 2, hidden=64),
        featurise_fn=featurise,
        target_fn=fx.class_target,
        log_key=log_key,
    )


def _vision_pose() -> ModelSpec:
    return _vision(
        "vision_pose",
        TaskType.POSE,
        5,
        "f_V: wrist RGB-D crop -> screw pose relative to the TCP [dx, dy, dz mm, cos 6Δθ, "
        "sin 6Δθ].",
    )


def _force_pose() -> ModelSpec:
    return ModelSpec(
        name="force_pose",
        task=TaskType.POSE,
        modality=Modality.FORCE,
        record_kind=ForceProbe.KIND,
        input_shape=(fx.PROBE_FEATURES,),
        output_dim=3,
        featuriser="probe_touch_table_v3",
        featuriser_config=MappingProxyType(
            {"max_touches": fx.PROBE_MAX_TOUCHES, "touch_features": fx.PROBE_TOUCH_FEATURES}
        ),
        architecture=MappingProxyType(
            {"class": "VectorMLP", "in_dim": fx.PROBE_FEATURES, "hidden": 64, "out_dim": 3}
        ),
        doc="f_F: exploratory touches -> head top relative to the probe reference (mm).",
        build_fn=lambda: VectorMLP(fx.PROBE_FEATURES, 3, hidden=64),
        featurise_fn=fx.probe_features,
        target_fn=fx.force_pose_target,
        decode_fn=fx.force_pose_decode,
        target_scale=(1.0, 1.0, 1.0),
    )


def _classifier(pred: NeuralPredicate) -> ModelSpec:
    """The classifier of neural predicate ``pred``, of the kind its definition names."""
    doc = f"{pred.modality.value.capitalize()}: {pred.doc}"
    if pred.model == "vision_region":
        assert pred.region is not None
        rule = "radius" if pred.region.height_m is None else "box"
        tau = pred.region.thresholds_mm(CAPTURE_TOLERANCE_MM)
        return _vision(pred.name, TaskType.CLASSIFIER, 2, doc, rule=rule, tau=tau)
    if pred.model == "insert_trace":
        return _vector(
            pred.name, InsertRecord.KIND, fx.INSERT_FEATURES, fx.insert_features, "Insert", doc
        )
    if pred.model == "unscrew_trace":
        return _vector(
            pred.name,
            UnscrewRecord.KIND,
            fx.UNSCREW_FEATURES,
            fx.unscrew_features,
            "Disassemble",
            doc,
        )
    raise PerceptionConfigError(f"{pred.name}: no classifier factory {pred.model!r}")


def _specs() -> dict[str, ModelSpec]:
    """The pose models and one classifier per defined neural predicate, vision first."""
    preds = list(neural_predicates().values())
    specs = [
        _vision_pose(),
        *(_classifier(p) for p in preds if p.modality is Modality.VISION),
        _force_pose(),
        *(_classifier(p) for p in preds if p.modality is Modality.FORCE),
    ]
    return {s.name: s for s in specs}


class _LiveSpecs(Mapping[str, ModelSpec]):
    """``MODEL_SPECS``: ``_specs()``, rebuilt when the neural predicate definitions change."""

    def __init__(self) -> None:
        self._version = -1
        self._specs: dict[str, ModelSpec] = {}

    def _current(self) -> dict[str, ModelSpec]:
        if self._version != registry_version():
            self._specs = _specs()
            self._version = registry_version()
        return self._specs

    def __getitem__(self, name: str) -> ModelSpec:
        return self._current()[name]

    def __iter__(self):
        return iter(self._current())

    def __len__(self) -> int:
        return len(self._current())

    def __repr__(self) -> str:
        return f"MODEL_SPECS({sorted(self._current())})"


MODEL_SPECS: Mapping[str, ModelSpec] = _LiveSpecs()


def get_spec(name: str) -> ModelSpec:
    """The spec of model ``name``; UnknownModelError listing the registered names."""
    try:
        return MODEL_SPECS[name]
    except KeyError:
        raise UnknownModelError("perception model", name, sorted(MODEL_SPECS)) from None


def check_domain(domain: Domain, specs: Mapping[str, ModelSpec] = MODEL_SPECS) -> None:
    """Raise PerceptionConfigError unless the classifiers match the domain's neural predicates
    one to one, each with the modality the domain metadata gives it."""
    neural = set(domain.neural())
    problems = []
    for pred in sorted(neural):
        spec = specs.get(pred)
        if spec is None or spec.task is not TaskType.CLASSIFIER:
            problems.append(f"neural predicate {pred!r} has no classifier model")
        elif spec.modality is not domain.info[pred].modality:
            problems.append(
                f"{pred!r}: domain says {domain.info[pred].modality.value}, "
                f"model is {spec.modality.value}"
            )
    for name, spec in specs.items():
        if spec.task is TaskType.CLASSIFIER and name not in neural:
            problems.append(f"classifier {name!r} is not a neural predicate of the domain")
    if problems:
        raise PerceptionConfigError(
            f"perception models vs domain {domain.path.name}: " + "; ".join(problems)
        )


def probabilities(logits: torch.Tensor) -> torch.Tensor:
    """Classifier logits (..., 2) -> [p0, p1] (softmax, float64 for a clean p0 + p1 = 1)."""
    return torch.softmax(logits.double(), dim=-1)
