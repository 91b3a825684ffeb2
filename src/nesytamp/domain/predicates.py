"""The neural predicates: one definition each, and everything else loops over them.

A ``NeuralPredicate`` holds what the predicate means and how it is sensed:

- its ``name`` (as in the PDDL), the ``modality`` that computes it, and ``doc``: when it is true;
- how its truth is judged from geometry: a ``TipRegion`` (vision predicates: where the socket
  tip must be relative to the screw's head) or a ``state`` read off a ``ScrewRelation``
  (force predicates: the contact state the poses imply). The same judgement labels the
  pretraining data (``nesytamp.pretraining.datagen``), grades the loop
  (``nesytamp.experiments.grading``) and, for a region, relabels samples in the geometric rules
  (``nesytamp.learning.rules.geometric``, which add their own uncertainty around its boundary);
- as plain names, the pretraining data sources whose records train its classifier (generators
  of ``nesytamp.pretraining.datagen``) and the kind of classifier (``model``, a factory of
  ``nesytamp.perception.specs``). The pretraining bridge resolves them, so this module imports
  neither the twin nor torch.

The PDDL file lists the predicates; ``disassembly.json`` describes the non-neural ones; a PDDL
predicate with a definition here is neural. ``register`` adds one (a test adds a toy predicate
that way); ``neural_predicates()`` gives the current ones in registration order.

Frames and units: metres. A tip offset is the socket tip's lateral distance from the screw
axis; a tip height is its height above the top of the head (negative once the head is inside
the socket).
"""

from __future__ import annotations

from collections.abc import Callable, Iterator, Mapping
from contextlib import contextmanager
from dataclasses import dataclass
from types import MappingProxyType

from nesytamp.errors import NesytampError, UnknownNameError
from nesytamp.values import Modality

# The classifier kinds a definition can name (``NeuralPredicate.model``), each built by the
# factory of that name in ``nesytamp.perception.specs``:
# ``vision_region``: the wrist RGB-D crop -> regressed tip geometry -> the predicate's region;
# ``insert_trace`` / ``unscrew_trace``: the force record of Insert / Disassemble -> class.
CLASSIFIER_KINDS = ("vision_region", "insert_trace", "unscrew_trace")


class PredicateDefinitionError(NesytampError, ValueError):
    """A neural predicate definition that cannot be used (named in the message)."""


class UnknownPredicateError(UnknownNameError):
    """A neural predicate name with no definition; the message lists the defined ones."""


@dataclass(frozen=True)
class ScrewRelation:
    """The socket relative to one screw at one moment: what a predicate's truth is judged from.

    ``tip_offset_m``, ``tip_height_m``: the socket tip relative to the screw (module doc);
    ``capture_tolerance_m``: the lateral offset within which lowering the socket engages the
    head (``nesytamp.cad.SocketSpec.capture_tolerance``); ``engaged``: the head sits in the
    socket's bore deep and square enough for the flats to transmit torque; ``removed``: the
    screw has backed out its whole thread length. On the twin, the oracle computes them from
    the true poses; a geometric rule computes the first two from estimated ones.
    """

    tip_offset_m: float
    tip_height_m: float
    capture_tolerance_m: float
    engaged: bool = False
    removed: bool = False


@dataclass(frozen=True)
class TipRegion:
    """Where the socket tip must be relative to the screw's head for a vision predicate to hold.

    ``radius_m``: the tip offset at most this (inclusive); ``None`` means the socket's capture
    tolerance (``ScrewRelation.capture_tolerance_m``). ``height_m``: ``(low, high)``, the tip
    height within it (both inclusive); ``None`` means any height.
    """

    radius_m: float | None
    height_m: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if self.radius_m is not None and not self.radius_m > 0:
            raise PredicateDefinitionError(f"TipRegion: radius_m must be > 0, got {self.radius_m}")
        if self.height_m is not None and not self.height_m[0] < self.height_m[1]:
            raise PredicateDefinitionError(f"TipRegion: height_m needs low < high: {self.height_m}")

    def radius(self, capture_tolerance_m: float) -> float:
        """The lateral bound (m) for a socket of ``capture_tolerance_m``."""
        return capture_tolerance_m if self.radius_m is None else self.radius_m

    def contains(self, offset_m: float, height_m: float, capture_tolerance_m: float) -> bool:
        """Whether a tip ``offset_m`` off the axis and ``height_m`` above the head is inside."""
        if not offset_m <= self.radius(capture_tolerance_m):
            return False
        return self.height_m is None or self.height_m[0] <= height_m <= self.height_m[1]

    def decide(
        self,
        offset_m: float,
        height_m: float,
        capture_tolerance_m: float,
        lateral_uncertainty_m: float,
        height_uncertainty_m: float,
    ) -> bool | None:
        """True when the tip is inside with a margin of the uncertainties, False when outside
        with that margin, None near the boundary (undecided)."""
        r = self.radius(capture_tolerance_m)
        if offset_m > r + lateral_uncertainty_m:
            return False
        if self.height_m is not None:
            lo, hi = self.height_m
            if height_m < lo - height_uncertainty_m or height_m > hi + height_uncertainty_m:
                return False
        if offset_m <= r - lateral_uncertainty_m and (
            self.height_m is None
            or self.height_m[0] + height_uncertainty_m
            <= height_m
            <= self.height_m[1] - height_uncertainty_m
        ):
            return True
        return None

    def thresholds_mm(self, capture_tolerance_mm: float) -> tuple[float, ...]:
        """The region as a geometry rule's thresholds (mm): ``(radius,)``, or ``(radius, low,
        high)`` with a height band; ``capture_tolerance_mm`` stands for a ``None`` radius."""
        r = capture_tolerance_mm if self.radius_m is None else self.radius_m * 1e3
        if self.height_m is None:
            return (r,)
        return (r, self.height_m[0] * 1e3, self.height_m[1] * 1e3)


@dataclass(frozen=True)
class NeuralPredicate:
    """One neural predicate (module doc). Exactly one of ``region`` (vision) and ``state``
    (force) says how its truth is judged."""

    name: str
    modality: Modality
    doc: str
    model: str
    data_sources: tuple[str, ...]
    region: TipRegion | None = None
    state: Callable[[ScrewRelation], bool] | None = None

    def __post_init__(self) -> None:
        where = f"neural predicate {self.name!r}"
        if not self.name.isidentifier():
            raise PredicateDefinitionError(f"{where}: the name must be an identifier")
        if self.modality not in (Modality.VISION, Modality.FORCE):
            raise PredicateDefinitionError(f"{where}: modality must be vision or force")
        if not self.doc.strip():
            raise PredicateDefinitionError(f"{where}: doc must say when it is true")
        if self.model not in CLASSIFIER_KINDS:
            raise PredicateDefinitionError(
                f"{where}: model {self.model!r} is not one of {list(CLASSIFIER_KINDS)}"
            )
        if not self.data_sources:
            raise PredicateDefinitionError(f"{where}: needs at least one data source")
        if (self.region is None) == (self.state is None):
            raise PredicateDefinitionError(f"{where}: give exactly one of region and state")
        if (self.region is not None) != (self.modality is Modality.VISION):
            raise PredicateDefinitionError(
                f"{where}: a vision predicate is judged by a region, a force one by a state"
            )

    def holds(self, rel: ScrewRelation) -> bool:
        """The predicate's truth for the socket and screw in ``rel``."""
        if self.region is not None:
            return self.region.contains(rel.tip_offset_m, rel.tip_height_m, rel.capture_tolerance_m)
        assert self.state is not None
        return bool(self.state(rel))


def _engaged(rel: ScrewRelation) -> bool:
    return rel.engaged


def _removed(rel: ScrewRelation) -> bool:
    return rel.removed


_DEFAULTS = (
    NeuralPredicate(
        name="above_screw",
        modality=Modality.VISION,
        doc="True when the tool hovers at approach height over the screw head, not in contact: "
        "the tip within 5 mm of the axis (inside the head's outline), 8-60 mm above the head.",
        model="vision_region",
        data_sources=("vision", "vision_mount"),
        region=TipRegion(radius_m=0.005, height_m=(0.008, 0.060)),
    ),
    NeuralPredicate(
        name="target_aim",
        modality=Modality.VISION,
        doc="True when the socket axis is within the screw's capture tolerance, so lowering "
        "would engage (1.0 mm for the M6 socket).",
        model="vision_region",
        data_sources=("vision", "vision_mount"),
        region=TipRegion(radius_m=None),
    ),
    NeuralPredicate(
        name="socketed",
        modality=Modality.FORCE,
        doc="True when the socket is engaged on the screw head (lateral pushes meet the hex), "
        "so torque transmits.",
        model="insert_trace",
        data_sources=("insert", "unscrew"),
        state=_engaged,
    ),
    NeuralPredicate(
        name="disassembled",
        modality=Modality.FORCE,
        doc="True when the screw is free of its thread (torque dropped and axial travel "
        "reached the thread length).",
        model="unscrew_trace",
        data_sources=("unscrew",),
        state=_removed,
    ),
)

_REGISTRY: dict[str, NeuralPredicate] = {p.name: p for p in _DEFAULTS}
_version = 0  # bumped by every change of the registry (derived tables rebuild on it)


def registry_version() -> int:
    """A number that changes whenever a predicate is registered or removed."""
    return _version


def neural_predicates() -> Mapping[str, NeuralPredicate]:
    """The defined neural predicates, name -> definition, in registration order (a view)."""
    return MappingProxyType(_REGISTRY)


def get_predicate(name: str) -> NeuralPredicate:
    """The definition of ``name``; UnknownPredicateError listing the defined ones."""
    try:
        return _REGISTRY[name]
    except KeyError:
        raise UnknownPredicateError("neural predicate", name, list(_REGISTRY)) from None


def region_predicates() -> tuple[str, ...]:
    """The neural predicates judged by a region (the vision ones), in registration order."""
    return tuple(n for n, p in _REGISTRY.items() if p.region is not None)


def register(pred: NeuralPredicate) -> None:
    """Add a neural predicate (PredicateDefinitionError if its name is taken)."""
    if pred.name in _REGISTRY:
        raise PredicateDefinitionError(f"neural predicate {pred.name!r} is already defined")
    global _version
    _REGISTRY[pred.name] = pred
    _version += 1


def unregister(name: str) -> None:
    """Remove a registered neural predicate."""
    get_predicate(name)
    global _version
    del _REGISTRY[name]
    _version += 1


@contextmanager
def registered(pred: NeuralPredicate) -> Iterator[NeuralPredicate]:
    """``pred`` registered for the duration of the block."""
    register(pred)
    try:
        yield pred
    finally:
        unregister(pred.name)
