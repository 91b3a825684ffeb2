"""Digital twin: physics steps/s, wrist RGB-D frame cost, one complete scripted removal.

Everything single-threaded (MuJoCo steps on one core; torch is not involved and is set to one
thread anyway). Figures:

- *physics*: ``mj_step`` alone and ``Scene.step`` (``mj_step`` + the pack's ``after_step`` hook)
  on the full cell, at rest (no contact) and with the socket engaged on a turning screw (the
  costliest phase: ~30 socket-head contacts);
- *RGB-D*: one wrist frame (128 x 128, RGB + metric depth + sensor noise) = what
  ``capture_rgbd`` costs beyond its 1/30 s of held robot time;
- *removal*: ``scripted_removal`` from the oracle pose (approach, touch, hex-angle search
  turn, seat, breakaway, 6.5 turns at 2 turns/s, lift), wall time and real-time factor =
  robot seconds / wall seconds, for every screw of the pack; and where the wall time goes
  (physics + pack hook vs the Python controller).
"""

from __future__ import annotations

import math
import os
import statistics
import time

import numpy as np
import torch

from nesytamp.execution.backend import TcpPose
from nesytamp.sim.rendering import add_noise
from nesytamp.sim.scripted import RemovalPlan, scripted_removal
from nesytamp.sim.twin import Twin

RTF_BUDGET = 20.0


def _per_step(fn, n: int) -> float:
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return (time.perf_counter() - t) / n


def _physics(twin: Twin, n: int = 3000) -> tuple[float, float]:
    """(µs per mj_step, µs per Scene.step) from the current state, restored afterwards."""
    import mujoco  # after nesytamp.sim, which selects the headless GL backend first

    m, d = twin.scene.model, twin.scene.data
    saved = mujoco.MjData(m)
    mujoco.mj_copyData(saved, m, d)
    raw = _per_step(lambda: mujoco.mj_step(m, d), n)
    mujoco.mj_copyData(d, m, saved)
    full = _per_step(lambda: twin.scene.step(1), n)
    mujoco.mj_copyData(d, m, saved)
    return raw * 1e6, full * 1e6


def run() -> str:
    torch.set_num_threads(1)
    load = os.getloadavg()[0]
    twin = Twin.create(seed=0)
    b, o = twin.backend, twin.oracle
    model = twin.scene.model

    # --- physics at rest and while unscrewing ------------------------------------------------
    twin.new_task(0, "s1")
    rest_raw, rest_full = _physics(twin)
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
    turn_raw, turn_full = _physics(twin, 2000)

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
    inner = {"s": 0.0}
    plain_step = twin.scene.step

    def timed_step(n: int = 1) -> None:
        t = time.perf_counter()
        plain_step(n)
        inner["s"] += time.perf_counter() - t

    twin.scene.step = timed_step
    rows = []
    for k, sid in enumerate(twin.layout.screw_ids):
        twin.new_task(k, sid)
        steps0 = round(twin.scene.time / twin.scene.timestep)
        t = time.perf_counter()
        rep = scripted_removal(b, o.screw_pose(sid))
        wall = time.perf_counter() - t
        nsteps = round(twin.scene.time / twin.scene.timestep) - steps0
        rows.append((sid, rep.ok and o.is_removed(sid), rep.sim_seconds, wall, nsteps))
    twin.scene.step = plain_step
    twin.close()

    sims = [r[2] for r in rows]
    walls = [r[3] for r in rows]
    rtfs = [r[2] / r[3] for r in rows]
    total_steps = sum(r[4] for r in rows)
    us_per_step = sum(walls) / total_steps * 1e6
    med = statistics.median(rtfs)
    cone = "elliptic" if model.opt.cone == 1 else "pyramidal"
    step_share = inner["s"] / sum(walls)
    lines = [
        "## Digital twin: physics, RGB-D, complete removal",
        "",
        f"Full cell: {model.nbody} bodies, {model.nv} DoF, {model.ngeom} geoms, timestep "
        f"{model.opt.timestep * 1e3:.1f} ms, implicitfast, {cone} friction cones; controller at "
        f"{1.0 / (b.controller.dt):.0f} Hz; one core (1-min load average of the 2-core "
        f"machine when this ran: {load:.1f}; figures scale with it).",
        "",
        "| physics | µs/step (mj_step) | µs/step (+ pack hook) | steps/s (+ hook) |",
        "|---|---:|---:|---:|",
        f"| at rest, no contact | {rest_raw:.1f} | {rest_full:.1f} | {1e6 / rest_full:,.0f} |",
        f"| socket engaged, screw turning ({ncon} contacts) | {turn_raw:.1f} | "
        f"{turn_full:.1f} | {1e6 / turn_full:,.0f} |",
        "",
        f"Wrist RGB-D frame ({cam.width}x{cam.height}, RGB + metric depth + noise, EGL/Mesa "
        f"software, no shadows): median {statistics.median(frame_ms):.2f} ms, "
        f"p95 {float(np.percentile(frame_ms, 95)):.2f} ms.",
        "",
        "Scripted removal from the oracle pose (approach, touch, hex-angle search turn, seat, "
        "breakaway, "
        f"{plan.unscrew_turns} turns at {plan.unscrew_speed_rad_s / (2 * math.pi):.0f} turns/s, "
        f"lift), every screw of the default pack:",
        "",
        "| screw | removed | robot time (s) | wall (s) | real-time factor |",
        "|---|---|---:|---:|---:|",
    ]
    for sid, ok, sim, wall, _ in rows:
        lines.append(
            f"| {sid} | {'yes' if ok else 'NO'} | {sim:.2f} | {wall:.3f} | {sim / wall:.1f} |"
        )
    lines += [
        "",
        f"Median real-time factor {med:.1f}x (budget ≥ {RTF_BUDGET:.0f}x: "
        f"{'within' if med >= RTF_BUDGET else 'NOT within'}); mean robot time per removal "
        f"{statistics.mean(sims):.2f} s, mean wall {statistics.mean(walls):.3f} s. Per 1 ms "
        f"physics step {us_per_step:.0f} µs of wall time: {us_per_step * step_share:.0f} µs "
        f"inside `Scene.step` (mj_step + the pack's `after_step` hook, measured in the loop), "
        f"{us_per_step * (1 - step_share):.0f} µs in the Python controller (IK, F/T model, "
        "safety checks, logging; 500 Hz, i.e. every second step).",
    ]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(run())
