"""The motion programs of the contact primitives, and the sensor records they return.

``run_force_probe`` (Mate_force), ``run_insert`` with its ``run_push_test`` (Insert) and
``run_unscrew`` (Disassemble) use only ``RobotBackend`` methods, so they run unchanged on the
twin and on a real cell; each returns its record (``nesytamp.execution.records``). A motion that
ends other than the program expects raises ``ProbeMotionError`` carrying the backend's result;
the calling primitive turns it into a FAILED outcome (FAULT when the status is
``MotionStatus.FAULT``). Their default parameters are starting points to be tuned on the twin.
Frames and units follow ``nesytamp.execution.backend``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from nesytamp.errors import NesytampError
from nesytamp.execution.backend import (
    MotionResult,
    MotionStatus,
    RobotBackend,
    SpindleResult,
    TcpPose,
)
from nesytamp.execution.records import (
    PHASE_DESCENT,
    PHASE_SEAT,
    PHASE_TURN,
    PUSH_DIRECTIONS,
    TOUCH_SIDE,
    TOUCH_TOP,
    ForceProbe,
    InsertRecord,
    PushTest,
    UnscrewRecord,
    pose4,
    tcp_array,
)


class ProbeMotionError(NesytampError, RuntimeError):
    """A motion inside a probing program ended in a way the program cannot continue from.

    ``step`` names the motion (e.g. ``"side touch 3"``), ``status`` the backend's
    ``MotionStatus`` and ``result`` the full ``MotionResult`` / ``SpindleResult``. A primitive
    maps it to a FAILED outcome, or FAULT when ``status is MotionStatus.FAULT``.
    """

    def __init__(self, step: str, result: MotionResult | SpindleResult) -> None:
        self.step = step
        self.status = result.status
        self.result = result
        super().__init__(f"{step}: motion ended with {result.status.value}: {result.message}")


_OK = (MotionStatus.REACHED, MotionStatus.CONTACT)


def _require(step: str, result, allowed: tuple[MotionStatus, ...] = _OK):
    if result.status not in allowed:
        raise ProbeMotionError(step, result)
    return result


def _window(log: np.ndarray, width: int) -> np.ndarray:
    log = np.asarray(log, dtype=float).reshape(-1, 6)[-width:] if width else np.zeros((0, 6))
    out = np.zeros((width, 6))
    if len(log):
        out[width - len(log) :] = log
    return out


@dataclass(frozen=True)
class ProbeConfig:
    """Parameters of ``run_force_probe`` (SI units), chosen on the twin's M6 pack.

    ``standoff_m`` must exceed the socket's outer radius plus the head's corner radius plus the
    estimate's error (8 + 5.8 + up to 8 mm for the M6 tool); ``side_depth_m`` puts the
    socket's wall below the head top but above the cover (head height 4 mm); ``clearance_m`` is
    the travel height above the head top (``search_m`` / ``top_depth_m``: see below).
    ``yaw_offset_rad``: the tool yaw of every touch
    relative to the estimate's θ: -15°, the yaw Insert will use (θ minus its 15° lead), so a
    lateral offset of the real socket from the nominal TCP (tool wear, which turns with the
    tool) is measured in the orientation Insert has and cancels out of the estimate; 15° off the
    hex is also far outside the socket's ±3° angular window, so the top touch lands on the head
    instead of dropping over it. ``passes`` side-touch pairs alternate x, y, x, ... (3: the second
    x pair runs through the y-corrected centre, removing the bias the hex corners give a line
    that misses the axis). ``axis_jitter_rad``: the probing axes are the world's x/y turned by
    a random angle within ±this (from the caller's rng), so repeated probes of a screw sample
    different lines and a systematic error of one line geometry does not repeat.
    """

    standoff_m: float = 0.022
    side_depth_m: float = 0.002
    clearance_m: float = 0.003
    # The top touch searches the head top from ``search_m`` above to ``top_depth_m`` below the
    # estimate's height: a vision estimate under camera displacement can be 10 mm off in z, and
    # the side touches are placed relative to the height found, never to the estimate's.
    search_m: float = 0.015
    top_depth_m: float = 0.012
    force_threshold_n: float = 4.0
    touch_speed_m_s: float = 0.01
    travel_speed_m_s: float = 0.25
    yaw_offset_rad: float = -math.radians(15.0)
    passes: int = 3
    axis_jitter_rad: float = math.pi / 12
    window: int = 16

    def __post_init__(self) -> None:
        for name in ("standoff_m", "side_depth_m", "clearance_m", "search_m", "top_depth_m",
                     "force_threshold_n", "touch_speed_m_s", "travel_speed_m_s"):  # fmt: skip
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"ProbeConfig.{name}: must be > 0, got {v}")
        if not 1 <= self.passes <= 3:
            raise ValueError(f"ProbeConfig.passes: 1..3 (at most 7 touches), got {self.passes}")


def run_force_probe(
    backend: RobotBackend,
    center: Sequence[float],
    rng: np.random.Generator,
    cfg: ProbeConfig | None = None,
) -> ForceProbe:
    """Locate the head around ``center`` = [x, y, z, θ] (world, z = estimated head top) by
    touching it, and record every touch.

    Program (the touch order the force model relies on):
    1. top touch: from ``search_m`` above the centre, a guarded descent to ``top_depth_m``
       below it (yaw θ - 15°, so the hex socket cannot drop over the head and its rim lands on
       it) gives the head-top height ``z_top`` (the estimate's z if nothing was touched);
    2. ``passes`` side-touch pairs along axis a (x, y, x: the probing axes, see ``ProbeConfig``):
       for each side s = +1, -1, travel above ``c + s·standoff·a`` at ``z_top + clearance``, lower
       to ``z_top - side_depth`` (guarded), then a guarded horizontal touch towards the current
       centre c, and back up. After a pair the centre along a is moved to the midpoint of the
       two stops, so the next pair's line runs through the corrected centre.
    The tool ends ``clearance_m`` above the head top, beside the head.
    """
    cfg = cfg or ProbeConfig()
    c0 = pose4("run_force_probe", "center", center)
    yaw = c0[3] + cfg.yaw_offset_rad
    phi = float(rng.uniform(-cfg.axis_jitter_rad, cfg.axis_jitter_rad))
    axes = [np.array([math.cos(phi), math.sin(phi)]), np.array([-math.sin(phi), math.cos(phi)])]
    rows: list[tuple[int, np.ndarray, np.ndarray, MotionResult, np.ndarray]] = []

    def touch(kind: int, name: str, begin: TcpPose, target: TcpPose) -> MotionResult:
        res = _require(
            name, backend.guarded_move(target, cfg.force_threshold_n, cfg.touch_speed_m_s)
        )
        d = target.xyz - begin.xyz
        rows.append((kind, tcp_array(begin), d / np.linalg.norm(d), res, backend.read_wrench()))
        return res

    x, y, z = c0[0], c0[1], c0[2]
    above = TcpPose(x, y, z + cfg.search_m, yaw)
    _require("top approach", backend.move_tcp(above, cfg.travel_speed_m_s))
    top = touch(TOUCH_TOP, "top touch", above, TcpPose(x, y, z - cfg.top_depth_m, yaw))
    z_top = top.tcp.z if top.status is MotionStatus.CONTACT else z
    high, low = z_top + cfg.clearance_m, z_top - cfg.side_depth_m
    _require("top retract", backend.move_tcp(TcpPose(x, y, high, yaw), cfg.travel_speed_m_s))
    centre = np.array([x, y])
    for p in range(cfg.passes):
        a = axes[p % 2]
        stops = []
        for side in (1.0, -1.0):
            sx, sy = centre + side * cfg.standoff_m * a
            name = f"side touch {len(rows)}"
            over = TcpPose(sx, sy, high, yaw)
            _require(f"{name} approach", backend.move_tcp(over, cfg.travel_speed_m_s))
            begin = TcpPose(sx, sy, low, yaw)
            # Lowering beside the head meets nothing unless the estimate is far off; a contact
            # here is recorded by the side touch that follows (it cannot move: stop at once).
            _require(f"{name} lower", backend.guarded_move(begin, cfg.force_threshold_n, 0.02))
            begin = backend.tcp_pose()
            res = touch(TOUCH_SIDE, name, begin, TcpPose(centre[0], centre[1], begin.z, yaw))
            stops.append(np.array([res.tcp.x, res.tcp.y]))
            _require(f"{name} retract", backend.move_tcp(
                TcpPose(res.tcp.x, res.tcp.y, high, yaw), cfg.travel_speed_m_s
            ))  # fmt: skip
        # Move the centre along a only: the midpoint of the two stops along this axis.
        mid = 0.5 * (stops[0] + stops[1])
        centre = centre + float((mid - centre) @ a) * a
    k = len(rows)
    return ForceProbe(
        center=c0,
        touch_kind=np.array([r[0] for r in rows], np.int8),
        start=np.array([r[1] for r in rows]),
        direction=np.array([r[2] for r in rows]),
        contact_tcp=np.array([tcp_array(r[3].tcp) for r in rows]),
        contact_wrench=np.array([np.asarray(r[4], float) for r in rows]),
        contacted=np.array([r[3].status is MotionStatus.CONTACT for r in rows]),
        wrench_window=np.array([_window(r[3].wrench_log, cfg.window) for r in rows]).reshape(
            k, cfg.window, 6
        ),
        force_threshold_n=cfg.force_threshold_n,
    )


# ---------------------------------------------------------------------------------------------
# Insert and the lateral push test (socketed)


def run_push_test(
    backend: RobotBackend,
    distance_m: float = 0.001,
    force_threshold_n: float = 20.0,
    speed_m_s: float = 0.005,
    lift_m: float = 0.002,
) -> PushTest:
    """Lift the TCP by ``lift_m``, then push ±``distance_m`` in world x and y (guarded,
    stopping at ``force_threshold_n``), coming back after each push.

    Why the lift: after seating, a spring-loaded socket resting *on* the head presses down
    with well over 10 N, which a guarded push (whose threshold is on the force magnitude) would
    read as resistance; 2 mm up, a socket on the head hangs nearly free while an engaged one
    still has the head 2 mm deep in its bore (below the lead-in), so only an engaged socket
    pushes back. The tool goes back down to where it started (guarded) at the end.
    """
    seated = backend.tcp_pose()
    # A lift that ends a little short of its target (the spring still settling) is fine.
    _require("push lift", backend.move_tcp(seated.offset(dz=lift_m), 0.01),
             (*_OK, MotionStatus.TIMEOUT))  # fmt: skip
    origin = backend.tcp_pose()
    wrenches, forces, reached, statuses = [], [], [], []
    for i, (ux, uy) in enumerate(PUSH_DIRECTIONS):
        target = origin.offset(dx=ux * distance_m, dy=uy * distance_m)
        res = _require(f"push {i}", backend.guarded_move(target, force_threshold_n, speed_m_s))
        wrenches.append(np.asarray(backend.read_wrench(), dtype=float))
        forces.append(res.max_force_n)
        reached.append(tcp_array(res.tcp))
        statuses.append(res.status.value)
        _require(f"push {i} return", backend.guarded_move(origin, force_threshold_n, speed_m_s))
    # Back down to where the insertion left the socket, so the test changes nothing.
    _require("push reseat", backend.guarded_move(seated, force_threshold_n, speed_m_s))
    return PushTest(
        origin=tuple(tcp_array(origin)),
        distance_m=distance_m,
        wrench=np.array(wrenches),
        max_force_n=np.array(forces, dtype=float),
        reached=np.array(reached),
        statuses=tuple(statuses),
    )


def _logs(step: str, res: MotionResult | SpindleResult) -> tuple[np.ndarray, np.ndarray]:
    w = np.asarray(res.wrench_log, dtype=float).reshape(-1, 6)
    t = np.asarray(res.tcp_log, dtype=float).reshape(-1, 4)
    if len(w) != len(t):
        raise ValueError(f"{step}: backend logged {len(w)} wrench but {len(t)} TCP samples")
    return w, t


@dataclass(frozen=True)
class InsertConfig:
    """Parameters of ``run_insert`` (SI units), chosen on the twin's M6 pack and its
    spring-loaded spindle (the socket yields upwards above a 4 N preload).

    1. approach: ``clearance_m`` above the head top at yaw θ - ``lead_rad``;
    2. touch: guarded descent towards ``depth_m`` below the estimated head top, stopping at
       ``touch_force_n``: the socket rests on the head's corners in its lead-in, the spring
       pressing it (or, with the hex in line, it is already over the head);
    3. find angle: turn the socket counter-clockwise by ``turn_rad`` (more than the 60° hex
       period plus the lead) at ``turn_speed_rad_s`` with a ``turn_torque_limit_nm`` torque
       limit, well below a seated screw's breakaway torque so nothing is loosened: when the
       flats line up the spring snaps the socket over the head and the spindle stalls against
       the seated screw (TORQUE_LIMIT: the socket caught the head; a turn that completes found
       nothing to grip);
    4. seat: guarded descent to the same depth at ``seat_force_n``: the move ends when the
       socket's mouth presses on the cover around the head (insertion = head height, 4 mm for
       M6), not at the estimated depth;
    5. the lateral push test (if ``push``).
    """

    # 8 mm: a vision estimate up to that much too high still ends in a touch (the descent is
    # guarded, so the extra height costs time, 1.6 s at 5 mm/s, not force).
    clearance_m: float = 0.008
    # The mouth meets the cover 4 mm (M6 head height) below the true head top and the flats
    # grip from 3.5 mm (``SocketSpec.engage_depth``): aiming 8.5 mm below the estimate lets the
    # seat force, not the estimate, end the descent, so an estimate up to 4 mm too high still
    # seats. At 4.5 mm a vision z error above 1 mm left the head short of the flats and Insert
    # failed although the socket was aligned (measured: 0/4 engaged at +1.5 mm, 4/4 at 8.5 mm).
    depth_m: float = 0.0085
    lead_rad: float = math.radians(15.0)
    touch_speed_m_s: float = 0.005
    touch_force_n: float = 10.0
    turn_rad: float = math.radians(75.0)
    turn_speed_rad_s: float = 0.5
    turn_torque_limit_nm: float = 0.5
    seat_force_n: float = 20.0
    travel_speed_m_s: float = 0.25
    push: bool = True
    push_distance_m: float = 0.001
    push_threshold_n: float = 20.0
    push_speed_m_s: float = 0.005
    push_lift_m: float = 0.002


def run_insert(
    backend: RobotBackend, pose: Sequence[float], cfg: InsertConfig | None = None
) -> InsertRecord:
    """Insert at ``pose`` = [x, y, z, θ] (world, z = estimated head top), see ``InsertConfig``.
    The tool is left where the insertion ended (pressing on whatever it stands on)."""
    cfg = cfg or InsertConfig()
    p = pose4("run_insert", "pose", pose)
    x, y, z, th = p
    yaw = th - cfg.lead_rad
    above = TcpPose(x, y, z + cfg.clearance_m, yaw)
    _require("insert approach", backend.move_tcp(above, cfg.travel_speed_m_s))
    start = tcp_array(backend.tcp_pose())
    bottom = TcpPose(x, y, z - cfg.depth_m, yaw)
    touch = _require(
        "insert touch", backend.guarded_move(bottom, cfg.touch_force_n, cfg.touch_speed_m_s)
    )
    parts = [(*_logs("insert touch", touch), PHASE_DESCENT)]
    descent = tcp_array(touch.tcp)
    turn = backend.rotate_spindle(cfg.turn_rad, cfg.turn_speed_rad_s, cfg.turn_torque_limit_nm)
    # A stall is the expected ending (the socket caught the head), not a failure.
    _require("insert find angle", turn, (*_OK, MotionStatus.TORQUE_LIMIT))
    parts.append((*_logs("insert find angle", turn), PHASE_TURN))
    here = backend.tcp_pose()
    seat = _require(
        "insert seat",
        backend.guarded_move(
            TcpPose(here.x, here.y, bottom.z, here.yaw), cfg.seat_force_n, cfg.touch_speed_m_s
        ),
    )
    parts.append((*_logs("insert seat", seat), PHASE_SEAT))
    final = tcp_array(backend.tcp_pose())
    push_test = (
        run_push_test(
            backend, cfg.push_distance_m, cfg.push_threshold_n, cfg.push_speed_m_s, cfg.push_lift_m
        )
        if cfg.push
        else None
    )
    return InsertRecord(
        target=p,
        start_tcp=start,
        descent_tcp=descent,
        final_tcp=final,
        descent_status=touch.status.value,
        turn_angle_rad=float(turn.angle_rad),
        turn_max_torque_nm=float(turn.max_torque_nm),
        turn_status=turn.status.value,
        wrench_log=np.concatenate([w for w, _, _ in parts]),
        tcp_log=np.concatenate([t for _, t, _ in parts]),
        phase=np.concatenate([np.full(len(w), ph, np.int8) for w, _, ph in parts]),
        spin_rad=float(turn.angle_rad),
        push=push_test,
    )


# ---------------------------------------------------------------------------------------------
# Disassemble (disassembled)


def run_unscrew(
    backend: RobotBackend,
    total_angle_rad: float,
    step_rad: float = math.pi / 2,
    speed_rad_s: float = 3.0,
    torque_limit_nm: float = 10.0,
    on_step: Callable[[int], None] | None = None,
) -> UnscrewRecord:
    """Turn the socket counter-clockwise by ``total_angle_rad`` in steps of ``step_rad``.

    Stops early after a step that ended on the torque limit (a seized screw, or a socket that
    is not on the head and cannot transmit torque does not stall, so it simply keeps turning).
    Axial travel is measured from the arm's kinematics (TCP z), so it does not depend on the
    backend filling ``SpindleResult.axial_travel_m`` the same way a real cell would.
    ``on_step(i)`` is called after step i (e.g. to record ground truth alongside, in tests and
    data generation).
    """
    if not (total_angle_rad > 0 and step_rad > 0):
        raise ValueError(
            f"run_unscrew: total_angle_rad and step_rad must be > 0, "
            f"got {total_angle_rad}, {step_rad}"
        )
    z0 = backend.tcp_pose().z
    angle, torque, travel, statuses, wlogs, tlogs = [], [], [], [], [], []
    turned = 0.0
    i = 0
    while turned < total_angle_rad - 1e-9:
        step = min(step_rad, total_angle_rad - turned)
        res = backend.rotate_spindle(step, speed_rad_s, torque_limit_nm)
        _require(f"unscrew step {i}", res, (*_OK, MotionStatus.TORQUE_LIMIT))
        w, t = _logs(f"unscrew step {i}", res)
        wlogs.append(w)
        tlogs.append(t)
        turned += res.angle_rad
        angle.append(turned)
        torque.append(res.max_torque_nm)
        travel.append(backend.tcp_pose().z - z0)
        statuses.append(res.status.value)
        if on_step is not None:
            on_step(i)
        i += 1
        if res.status is MotionStatus.TORQUE_LIMIT or res.angle_rad <= 1e-6:
            break
    return UnscrewRecord(
        angle=np.array(angle),
        torque=np.array(torque),
        travel=np.array(travel),
        statuses=tuple(statuses),
        wrench_log=np.concatenate(wlogs),
        tcp_log=np.concatenate(tlogs),
    )
