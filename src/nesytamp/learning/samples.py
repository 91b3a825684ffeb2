"""``Sample``: one corrected training example produced by the backward learning flow."""

from __future__ import annotations

import math
from dataclasses import dataclass, field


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
        label = tuple(float(v) for v in self.label)
        if not label or not all(math.isfinite(v) for v in label):
            raise ValueError(f"sample for {self.model!r}: label must be finite numbers, got {label}")
        if not self.input_ref:
            raise ValueError(f"sample for {self.model!r}: empty input_ref")
        object.__setattr__(self, "label", label)
