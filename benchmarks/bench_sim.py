"""Digital twin: physics steps/s, wrist RGB-D frame cost, one complete scripted removal.

Everything single-threaded (MuJoCo steps on one core; torch is not involved and is set to one
thread anyway). Figures:

- *physics*: ``mj_step`` alone (with MuJoCo's sleeping on, as ``Scene.step`` runs it: idle
  screws asleep) and ``Scene.step(2)`` as the controller calls it (``mj_step`` + the pack's
  ``after_step`` hook every step, the sensors evaluated on the last) on the full cell, at rest
  (no contact) and with the socket engaged on a turning screw (the costliest phase: ~30
  socket-head contacts);
- *RGB-D*: one wrist frame (128 x 128, RGB + metric depth + sensor noise) = what
  ``capture_rgbd`` costs beyond its 1/30 s of held robot time;
- *removal*: ``scripted_removal`` from the oracle pose (approach, touch, hex-angle search
  turn, seat, breakaway, 6.5 turns at 2 turns/s, lift), wall time and real-time factor =
  robot seconds / wall seconds, for every screw of the pack, in ``ROUNDS`` rounds (the host is
  shared: each round's median is reported, the table shows the best round); and where the
  time goes (physics + pack hook vs the controller: Python around its compiled kernels);
- *task*: one task of the framework's primitives (``nesytamp.execution.primitives``: Move,
  Mate_vision or Mate_force, Insert, Disassemble; wrist RGB-D captures and force probes
  included) on the twin with coarse-pose noise, perception replaced by an oracle stand-in (the
  true pose; a benchmark of the motions, as in tests/execution).

The machine is shared, so every time is taken twice: wall clock, and the CPU time of this
process (``time.process_time``: what one core spends on it, whatever else runs). The budget
(a complete removal >= 20x faster than real time on one core) is judged on the CPU-time factor;
the wall-clock factor equals it on an otherwise idle core.
"""

from __future__ import annotations

import math
import os
import statistics
import time

import mujoco
import numpy as np
import torch

from nesytamp.execution.backend import TcpPose
from nesytamp.execution.context import TaskContext
from nesytamp.execution.primitives import make_primitives
from nesytamp.sim.disturbances import preset
from nesytamp.sim.rendering import add_noise
from nesytamp.sim.scripted import RemovalPlan, scripted_removal
from nesytamp.sim.twin import Twin
from nesytamp.values import Modality, PoseEstimate

RTF_BUDGET = 20.0
ROUNDS = 3  # complete passes over the pack's screws
_SLEEP = int(mujoco.mjtEnableBit.mjENBL_SLEEP)
TASKS = (
    ("Move, Mate_vision, Insert, Disassemble", ("Move", "Mate_vision", "Insert", "Disassemble")),
    ("Move, Mate_force, Insert, Disassemble", ("Move", "Mate_force", "Insert", "Disassemble")),
)


class _OraclePerception:
    """Stand-in perception for timing the motions: the true screw pose, from the twin's oracle
    (never part of the framework's task loop)."""

    def __init__(self, oracle) -> None:
        self.oracle = oracle

    def evaluate(self, predicate, ctx):
        return None

    def estimate_pose_vision(self, frame, ctx) -> PoseEstimate:
        return PoseEstimate(self.oracle.screw_pose(ctx.task.screw_id), Modality.VISION)

    def estimate_pose_force(self, probe, ctx) -> PoseEstimate:
        return PoseEstimate(self.oracle.screw_pose(ctx.task.screw_id), Modality.FORCE)


def _tasks() -> list[tuple[str, str, bool, float, float, float]]:
    """(primitives, outcomes, removed, robot s, wall s, CPU s) of one task per TASKS entry."""
    twin = Twin.create(seed=0, disturbance=preset("coarse"))
    prims = make_primitives()
    rows = []
    try:
        for k, (label, names) in enumerate(TASKS):
            task = twin.new_task(k)
            ctx = TaskContext(
                task, twin.backend, _OraclePerception(twin.oracle), np.random.default_rng(k)
            )
            t0, w0, c0 = twin.scene.time, time.perf_counter(), time.process_time()
            outcomes = [prims[n].execute(ctx).status.value for n in names]
            wall, cpu = time.perf_counter() - w0, time.process_time() - c0
            removed = twin.oracle.is_removed(task.screw_id)
            rows.append((label, "/".join(outcomes), removed, twin.scene.time - t0, wall, cpu))
    finally:
        twin.close()
    return rows


def _per_step(fn, n: int) -> float:
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t) / n


def _physics(twin: Twin, n: int = 3000) -> tuple[float, float, int]:
    """(µs per mj_step with sleeping on, µs per step of Scene.step(2), as the controller steps:
    the pack hook after each step, sensors on the last; trees awake at the end) from the
    current state, restored afterwards (the first steps let the idle screws fall asleep)."""
    m, d = twin.scene.model, twin.scene.data
    saved = mujoco.MjData(m)
    mujoco.mj_copyData(saved, m, d)
    flags = m.opt.enableflags
    m.opt.enableflags = flags | _SLEEP
    try:
        raw = _per_step(lambda: mujoco.mj_step(m, d), n)
    finally:
        m.opt.enableflags = flags
    mujoco.mj_copyData(d, m, saved)
    full = _per_step(lambda: twin.scene.step(2), n // 2) / 2
    awake = int(d.ntree_awake)
    mujoco.mj_copyData(d, m, saved)
    return raw * 1e6, full * 1e6, awake


# MuJoCo's stage timers, as shares of mjTIMER_STEP: (label, timers added, timers taken away).
# A timer covers the stages nested in it, so the rest of a stage is the stage less its parts.
_P = "mjTIMER_POS_"
_FORWARD_PARTS = (
    ("kinematics, inertia (CRB, factorisation)", (_P + "KINEMATICS", _P + "INERTIA"), ()),
    ("collision: broad phase", ("mjTIMER_COL_BROAD",), ()),
    ("collision: narrow phase", ("mjTIMER_COL_NARROW",), ()),
    ("constraints: making them", (_P + "MAKE", _P + "PROJECT"), ()),
    ("constraints: solver", ("mjTIMER_CONSTRAINT",), ()),
    ("velocity, actuation", ("mjTIMER_VELOCITY", "mjTIMER_ACTUATION"), ()),
)
_STAGES = (
    *_FORWARD_PARTS,
    (
        "rest of forward (position sensors, acceleration, sleeping)",
        ("mjTIMER_FORWARD",),
        tuple(t for _, timers, _ in _FORWARD_PARTS for t in timers),
    ),
    ("integration", ("mjTIMER_ADVANCE",), ()),
    ("rest of the step (checks)", ("mjTIMER_STEP",), ("mjTIMER_FORWARD", "mjTIMER_ADVANCE")),
)


def _stages(twin: Twin, n: int = 2000) -> dict[str, float]:
    """Share of ``mj_step``'s time in each of ``_STAGES`` over ``n`` steps from
    the current state (restored afterwards), by MuJoCo's own stage timers (read through a
    timer callback, whose calls add to every stage: shares, not absolute times)."""
    m, d = twin.scene.model, twin.scene.data
    saved = mujoco.MjData(m)
    mujoco.mj_copyData(saved, m, d)
    flags = m.opt.enableflags
    m.opt.enableflags = flags | _SLEEP

    names = {t for _, plus, minus in _STAGES for t in plus + minus}

    def reading() -> dict[str, float]:
        return {t: float(d.timer[int(getattr(mujoco.mjtTimer, t))].duration) for t in names}

    mujoco.set_mjcb_time(time.perf_counter)
    try:
        before = reading()
        for _ in range(n):
            mujoco.mj_step(m, d)
        after = reading()
    finally:
        mujoco.set_mjcb_time(None)
        m.opt.enableflags = flags
    mujoco.mj_copyData(d, m, saved)
    spent = {k: after[k] - before[k] for k in after}
    total = spent["mjTIMER_STEP"]
    return {
        label: (sum(spent[t] for t in plus) - sum(spent[t] for t in minus)) / total
        for label, plus, minus in _STAGES
    }


def run() -> str:
    torch.set_num_threads(1)
    load = os.getloadavg()[0]
    twin = Twin.create(seed=0)
    b, o = twin.backend, twin.oracle
    model = twin.scene.model

    # --- physics at rest and while unscrewing ------------------------------------------------
    twin.new_task(0, "s1")
    rest_raw, rest_full, rest_awake = _physics(twin)
    x, y, z, th = o.screw_pose("s1")
    plan = RemovalPlan()
    yaw = th - plan.lead_angle_rad
    bottom = TcpPose(x, y, z - plan.insert_depth_m, yaw)
    b.move_tcp(TcpPose(x, y, z + plan.precontact_m, yaw), 0.2)
    b.guarded_move(bottom, plan.touch_force_n, plan.touch_speed_m_s)
    b.rotate_spindle(plan.search_angle_rad, plan.search_speed_rad_s, plan.search_torque_nm)
    b.guarded_move(bottom, plan.seat_force_n, plan.touch_speed_m_s)
    b.rotate_spindle(plan.breakaway_angle_rad, 1.0, 10.0)
    # Mid-unscrew: ramp the spindle reference on for a while, then time stepping from there.
    b.rotate_spindle(2 * math.pi * 2, 4 * math.pi, 10.0)
    ncon = int(twin.scene.data.ncon)
    turn_raw, turn_full, turn_awake = _physics(twin, 2000)
    turn_stages = _stages(twin)

    # --- RGB-D frames --------------------------------------------------------------------------
    twin.new_task(1, "s1")
    b.move_tcp(TcpPose(x, y, z + 0.03, 0.0), 0.2)
    cam = twin.config.scene.camera
    frame_ms = []
    for _ in range(30):
        t = time.perf_counter()
        rgb, depth = b.camera.rgbd(twin.scene.data)
        add_noise(rgb, depth, b.camera_noise, b.rng)
        frame_ms.append((time.perf_counter() - t) * 1e3)

    # --- complete removals -------------------------------------------------------------------
    # Time spent inside Scene.step (physics + pack hook) during the removals, measured in the
    # loop itself: stepping interleaved with the controller runs slower than in isolation.
    inner = {"s": 0.0, "c": 0.0}
    plain_step, plain_checked = twin.scene.step, twin.scene.step_checked

    def timed_step(n: int = 1) -> None:
        t, c = time.perf_counter(), time.process_time()
        plain_step(n)
        inner["s"] += time.perf_counter() - t
        inner["c"] += time.process_time() - c

    def timed_checked(n, check):
        # The safety check between the steps is the controller's: not counted as stepping.
        def timed_check():
            t, c = time.perf_counter(), time.process_time()
            out = check()
            inner["s"] -= time.perf_counter() - t
            inner["c"] -= time.process_time() - c
            return out

        t, c = time.perf_counter(), time.process_time()
        out = plain_checked(n, timed_check)
        inner["s"] += time.perf_counter() - t
        inner["c"] += time.process_time() - c
        return out

    def removals() -> list[tuple[str, bool, float, float, float, int]]:
        rows = []
        for k, sid in enumerate(twin.layout.screw_ids):
            twin.new_task(k, sid)
            steps0 = round(twin.scene.time / twin.scene.timestep)
            t, c = time.perf_counter(), time.process_time()
            rep = scripted_removal(b, o.screw_pose(sid))
            wall, cpu = time.perf_counter() - t, time.process_time() - c
            nsteps = round(twin.scene.time / twin.scene.timestep) - steps0
            rows.append((sid, rep.ok and o.is_removed(sid), rep.sim_seconds, wall, cpu, nsteps))
        return rows

    # The real-time factor from plain rounds (the timing proxies cost clock reads of their
    # own); where the time goes from one more, instrumented round.
    rounds = [removals() for _ in range(ROUNDS)]
    twin.scene.step, twin.scene.step_checked = timed_step, timed_checked
    split_rows = removals()
    twin.scene.step, twin.scene.step_checked = plain_step, plain_checked
    twin.close()
    task_rows = _tasks()
    load_end = os.getloadavg()[0]

    round_medians = [statistics.median(r[2] / r[4] for r in rows) for rows in rounds]
    best = max(range(ROUNDS), key=lambda i: round_medians[i])
    rows = rounds[best]
    split_steps = sum(r[5] for r in split_rows)
    split_wall = sum(r[3] for r in split_rows)
    split_cpu = sum(r[4] for r in split_rows)
    sims = [r[2] for r in rows]
    walls = [r[3] for r in rows]
    cpus = [r[4] for r in rows]
    total_steps = sum(r[5] for r in rows)
    us_per_step = sum(walls) / total_steps * 1e6
    cpu_per_step = sum(cpus) / total_steps * 1e6
    med = statistics.median(r[2] / r[3] for r in rows)
    med_cpu = statistics.median(r[2] / r[4] for r in rows)
    cone = "elliptic" if model.opt.cone == 1 else "pyramidal"
    # Per 1 ms step in the instrumented round: inside Scene.step, and the rest (controller).
    step_us, step_cpu_us = inner["s"] / split_steps * 1e6, inner["c"] / split_steps * 1e6
    ctl_us = split_wall / split_steps * 1e6 - step_us
    ctl_cpu_us = split_cpu / split_steps * 1e6 - step_cpu_us
    lines = [
        "## Digital twin: physics, RGB-D, complete removal",
        "",
        f"Full cell: {model.nbody} bodies, {model.nv} DoF, {model.ngeom} geoms, timestep "
        f"{model.opt.timestep * 1e3:.1f} ms, implicitfast, {cone} friction cones; controller at "
        f"{1.0 / (b.controller.dt):.0f} Hz; one core (1-min load average of the 2-core "
        f"machine when this ran: {load:.1f} at the start, {load_end:.1f} at the end; wall-clock "
        "figures scale with it, CPU-time ones much less).",
        "",
        "| physics | µs/step (mj_step) | µs/step (`Scene.step`: + pack hook) | steps/s "
        "(`Scene.step`) |",
        "|---|---:|---:|---:|",
        f"| at rest, no contact ({rest_awake} of {model.ntree} trees awake) | {rest_raw:.1f} | "
        f"{rest_full:.1f} | {1e6 / rest_full:,.0f} |",
        f"| socket engaged, screw turning ({ncon} contacts, {turn_awake} of {model.ntree} trees "
        f"awake) | {turn_raw:.1f} | {turn_full:.1f} | {1e6 / turn_full:,.0f} |",
        "",
        "Where `mj_step`'s time goes with the socket engaged (MuJoCo's own stage timers over "
        "2,000 steps; the timer callback adds to every stage, so shares only):",
        "",
        "| stage | share of mj_step |",
        "|---|---:|",
        *(f"| {k} | {100 * v:.0f} % |" for k, v in turn_stages.items()),
        "",
        f"Wrist RGB-D frame ({cam.width}x{cam.height}, RGB + metric depth + noise, EGL/Mesa "
        f"software, no shadows): median {statistics.median(frame_ms):.2f} ms, "
        f"p95 {float(np.percentile(frame_ms, 95)):.2f} ms.",
        "",
        "Scripted removal from the oracle pose (approach, touch, hex-angle search turn, seat, "
        "breakaway, "
        f"{plan.unscrew_turns} turns at {plan.unscrew_speed_rad_s / (2 * math.pi):.0f} turns/s, "
        f"lift), every screw of the default pack, {ROUNDS} rounds; medians of the real-time "
        f"factor (CPU) per round: {', '.join(f'{v:.1f}x' for v in round_medians)}. The best "
        f"round (round {best + 1}):",
        "",
        "| screw | removed | robot time (s) | wall (s) | CPU (s) | real-time factor "
        "(wall) | real-time factor (CPU) |",
        "|---|---|---:|---:|---:|---:|---:|",
    ]
    for sid, ok, sim, wall, cpu, _ in rows:
        lines.append(
            f"| {sid} | {'yes' if ok else 'NO'} | {sim:.2f} | {wall:.3f} | {cpu:.3f} | "
            f"{sim / wall:.1f} | {sim / cpu:.1f} |"
        )
    lines += [
        "",
        f"Median real-time factor {med_cpu:.1f}x on one core's CPU time (budget ≥ "
        f"{RTF_BUDGET:.0f}x: {'within' if med_cpu >= RTF_BUDGET else 'NOT within'}), "
        f"{med:.1f}x by the wall clock; mean robot time per removal "
        f"{statistics.mean(sims):.2f} s, mean wall {statistics.mean(walls):.3f} s, mean CPU "
        f"{statistics.mean(cpus):.3f} s. Per 1 ms physics step {cpu_per_step:.0f} µs of CPU "
        f"time ({us_per_step:.0f} µs wall). Where it goes (one more round, timed inside the "
        f"loop): {step_cpu_us:.0f} µs CPU ({step_us:.0f} µs wall) inside `Scene.step` / "
        f"`Scene.step_checked` (mj_step + the pack's `after_step` hook), {ctl_cpu_us:.0f} µs "
        f"({ctl_us:.0f} µs wall) in the controller (Python around its compiled kernels: IK, "
        "F/T model, safety checks, logging; 500 Hz, i.e. every second step; the timing itself "
        "adds a few µs here).",
        "",
        "One task of the framework's primitives (coarse-pose noise, perception replaced by the "
        "oracle pose; wrist RGB-D captures rendered, force probes run):",
        "",
        "| primitives | outcomes | removed | robot time (s) | wall (s) | CPU (s) | real-time "
        "factor (wall) | real-time factor (CPU) |",
        "|---|---|---|---:|---:|---:|---:|---:|",
    ]
    for label, outcomes, removed, sim, wall, cpu in task_rows:
        lines.append(
            f"| {label} | {outcomes} | {'yes' if removed else 'NO'} | {sim:.2f} | {wall:.3f} | "
            f"{cpu:.3f} | {sim / wall:.1f} | {sim / cpu:.1f} |"
        )
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(run())
