"""A scripted screw removal on any ``RobotBackend``, from a given screw pose.

Not the framework's primitives (those live in ``nesytamp.execution``): a fixed motion program
used to test the twin, to film the demo and to benchmark a complete removal. Given the screw
pose (the oracle's in tests and the demo), it runs:

1. approach: straight move to ``approach_height_m`` above the head, tool yaw at the head's hex
   angle minus ``lead_angle_rad`` (deliberately out of line by default, so that the angle
   search below really searches);
2. pre-contact: down to ``precontact_m`` above the head;
3. touch: guarded descent towards ``insert_depth_m`` below the head top (the socket mouth meets
   the cover at the head height) that stops on ``touch_force_n``: the socket sits on the head's
   corners in the lead-in chamfer, the spring-loaded spindle pressing (or, if the hex happened
   to be in line, the head is already in and the descent reaches its end);
4. find angle: turn the socket slowly counter-clockwise with a low torque limit while the arm
   keeps pressing; when the hex comes into line the spring snaps the socket over the head and
   the spindle stalls against the seated screw (TORQUE_LIMIT: the expected ending, and the
   force-modality sign that the socket caught the head);
5. seat: guarded descent to the end;
6. breakaway: a slow first turn of ``breakaway_angle_rad`` (as nutrunners do);
7. unscrew: ``unscrew_turns`` more turns at ``unscrew_speed_rad_s``; the arm complies axially;
8. lift: straight up (from where the socket is) to ``approach_height_m`` above the head top.

It stops at the first step that does not end as expected and says which.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from nesytamp.cad import ScrewSpec
from nesytamp.execution.backend import (
    MotionResult,
    MotionStatus,
    RobotBackend,
    SpindleResult,
    TcpPose,
)


@dataclass(frozen=True)
class RemovalPlan:
    """Parameters of the scripted removal (SI units). Defaults suit the M6 pack."""

    approach_height_m: float = 0.03
    approach_speed_m_s: float = 0.25
    lead_angle_rad: float = math.radians(15.0)
    precontact_m: float = 0.002
    insert_depth_m: float = 0.0045
    touch_speed_m_s: float = 0.005
    touch_force_n: float = 10.0
    search_angle_rad: float = math.radians(75.0)
    search_speed_rad_s: float = 0.5
    search_torque_nm: float = 0.5
    seat_force_n: float = 20.0
    breakaway_angle_rad: float = math.radians(30.0)
    breakaway_speed_rad_s: float = 1.0
    unscrew_turns: float = 6.5
    unscrew_speed_rad_s: float = 4.0 * math.pi
    torque_limit_nm: float = 10.0
    lift_speed_m_s: float = 0.1

    @classmethod
    def for_screw(cls, screw: ScrewSpec) -> RemovalPlan:
        """The default plan with the depths, turns and torque of ``screw``: descend 0.5 mm past
        the head height (the mouth then sits on the cover), turn 0.3 turn past the release,
        allow 1.5x the breakaway torque."""
        return cls(
            insert_depth_m=screw.head_height + 0.0005,
            unscrew_turns=screw.turns_to_release + 0.3 - 30.0 / 360.0,
            torque_limit_nm=max(10.0, 1.5 * screw.breakaway_torque_nm),
        )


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
    bottom = TcpPose(x, y, z - plan.insert_depth_m, yaw)
    r = backend.guarded_move(bottom, plan.touch_force_n, plan.touch_speed_m_s)
    steps.append(("touch", r))
    if not r.ok:
        return done("touch")
    s = backend.rotate_spindle(
        plan.search_angle_rad, plan.search_speed_rad_s, plan.search_torque_nm
    )
    steps.append(("find_angle", s))
    if s.status is not MotionStatus.TORQUE_LIMIT:
        return done("find_angle")
    r = backend.guarded_move(bottom, plan.seat_force_n, plan.touch_speed_m_s)
    steps.append(("seat", r))
    if not r.ok:
        return done("seat")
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
    # Straight up from where the socket is: the insert may have centred it on the true axis,
    # and a screw riding in the socket must leave along that axis.
    here = backend.tcp_pose()
    r = backend.move_tcp(TcpPose(here.x, here.y, above.z, here.yaw), plan.lift_speed_m_s)
    steps.append(("lift", r))
    if not r.ok:
        return done("lift")
    return done(None)
