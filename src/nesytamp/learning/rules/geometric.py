"""Rule set ``"geometric"``: the truth of the vision preconditions from geometry, once a task has
verified where the screw is.

When a task succeeds, the force-verified pose is known: the Insert aligned to
``Trace.final_pose`` engaged (``socketed`` confirmed by force). Every vision capture records
the TCP (socket tip) pose it was taken from (``VisionCapture`` meta ``tcp`` in the sensor store).
The truth of the vision predicates at that capture then follows from geometry, with the very
definitions the pretraining labels use: each predicate's ``TipRegion``
(``nesytamp.domain.predicates``; ``target_aim``: the socket tip's lateral offset from the screw
axis within the socket's capture tolerance, ``capture_tolerance_m``: the robot knows its socket
from CAD, the experiment passes ``socket_for(layout.screw).capture_tolerance``, never an oracle
value; ``above_screw``: that offset within 5 mm and the tip 8-60 mm above the head top).

**The verified axis.** The engaged socket centres itself on the head (the chamfer guides the
laterally compliant tool onto it), so the TCP while the confirmed Disassemble turned the screw
(the median of ``UnscrewRecord.tcp_log``, read from the store through the ``disassembled``
observation's input), or else where the successful Insert ended (``InsertRecord.final_tcp``,
through the ``socketed`` observation's input), is the screw axis to within the socket's play
(``engaged_uncertainty_m``, 0.15 mm, the clearance per flat). Without those records the axis
is the final pose itself, known only to within the capture tolerance (it engaged from there).
The head-top height is where the task's force probes touched the head top with the socket's
rim (the stop of a top touch, a direct measurement, counted only where the rim lands on the
flat top: ``touched_head_top``), or else the final pose's z where it agrees with the pack
layout's head top; a z that rests on a touch that may have sunk into the lead-in, or that
disagrees with the layout, is unmeasured (then no pose label). Either is taken to within
``height_uncertainty_m`` (1 mm). A
predicate is *decided* only where the geometry is unambiguous: an offset within the axis
uncertainty of the tolerance boundary (or a height within the height uncertainty of the band's
edges) is undecided, and so is a capture whose TCP is not known (no store entry with a ``tcp``,
and no executed step before it whose ``tcp_after`` the trace kept).

**Tool wear.** A worn socket sits off the believed TCP by a lateral drift d fixed in the tool
(housing) frame, unknown to the robot; every TCP above is the *believed* one. The successful
Insert was aligned with the same believed TCP, so the verified axis is expressed in the
believed-TCP frame too: believed axis = true axis - R(yaw_insert) d. At a capture with tool yaw
yaw_c, the true tip offset is (tcp_c + R(yaw_c) d) - true axis = (tcp_c - believed axis) +
(R(yaw_c) - R(yaw_insert)) d: the computed offset is exact when the two yaws agree, and off by
at most 2 |d| |sin((yaw_c - yaw_insert) / 2)| otherwise. ``wear_bound_m`` (default 0: no wear
assumed) adds that bound to the lateral uncertainty (the full 2 |d| when the Insert's yaw is not
known).

Rules (decisions carry the reason in ``RuleDecision.reason`` and figures in ``details``):

- ``geometric.predicate`` — at every failed step (``steps="failed"``; ``"all"``: every step),
  each perceived vision precondition (``target_aim``, ``above_screw``) gets its geometric truth
  as label, whether the classifier was right or not (a confirmed prediction is a true label
  too). One decision per (predicate, input): LABELLED, or WITHHELD saying why geometry could not
  decide.
- ``geometric.fallback_flip`` — the paper's flip, only where geometry cannot decide: on the
  first failed action, if geometry found no misjudged vision precondition there, the least
  confident of the neural preconditions geometry did *not* decide (force predicates, a capture
  without a TCP, an offset on the boundary) is flipped. If geometry decided every candidate and
  found them all right, the failure was not a misjudged precondition: WITHHELD, nothing flipped.
- ``geometric.pose`` — every pose estimate of the task other than the final one (either
  modality; the verified pose is ground truth for all of them) is labelled with the verified
  pose: x, y, z of the verified axis (z: the head top, as above), θ of the final pose.

Only a task that succeeded after n > 0 replans is used (as in the paper). With ``trust`` (a
``TrustConfig``; off by default, on in the improved rule set) a task whose verified pose is not
trusted (``nesytamp.learning.evidence``) gives no sample: every rule is WITHHELD.

Options: ``capture_tolerance_m`` (required), ``store`` (the run's ``SensorStore``; without it
TCPs come from the trace and the axis from the final pose), ``engaged_uncertainty_m``,
``height_uncertainty_m``, ``wear_bound_m``, ``touch_offset_max_m`` (how far off the axis a
top touch still measures the head top), ``steps``, ``trust``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar

import numpy as np

from nesytamp.domain import Domain
from nesytamp.domain.predicates import neural_predicates, region_predicates
from nesytamp.execution.records import ForceProbe
from nesytamp.learning.backward import (
    Corrections,
    RuleDecision,
    RuleSet,
    Verdict,
    register_rule_set,
)
from nesytamp.learning.evidence import (
    ModalityAgreement,
    StoreReader,
    TrustConfig,
    assess,
    coarse_pose,
    engaged_tcps,
    is_final,
    mate_estimates,
    neural_candidates,
    planar,
    turned_after,
    verified_state_start,
)
from nesytamp.learning.rules.paper import admits_paper, flip_sample
from nesytamp.learning.samples import Sample, pose_model
from nesytamp.trace import StepKind, StepRecord, Trace
from nesytamp.values import Modality, PoseEstimate, PredicateValue

PREDICATE_RULE = "geometric.predicate"
FALLBACK_RULE = "geometric.fallback_flip"
POSE_RULE = "geometric.pose"
TRUST_RULE = "geometric.trust"


@dataclass(frozen=True)
class GeometryConfig:
    """Geometry of the tool and how well the verified axis is known (metres; module doc)."""

    capture_tolerance_m: float
    engaged_uncertainty_m: float = 0.00015
    height_uncertainty_m: float = 0.001
    wear_bound_m: float = 0.0
    # The farthest off the axis a top touch still counts as landing on the head (m): measured on
    # the twin's M6 pack up to 9.9 mm (errors 0.06-0.16 mm); the rim's outer edge (6.75 mm
    # apothem) leaves the head's (5 mm) about 11.7 mm off.
    touch_offset_max_m: float = 0.010

    def __post_init__(self) -> None:
        for name in (
            "capture_tolerance_m",
            "engaged_uncertainty_m",
            "height_uncertainty_m",
            "touch_offset_max_m",
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not (
                isinstance(v, int | float) and math.isfinite(v) and v > 0
            ):
                raise ValueError(f"geometric rules: {name} must be a number > 0 (m), got {v!r}")
        w = self.wear_bound_m
        if isinstance(w, bool) or not (isinstance(w, int | float) and math.isfinite(w) and w >= 0):
            raise ValueError(f"geometric rules: wear_bound_m must be a number >= 0, got {w!r}")
        if self.touch_offset_max_m <= self.capture_tolerance_m:
            raise ValueError(
                "geometric rules: touch_offset_max_m must be above capture_tolerance_m, got "
                f"{self.touch_offset_max_m!r} <= {self.capture_tolerance_m!r}"
            )


@dataclass(frozen=True)
class VerifiedAxis:
    """The screw axis the successful Insert verified, in the believed-TCP world frame: ``x``,
    ``y`` (axis), ``z`` (head top), ``yaw`` of the tool when it was measured (None: unknown),
    its lateral uncertainty (m) and where it came from (``"unscrew_tcp"``: the TCP while the
    confirmed Disassemble turned the screw; ``"engaged_tcp"``: the engaged Insert's final TCP;
    ``"final_pose"``: the pose the Insert was aligned to)."""

    x: float
    y: float
    z: float
    yaw: float | None
    lateral_uncertainty_m: float
    source: str
    # Where ``z`` came from: "top_touch", "final_pose", or "unmeasured" (no pose label then;
    # ``z_unmeasured`` says why: see ``verified_axis``).
    z_source: str = "final_pose"
    z_unmeasured: str = ""


UNMEASURED_HEIGHT = (
    "head-top height not measured: the final pose's probe touched the head within the capture "
    "tolerance of its axis, where the socket's lead-in can swallow the head's corners (its z up "
    "to the chamfer's height low), and no other top touch landed on the flat top"
)


def verified_axis(
    trace: Trace, store: StoreReader | None, cfg: GeometryConfig
) -> VerifiedAxis | None:
    """The verified axis of a successful trace (None without a final pose). Its z, the head
    top: where a top touch measured it (``touched_head_top``); else the final pose's z if that
    agrees with the pack layout's head top within ``height_uncertainty_m``; else unmeasured."""
    final = trace.final_pose
    if final is None:
        return None
    x, y, z, _ = final.pose
    yaw: float | None = None
    source, u = "final_pose", cfg.capture_tolerance_m
    tcps = engaged_tcps(trace, store)
    if tcps:
        (x, y, _, yaw), source = tcps[0]
        u = cfg.engaged_uncertainty_m
    touched, final_sank = touched_head_top(trace, store, (x, y), u, cfg)
    if touched is not None:
        return VerifiedAxis(x, y, touched, yaw, u, source, "top_touch")
    if final_sank:
        return VerifiedAxis(x, y, z, yaw, u, source, "unmeasured", UNMEASURED_HEIGHT)
    # No touch measured the height: the final pose's z is only an estimate. It is kept where it
    # agrees with the pack layout's head top (the CAD height the task started from) to within
    # the height uncertainty the label claims; else neither is trusted as the label's z.
    coarse = coarse_pose(trace)
    if coarse is not None and abs(z - coarse.pose[2]) > cfg.height_uncertainty_m:
        why = (
            f"head-top height not measured: no top touch landed on the flat top, and the final "
            f"pose's z is {(z - coarse.pose[2]) * 1e3:+.2f} mm from the pack layout's (more than "
            f"the {cfg.height_uncertainty_m * 1e3:.2f} mm a label's height may be off)"
        )
        return VerifiedAxis(x, y, z, yaw, u, source, "unmeasured", why)
    return VerifiedAxis(x, y, z, yaw, u, source, "final_pose")


def touched_head_top(
    trace: Trace,
    store: StoreReader | None,
    axis_xy: tuple[float, float],
    axis_uncertainty_m: float,
    cfg: GeometryConfig,
) -> tuple[float | None, bool]:
    """The head top's height (m, world) as the trace's force probes touched it (None if no
    touch measured it), and whether the final pose's own probe touched where it may have sunk.

    A probe's first top touch stops with the socket on the head. Where the rim lands on the
    flat top it measures the head top directly: 0.06-0.16 mm low on the twin (the 4 N stop),
    0.6 to 9.9 mm off the axis (docs/learning_rules.md). But a socket whose axis is within the
    capture tolerance of the head's (``capture_tolerance_m``, clearance + lead-in width: the
    head then fits inside the mouth at the right angle) can take the head's corners into its
    lead-in and stop up to the chamfer's height lower (1.5 mm for M6; 1.1-1.2 mm seen, twice in
    a 300-task run, centred within 0.3 mm). So a touch counts when its offset from the verified
    axis ``axis_xy`` exceeds the capture tolerance, and stays under ``touch_offset_max_m``, by
    more than ``axis_uncertainty_m`` plus the wear bound (the touch TCP is the believed one).
    The height is the median of the touches that count, over the force probes sensed in the
    verified screw state (none before a turn of the screw).

    Why not the final pose's z: the force model predicts a residual from its probe's top touch,
    and when that touch sank its estimate sank with it (the two cases above: 1.48 and 1.33 mm
    low); ``final_sank`` says the final pose is such an estimate, so its z is not a measurement
    either (the pose rules then withhold)."""
    if store is None:
        return None, False
    margin = axis_uncertainty_m + cfg.wear_bound_m
    lo, hi = cfg.capture_tolerance_m + margin, cfg.touch_offset_max_m - margin
    until = verified_state_start(trace)
    heights: list[float] = []
    final_sank = False
    for step, est in mate_estimates(trace):
        ref = est.input_ref
        if est.modality is not Modality.FORCE or ref is None or ref not in store:
            continue
        if turned_after(trace, step.index, until) is not None:
            continue
        record = store.get(ref)
        if getattr(record, "kind", None) != ForceProbe.KIND:
            continue
        stop = ForceProbe.from_arrays(record.arrays, record.meta).top_stop
        if stop is None:
            continue
        tx, ty, tz = (float(v) for v in stop[:3])
        offset = math.hypot(tx - axis_xy[0], ty - axis_xy[1])
        if lo <= offset <= hi and math.isfinite(tz):
            heights.append(tz)
        elif offset < lo and is_final(est, trace.final_pose):
            final_sank = True
    return (float(np.median(heights)) if heights else None), final_sank


def capture_tcp(
    pv: PredicateValue, step: StepRecord, trace: Trace, store: StoreReader | None
) -> tuple[tuple[float, float, float, float], str] | None:
    """The believed TCP [x, y, z, yaw] when ``pv``'s input was captured, and its source:
    ``"store"`` (the capture's ``tcp`` meta) or ``"trace"`` (the ``tcp_after`` of the last
    executed step before ``step``: nothing moves between primitives, so the tool was still
    there when the precondition was perceived). None when neither knows."""
    if store is not None and pv.input_ref is not None and pv.input_ref in store:
        tcp = store.get(pv.input_ref).meta.get("tcp")
        if isinstance(tcp, list | tuple) and len(tcp) == 4:
            try:
                t = tuple(float(v) for v in tcp)
            except (TypeError, ValueError):
                t = ()
            if len(t) == 4 and all(math.isfinite(v) for v in t):
                return (t[0], t[1], t[2], t[3]), "store"
    for earlier in reversed(trace.steps[: step.index]):
        if earlier.kind is StepKind.EXECUTED and earlier.outcome is not None:
            after = earlier.outcome.tcp_after
            if after is None:
                return None  # the tool moved and where it ended is not recorded
            return (after.x, after.y, after.z, after.yaw), "trace"
    return None


@dataclass(frozen=True)
class Judgement:
    """Geometry's verdict on one perceived vision precondition at one step: ``truth`` None
    when undecided (``why`` says why); offsets in m."""

    step_index: int
    primitive: str
    value: PredicateValue
    truth: bool | None
    why: str
    offset_m: float | None = None
    height_m: float | None = None
    uncertainty_m: float | None = None
    tcp_source: str | None = None

    @property
    def misjudged(self) -> bool:
        return self.truth is not None and self.truth != self.value.value

    def details(self, axis: VerifiedAxis | None) -> dict[str, Any]:
        def mm(v: float | None) -> float | None:
            return None if v is None else round(v * 1e3, 4)

        return {
            "step_index": self.step_index,
            "primitive": self.primitive,
            "predicate": self.value.name,
            "input_ref": self.value.input_ref,
            "p_true": self.value.p_true,
            "predicted": self.value.value,
            "truth": self.truth,
            "offset_mm": mm(self.offset_m),
            "height_mm": mm(self.height_m),
            "lateral_uncertainty_mm": mm(self.uncertainty_m),
            "tcp_source": self.tcp_source,
            "axis_source": None if axis is None else axis.source,
        }


def judge(
    pv: PredicateValue,
    step: StepRecord,
    trace: Trace,
    axis: VerifiedAxis | None,
    store: StoreReader | None,
    cfg: GeometryConfig,
) -> Judgement:
    """Geometry's verdict on ``pv`` (a vision precondition perceived before ``step``)."""
    base = dict(step_index=step.index, primitive=step.primitive, value=pv)
    if axis is None:
        return Judgement(**base, truth=None, why="no verified pose in the trace")
    got = capture_tcp(pv, step, trace, store)
    if got is None:
        why = "the TCP at capture is unknown (no stored tcp meta, no tcp_after in the trace)"
        return Judgement(**base, truth=None, why=why)
    (tx, ty, tz, tyaw), source = got
    offset = math.hypot(tx - axis.x, ty - axis.y)
    height = tz - axis.z
    unc = axis.lateral_uncertainty_m
    if cfg.wear_bound_m > 0:
        dyaw = 2 * math.pi if axis.yaw is None else tyaw - axis.yaw
        unc += 2 * cfg.wear_bound_m * min(1.0, abs(math.sin(dyaw / 2)))
    figures = dict(offset_m=offset, height_m=height, uncertainty_m=unc, tcp_source=source)
    pred = neural_predicates().get(pv.name)
    if pred is None or pred.region is None:
        return Judgement(**base, truth=None, why=f"geometry does not define {pv.name}")
    region, tol = pred.region, cfg.capture_tolerance_m
    truth = region.decide(offset, height, tol, unc, cfg.height_uncertainty_m)
    bounds = f"within {region.radius(tol) * 1e3:.2f} mm of the axis"
    if region.height_m is not None:
        bounds += f", {region.height_m[0] * 1e3:.0f}-{region.height_m[1] * 1e3:.0f} mm above"
    verdict = (
        f"undecided (within ±{unc * 1e3:.2f} mm of the boundary)"
        if truth is None
        else ("inside" if truth else "outside")
    )
    why = (
        f"offset {offset * 1e3:.2f} mm, height {height * 1e3:.1f} mm: {verdict} "
        f"{pv.name}'s region ({bounds})"
    )
    return Judgement(**base, truth=truth, why=why, **figures)


def vision_preconditions(step: StepRecord, domain: Domain) -> list[PredicateValue]:
    """The step's perceived neural preconditions that geometry can decide (those judged by a
    region), in recorded order."""
    usable, _ = neural_candidates(step, domain)
    regions = region_predicates()
    return [pv for pv in usable if pv.name in regions]


def judge_trace(
    trace: Trace,
    domain: Domain,
    axis: VerifiedAxis | None,
    store: StoreReader | None,
    cfg: GeometryConfig,
    steps: str = "failed",
) -> list[Judgement]:
    """Judgements of every vision precondition at the failed steps (or every step), each
    (predicate, input) once, in trace order."""
    out: list[Judgement] = []
    seen: set[tuple[str, str | None]] = set()
    for step in trace.steps:
        if steps == "failed" and not step.failed:
            continue
        for pv in vision_preconditions(step, domain):
            key = (pv.name, pv.input_ref)
            if key in seen:
                continue  # a value reused without motion (same input): judged once
            seen.add(key)
            out.append(judge(pv, step, trace, axis, store, cfg))
    return out


def predicate_labels(
    trace: Trace, judgements: list[Judgement], axis: VerifiedAxis | None, rule: str
) -> tuple[list[RuleDecision], list[Sample]]:
    """A sample per decided judgement, a decision per judgement."""
    decisions: list[RuleDecision] = []
    samples: list[Sample] = []
    for j in judgements:
        details = j.details(axis)
        if j.truth is None:
            decisions.append(
                RuleDecision(rule, Verdict.WITHHELD, j.why, j.step_index, details=details)
            )
            continue
        assert j.value.input_ref is not None  # perceived values only
        samples.append(
            Sample(
                model=j.value.name,
                input_ref=j.value.input_ref,
                label=(1.0 if j.truth else 0.0,),
                source_rule=rule,
                task_id=trace.task_id,
                model_version=j.value.model_version,
                meta=details,
            )
        )
        verdict = "misjudged" if j.misjudged else "confirmed"
        reason = f"{j.value.name} at {j.primitive} (#{j.step_index}): {j.why}: {verdict}"
        decisions.append(RuleDecision(rule, Verdict.LABELLED, reason, j.step_index, 1, details))
    return decisions, samples


def fallback_flip(
    trace: Trace, domain: Domain, judgements: list[Judgement], rule: str = FALLBACK_RULE
) -> tuple[RuleDecision, list[Sample]]:
    """The paper's flip on the first failed action, restricted to what geometry left
    undecided."""
    step = trace.first_failed_action()
    if step is None:
        reason = "no executed action failed to achieve its effects"
        return RuleDecision(rule, Verdict.NOT_APPLICABLE, reason), []
    usable, _ = neural_candidates(step, domain)
    by_key = {(j.value.name, j.value.input_ref): j for j in judgements}
    here = {pv.name: by_key[k] for pv in usable if (k := (pv.name, pv.input_ref)) in by_key}
    wrong = sorted(n for n, j in here.items() if j.misjudged)
    details: dict[str, Any] = {
        "primitive": step.primitive,
        "geometry_decided": sorted(n for n, j in here.items() if j.truth is not None),
        "geometry_misjudged": wrong,
    }
    if wrong:
        reason = f"geometry found the misjudged precondition(s) {wrong} of {step.primitive}"
        return RuleDecision(rule, Verdict.NOT_APPLICABLE, reason, step.index, details=details), []
    left = [pv for pv in usable if pv.name not in here or here[pv.name].truth is None]
    undecided = {pv.name: here[pv.name].why if pv.name in here else "not a vision predicate"
                 for pv in left}  # fmt: skip
    details["undecided"] = undecided
    if not usable:
        reason = f"first failed action {step.primitive} has no perceived neural precondition"
        return RuleDecision(rule, Verdict.NOT_APPLICABLE, reason, step.index, details=details), []
    if not left:
        reason = (
            f"geometry shows every neural precondition of {step.primitive} (#{step.index}) was "
            "right: the failure is not a misjudged precondition, nothing to flip"
        )
        return RuleDecision(rule, Verdict.WITHHELD, reason, step.index, details=details), []
    pick = min(left, key=lambda pv: pv.confidence)
    details["confidences"] = {pv.name: pv.confidence for pv in left}
    sample = flip_sample(trace, step, pick, rule)
    flipped = sample.label[0]
    reason = (
        f"geometry could not decide {sorted(undecided)} at {step.primitive} (#{step.index}): "
        f"flipped the least confident, {pick.name} (c = {pick.confidence:.3f}), to {int(flipped)}"
    )
    return RuleDecision(rule, Verdict.LABELLED, reason, step.index, 1, details), [sample]


def axis_pose(trace: Trace, axis: VerifiedAxis) -> tuple[float, float, float, float]:
    """The pose label: the verified axis's x, y, z (head top); the final pose's θ."""
    assert trace.final_pose is not None
    return (axis.x, axis.y, axis.z, trace.final_pose.pose[3])


def pose_sample(
    trace: Trace,
    step: StepRecord,
    est: PoseEstimate,
    label: tuple[float, ...],
    rule: str,
    axis: VerifiedAxis,
) -> Sample:
    """A pose sample labelling ``est``'s input with ``label`` (meta: its error, the axis)."""
    assert est.input_ref is not None
    return Sample(
        model=pose_model(est.modality),
        input_ref=est.input_ref,
        label=label,
        source_rule=rule,
        task_id=trace.task_id,
        model_version=est.model_version,
        meta={
            "step_index": step.index,
            "estimate": list(est.pose),
            "error_mm": round(planar(est, label) * 1e3, 4),
            "axis_source": axis.source,
            "z_source": axis.z_source,
            "label_modality": str(trace.final_pose.modality) if trace.final_pose else None,
        },
    )


def pose_labels(
    trace: Trace, axis: VerifiedAxis | None, rule: str = POSE_RULE
) -> tuple[RuleDecision, list[Sample]]:
    """Every estimate other than the final one, labelled with the verified pose."""
    if axis is None:
        return RuleDecision(rule, Verdict.NOT_APPLICABLE, "trace has no verified pose"), []
    label = axis_pose(trace, axis)
    samples: list[Sample] = []
    no_input: list[int] = []
    moved: list[int] = []
    until = verified_state_start(trace)
    for step, est in mate_estimates(trace):
        if is_final(est, trace.final_pose):
            continue
        if turned_after(trace, step.index, until) is not None:
            moved.append(step.index)  # sensed before a turn of the screw: it may have moved
            continue
        if est.input_ref is None:
            no_input.append(step.index)
            continue
        samples.append(pose_sample(trace, step, est, label, rule, axis))
    details = {
        "axis_source": axis.source,
        "estimates_without_input": no_input,
        "estimates_before_a_turn": moved,
    }
    if not samples:
        reason = "no earlier pose estimate with a stored input"
        return RuleDecision(rule, Verdict.NOT_APPLICABLE, reason, details=details), []
    if axis.z_source == "unmeasured":
        first = int(samples[0].meta["step_index"])  # type: ignore[call-overload]
        return RuleDecision(rule, Verdict.WITHHELD, axis.z_unmeasured, first, details=details), []
    reason = f"verified pose ({axis.source}) labels {len(samples)} earlier estimate(s)"
    first = int(samples[0].meta["step_index"])  # type: ignore[call-overload]
    return RuleDecision(rule, Verdict.LABELLED, reason, first, len(samples), details), samples


def withheld_all(
    rules: tuple[str, ...], trust: ModalityAgreement, trust_rule: str
) -> tuple[RuleDecision, ...]:
    """Decisions when the verified pose is not trusted: every rule WITHHELD, with the reasons."""
    reason = "verified pose not trusted: " + "; ".join(trust.reasons)
    details = trust.details()
    return (
        RuleDecision(trust_rule, Verdict.WITHHELD, reason, details=details),
        *(RuleDecision(r, Verdict.WITHHELD, reason) for r in rules),
    )


@dataclass
class GeometricRules:
    """The ``"geometric"`` rule set (module docstring)."""

    domain: Domain
    geometry: GeometryConfig
    store: StoreReader | None = None
    steps: str = "failed"
    trust: TrustConfig | None = None
    name: str = field(default="geometric", init=False)

    def __post_init__(self) -> None:
        if self.steps not in ("failed", "all"):
            raise ValueError(f"geometric rules: steps is 'failed' or 'all', got {self.steps!r}")

    def process(self, trace: Trace) -> Corrections:
        rules = (PREDICATE_RULE, FALLBACK_RULE, POSE_RULE)
        refusal = admits_paper(trace)
        if refusal is not None:
            decisions = tuple(RuleDecision(r, Verdict.NOT_APPLICABLE, refusal) for r in rules)
            return Corrections(trace.task_id, self.name, (), decisions)
        head: list[RuleDecision] = []
        if self.trust is not None:
            agreement = assess(trace, self.trust, self.store)
            if not agreement.trusted:
                withheld = withheld_all(rules, agreement, TRUST_RULE)
                return Corrections(trace.task_id, self.name, (), withheld)
            reason = "verified pose trusted: the modalities' disagreement is explained"
            head.append(RuleDecision(TRUST_RULE, Verdict.NOT_APPLICABLE, reason,
                                     details=agreement.details()))  # fmt: skip
        axis = verified_axis(trace, self.store, self.geometry)
        judgements = judge_trace(trace, self.domain, axis, self.store, self.geometry, self.steps)
        d_pred, s_pred = predicate_labels(trace, judgements, axis, PREDICATE_RULE)
        if not judgements:
            d_pred = [
                RuleDecision(
                    PREDICATE_RULE, Verdict.NOT_APPLICABLE, "no perceived vision precondition"
                )
            ]
        d_flip, s_flip = fallback_flip(trace, self.domain, judgements)
        d_pose, s_pose = pose_labels(trace, axis)
        return Corrections(
            trace.task_id,
            self.name,
            (*s_pred, *s_flip, *s_pose),
            (*head, *d_pred, d_flip, d_pose),
        )


GEOMETRY_OPTIONS = tuple(f.name for f in fields(GeometryConfig))
"""The option names that make a ``GeometryConfig``."""


def geometry_from_options(options: dict[str, Any], rule_set: str) -> GeometryConfig:
    """Pop the geometry options (``capture_tolerance_m`` required) into a ``GeometryConfig``."""
    if "capture_tolerance_m" not in options:
        raise TypeError(
            f"rule set {rule_set!r} needs capture_tolerance_m (the socket's capture tolerance "
            "from its CAD data, e.g. socket_for(layout.screw).capture_tolerance)"
        )
    return GeometryConfig(**{k: options.pop(k) for k in GEOMETRY_OPTIONS if k in options})


def trust_from_option(value: Any) -> TrustConfig | None:
    """``trust``: None/False (off), True (defaults), a mapping of ``TrustConfig`` fields, or a
    ``TrustConfig``."""
    if value is None or value is False:
        return None
    if value is True:
        return TrustConfig()
    if isinstance(value, TrustConfig):
        return value
    if isinstance(value, Mapping):
        return TrustConfig(**value)
    raise TypeError(f"trust must be a bool, a TrustConfig or a mapping, got {value!r}")


@dataclass(frozen=True)
class GeometricOptions:
    """The ``geometric`` rule set's configuration, parsed from its options (module doc):
    the ``GeometryConfig`` fields, ``store``, ``steps`` and ``trust`` (off by default)."""

    geometry: GeometryConfig
    store: StoreReader | None = None
    steps: str = "failed"
    trust: TrustConfig | None = None
    OPTIONS: ClassVar[tuple[str, ...]] = (*GEOMETRY_OPTIONS, "store", "steps", "trust")

    @classmethod
    def from_options(cls, options: Mapping[str, Any]) -> GeometricOptions:
        opts = dict(options)
        geometry = geometry_from_options(opts, "geometric")
        store, steps = opts.pop("store", None), opts.pop("steps", "failed")
        return cls(geometry, store, steps, trust_from_option(opts.pop("trust", None)))


@register_rule_set("geometric", GeometricOptions)
def _geometric(domain: Domain, o: GeometricOptions) -> RuleSet:
    return GeometricRules(domain, o.geometry, o.store, o.steps, o.trust)


__all__ = [
    "FALLBACK_RULE",
    "POSE_RULE",
    "PREDICATE_RULE",
    "TRUST_RULE",
    "GeometricRules",
    "GeometryConfig",
    "Judgement",
    "VerifiedAxis",
    "capture_tcp",
    "fallback_flip",
    "judge",
    "judge_trace",
    "pose_labels",
    "predicate_labels",
    "verified_axis",
]
