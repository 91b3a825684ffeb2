"""Learning modes: which rule set, gate, replay and fallback strategy a run uses, by name.

The experiment harness reads this table so that every mode is run the same way, in the same
run, on the same seeds and scenarios:

=============  ==============  =====  ======  ======  ========================================
mode           rules           gate   replay  anchor  primitives
=============  ==============  =====  ======  ======  ========================================
paper          paper           off    off     off     the paper's
geometric      geometric       off    off     off     the paper's (ablation: one mechanism)
probabilistic  probabilistic   off    off     off     the paper's (ablation: one mechanism)
improved       improved        on     on      300     exploratory Mate_force after 2 failed
                                                      alignments of a task, then its consensus
                                                      trusted; Insert reaches at least the
                                                      pack's CAD head height; Mate_vision looks
                                                      again from the aligned view; a Mate_force
                                                      probe that failed restarts from the
                                                      layout's pose; vision preconditions
                                                      fused with learnt transition priors
improved_      paper           off    off     off     improved's (decomposition)
primitives
improved_      paper           off    off     off     improved's + transition priors
primitives_                                           (decomposition)
priors
improved_      improved        on     on      300     the paper's + transition priors
learning                                              (decomposition)
=============  ==============  =====  ======  ======  ========================================

What the harness passes in (``rule_options``): the run's ``SensorStore`` (the geometric rules
read the TCP at capture and the engaged Insert's record from it) and the socket's capture
tolerance from the tool's CAD data (``capture_tolerance(layout)``: the pack layout's screw spec
gives the socket; never an oracle value). ``make_replay`` needs the pretraining run's directory
(``runs/pretrain``: its ``data/labels.jsonl`` and ``data/sensors.sqlite``) and copies the
replayed pretraining inputs into the run's store; its result goes to
``perception_updater(..., gate=mode.gate, replay=..., anchor=...)``; ``make_mode_anchor``
draws the nominal anchor (``learning.training.anchor``) apart from the replay slice.
``primitive_config`` switches the exploratory fallback on in the primitives' configuration.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from nesytamp.cad import socket_for
from nesytamp.errors import UnknownNameError
from nesytamp.execution.primitives import PrimitiveConfig
from nesytamp.learning.backward import rule_set_entry
from nesytamp.learning.buffer import SampleBuffer
from nesytamp.learning.training.anchor import NominalAnchor, make_anchor
from nesytamp.learning.training.replay import ReplayReservoir, copy_inputs, pretrain_slice


@dataclass(frozen=True)
class LearningMode:
    """One row of the mode table. ``rules``: a registered rule set; ``gate``: promote a
    candidate only if it is not worse on held-out buffer samples; ``replay``: mix earlier
    samples (a reservoir of ``replay_capacity`` consumed samples + ``replay_pretrain``
    pretraining samples per model) into each update; ``explore_after_failed_alignments``: k >= 1
    switches Mate_force to the exploratory program after k failed alignments (0 = off);
    ``anchor_per_model`` > 0: reject a candidate classifier that loses more than
    ``anchor_tolerance_points`` of the pretrained version's accuracy on that many nominal
    pretraining samples per model (``learning.training.anchor``; 0 = no anchor);
    ``trust_exploration``: after an exploratory Mate_force, Insert's vision preconditions take
    the belief and force verifies the Insert (``execution.exploration.ExplorationTrust``);
    ``insert_floor_from_coarse``: Insert descends at least to the pack's CAD head height
    (``execution.primitives.Insert``); ``vision_refinements``: Mate_vision looks again from the
    aligned view that many times (``execution.primitives.MateVision``); ``reprobe_from_coarse``: a
    Mate_force whose centre already failed a probe starts from the layout's pose
    (``execution.primitives.MateForce``); ``transition_priors``: the vision preconditions are
    decided on their classifier output fused with the prior learnt from the robot's verified
    traces of how often they held after the same motion (``learning.training.priors``)."""

    name: str
    rules: str
    gate: bool
    replay: bool
    explore_after_failed_alignments: int
    doc: str
    replay_capacity: int = 75
    replay_pretrain: int = 75
    anchor_per_model: int = 0
    anchor_tolerance_points: float = 1.0
    trust_exploration: bool = False
    insert_floor_from_coarse: bool = False
    vision_refinements: int = 0
    reprobe_from_coarse: bool = False
    transition_priors: bool = False


# What the improved mode changes in the primitives (with its exploratory Mate_force after 2
# failed alignments, given as ``explore_after_failed_alignments``).
_IMPROVED_PRIMITIVES = dict(
    trust_exploration=True,
    insert_floor_from_coarse=True,
    vision_refinements=1,
    reprobe_from_coarse=True,
)

MODES: dict[str, LearningMode] = {
    m.name: m
    for m in (
        LearningMode("paper", "paper", False, False, 0, "the paper's rules, exactly"),
        LearningMode(
            "geometric", "geometric", False, False, 0, "geometric relabelling only (ablation)"
        ),
        LearningMode(
            "probabilistic", "probabilistic", False, False, 0, "probabilistic blame only (ablation)"
        ),
        LearningMode(
            "improved",
            "improved",
            True,
            True,
            2,
            "geometry + probabilistic blame + explained pose correction + abstention, "
            "validation gate, replay, nominal anchor, exploratory fallback, transition priors",
            anchor_per_model=300,
            trust_exploration=True,
            insert_floor_from_coarse=True,
            vision_refinements=1,
            reprobe_from_coarse=True,
            transition_priors=True,
        ),
        # The decomposition of the improved mode's gain (docs/experiments.md): its primitives
        # with the paper's learning, the same with the transition priors, and the paper's
        # primitives with its learning.
        LearningMode(
            "improved_primitives",
            "paper",
            False,
            False,
            2,
            "the improved mode's primitives (exploratory Mate_force, Insert floor, second look, "
            "re-probe), the paper's rules (decomposition)",
            **_IMPROVED_PRIMITIVES,
        ),
        LearningMode(
            "improved_primitives_priors",
            "paper",
            False,
            False,
            2,
            "the improved mode's primitives and transition priors, the paper's rules "
            "(decomposition)",
            **_IMPROVED_PRIMITIVES,
            transition_priors=True,
        ),
        LearningMode(
            "improved_learning",
            "improved",
            True,
            True,
            0,
            "the improved mode's learning (rules, gate, replay, anchor, transition priors) with "
            "the paper's primitives (decomposition)",
            anchor_per_model=300,
            transition_priors=True,
        ),
    )
}


def learning_mode(name: str) -> LearningMode:
    """The mode called ``name``; KeyError listing the modes."""
    try:
        return MODES[name]
    except KeyError:
        raise UnknownNameError("learning mode", name, sorted(MODES)) from None


def capture_tolerance(layout: Any) -> float:
    """The socket's capture tolerance (m) for the pack's screws, from the tool's CAD data
    (``cad.socket_for`` of the layout's screw spec): what the robot knows about its
    own socket, not a measurement of the pack."""
    return float(socket_for(layout.screw).capture_tolerance)


def rule_options(
    mode: LearningMode,
    *,
    store: Any,
    capture_tolerance_m: float,
    blame_state: str | Path | None = None,
) -> dict[str, Any]:
    """Options for ``BackwardFlow(domain, mode.rules, **options)``: of what the harness offers
    (the run's sensor store, the socket's capture tolerance, the blame model's state file when
    it exists), the options the mode's rule set takes."""
    offered: dict[str, Any] = {"store": store, "capture_tolerance_m": capture_tolerance_m}
    if blame_state is not None:
        offered["state"] = str(blame_state)
    accepted = rule_set_entry(mode.rules).options
    return {k: v for k, v in offered.items() if k in accepted}


def make_replay(
    mode: LearningMode,
    buffer: SampleBuffer,
    store: Any,
    pretrain_dir: str | Path,
    seed: int,
    holdout_every: int = 5,
) -> ReplayReservoir | None:
    """The updater's replay source for ``mode`` (None when replay is off). The pretraining
    slice of every buffer model is drawn (seeded) from ``pretrain_dir`` and its inputs copied
    into ``store``; with the gate on, the updater's hold-outs (``holdout_every``, the
    updater's own setting) are kept out of the reservoir."""
    if not mode.replay:
        return None
    from nesytamp.perception.store import SensorStore

    sl = pretrain_slice(pretrain_dir, buffer.models, mode.replay_pretrain, seed)
    with SensorStore(Path(pretrain_dir) / "data" / "sensors.sqlite") as source:
        copy_inputs([s for samples in sl.values() for s in samples], source, store)
    return ReplayReservoir(
        buffer, mode.replay_capacity, sl, seed, holdout_every if mode.gate else None
    )


def make_mode_anchor(
    mode: LearningMode,
    registry: Any,
    buffer: SampleBuffer,
    store: Any,
    pretrain_dir: str | Path,
    seed: int,
    replay: ReplayReservoir | None = None,
) -> NominalAnchor | None:
    """The updater's nominal anchor for ``mode`` (None when the mode has none), drawn apart
    from ``replay``'s pretraining slice and checked against the versions served now."""
    if mode.anchor_per_model <= 0:
        return None
    exclude = [s.input_ref for v in (replay.pretrain if replay else {}).values() for s in v]
    return make_anchor(
        registry,
        store,
        pretrain_dir,
        buffer.models,
        mode.anchor_per_model,
        seed,
        exclude,
        mode.anchor_tolerance_points,
    )


def primitive_config(mode: LearningMode, base: PrimitiveConfig | None = None) -> PrimitiveConfig:
    """``base`` (default ``PrimitiveConfig()``) with the mode's exploratory fallback, Insert
    height floor, Mate_vision refinements and Mate_force re-probing."""
    base = base or PrimitiveConfig()
    return replace(
        base,
        explore_after_failed_alignments=mode.explore_after_failed_alignments,
        insert_floor_from_coarse=mode.insert_floor_from_coarse,
        vision_refinements=mode.vision_refinements,
        reprobe_from_coarse=mode.reprobe_from_coarse,
    )


__all__ = [
    "MODES",
    "LearningMode",
    "capture_tolerance",
    "learning_mode",
    "make_mode_anchor",
    "make_replay",
    "primitive_config",
    "rule_options",
]
