"""Ablations by name: each is a set of ``RunConfig`` overrides applied to the same base run
(same seed, same scenario), so every row differs from ``paper`` in exactly what its name says.

==============  ===============================================  ===========================
name            overrides                                        what it removes / changes
==============  ===============================================  ===========================
paper           mode=paper, learning, sensing=both               nothing: the paper's full
                                                                 system (alias: ``full``)
no_learning     mode=paper, learning=False                       continual learning (models
                                                                 frozen at the pretrained)
vision_only     mode=paper, sensing=vision_only                  force: no cross-validation,
                                                                 no Mate_force fallback
force_only      mode=paper, sensing=force_only                   vision: every alignment by
                                                                 the force probe, no camera
geometric       mode=geometric                                   paper rules → geometric
                                                                 relabelling
probabilistic   mode=probabilistic                               paper rules → probabilistic
                                                                 blame
improved        mode=improved                                    the project's rule set, gate,
                                                                 replay, exploratory fallback
improved_       mode=improved_primitives, learning=False         the improved primitives
primitives_                                                      alone (decomposition)
frozen
improved_       mode=improved_primitives_priors, learning=False  + transition priors
primitives_
priors_frozen
improved_       mode=improved_primitives                         + the paper's learning
primitives
improved_       mode=improved_learning                           the paper's primitives, the
learning                                                         improved learning
==============  ===============================================  ===========================

``paper``, ``geometric``, ``probabilistic`` and ``improved`` are the backward-flow modes of
``nesytamp.experiments.modes.MODES``; the sensing variants are ``nesytamp.experiments.sensing``.
An ablation's overrides win over the base run's options (it is the point of the run); every
other option (iterations, threshold, max_tasks, ...) is the base run's.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from types import MappingProxyType
from typing import Any

from nesytamp.errors import UnknownNameError


@dataclass(frozen=True)
class Ablation:
    """One named variant of a run: ``overrides`` are ``RunConfig`` field values."""

    name: str
    overrides: Mapping[str, Any]
    doc: str

    def apply(self, base: Any) -> Any:
        """``base`` (a ``RunConfig``) with this ablation's overrides."""
        return dataclasses.replace(base, **self.overrides)


def _ablation(name: str, doc: str, **overrides: Any) -> Ablation:
    return Ablation(name, MappingProxyType(overrides), doc)


_PAPER = {"mode": "paper", "learning": True, "sensing": "both"}

ABLATIONS: dict[str, Ablation] = {
    a.name: a
    for a in (
        _ablation(
            "paper", "the paper's full system (vision + force, continual learning)", **_PAPER
        ),
        _ablation(
            "no_learning", "no continual learning: models frozen", **{**_PAPER, "learning": False}
        ),
        _ablation(
            "vision_only",
            "vision only: no force cross-validation, no Mate_force fallback",
            **{**_PAPER, "sensing": "vision_only"},
        ),
        _ablation(
            "force_only",
            "force only: every alignment by the force probe, no camera",
            **{**_PAPER, "sensing": "force_only"},
        ),
        _ablation(
            "geometric",
            "backward flow: geometric relabelling",
            **{**_PAPER, "mode": "geometric"},
        ),
        _ablation(
            "probabilistic",
            "backward flow: probabilistic blame",
            **{**_PAPER, "mode": "probabilistic"},
        ),
        _ablation(
            "improved",
            "backward flow: the improved mode (rules, gate, replay, exploration)",
            **{**_PAPER, "mode": "improved"},
        ),
        # The decomposition of the improved mode's gain (docs/experiments.md).
        _ablation(
            "improved_primitives_frozen",
            "the improved primitives, learning and transition priors off",
            **{**_PAPER, "mode": "improved_primitives", "learning": False},
        ),
        _ablation(
            "improved_primitives_priors_frozen",
            "the improved primitives with transition priors, no model update",
            **{**_PAPER, "mode": "improved_primitives_priors", "learning": False},
        ),
        _ablation(
            "improved_primitives",
            "the improved primitives with the paper's learning",
            **{**_PAPER, "mode": "improved_primitives"},
        ),
        _ablation(
            "improved_primitives_priors",
            "the improved primitives and transition priors with the paper's learning",
            **{**_PAPER, "mode": "improved_primitives_priors"},
        ),
        _ablation(
            "improved_learning",
            "the paper's primitives with the improved learning (and transition priors)",
            **{**_PAPER, "mode": "improved_learning"},
        ),
    )
}
ALIASES: dict[str, str] = {"full": "paper"}


def ablation(name: str) -> Ablation:
    """The ablation called ``name`` (or an alias); KeyError listing the names."""
    try:
        return ABLATIONS[ALIASES.get(name, name)]
    except KeyError:
        raise UnknownNameError(
            "ablation", name, ABLATIONS, f"aliases: {ALIASES}; 'all' = every one"
        ) from None


def parse_ablations(spec: str) -> list[Ablation]:
    """``"all"`` or a comma-separated list of names → the ablations, in the order given,
    without repeats (an alias and its target count once); KeyError for an unknown name."""
    names = [s.strip() for s in spec.split(",") if s.strip()]
    if not names:
        raise KeyError(f"no ablation named in {spec!r}; known: {list(ABLATIONS)} or 'all'")
    out: list[Ablation] = []
    for n in names:
        chosen = list(ABLATIONS.values()) if n == "all" else [ablation(n)]
        out += [a for a in chosen if a not in out]
    return out


__all__ = ["ABLATIONS", "ALIASES", "Ablation", "ablation", "parse_ablations"]
