"""A longer physics step: what 2 ms would buy, and what it would change.

The twin steps its physics at 1 ms (``SceneConfig.timestep``) with the controller every second
step (500 Hz). The one lever big enough for a much faster loop is a 2 ms step with the
controller every step (the same 500 Hz): half the ``mj_step`` calls per robot second. This
benchmark runs the scripted removal (``sim.scripted``, from the oracle pose) on every screw of
the default pack, ``ROUNDS`` times, at both steps, in one process, and compares:

- *cost*: CPU time of this process (``time.process_time``) per removal, as a ratio of the two
  steps measured in the same run (the host is shared: a ratio, not an absolute);
- *physics*: whether each screw is removed, the robot time, and each step's peak (contact force
  in N for the motions, spindle torque in N·m for the turns) as a ratio 2 ms / 1 ms per screw;
  judged as issue "Throughput and storage" asks (contact steps only: the median ratio within
  5 %, the 95th percentile of |ratio - 1| within 10 %);
- *why*: MuJoCo clamps every constraint's time constant to at least two steps (its
  ``refsafe``), and the pack's steel contacts, thread, limits and friction are tuned at 2 ms
  (``sim.geometry.STEEL_SOLREF``, ``sim.pack``): at a 2 ms step each is softened to 4 ms.
  Turning that clamp off (``mjDSBL_REFSAFE``) keeps the 2 ms constants at a 2 ms step, but the
  simulation then diverges (MuJoCo reports NaN accelerations 0.13 s into the first removal):
  a 2 ms time constant needs a step well below it.

It decides nothing at run time: the twin stays at 1 ms (``sim.scene``), and the section says
whether a 2 ms step keeps the physics that matters.
"""

from __future__ import annotations

import os
import statistics
import time
from dataclasses import replace

import numpy as np

from nesytamp.sim.scripted import scripted_removal
from nesytamp.sim.twin import Twin, TwinConfig

ROUNDS = 3
STEPS = ((1e-3, 2), (2e-3, 1))  # (physics step s, physics steps per 500 Hz control tick)
CONTACT = ("touch", "find_angle", "seat", "breakaway", "unscrew")  # steps in contact
MEDIAN_TOL, P95_TOL = 0.05, 0.10


def _peak(result) -> float:  # type: ignore[no-untyped-def]
    """A step's peak: contact force (N) of a motion, torque (N·m) of a spindle turn."""
    return float(getattr(result, "max_force_n", None) or getattr(result, "max_torque_nm", 0.0))


def remove_every_screw(twin: Twin) -> list[dict]:
    """One scripted removal (from the oracle pose) of every screw of the twin's pack: per
    removal the screw, whether it came out, its robot time (s), this process's CPU time (s)
    and each step's peak (``_peak``)."""
    b, o = twin.backend, twin.oracle
    rows = []
    for k, sid in enumerate(twin.layout.screw_ids):
        twin.new_task(k, sid)
        c = time.process_time()
        rep = scripted_removal(b, o.screw_pose(sid))
        cpu = time.process_time() - c
        rows.append(
            {
                "screw": sid,
                "removed": rep.ok and o.is_removed(sid),
                "robot_s": rep.sim_seconds,
                "cpu_s": cpu,
                "peaks": {name: _peak(r) for name, r in rep.steps},
            }
        )
    return rows


def contact_ratios(r1: list[dict], r2: list[dict]) -> list[float]:
    """Peak of ``r2`` over that of ``r1``, removal by removal, for the steps in contact."""
    return [
        b["peaks"][s] / a["peaks"][s]
        for a, b in zip(r1, r2, strict=True)
        for s in CONTACT
        if a["peaks"].get(s, 0.0) > 0 and np.isfinite(b["peaks"].get(s, float("nan")))
    ]


def judge(ratios: list[float]) -> tuple[float, float, bool, bool]:
    """(median ratio, 95th percentile of |ratio - 1|, each within its bound)."""
    med = statistics.median(ratios)
    p95 = float(np.percentile([abs(x - 1) for x in ratios], 95))
    return med, p95, abs(med - 1) <= MEDIAN_TOL, p95 <= P95_TOL


def _removals(dt: float, period: int) -> tuple[list[dict], float, float]:
    """Every screw ``ROUNDS`` times at step ``dt``: per removal (screw, removed, robot s, CPU s,
    peaks by step); and the smallest constraint time constant of the model, and MuJoCo's
    floor for it at this step (2 dt)."""
    base = TwinConfig()
    config = replace(
        base,
        scene=replace(base.scene, timestep=dt),
        controller=replace(base.controller, control_period_steps=period),
    )
    twin = Twin(config, 0)
    m = twin.scene.model
    rows = []
    try:
        for _ in range(ROUNDS):
            rows += remove_every_screw(twin)
        # The time constants the model asks for (solref[0] > 0: a time constant, not a
        # stiffness), geoms, joints' limits and friction, equality constraints.
        refs = np.concatenate(
            [m.geom_solref[:, 0], m.jnt_solref[:, 0], m.dof_solref[:, 0], m.eq_solref[:, 0]]
        )
        tc = float(refs[refs > 0].min())
    finally:
        twin.close()
    return rows, tc, 2 * dt


def measure() -> dict:
    load = os.getloadavg()[0]
    runs = {dt: _removals(dt, period) for dt, period in STEPS}
    return {"load": load, "runs": runs}


def format_section(result: dict) -> str:
    (dt1, _), (dt2, _) = STEPS
    r1, tc1, floor1 = result["runs"][dt1]
    r2, tc2, floor2 = result["runs"][dt2]
    cpu1 = statistics.median(r["cpu_s"] for r in r1)
    cpu2 = statistics.median(r["cpu_s"] for r in r2)
    robot1 = statistics.mean(r["robot_s"] for r in r1)
    robot2 = statistics.mean(r["robot_s"] for r in r2)
    steps = list(r1[0]["peaks"])
    lines = [
        "## Physics step: 1 ms against 2 ms",
        "",
        f"`benchmarks/bench_timestep.py`: the scripted removal from the oracle pose on every "
        f"screw of the default pack, {ROUNDS} rounds, at the twin's 1 ms step (controller every "
        "second step) and at 2 ms (controller every step: the same 500 Hz), in one process "
        f"(1-min load average {result['load']:.1f} at the start; the cost is a ratio measured "
        "in the same run).",
        "",
        f"Removed: {sum(r['removed'] for r in r1)}/{len(r1)} at 1 ms, "
        f"{sum(r['removed'] for r in r2)}/{len(r2)} at 2 ms. Robot time per removal: "
        f"{robot1:.2f} s and {robot2:.2f} s. CPU per removal (median): {cpu1:.3f} s and "
        f"{cpu2:.3f} s: **{cpu1 / cpu2:.2f}x** fewer CPU seconds at 2 ms.",
        "",
        "Peak of each step (contact force, N; the spindle turns `find_angle`, `breakaway`, "
        "`unscrew`: torque, N·m), median over the removals, and the ratio 2 ms / 1 ms per "
        "screw and round:",
        "",
        "| step | in contact | 1 ms | 2 ms | ratio: median | ratio: 5th-95th percentile |",
        "|---|---|---:|---:|---:|---|",
    ]
    for s in steps:
        a = [r["peaks"].get(s, float("nan")) for r in r1]
        b = [r["peaks"].get(s, float("nan")) for r in r2]
        q = [y / x for x, y in zip(a, b, strict=True) if x > 0 and np.isfinite(y)]
        lo, hi = np.percentile(q, [5, 95]) if q else (float("nan"), float("nan"))
        lines.append(
            f"| `{s}` | {'yes' if s in CONTACT else 'no'} | {statistics.median(a):.2f} | "
            f"{statistics.median(b):.2f} | {statistics.median(q):.3f} | {lo:.3f}-{hi:.3f} |"
        )
    med, p95, ok_med, ok_p95 = judge(contact_ratios(r1, r2))
    same_outcome = all(a["removed"] == b["removed"] for a, b in zip(r1, r2, strict=True))
    lines += [
        "",
        f"Contact steps, every screw and round: median ratio {med:.3f} (within "
        f"{MEDIAN_TOL:.0%}: {'yes' if ok_med else 'no'}), 95th percentile of |ratio - 1| "
        f"{p95:.3f} (within {P95_TOL:.0%}: {'yes' if ok_p95 else 'no'}); same outcome for every "
        f"screw: {'yes' if same_outcome else 'no'}.",
        "",
        f"The smallest constraint time constant the model asks for is {tc1 * 1e3:.1f} ms; MuJoCo "
        f"holds every one at two steps or more, {floor1 * 1e3:.0f} ms at a 1 ms step and "
        f"{floor2 * 1e3:.0f} ms at 2 ms, so at 2 ms the pack's steel contacts, thread, limits and "
        "friction are all "
        + (
            f"softened ({tc2 * 1e3:.1f} ms asked, {floor2 * 1e3:.0f} ms used)."
            if tc2 < floor2
            else "kept."
        )
        + " The twin stays at 1 ms: "
        + (
            "the 2 ms step keeps the physics that matters here."
            if ok_med and ok_p95 and same_outcome
            else "a 2 ms step changes the physics beyond the bounds above."
        ),
    ]
    return "\n".join(lines) + "\n"


def run() -> str:
    return format_section(measure())


if __name__ == "__main__":
    print(run())
