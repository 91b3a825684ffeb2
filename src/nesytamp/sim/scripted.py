"""A scripted screw removal on any ``RobotBackend``, from a given screw pose.

Not the framework's primitives (those live in ``nesytamp.execution``): a fixed motion program
used to test the twin, to film the demo and to benchmark a complete removal. Given the screw
pose (the oracle's in tests and the demo), it runs:

1. approach: straight move to ``approach_height_m`` above the head, tool yaw at the head's hex
   angle minus ``lead_angle_rad`` (deliberately out of line: the socket then lands on the
   head's corners, and the spring-loaded spindle is already pressing when the hex comes into
   line, so it snaps over the head; an aligned socket would pass the narrow angular window
   before the slow descent had taken it over the head);
2. pre-contact: down to ``precontact_m`` above the head;
3. insert: guarded descent to ``insert_depth_m`` below the head top (the socket mouth meets the
   cover at the head height), spinning slowly counter-clockwise until the hex drops in (the
   spindle then stalls at the insert torque limit and stops);
4. breakaway: a slow first turn of ``breakaway_angle_rad`` (as nutrunners do, so the stored
   torque does not snap the socket);
5. unscrew: ``unscrew_turns`` more turns at ``unscrew_speed_rad_s``; the arm complies axially;
6. lift: straight up to ``approach_height_m`` above the original head top.

It stops at the first step that does not end as expected and says which.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from nesytamp.execution.backend import MotionResult, RobotBackend, SpindleResult, TcpPose


@dataclass(frozen=True)
class RemovalPlan:
    """Parameters of the scripted removal (SI units). Defaults suit the M6 pack."""

    approach_height_m: float = 0.03
    approach_speed_m_s: float = 0.25
    precontact_m: float = 0.0
    insert_depth_m: float = 0.0045
    insert_speed_m_s: float = 0.002
    insert_spin_rad_s: float = 0.5
    lead_angle_rad: float = math.radians(25.0)
    insert_force_n: float = 20.0
    breakaway_angle_rad: float = math.radians(30.0)
    breakaway_speed_rad_s: float = 1.0
    unscrew_turns: float = 6.5
    unscrew_speed_rad_s: float = 4.0 * math.pi
    torque_limit_nm: float = 10.0
    lift_speed_m_s: float = 0.1


@dataclass(frozen=True)
class RemovalReport:
    """What happened: ``ok`` when every step ended as expected (removal itself is judged by the
    caller, e.g. with the oracle); ``failed_step`` names the first step that did not."""

    ok: bool
    failed_step: str | None
    steps: tuple[tuple[str, MotionResult | SpindleResult], ...] = field(default_factory=tuple)
    sim_seconds: float = 0.0

    def result(self, name: str) -> MotionResult | SpindleResult:
        for n, r in self.steps:
            if n == name:
                return r
        raise KeyError(f"no step {name!r}; steps: {[n for n, _ in self.steps]}")


def scripted_removal(
    backend: RobotBackend,
    screw_pose: tuple[float, float, float, float],
    plan: RemovalPlan | None = None,
) -> RemovalReport:
    """Run the removal on ``backend`` for the screw at ``screw_pose`` [x, y, z, θ]."""
    plan = plan or RemovalPlan()
    x, y, z, theta = (float(v) for v in screw_pose)
    yaw = theta - plan.lead_angle_rad
    t0 = backend.time_s()
    steps: list[tuple[str, MotionResult | SpindleResult]] = []

    def done(failed: str | None) -> RemovalReport:
        return RemovalReport(failed is None, failed, tuple(steps), backend.time_s() - t0)

    above = TcpPose(x, y, z + plan.approach_height_m, yaw)
    r = backend.move_tcp(above, plan.approach_speed_m_s)
    steps.append(("approach", r))
    if not r.ok:
        return done("approach")
    r = backend.move_tcp(TcpPose(x, y, z + plan.precontact_m, yaw), 0.05)
    steps.append(("precontact", r))
    if not r.ok:
        return done("precontact")
    r = backend.guarded_move(
        TcpPose(x, y, z - plan.insert_depth_m, yaw),
        plan.insert_force_n,
        plan.insert_speed_m_s,
        plan.insert_spin_rad_s,
    )
    steps.append(("insert", r))
    if not r.ok:
        return done("insert")
    s = backend.rotate_spindle(
        plan.breakaway_angle_rad, plan.breakaway_speed_rad_s, plan.torque_limit_nm
    )
    steps.append(("breakaway", s))
    if not s.ok:
        return done("breakaway")
    s = backend.rotate_spindle(
        2.0 * math.pi * plan.unscrew_turns, plan.unscrew_speed_rad_s, plan.torque_limit_nm
    )
    steps.append(("unscrew", s))
    if not s.ok:
        return done("unscrew")
    r = backend.move_tcp(above, plan.lift_speed_m_s)
    steps.append(("lift", r))
    if not r.ok:
        return done("lift")
    return done(None)
