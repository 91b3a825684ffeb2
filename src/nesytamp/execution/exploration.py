"""Exploratory Mate_force: the slower fallback for a task whose Inserts keep failing.

Why: when every modality is disturbed at once (F/T noise with a displaced camera, say), one
force probe can give an outlier estimate, and the paper's loop then alternates vision and force
until n_th replans. ``Mate_force`` switches to this program once k alignments of the task
have failed (``PrimitiveConfig.explore_after_failed_alignments``; 0 = never, the paper's
behaviour):

- ``probes`` standard force probes (``run_force_probe`` with its default ``ProbeConfig``: the
  touch program the force model was pretrained on, so every record stays in its distribution),
  the first centred on the current estimate, the others on a circle of ``radius_m`` around it
  at evenly spaced angles with a random phase (the task's rng): more touches over a wider area;
- with ``z_from_coarse`` (default) the probes are made at the pack layout's head height (the
  task's coarse pose z, off the true head by at most ~4.5 mm: the coarse pose errs in height
  and tilt too, well inside the probe's top-touch search of +15 / -12 mm) instead of the
  estimate's: an estimate off in height (a displaced camera puts vision's z 15-20 mm high on
  the twin) would otherwise put every touch in the air;
- each probe is estimated by f_F; the estimate kept is the **medoid**, the one whose summed
  planar distance to the others is smallest (ties: the earlier probe), so one outlier probe
  cannot move the tool. It is the model's own output for one stored input, so the backward flow
  can relabel that input like any other force estimate.

It costs ``probes`` times the touches and motions of one Mate_force.

**Trusting the consensus** (``ExplorationTrust``, improved mode): while the tool stands where
an exploratory Mate_force aligned it, the vision classifiers are not asked about Insert's
preconditions (``target_aim``, ``above_screw``); the flow takes its belief (the Mate's effects:
above and aimed), so Insert runs and force verifies it. Two alignments of the task have failed
by then, and the medoid of the probes is the robot's best estimate; a vision classifier that
contradicts it is the likelier one to be wrong (a camera displaced beyond the mounting range the
classifiers learnt rejects even correct alignments, and the task loops to n_th). Insert is
guarded and force-capped, and ``socketed`` is verified by force after it, so a wrong consensus
costs one Insert and a replan, as a vision rejection would. Failed alignments are
counted per task in ``ctx.logs.mates`` (by both Mates): when a Mate runs again, the
previous alignment failed (its Insert missed, or Insert's preconditions did not hold there;
the domain plans a Mate only then), so the Mates run before are the failed alignments.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from nesytamp.domain.model import Domain
from nesytamp.execution.backend import MotionResult
from nesytamp.execution.context import Perception, PerceptionWrapper, TaskContext
from nesytamp.execution.probes import ProbeMotionError, run_force_probe
from nesytamp.execution.records import ForceProbe
from nesytamp.values import Modality, PoseEstimate, PredicateValue

MAX_RADIUS_M = 0.005  # the force model was pretrained on probes centred up to 5 mm off the head


@dataclass(frozen=True)
class ExploreConfig:
    """``probes``: standard probes per exploratory Mate (>= 2; 3 outvotes one outlier);
    ``radius_m``: distance of the extra probe centres from the current estimate (m, at most
    5 mm: the pretraining range of probe centre errors); ``z_from_coarse``: probe at the
    layout's head height rather than the estimate's (module docstring)."""

    probes: int = 3
    radius_m: float = 0.0015
    z_from_coarse: bool = True

    def __post_init__(self) -> None:
        if isinstance(self.probes, bool) or not isinstance(self.probes, int) or self.probes < 2:
            raise ValueError(f"ExploreConfig.probes must be an int >= 2, got {self.probes!r}")
        r = self.radius_m
        if not (isinstance(r, int | float) and math.isfinite(r) and 0.0 <= r <= MAX_RADIUS_M):
            raise ValueError(f"ExploreConfig.radius_m must be in [0, {MAX_RADIUS_M}], got {r!r}")
        if not isinstance(self.z_from_coarse, bool):
            raise ValueError(
                f"ExploreConfig.z_from_coarse must be a bool, got {self.z_from_coarse!r}"
            )


def failed_alignments(ctx: TaskContext) -> int:
    """Alignments of the current task that failed: the Mates it has run so far (call before
    ``count_alignment`` for the Mate about to run)."""
    return ctx.logs.mates


def count_alignment(ctx: TaskContext) -> None:
    """Record that a Mate (an alignment) starts in the current task."""
    ctx.logs.mates += 1


@dataclass(frozen=True)
class Exploration:
    """What an exploratory Mate found: ``estimate`` (the medoid, = ``estimates[chosen]``), every
    probe's estimate in probe order, ``probe`` the medoid's record, and ``spread_m`` the
    largest planar distance between two estimates (how much the probes disagreed)."""

    estimate: PoseEstimate
    estimates: tuple[PoseEstimate, ...]
    chosen: int
    probe: ForceProbe
    spread_m: float


def probe_centres(
    center: Sequence[float], cfg: ExploreConfig, rng: np.random.Generator
) -> list[tuple[float, float, float, float]]:
    """The current estimate, then ``probes - 1`` points on the circle of ``radius_m`` around
    it (same z and θ), evenly spaced from a random phase."""
    x, y, z, th = (float(v) for v in center)
    phase = float(rng.uniform(0.0, 2.0 * math.pi))
    out = [(x, y, z, th)]
    n = cfg.probes - 1
    for k in range(n):
        a = phase + 2.0 * math.pi * k / n
        out.append((x + cfg.radius_m * math.cos(a), y + cfg.radius_m * math.sin(a), z, th))
    return out


def medoid(estimates: Sequence[PoseEstimate]) -> int:
    """Index of the estimate with the smallest summed planar distance to the others."""
    xy = np.array([e.pose[:2] for e in estimates])
    cost = np.linalg.norm(xy[:, None, :] - xy[None, :, :], axis=2).sum(axis=1)
    return int(np.argmin(cost))  # argmin keeps the first of equal costs


def explore_force(
    ctx: TaskContext,
    center: Sequence[float],
    cfg: ExploreConfig,
    go_hover: Callable[[tuple[float, float, float, float]], MotionResult],
) -> Exploration:
    """Run the exploratory probes around ``center`` (world [x, y, z, θ]) and pick the medoid.

    ``go_hover(pose)`` brings the tool to hover over ``pose`` (the calling primitive's own
    motion, e.g. lift then move); a hover that does not end as planned, or a probe motion that
    does not, raises ``ProbeMotionError`` for the primitive to turn into its outcome.
    """
    estimates: list[PoseEstimate] = []
    probes: list[ForceProbe] = []
    if cfg.z_from_coarse:
        center = (center[0], center[1], ctx.task.coarse_pose[2], center[3])
    for k, c in enumerate(probe_centres(center, cfg, ctx.rng)):
        res = go_hover(c)
        if not res.ok:
            raise ProbeMotionError(f"exploratory probe {k} hover", res)
        probe = run_force_probe(ctx.backend, c, ctx.rng)
        probes.append(probe)
        estimates.append(ctx.perception.estimate_pose_force(probe, ctx))
    i = medoid(estimates)
    xy = np.array([e.pose[:2] for e in estimates])
    spread = float(np.linalg.norm(xy[:, None, :] - xy[None, :, :], axis=2).max())
    return Exploration(estimates[i], tuple(estimates), i, probes[i], spread)


def aligned_by_exploration(ctx: TaskContext) -> bool:
    """Whether the tool stands where an exploratory Mate_force aligned it (no Mate since: every
    Mate replaces ``ctx.pose_estimate``)."""
    est = ctx.logs.explored
    return est is not None and ctx.pose_estimate is est


class ExplorationTrust(PerceptionWrapper):
    """A ``Perception`` that answers ``None`` (the flow uses its belief) for the vision
    predicates while ``aligned_by_exploration(ctx)``, and passes everything else to ``inner``
    (module docstring: trusting the consensus). ``trusted`` counts the answers it withheld."""

    def __init__(self, inner: Perception, domain: Domain) -> None:
        super().__init__(inner)
        self.vision = frozenset(
            p for p in domain.neural() if domain.info[p].modality is Modality.VISION
        )
        self.trusted = 0

    def evaluate(self, predicate: str, ctx: TaskContext) -> PredicateValue | None:
        if predicate in self.vision and aligned_by_exploration(ctx):
            self.trusted += 1
            return None
        return self.inner.evaluate(predicate, ctx)
