"""Small typed values that flow between the modules of the loop.

Modules talk through these values only (never through each other's internals), so that a real
robot, another planner or another perception stack can replace a part without touching the loop.
"""

from __future__ import annotations

import enum
import math
import numbers
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field

import numpy as np

from nesytamp.errors import UnknownNameError


class Modality(enum.StrEnum):
    """Which sensing modality produced a value."""

    VISION = "vision"  # wrist RGB-D camera
    FORCE = "force"  # wrist force/torque sensor during contact
    SYMBOLIC = "symbolic"  # non-neural: task data, kinematics or the flow's own memory


@dataclass(frozen=True)
class PredicateValue:
    """One evaluated predicate.

    ``p_true`` is the classifier's probability p1 that the predicate holds (p0 = 1 - p1);
    ``value`` is ``p_true >= 0.5``. ``confidence`` is the paper's c = max(p0, p1).
    ``input_ref`` names the stored sensor sample the value was computed from, so the backward
    learning flow can relabel it later; it is ``None`` for non-neural predicates.
    ``model_version`` is the version of the classifier that produced it (``None`` if non-neural).

    ``p_model`` and ``prior`` are set only where ``p_true`` is a posterior: the classifier's own
    output ``p_model`` fused with the ``prior`` probability that the predicate holds after the
    motion that put the tool where it is (``nesytamp.learning.training.priors``); both
    ``None`` otherwise (``p_true`` is then the classifier's output).
    """

    name: str
    value: bool
    p_true: float
    modality: Modality
    input_ref: str | None = None
    model_version: str | None = None
    p_model: float | None = None
    prior: float | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.p_true, numbers.Real):  # numpy scalars are registered Reals
            raise ValueError(
                f"predicate {self.name!r}: p_true must be a number in [0, 1], got {self.p_true!r}"
            )
        object.__setattr__(self, "p_true", float(self.p_true))
        if not (0.0 <= self.p_true <= 1.0) or math.isnan(self.p_true):
            raise ValueError(
                f"predicate {self.name!r}: p_true must be in [0, 1], got {self.p_true}"
            )
        for extra in ("p_model", "prior"):
            v = getattr(self, extra)
            if v is None:
                continue
            if not isinstance(v, numbers.Real) or not (0.0 <= float(v) <= 1.0):
                raise ValueError(
                    f"predicate {self.name!r}: {extra} must be None or in [0, 1], got {v!r}"
                )
            object.__setattr__(self, extra, float(v))
        if (self.p_model is None) != (self.prior is None):
            raise ValueError(
                f"predicate {self.name!r}: p_model and prior are set together (a fused value) "
                f"or not at all, got p_model={self.p_model!r}, prior={self.prior!r}"
            )
        if self.value != (self.p_true >= 0.5):
            raise ValueError(
                f"predicate {self.name!r}: value={self.value} disagrees with p_true={self.p_true}"
            )

    @property
    def confidence(self) -> float:
        """c = max(p0, p1), the paper's confidence score."""
        return max(self.p_true, 1.0 - self.p_true)

    @classmethod
    def symbolic(cls, name: str, value: bool) -> PredicateValue:
        """A non-neural predicate: certain, from task data, kinematics or memory."""
        return cls(name, value, 1.0 if value else 0.0, Modality.SYMBOLIC)


@dataclass(frozen=True)
class SymbolicState(Mapping[str, bool]):
    """A complete truth assignment over the domain's predicates (closed world).

    Iterating and indexing give plain booleans; ``values`` keeps the ``PredicateValue`` behind
    each atom where one was perceived (confidences, sensor references).
    """

    truth: Mapping[str, bool]
    values: Mapping[str, PredicateValue] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "truth", dict(sorted(self.truth.items())))
        object.__setattr__(self, "values", dict(self.values))
        for name, pv in self.values.items():
            if pv.value != self.truth.get(name):
                raise ValueError(f"state: {name} is {self.truth.get(name)} but value says {pv}")

    def __getitem__(self, name: str) -> bool:
        return self.truth[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self.truth)

    def __len__(self) -> int:
        return len(self.truth)

    def __hash__(self) -> int:
        return hash(self.key())

    def key(self) -> frozenset[str]:
        """The set of true atoms: what identifies the state for planning and caching."""
        return frozenset(n for n, v in self.truth.items() if v)

    def with_values(self, updates: Mapping[str, bool | PredicateValue]) -> SymbolicState:
        """A copy with some atoms replaced (by a bool or by a perceived value)."""
        truth = dict(self.truth)
        values = dict(self.values)
        for name, upd in updates.items():
            if name not in truth:
                raise UnknownNameError("predicate", name, sorted(truth))
            if isinstance(upd, PredicateValue):
                truth[name] = upd.value
                values[name] = upd
            else:
                truth[name] = bool(upd)
                values.pop(name, None)
        return SymbolicState(truth, values)

    def describe(self) -> str:
        """Human-readable conjunction, e.g. ``pattern ∧ ¬near_screw``."""
        return " ∧ ".join(n if v else f"¬{n}" for n, v in self.truth.items())


@dataclass(frozen=True)
class PoseEstimate:
    """Estimated screw pose p = [x, y, z, θ].

    Frame: the pack (world) frame; x, y, z in metres of the screw head's top centre, θ in
    radians the hex angle about the screw axis (modulo 60° is what matters for engagement).
    """

    pose: tuple[float, float, float, float]
    modality: Modality
    model_version: str | None = None
    input_ref: str | None = None

    def __post_init__(self) -> None:
        try:
            if isinstance(self.pose, str | bytes):
                raise TypeError("a string is not a pose")
            pose = tuple(float(v) for v in self.pose)
        except (TypeError, ValueError):
            raise ValueError(
                f"pose estimate must be 4 finite numbers [x, y, z, θ], got {self.pose!r}"
            ) from None
        if len(pose) != 4 or not all(math.isfinite(v) for v in pose):
            raise ValueError(
                f"pose estimate must be 4 finite numbers [x, y, z, θ], got {self.pose}"
            )
        object.__setattr__(self, "pose", pose)

    @property
    def xyz(self) -> np.ndarray:
        return np.asarray(self.pose[:3])

    @property
    def theta(self) -> float:
        return self.pose[3]
