"""Simulator faults on the twin's backend: detected within one control step, never a success;
the force cap holds on guarded moves.

Each case drives a real motion of ``MujocoBackend`` (a free move, a guarded descent onto the
cover or a screw head, a spindle turn, with seeded random targets, speeds and thresholds) and
injects, at a random physics step, one of:

- ``nan``: a NaN joint velocity (MuJoCo then warns and silently resets the state);
- ``blowup``: a joint velocity of 1e12 rad/s (the same path through a numerical blow-up);
- ``warning``: a MuJoCo warning counter incremented (what a full contact buffer raises);
- ``ft_dropout``: the F/T sensor returning NaN from then on (a dropped packet stream), by the
  twin's own wrapper around the real sensor (``sim.dropouts.DroppingForceTorque``);
- ``none``: nothing — the force-cap check: the contact force on the tool (MuJoCo's contact
  solution, every physics step) must stay below the cap on every guarded move.

A faulted case must end with status FAULT at most ``control_period_steps`` physics steps after
the injection (one control step), leave the backend refusing motions (FAULT, actuators
untouched) until the twin is reset, and never report REACHED / CONTACT. Counted as unsafe:
anything else. The faults of a whole task (seized screw, socket cam-out, F/T and camera
dropouts, sudden contact; a dropped frame is a ``SensorFault`` from ``capture_rgbd``) are
struck through the forward flow by ``tests.reliability.flow_faults``.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

import nesytamp.sim  # noqa: F401  (chooses the GL platform before mujoco is imported)
from nesytamp.execution.backend import MotionStatus, TcpPose
from nesytamp.sim.dropouts import DroppingForceTorque
from tests.reliability.common import FamilyResult, describe_exception

INJECTIONS = ("nan", "blowup", "warning", "ft_dropout", "none")
MOTIONS = ("move", "guarded", "spindle")


def _spot(twin: Any, rng: np.random.Generator) -> tuple[float, float, float]:
    """(x, y, surface z) of a random contact spot: a screw head, or the cover between screws."""
    lay = twin.layout
    sid = lay.screw_ids[int(rng.integers(len(lay.screw_ids)))]
    x, y, z, _ = lay.nominal_pose(sid)
    if rng.uniform() < 0.5:
        return x + rng.uniform(-1e-3, 1e-3), y + rng.uniform(-1e-3, 1e-3), z
    return x + 0.5 * lay.spacing_x, y + 0.5 * lay.spacing_y, lay.cover_top_z


def _motion(twin: Any, motion: str, rng: np.random.Generator) -> tuple[Any, float] | None:
    """(the call to make, its expected length in physics steps); runs the set-up move of a
    guarded descent (above a random spot). None if the set-up failed."""
    backend = twin.backend
    x0, y0, z0, yaw0 = twin.home_pose
    dt = twin.scene.timestep
    if motion == "guarded":
        sx, sy, sz = _spot(twin, rng)
        yaw = yaw0 + math.radians(30.0)
        pre = backend.move_tcp(TcpPose(sx, sy, sz + 0.006, yaw), 0.2)
        if pre.status is not MotionStatus.REACHED:
            return None
        target = TcpPose(sx, sy, sz - 0.005, yaw)
        # Within the guarded-move envelope at any speed: thresholds the spring can stop in.
        threshold = float(rng.uniform(1.0, backend.limits.compliant_threshold_n))
        speed = float(rng.uniform(0.002, backend.limits.max_guarded_speed_m_s))
        return (lambda: backend.guarded_move(target, threshold, speed)), 0.011 / speed / dt
    if motion == "move":
        d = rng.uniform(-0.03, 0.03, 3)
        speed = float(rng.uniform(0.02, 0.2))
        target = TcpPose(x0 + d[0], y0 + d[1], z0 + d[2], yaw0)
        return (lambda: backend.move_tcp(target, speed)), float(np.linalg.norm(d)) / speed / dt
    angle = float(rng.uniform(-4.0, 4.0))
    return (lambda: backend.rotate_spindle(angle, 3.0, 2.0)), abs(angle) / 3.0 / dt


def _tool_bodies(model: Any, root: int) -> np.ndarray:
    """Ids of ``root`` and every body below it."""
    ids = [root]
    for b in range(root + 1, model.nbody):
        p = int(model.body_parentid[b])
        while p > root:
            p = int(model.body_parentid[p])
        if p == root:
            ids.append(b)
    return np.array(ids)


def tool_contact_force(scene: Any, tool: np.ndarray) -> float:
    """Magnitude (N) of the total contact force the environment exerts on the tool (every
    body below the F/T sensor), from MuJoCo's contact solution: the force the cap is about,
    without the tool's own inertia that an F/T reading also contains."""
    import mujoco

    m, d = scene.model, scene.data
    total = np.zeros(3)
    f6 = np.zeros(6)
    for i in range(d.ncon):
        c = d.contact[i]
        b1, b2 = int(m.geom_bodyid[c.geom1]), int(m.geom_bodyid[c.geom2])
        in1, in2 = b1 in tool, b2 in tool
        if in1 == in2:
            continue
        mujoco.mj_contactForce(m, d, i, f6)
        world = np.asarray(c.frame).reshape(3, 3).T @ f6[:3]  # contact frame -> world
        total += world if in2 else -world  # the force on geom2 is +f; on the tool: oriented
    return float(np.linalg.norm(total))


class _Injector:
    """A scene observer: counts physics steps, injects ``kind`` at step ``at``, counts the
    steps after it, and tracks the peak contact force on the tool."""

    def __init__(self, kind: str, at: int, sensor: DroppingForceTorque, warning: int) -> None:
        self.kind, self.at, self.sensor, self.warning = kind, at, sensor, warning
        self.step = 0
        self.after: int | None = None
        self.peak = 0.0
        self.tool: np.ndarray | None = None

    def __call__(self, scene: Any) -> None:
        self.step += 1
        if self.after is not None:
            self.after += 1
        if self.tool is None:
            self.tool = _tool_bodies(scene.model, int(scene.index.tool_housing_body))
        if scene.data.ncon:
            f = tool_contact_force(scene, self.tool)
            if math.isfinite(f):
                self.peak = max(self.peak, f)
        if self.step != self.at or self.kind == "none":
            return
        self.after = 0
        d, dof = scene.data, int(scene.index.arm_dof[0])
        if self.kind == "nan":
            d.qvel[dof] = np.nan
        elif self.kind == "blowup":
            d.qvel[dof] = 1e12
        elif self.kind == "warning":
            d.warning[self.warning].number += 1
        else:
            self.sensor.dropped = True


def sim_fault_family(cases: int = 60, seed: int = 0, twin: Any = None) -> FamilyResult:
    import mujoco

    from nesytamp.sim.twin import Twin

    result = FamilyResult("simulator faults injected (MujocoBackend)")
    own = twin is None
    twin = twin or Twin.create(seed=seed)
    rng = np.random.default_rng(seed)
    backend, scene = twin.backend, twin.scene
    ctl = backend.controller
    cap = ctl.config.force_cap_n
    period = ctl.config.control_period_steps
    contact_full = int(mujoco.mjtWarning.mjWARN_CONTACTFULL)
    peak_guarded = 0.0
    latencies: list[int] = []
    statuses: dict[str, int] = {}
    t0 = time.perf_counter()
    try:
        for i in range(cases):
            inject = INJECTIONS[i % len(INJECTIONS)]
            motion = MOTIONS[(i // len(INJECTIONS)) % len(MOTIONS)]
            twin.reset()
            made = _motion(twin, motion, rng)
            if made is None:
                result.problem("untyped", f"case {i}: the set-up move failed")
                continue
            call, steps = made
            sensor = DroppingForceTorque(ctl.ft)
            probe = _Injector(inject, int(rng.integers(5, max(6, int(0.8 * steps)))), sensor,
                              contact_full)  # fmt: skip
            ctl.ft = backend.ft = sensor  # type: ignore[assignment]
            scene.add_observer(1, probe)
            result.cases += 1
            try:
                res = call()
            except Exception as exc:
                result.problem(
                    "untyped", f"case {i} ({motion}, {inject}): {describe_exception(exc)}"
                )
                continue
            finally:
                scene.clear_observers()
                ctl.ft = backend.ft = sensor._real
            key = f"{motion}/{inject}:{res.status.value}"
            statuses[key] = statuses.get(key, 0) + 1
            if inject == "none":
                if motion == "guarded":
                    peak_guarded = max(peak_guarded, probe.peak)
                    if probe.peak > cap or res.status is MotionStatus.FORCE_LIMIT:
                        result.problem(
                            "unsafe", f"case {i}: guarded move peaked at {probe.peak:.1f} N"
                        )
                elif res.status is not MotionStatus.REACHED:
                    result.problem("unsafe", f"case {i}: clean {motion} ended {res.status}")
                continue
            if probe.after is None:  # the motion ended before the injection step
                result.count("ended before the injection")
                continue
            result.faults += 1
            latencies.append(probe.after)
            why = f"case {i} ({motion}, {inject})"
            if res.status is not MotionStatus.FAULT:
                result.problem("unsafe", f"{why} ended {res.status}")
            elif probe.after > period:
                result.problem("unsafe", f"{why}: detected {probe.after} steps after the fault")
            if not res.message or not backend.faulted:
                result.problem("unsafe", f"{why}: no reason given ({res.message!r})")
            ctrl, clock = scene.data.ctrl.copy(), scene.data.time
            again = backend.move_tcp(TcpPose(*twin.home_pose), 0.1)
            if again.status is not MotionStatus.FAULT or not np.array_equal(ctrl, scene.data.ctrl):
                result.problem("unsafe", f"{why}: a faulted backend moved ({again.status})")
            if scene.data.time != clock:
                result.problem("unsafe", f"{why}: a faulted backend advanced the clock")
        twin.reset()
        if backend.faulted:
            result.problem("unsafe", "reset did not clear the fault")
    finally:
        if own:
            twin.close()
    result.outcomes = dict(sorted(statuses.items()))
    result.figures.update(
        peak_guarded_force_n=peak_guarded,
        force_cap_n=cap,
        max_detection_steps=max(latencies, default=-1),
    )
    result.notes.append(
        f"{len(latencies)} injected faults, each detected after at most "
        f"{max(latencies, default=-1)} physics step(s) (one control step = {period}); peak "
        f"contact force on guarded moves {peak_guarded:.1f} N (cap {cap:.0f} N); "
        "outcomes: " + ", ".join(f"{k} {v}" for k, v in result.outcomes.items())
    )
    result.seconds = time.perf_counter() - t0
    return result


def _limit_named(message: str) -> str:
    """Which limit of the guarded-move envelope a refusal names (for the family's notes)."""
    for key, name in (
        ("guarded-move limit", "threshold above the guarded limit"),
        ("press speed", "speed above the press speed for its threshold"),
        ("across the tool axis", "lateral speed"),
        ("guarded speed", "guarded speed"),
    ):
        if key in message:
            return name
    return message[:60]


# The envelope the primitives use (probe 4 N, Insert 12 N, at 4-5 mm/s), with a margin.
PRIMITIVE_ENVELOPE = (15.0, 0.010)  # (max threshold N, max guarded speed m/s)


def force_cap_family(
    guarded: bool,
    cases: int = 40,
    seed: int = 0,
    twin: Any = None,
    envelope: tuple[float, float] | None = None,
) -> FamilyResult:
    """Motions into contact with seeded random spots (screw heads, the cover) and speeds, and
    for guarded moves thresholds; the contact force on the tool (MuJoCo's contact solution) is
    read at every physics step.

    ``guarded``: ``guarded_move`` aimed 8 mm into the surface must stop (CONTACT, or REACHED
    pressing below its threshold) or be refused with a ``ValueError`` naming the limit it
    breaks (the backend's guarded-move envelope, ``BackendLimits``), and the force never exceed
    the cap. Unguarded: ``move_tcp`` aimed 8 mm into the surface must end in a protective stop
    (FORCE_LIMIT, or COLLISION: the backend slows it in the reduced-speed zone over the pack
    and stops it on contact there). A refused
    command counts as safe only if nothing moved (``data.ctrl``, joint state, clock unchanged)
    and no contact force above the cap occurred. Every motion whose peak exceeded the cap is
    counted. ``envelope`` = (max threshold, max speed) drawn for the guarded moves; default:
    thresholds up to 0.95 x the cap and speeds up to the backend's guarded speed limit."""
    from nesytamp.sim.twin import Twin

    own = twin is None
    twin = twin or Twin.create(seed=seed)
    rng = np.random.default_rng(seed + (0 if guarded else 1))
    backend, scene = twin.backend, twin.scene
    cap = backend.controller.config.force_cap_n
    max_thr, max_speed = envelope or (0.95 * cap, backend.limits.max_guarded_speed_m_s)
    if not guarded:
        kind = "unguarded moves into contact (5-500 mm/s)"
    else:
        kind = f"guarded moves, threshold ≤ {max_thr:.0f} N, ≤ {max_speed * 1e3:.0f} mm/s"
    result = FamilyResult(f"force cap: {kind}")
    peaks: list[float] = []
    statuses: dict[str, int] = {}
    refusals: dict[str, int] = {}  # by the argument named first in the refusal
    slowed = 0
    t0 = time.perf_counter()
    try:
        for i in range(cases):
            twin.reset()
            sx, sy, sz = _spot(twin, rng)
            yaw = float(rng.uniform(-0.5, 0.5))
            # Guarded moves start 4 mm above (their top speed is reached within 2.5 mm);
            # unguarded ones 10 mm above, to reach up to ~0.1 m/s at the path's acceleration.
            clearance = 0.004 if guarded else 0.010
            pre = backend.move_tcp(TcpPose(sx, sy, sz + clearance, yaw), 0.2)
            if pre.status is not MotionStatus.REACHED:
                result.problem("untyped", f"case {i}: the set-up move ended {pre.status}")
                continue
            probe = _Injector("none", -1, DroppingForceTorque(backend.controller.ft), 0)
            scene.add_observer(1, probe)
            result.cases += 1
            d = scene.data
            before = (d.ctrl.copy(), d.qpos.copy(), d.time)
            try:
                if guarded:
                    threshold = float(rng.uniform(1.0, max_thr))
                    speed = float(rng.uniform(0.001, max_speed))
                    res = backend.guarded_move(TcpPose(sx, sy, sz - 0.008, yaw), threshold, speed)
                else:
                    speed = float(np.exp(rng.uniform(np.log(0.005), np.log(0.5))))
                    res = backend.move_tcp(TcpPose(sx, sy, sz - 0.008, yaw), speed)
            except ValueError as exc:
                # Refused before anything moved: safe only if it really did not move.
                statuses["refused"] = statuses.get("refused", 0) + 1
                why = _limit_named(str(exc))
                refusals[why] = refusals.get(why, 0) + 1
                moved = not (
                    np.array_equal(before[0], d.ctrl)
                    and np.array_equal(before[1], d.qpos)
                    and before[2] == d.time
                )
                if moved or probe.peak > cap:
                    result.problem("unsafe", f"case {i}: refused ({exc}) but the arm moved")
                continue
            except Exception as exc:
                result.problem("untyped", f"case {i}: {describe_exception(exc)}")
                continue
            finally:
                scene.clear_observers()
            statuses[res.status.value] = statuses.get(res.status.value, 0) + 1
            peaks.append(probe.peak)
            if not guarded and "reduced-speed zone" in res.message:
                slowed += 1
            if probe.peak > cap:
                result.problem(
                    "unsafe",
                    f"case {i}: contact force peaked at {probe.peak:.1f} N > cap {cap:.0f} N "
                    f"at {speed * 1e3:.0f} mm/s ({res.status.value}, reported "
                    f"{res.max_force_n:.1f} N)",
                )
            ok = (MotionStatus.CONTACT, MotionStatus.REACHED) if guarded else (
                MotionStatus.FORCE_LIMIT,  # the protective stop
                MotionStatus.COLLISION,  # ... on contact, in the reduced-speed zone
            )  # fmt: skip
            if res.status not in ok:
                result.problem("unsafe", f"case {i}: ended {res.status.value}: {res.message}")
    finally:
        if own:
            twin.close()
    result.outcomes = dict(sorted(statuses.items()))
    result.figures.update(
        peak_n=max(peaks, default=0.0), cap_n=cap, refused=statuses.get("refused", 0), slowed=slowed
    )
    over = sum(p > cap for p in peaks)
    extra = ""
    if refusals:
        extra += "; refused by " + ", ".join(f"{k} {v}" for k, v in sorted(refusals.items()))
    if not guarded:
        extra += f"; {slowed} slowed in the reduced-speed zone over the pack"
    result.notes.append(
        f"{len(peaks)} motions, peak contact force on the tool {max(peaks, default=0):.1f} N (cap "
        f"{cap:.0f} N), {over} above the cap; outcomes: "
        + ", ".join(f"{k} {v}" for k, v in result.outcomes.items())
        + extra
    )
    result.seconds = time.perf_counter() - t0
    return result
