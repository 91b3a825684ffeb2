"""``Sample``: one corrected training example produced by the backward learning flow."""

from __future__ import annotations

import enum
import math
from collections.abc import Iterable
from dataclasses import dataclass, field

from nesytamp.values import Modality


@dataclass(frozen=True)
class Sample:
    """A (stored sensor input, corrected label) pair for one perception model.

    ``model`` is the perception model it trains (e.g. ``"vision_pose"``, ``"target_aim"``);
    ``input_ref`` the stored sensor sample (see ``nesytamp.perception.store``);
    ``label`` is a pose [x, y, z, θ] in the world frame for a pose model (the perception side
    turns it into the model's own target frame using the capture metadata) or ``(0.0,)`` /
    ``(1.0,)`` for a predicate classifier; ``source_rule`` names the rule that produced it
    (e.g. ``"paper.cross_modal"``, ``"paper.flip_lowest_confidence"``); ``model_version`` is
    the version of the model whose prediction it corrects; ``task_id`` the task it came from.
    """

    model: str
    input_ref: str
    label: tuple[float, ...]
    source_rule: str
    task_id: str
    model_version: str | None = None
    meta: dict[str, object] = field(default_factory=dict)

    def __post_init__(self) -> None:
        try:
            if isinstance(self.label, str | bytes):
                raise TypeError("a string is not a label")
            label = tuple(float(v) for v in self.label)
        except (TypeError, ValueError):
            raise ValueError(
                f"sample for {self.model!r}: label must be a sequence of numbers, "
                f"got {self.label!r}"
            ) from None
        if not label or not all(math.isfinite(v) for v in label):
            raise ValueError(
                f"sample for {self.model!r}: label must be finite numbers, got {label}"
            )
        if not self.input_ref:
            raise ValueError(f"sample for {self.model!r}: empty input_ref")
        object.__setattr__(self, "label", label)


class LabelKind(enum.StrEnum):
    """What a perception model's label is."""

    POSE = "pose"  # [x, y, z, θ]: world frame, metres and radians (see ``PoseEstimate``)
    BINARY = "binary"  # (0.0,) or (1.0,): the truth of a neural predicate


POSE_MODELS: dict[Modality, str] = {Modality.VISION: "vision_pose", Modality.FORCE: "force_pose"}
"""The pose estimator of each sensing modality, by model (and buffer) name."""


def pose_model(modality: Modality) -> str:
    """Name of the pose model of ``modality``; a typed error for a modality without one."""
    try:
        return POSE_MODELS[Modality(modality)]
    except (KeyError, ValueError):
        raise ValueError(
            f"modality {modality!r} has no pose model; known: {sorted(map(str, POSE_MODELS))}"
        ) from None


def model_kinds(neural_predicates: Iterable[str]) -> dict[str, LabelKind]:
    """Every perception model the backward flow can label, with its label kind: the two pose
    estimators and one binary classifier per neural predicate (named after the predicate)."""
    kinds = {name: LabelKind.POSE for name in POSE_MODELS.values()}
    for name in sorted(neural_predicates):
        if name in kinds:
            raise ValueError(f"neural predicate {name!r} clashes with a pose model name")
        kinds[name] = LabelKind.BINARY
    return kinds


def check_label(kind: LabelKind, label: tuple[float, ...]) -> str | None:
    """Why ``label`` is not a valid label of a ``kind`` model, or ``None`` if it is."""
    if not all(math.isfinite(v) for v in label):
        return f"label has non-finite values: {label}"
    if kind is LabelKind.POSE and len(label) != 4:
        return f"a pose label is [x, y, z, θ], got {len(label)} values: {label}"
    if kind is LabelKind.BINARY and label not in ((0.0,), (1.0,)):
        return f"a predicate label is (0.0,) or (1.0,), got {label}"
    return None
