"""The evidence the rule sets share, read from a trace: which steps produced pose estimates and
which confirmed or turned the screw, each step's relabellable neural preconditions, the records
a step left in the sensor store; and the disagreement between the sensing modalities within one
task, which says when the verified pose of a successful task cannot be trusted as ground truth.

The backward flow's improved rules take the pose a successful Insert was aligned to
(``Trace.final_pose``, confirmed by the force classifier ``socketed``) as ground truth. That
holds while at least one modality works. When vision *and* force are disturbed at once (e.g.
lighting plus F/T noise), a "success" may rest on a lucky estimate or on a false ``socketed``,
and labels drawn from it would teach the models noise. This module measures, from the trace
only, how the task's pose estimates relate:

- the *estimates* are the pose estimates the executed ``Mate_vision`` / ``Mate_force`` steps
  produced (``outcome.pose_estimate``), one per stored input, in trace order;
- all distances are planar (x, y in the world frame, metres): the lateral error is what decides
  whether an aligned socket engages; heights are checked by touch during Insert anyway;
- a modality's *spread* is the largest distance between two of its estimates in the task
  (``None`` with fewer than two): repeats of one modality on one screw should agree;
- the *cross* distance is the smallest distance between a vision and a force estimate
  (``None`` unless both modalities estimated).

``assess`` declares the verified pose **untrusted** (the rules then abstain, verdict WITHHELD)
when any of these holds, each giving a reason:

1. there is no verified pose (the task did not succeed through a verified Insert);
2. the force estimates are inconsistent across repeats (force spread > ``spread_tol_m``):
   force is the verifying modality of every success (``socketed`` and ``disassembled`` are
   force classifiers), so a force channel that contradicts itself cannot vouch for the success;
3. the final pose's own modality is inconsistent across repeats (its spread >
   ``spread_tol_m``): the estimate that "worked" disagrees with another one of its own kind;
4. both modalities disagree with each other and with the final pose: vision and force
   estimates exist, no vision-force pair lies within ``disagree_tol_m``, and each modality has
   an estimate more than ``disagree_tol_m`` from the final pose. (One modality disagreeing with
   the final pose is the normal case the cross-modal correction exists for: it is not a reason.)
5. the final pose is implausible: its head-top height differs from the pack layout's (the coarse
   pose Move aligned to) by more than ``height_tol_m`` plus ``layout_height_tol_m``, how far the
   layout's head top may itself be off (the coarse pose errs in height and tilt too);
6. the socket never verifiably reached the head: neither where the verifying Insert ended (its
   ``InsertRecord``'s ``final_tcp``) nor the lowest TCP of the confirmed Disassemble (its
   ``UnscrewRecord``'s ``tcp_log``: the spindle's axial press can seat a socket the Insert left
   on the chamfer), read from the sensor store when one is given, is ``engage_depth_m`` less
   ``layout_height_tol_m`` below the layout's head top. An engaged socket sits over the head
   (~3-4 mm down for M6); one that stayed in the air or on top of the head cannot have turned
   the screw, whatever the force
   classifiers said.

Checks 5 and 6 catch a false "success" (a ``socketed`` false positive) that the estimates alone
cannot reveal: every estimate then agrees with the wrong final pose because the next Mate started
from it. ``height_tol_m`` / ``engage_depth_m`` set to None switch them off.

Defaults: ``spread_tol_m`` 1.5 mm (two estimates of a working modality on the same screw differ
by well under a millimetre on the twin; 1.5 mm is past the socket's 1 mm capture tolerance, so a
spread that large means at least one of them would have missed), ``disagree_tol_m`` 2 mm,
``height_tol_m`` 2 mm, ``engage_depth_m`` 2 mm (half the M6 head's height),
``layout_height_tol_m`` 4.5 mm: the coarse pose's height error at 3σ where it is largest, at an
outer screw 0.12 m from the pack's centre: 3·√(1 mm² + (0.12 m · 0.5°)²) with the global
camera's 1 mm σ in height and 0.5° σ of tilt (``nesytamp.sim.disturbances``, ``coarse``). Check
6 then only catches a socket that stayed clearly above the layout's head top: without a touch
that measured the head, the layout cannot tell a seated socket from one on top of the head.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any, Protocol

import numpy as np

from nesytamp.domain import Domain
from nesytamp.trace import StepKind, StepRecord, Trace
from nesytamp.values import Modality, PoseEstimate, PredicateValue

POSE_PRODUCERS = ("Mate_vision", "Mate_force")
"""Primitives that produce their ``pose_estimate`` (the others record the pose they aligned to)."""
VERIFYING_PRIMITIVE = "Insert"  # its verified effect (socketed) confirms the pose it aligned to
TURNING_PRIMITIVE = "Disassemble"  # turns the screw: it may move up its thread


class StoreReader(Protocol):
    """What the rules read from the sensor store (``perception.store.SensorStore``): a stored
    record by reference, and whether one is there."""

    def get(self, ref: str) -> Any: ...

    def __contains__(self, ref: object) -> bool: ...


def neural_candidates(step: StepRecord, domain: Domain) -> tuple[list[PredicateValue], list[str]]:
    """The step's neural preconditions (per the domain's action schema) that can be relabelled
    (perceived, with a stored input), in recorded order, and the names of those that cannot."""
    required = domain.action(step.primitive).preconditions
    neural = {name for name in required if domain.is_neural(name)}
    usable: list[PredicateValue] = []
    unusable = sorted(neural - set(step.preconditions))
    for name, pv in step.preconditions.items():
        if name not in neural:
            continue
        if pv.input_ref is None or pv.modality is Modality.SYMBOLIC:
            unusable.append(name)
        else:
            usable.append(pv)
    return usable, unusable


@dataclass(frozen=True)
class TrustConfig:
    """Thresholds of ``assess`` (metres, planar; see the module docstring)."""

    spread_tol_m: float = 0.0015
    disagree_tol_m: float = 0.002
    height_tol_m: float | None = 0.002
    engage_depth_m: float | None = 0.002
    layout_height_tol_m: float = 0.0045

    def __post_init__(self) -> None:
        if not (
            isinstance(self.layout_height_tol_m, int | float)
            and not isinstance(self.layout_height_tol_m, bool)
            and math.isfinite(self.layout_height_tol_m)
            and self.layout_height_tol_m >= 0
        ):
            raise ValueError(
                f"TrustConfig.layout_height_tol_m must be a finite number >= 0, "
                f"got {self.layout_height_tol_m!r}"
            )
        for name in ("spread_tol_m", "disagree_tol_m", "height_tol_m", "engage_depth_m"):
            v = getattr(self, name)
            if v is None and name in ("height_tol_m", "engage_depth_m"):
                continue
            if isinstance(v, bool) or not (
                isinstance(v, int | float) and math.isfinite(v) and v > 0
            ):
                raise ValueError(f"TrustConfig.{name} must be a finite number > 0, got {v!r}")


def planar(a: PoseEstimate | tuple[float, ...], b: PoseEstimate | tuple[float, ...]) -> float:
    """Distance in x, y (m) between two poses."""
    pa = a.pose if isinstance(a, PoseEstimate) else a
    pb = b.pose if isinstance(b, PoseEstimate) else b
    return math.hypot(pa[0] - pb[0], pa[1] - pb[1])


def turned_after(trace: Trace, index: int, until: int | None = None) -> int | None:
    """The first executed Disassemble after step ``index`` (and before step ``until``), or None.

    Turning the screw may move it. A Disassemble that loosened the screw although its effect
    was not confirmed (the screw rose 6 mm up its thread, ``disassembled`` read false, the flow
    replanned) leaves every pose sensed before it describing a head that is no longer there:
    on the twin, 3 force-consensus labels of a 300-task improved-mode run were 6 mm off in z so.
    A pose or a verified axis found after such a turn must not label what was sensed before."""
    for s in trace.steps:
        if s.index <= index:
            continue
        if until is not None and s.index >= until:
            break
        if s.primitive == TURNING_PRIMITIVE and s.kind is StepKind.EXECUTED:
            return s.index
    return None


def verified_state_start(trace: Trace) -> int | None:
    """The step a successful trace's verified axis holds back to: ``turned_after`` bound of the
    verifying Insert (the last confirmed Insert; else the last executed Disassemble), None if
    the trace has neither."""
    verify = verifying_step(trace)
    if verify is not None:
        return verify.index
    turns = [s.index for s in trace.steps if s.primitive == TURNING_PRIMITIVE]
    return turns[-1] if turns else None


def since_last_turn(trace: Trace) -> Trace:
    """``trace`` with only the steps after its last executed Disassemble (all of them if none
    ran): what still describes the screw as the task ended (see ``turned_after``)."""
    turns = [
        s.index
        for s in trace.steps
        if s.primitive == TURNING_PRIMITIVE and s.kind is StepKind.EXECUTED
    ]
    if not turns:
        return trace
    return replace(trace, steps=tuple(s for s in trace.steps if s.index > turns[-1]))


def mate_estimates(
    trace: Trace, intermediate: bool = True
) -> list[tuple[StepRecord, PoseEstimate]]:
    """(step, estimate) for each estimate an executed Mate step produced, in trace order; an
    input estimated twice (it cannot be: each Mate senses anew) is kept once. A refined
    Mate_vision produced several (``PrimitiveOutcome.estimates``); ``intermediate=False`` keeps
    only the last of each step, the one it aligned to."""
    out: list[tuple[StepRecord, PoseEstimate]] = []
    seen: set[str] = set()
    for step in trace.steps:
        if step.primitive not in POSE_PRODUCERS or step.kind is not StepKind.EXECUTED:
            continue
        if step.outcome is None:
            continue
        ests = step.outcome.all_estimates()
        for est in ests if intermediate else ests[-1:]:
            if est.modality not in (Modality.VISION, Modality.FORCE):
                continue
            if est.input_ref is not None:
                if est.input_ref in seen:
                    continue
                seen.add(est.input_ref)
            out.append((step, est))
    return out


def is_final(est: PoseEstimate, final: PoseEstimate | None) -> bool:
    """Whether ``est`` is the estimate the verified Insert was aligned to."""
    if final is None:
        return False
    if est.input_ref is not None and final.input_ref is not None:
        return est.input_ref == final.input_ref
    return est.pose == final.pose and est.modality is final.modality


def coarse_pose(trace: Trace) -> PoseEstimate | None:
    """The layout's pose the task started from: the first symbolic pose a step aligned to
    (Move's coarse pose)."""
    for step in trace.steps:
        est = step.pose_estimate
        if est is not None and est.modality is Modality.SYMBOLIC:
            return est
    return None


def verifying_step(trace: Trace) -> StepRecord | None:
    """The last executed Insert whose verified effects were all confirmed."""
    return _confirmed(trace, VERIFYING_PRIMITIVE)


def _confirmed(trace: Trace, primitive: str) -> StepRecord | None:
    """The last executed ``primitive`` step whose verified effects were all confirmed."""
    for step in reversed(trace.steps):
        check = step.effect_check
        if (
            step.primitive == primitive
            and step.kind is StepKind.EXECUTED
            and check is not None
            and check.ok
            and check.observed
        ):
            return step
    return None


def _stored_arrays(step: StepRecord | None, store: StoreReader, kind: str, name: str):
    if step is None or step.effect_check is None:
        return None
    for pv in step.effect_check.observed.values():
        if pv.input_ref is None or pv.input_ref not in store:
            continue
        stored = store.get(pv.input_ref)
        if stored.kind == kind and name in stored.arrays:
            return stored.arrays[name]
    return None


def engaged_tcps(
    trace: Trace, store: StoreReader | None
) -> list[tuple[tuple[float, float, float, float], str]]:
    """Where the socket was while verifiably on the screw, best first, from the records in
    ``store``: ``"unscrew_tcp"`` — during the confirmed Disassemble the screw turned with the
    socket, so the TCP was on the axis (x, y, yaw: medians of its ``tcp_log``; z: the lowest,
    before the screw rose); ``"engaged_tcp"`` — where the verifying Insert ended
    (``InsertRecord.final_tcp``). Empty without a store or records."""
    if store is None:
        return []
    out: list[tuple[tuple[float, float, float, float], str]] = []
    log = _stored_arrays(_confirmed(trace, "Disassemble"), store, "unscrew", "tcp_log")
    if log is not None and len(log) and np.isfinite(log).all():
        log = np.asarray(log, dtype=float).reshape(-1, 4)
        x, y, yaw = (float(np.median(log[:, i])) for i in (0, 1, 3))
        out.append(((x, y, float(log[:, 2].min()), yaw), "unscrew_tcp"))
    tcp = _stored_arrays(verifying_step(trace), store, "insert", "final_tcp")
    if tcp is not None and len(tcp) == 4 and np.isfinite(tcp).all():
        t = tuple(float(v) for v in tcp)
        out.append(((t[0], t[1], t[2], t[3]), "engaged_tcp"))
    return out


def _spread(ests: list[PoseEstimate]) -> float | None:
    if len(ests) < 2:
        return None
    return max(planar(a, b) for i, a in enumerate(ests) for b in ests[i + 1 :])


@dataclass(frozen=True)
class ModalityAgreement:
    """How a task's estimates agree (distances in m, planar) and whether the verified pose is
    trusted; ``reasons`` says why not (empty when trusted)."""

    final_modality: str | None
    n_vision: int
    n_force: int
    vision_spread_m: float | None
    force_spread_m: float | None
    cross_min_m: float | None
    final_to_vision_m: tuple[float, ...]
    final_to_force_m: tuple[float, ...]
    trusted: bool
    reasons: tuple[str, ...] = field(default_factory=tuple)
    final_height_error_m: float | None = None  # final pose z - layout head-top z
    engaged_depth_m: float | None = None  # layout head-top z - verifying Insert's final TCP z

    def details(self) -> dict[str, Any]:
        """JSON-ready figures in millimetres (for ``RuleDecision.details``)."""

        def mm(v: float | None) -> float | None:
            return None if v is None else round(v * 1e3, 4)

        return {
            "final_modality": self.final_modality,
            "n_vision": self.n_vision,
            "n_force": self.n_force,
            "vision_spread_mm": mm(self.vision_spread_m),
            "force_spread_mm": mm(self.force_spread_m),
            "cross_min_mm": mm(self.cross_min_m),
            "final_to_vision_mm": [mm(v) for v in self.final_to_vision_m],
            "final_to_force_mm": [mm(v) for v in self.final_to_force_m],
            "final_height_error_mm": mm(self.final_height_error_m),
            "engaged_depth_mm": mm(self.engaged_depth_m),
            "trusted": self.trusted,
            "reasons": list(self.reasons),
        }


def assess(
    trace: Trace, cfg: TrustConfig | None = None, store: StoreReader | None = None
) -> ModalityAgreement:
    """Measure the task's modality agreement and decide whether its verified pose is trusted
    (criteria: module docstring; check 6 needs ``store``)."""
    cfg = cfg or TrustConfig()
    final = trace.final_pose
    # A refined Mate_vision's earlier looks are not repeats of its measurement but the steps of
    # one: each Mate step counts once, by the estimate it aligned to.
    ests = mate_estimates(trace, intermediate=False)
    vision = [e for _, e in ests if e.modality is Modality.VISION]
    force = [e for _, e in ests if e.modality is Modality.FORCE]
    v_spread, f_spread = _spread(vision), _spread(force)
    cross = min((planar(v, f) for v in vision for f in force), default=None)
    others_v = [planar(e, final) for e in vision if final is not None and not is_final(e, final)]
    others_f = [planar(e, final) for e in force if final is not None and not is_final(e, final)]
    reasons: list[str] = []
    if final is None:
        reasons.append("no verified pose: the task did not end with a verified Insert")
    tol = cfg.spread_tol_m
    if f_spread is not None and f_spread > tol:
        reasons.append(
            f"force estimates inconsistent across repeats: spread {f_spread * 1e3:.2f} mm > "
            f"{tol * 1e3:.2f} mm (force verifies every success)"
        )
    final_vision = final is not None and final.modality is Modality.VISION
    if final_vision and v_spread is not None and v_spread > tol:
        reasons.append(
            f"vision (the final pose's modality) inconsistent across repeats: spread "
            f"{v_spread * 1e3:.2f} mm > {tol * 1e3:.2f} mm"
        )
    x = cfg.disagree_tol_m
    if (
        final is not None
        and cross is not None
        and cross > x
        and any(d > x for d in others_v)
        and any(d > x for d in others_f)
    ):
        reasons.append(
            f"both modalities disagree with each other (closest pair {cross * 1e3:.2f} mm) and "
            f"with the final pose (by more than {x * 1e3:.2f} mm each)"
        )
    coarse = coarse_pose(trace)
    dz = depth = None
    if final is not None and coarse is not None:
        dz = final.pose[2] - coarse.pose[2]
        h = None if cfg.height_tol_m is None else cfg.height_tol_m + cfg.layout_height_tol_m
        if h is not None and abs(dz) > h:
            reasons.append(
                f"final pose implausible: its head top is {dz * 1e3:+.2f} mm from the pack "
                f"layout's (more than {h * 1e3:.2f} mm)"
            )
        tcps = engaged_tcps(trace, store)
        if tcps:
            depth = max(coarse.pose[2] - tcp[2] for tcp, _ in tcps)
            need = cfg.engage_depth_m
            if need is not None:
                need -= cfg.layout_height_tol_m
            if need is not None and depth < need:
                reasons.append(
                    f"the socket never verifiably reached the head: at most {depth * 1e3:.2f} mm "
                    f"below the layout's head top (an engaged socket is >= {need * 1e3:.2f} mm)"
                )
    return ModalityAgreement(
        final_modality=None if final is None else str(final.modality),
        n_vision=len(vision),
        n_force=len(force),
        vision_spread_m=v_spread,
        force_spread_m=f_spread,
        cross_min_m=cross,
        final_to_vision_m=tuple(others_v),
        final_to_force_m=tuple(others_f),
        trusted=not reasons,
        reasons=tuple(reasons),
        final_height_error_m=dz,
        engaged_depth_m=depth,
    )
