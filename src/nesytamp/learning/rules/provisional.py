"""Labels from a *failed* task: the screw axis by force consensus instead of a verified Insert.

Why: when a disturbance breaks a vision classifier outright (on the twin, a displaced wrist
camera makes ``above_screw`` read false at every hover), no Insert is ever attempted, every task
fails with n = n_th, and the paper's rules (successful tasks only) never get a sample to learn
from: the loop is deadlocked. The force modality is still working in such a task: every
``Mate_force`` re-estimates the screw pose from fresh contacts, each probe centred on the
previous estimate. When they agree, the axis is known without any Insert.

**Force consensus** (``provisional_axis``): the largest group of the task's force estimates
that agree pairwise within ``spread_tol_m`` (0.5 mm, in x, y and z; the pretrained force
model's error is about 0.1 mm median) is the consensus if it holds at least ``min_estimates``
(default 2) and more than half of the force estimates (a probe that touched nothing, e.g. one
made at a vision height that was 15 mm off, is outvoted, but two camps of equal size are no
consensus). The axis is the group's mean (x, y, z), with lateral uncertainty ``uncertainty_m``
(1 mm, the socket's capture tolerance: the estimates were never confirmed by an engagement).
Under tool wear the force estimates are in the believed-TCP frame (the touches are made with the
worn socket), like the verified axis of ``rules.geometric``. Inconsistent force (e.g. under
raised F/T noise) gives no axis and no label.

Only the steps after the task's last executed Disassemble count (``since_last_turn``): a
Disassemble whose effect was not confirmed may still have loosened the screw and moved it up
its thread, so a consensus found after it does not describe what was sensed before it.

Rules (only for a task that FAILED, i.e. reached n_th; a successful task has its verified axis):

- ``geometric.provisional_predicate`` — the vision preconditions of the failed steps, judged by
  ``rules.geometric.judge`` against the consensus axis (decided only where the 1 mm uncertainty
  leaves no doubt: e.g. ``above_screw`` at a hover over the axis is true; ``target_aim`` can
  only be shown false, more than 2 mm off);
- ``geometric.provisional_pose`` — every vision pose estimate of the task, labelled with the
  consensus (x, y, z; θ of the last force estimate, i.e. of the probe centre it kept). Force
  estimates are the source of the truth here and are not labelled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from nesytamp.domain import Domain
from nesytamp.learning.backward import RuleDecision, Verdict
from nesytamp.learning.evidence import StoreReader, mate_estimates, since_last_turn
from nesytamp.learning.rules.geometric import (
    GeometryConfig,
    VerifiedAxis,
    judge_trace,
    pose_sample,
    predicate_labels,
)
from nesytamp.learning.samples import Sample
from nesytamp.trace import TaskStatus, Trace
from nesytamp.values import Modality

PROVISIONAL_PREDICATE_RULE = "geometric.provisional_predicate"
PROVISIONAL_POSE_RULE = "geometric.provisional_pose"


@dataclass(frozen=True)
class ProvisionalConfig:
    """Force-consensus thresholds (metres; module docstring)."""

    min_estimates: int = 2
    spread_tol_m: float = 0.0005
    uncertainty_m: float = 0.001

    def __post_init__(self) -> None:
        if isinstance(self.min_estimates, bool) or not (
            isinstance(self.min_estimates, int) and self.min_estimates >= 2
        ):
            raise ValueError(
                f"provisional: min_estimates must be an int >= 2, got {self.min_estimates!r}"
            )
        for name in ("spread_tol_m", "uncertainty_m"):
            v = getattr(self, name)
            if isinstance(v, bool) or not (
                isinstance(v, int | float) and math.isfinite(v) and v > 0
            ):
                raise ValueError(f"provisional: {name} must be a number > 0, got {v!r}")


def provisional_axis(
    trace: Trace, cfg: ProvisionalConfig
) -> tuple[VerifiedAxis | None, dict[str, Any]]:
    """The force-consensus axis (None if the force estimates are too few or disagree) and the
    figures behind the decision."""
    force = [e for _, e in mate_estimates(trace) if e.modality is Modality.FORCE]
    details: dict[str, Any] = {"n_force": len(force)}
    if len(force) < cfg.min_estimates:
        return None, details
    xyz = np.array([e.pose[:3] for e in force])
    group = consensus_group(xyz, cfg.spread_tol_m)
    details["consensus"] = len(group)
    details["force_spread_mm"] = round(_spread(xyz[group]) * 1e3, 4)
    if len(group) < cfg.min_estimates or 2 * len(group) <= len(force):
        return None, details
    x, y, z = (float(v) for v in xyz[group].mean(axis=0))
    axis = VerifiedAxis(x, y, z, None, cfg.uncertainty_m, "force_consensus", "force_consensus")
    return axis, details


def _spread(xyz: np.ndarray) -> float:
    if len(xyz) < 2:
        return 0.0
    return float(np.linalg.norm(xyz[:, None, :] - xyz[None, :, :], axis=2).max())


def consensus_group(xyz: np.ndarray, tol_m: float) -> list[int]:
    """Indices of a largest group of points agreeing pairwise within ``tol_m`` (3-D): the
    point with most neighbours, then its neighbours nearest first while they agree with every
    member (greedy; ties go to the earlier point)."""
    d = np.linalg.norm(xyz[:, None, :] - xyz[None, :, :], axis=2)
    near = d <= tol_m
    seed = int(np.argmax(near.sum(axis=1)))
    group = [seed]
    for j in np.argsort(d[seed], kind="stable"):
        j = int(j)
        if j != seed and all(near[j, k] for k in group):
            group.append(j)
    return sorted(group)


def provisional_labels(
    trace: Trace,
    domain: Domain,
    store: StoreReader | None,
    geometry: GeometryConfig,
    cfg: ProvisionalConfig,
) -> tuple[list[RuleDecision], list[Sample]]:
    """Decisions and samples of the provisional rules for ``trace`` (module docstring)."""
    rules = (PROVISIONAL_PREDICATE_RULE, PROVISIONAL_POSE_RULE)
    if trace.status is not TaskStatus.FAILED:
        reason = f"task ended {trace.status}: provisional labels come from failed tasks only"
        return [RuleDecision(r, Verdict.NOT_APPLICABLE, reason) for r in rules], []
    # Only what was sensed after the last turn of the screw describes the same screw state.
    trace = since_last_turn(trace)
    axis, figures = provisional_axis(trace, cfg)
    if axis is None:
        reason = (
            f"no force consensus: {figures.get('consensus', 0)} of {figures.get('n_force', 0)} "
            f"force estimates agree within {cfg.spread_tol_m * 1e3:.2f} mm (need >= "
            f"{cfg.min_estimates} and a majority)"
        )
        verdict = Verdict.WITHHELD if figures.get("n_force", 0) >= 2 else Verdict.NOT_APPLICABLE
        return [RuleDecision(r, verdict, reason, details=figures) for r in rules], []
    judgements = judge_trace(trace, domain, axis, store, geometry, "failed")
    decisions, samples = predicate_labels(trace, judgements, axis, PROVISIONAL_PREDICATE_RULE)
    if not judgements:
        decisions.append(
            RuleDecision(
                PROVISIONAL_PREDICATE_RULE, Verdict.NOT_APPLICABLE, "no perceived vision value"
            )
        )
    force = [e for _, e in mate_estimates(trace) if e.modality is Modality.FORCE]
    label = (axis.x, axis.y, axis.z, force[-1].pose[3])
    poses = [
        pose_sample(trace, step, est, label, PROVISIONAL_POSE_RULE, axis)
        for step, est in mate_estimates(trace)
        if est.modality is Modality.VISION and est.input_ref is not None
    ]
    if poses:
        reason = (
            f"force consensus ({figures['force_spread_mm']} mm) labels {len(poses)} vision pose(s)"
        )
        first = int(poses[0].meta["step_index"])  # type: ignore[call-overload]
        decisions.append(
            RuleDecision(
                PROVISIONAL_POSE_RULE, Verdict.LABELLED, reason, first, len(poses), figures
            )
        )
    else:
        decisions.append(
            RuleDecision(PROVISIONAL_POSE_RULE, Verdict.NOT_APPLICABLE, "no vision pose estimate")
        )
    return decisions, [*samples, *poses]


__all__ = [
    "PROVISIONAL_POSE_RULE",
    "PROVISIONAL_PREDICATE_RULE",
    "ProvisionalConfig",
    "provisional_axis",
    "provisional_labels",
]
