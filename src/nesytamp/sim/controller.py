"""The cell's motion controller: Cartesian TCP motion, guarded moves, spindle turns, safety.

How it works (per control tick, every ``control_period_steps`` physics steps = 500 Hz, the
UR's real-time rate):

1. A reference path gives the desired nominal TCP pose (straight line, trapezoidal speed).
2. Differential IK (damped least squares on the nominal TCP: flange pose + nominal tool offset,
   never the live ``socket_tip`` site, see ``kinematics``) turns it into joint references
   q_ref, clipped to the UR10e's joint speeds. Every ``jacobian_refresh_ticks`` ticks the
   Jacobian is recomputed and the reference's true pose error is corrected; in between only
   the change of the desired pose is mapped (quasi-Newton), so the reference converges exactly.
3. Joint position servos (``ur10e.ServoGains``) track q_ref with velocity feed-forward, gravity
   compensated by MuJoCo's ``gravcomp``. Their finite stiffness is the arm's compliance: a
   guarded stop presses with about the threshold force, a 1 mm lateral push on a held socket
   gives tens of newtons.
4. Safety, after every physics step (not only every tick): a MuJoCo warning counter that
   increased or a non-finite state is a FAULT (the simulator is unstable; the result must not
   be trusted), and so is a non-finite F/T reading (a sensor dropout); the raw contact force
   (the F/T sensor's unfiltered, noise-free channel: no 4 ms filter lag) above
   ``protective_stop_n`` = ``force_cap_n`` - ``protective_stop_margin_n`` for
   ``protective_stop_steps`` consecutive physics steps is a protective stop (FORCE_LIMIT: the
   references are frozen at the measured joint angles and the spindle's torque is cut until
   the next motion). The margin holds the force that still builds while the arm stops; three
   steps, because a spike of a step or two is a rigid-body impulse that no stop can act on (a
   released screw rattling in the turning socket gives ones up to ~60 N raw) and that the
   sensor's compliance spreads. What keeps impacts themselves below the cap is the motion
   envelope of the backend (``nesytamp.sim.backend.BackendLimits``): speeds and thresholds
   whose measured peaks stay below it, and a reduced-speed zone over the pack.

Guarded moves add lateral admittance across their direction of travel: the reference yields
to the measured horizontal force component perpendicular to the path with
``guard_lateral_stiffness_n_m``, as a UR in force mode with compliant axes would. A vertical
descent (Insert) is thus compliant in x and y, so a socket landing on the head's chamfer is
centred by it instead of jamming; a horizontal probe (the socketed check pushing ±1 mm) stays
stiff along its own direction and feels what it pushes against. When a guarded move spins the
socket and the spindle stalls at ``insert_torque_limit_nm`` (the hex caught a seated head), the
spin stops and the descent goes on. Spindle turns hold the TCP's x/y (with the same lateral
admittance, in every direction) and regulate the axial force to ``spindle_press_n`` (axial
admittance), so an engaged screw can rise out of its thread while the socket keeps pressing
lightly on it, and a socket turning on a head's corners to find the hex angle keeps the spring
loaded so it snaps over the head when the angle comes.

Force thresholds act on the magnitude of the force vector, so an axial press counts too: relieve
it (a sub-millimetre lift) before a lateral probe with a threshold below the press force.

The controller never reads the pack's truth; it only sees joint encoders, the spindle encoder
and motor torque, and the F/T sensor.

The arithmetic of a tick (the IK step and its limits, the servo set points, the F/T sensor,
the state check) is compiled (``sim.kernels``), the same numbers as the numpy it replaced; what
is left here is the motion logic around it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nesytamp.sim.control_config import ControllerConfig, Stop
from nesytamp.sim.joint_checks import (
    dot2,
    outside_test,
    ratio_bound,
    run_view,
    within_test,
)
from nesytamp.sim.kernels import (
    NOT_FINITE,
    PINV_INTS,
    PINV_WORK,
    WARNINGS_CHANGED,
    damped_pinv,
    ik_between,
    ik_full,
    servo_command,
    state_fault,
)
from nesytamp.sim.kinematics import (
    ArmKinematics,
    wrap_angle,
)
from nesytamp.sim.motion_path import LinearPath
from nesytamp.sim.scene import Scene
from nesytamp.sim.sensors import ForceTorqueSensor


@dataclass
class MotionLog:
    """What a motion leaves behind: samples at ``log_rate_hz`` and summary figures."""

    wrench: list[np.ndarray]
    tcp: list[tuple[float, float, float, float]]
    max_force: float = 0.0
    max_torque: float = 0.0
    message: str = ""

    @classmethod
    def empty(cls) -> MotionLog:
        return cls([], [])

    def wrench_array(self) -> np.ndarray:
        return np.array(self.wrench).reshape(-1, 6)

    def tcp_array(self) -> np.ndarray:
        return np.array(self.tcp).reshape(-1, 4)


class CellController:
    """Drives the arm and spindle of a ``Scene``; the only writer of ``data.ctrl``."""

    def __init__(self, scene: Scene, ft: ForceTorqueSensor, config: ControllerConfig) -> None:
        self.scene = scene
        self.ft = ft
        self.config = config
        cfg = scene.config
        self.kin = ArmKinematics(cfg.base_pos, cfg.base_yaw, scene.nominal_tcp_offset)
        ix = scene.index
        self._ix = ix
        gains = cfg.gains
        self._ff = np.array(gains.kv) / np.array(gains.kp)  # velocity feed-forward through ctrl
        self._spin_ff = cfg.spindle.kv / cfg.spindle.kp
        self._spin_max_torque = cfg.spindle.max_torque_nm
        self.dt = scene.timestep * config.control_period_steps
        self._log_every = max(1, round(1.0 / (config.log_rate_hz * self.dt)))
        self.q_ref = scene.data.qpos[ix.arm_qpos].copy()
        self.spindle_ref = float(scene.data.qpos[ix.spindle_qpos])
        self._warnings = scene.warning_count()
        self.last_wrench = np.zeros(6)  # also sets _wrench_list
        self._ik_last = np.zeros(4)  # (x, y, z, yaw) the last IK step aimed at
        self._dq = np.empty(6)  # the joint step of an IK tick (scratch)
        self._zeros6 = np.zeros(6)
        # Per-tick working set, resolved once (the tick runs at 500 Hz, so Python's per-call
        # costs matter): views of the simulation arrays (fixed for the life of scene.data),
        # the limits as Python floats, and the byte patterns of "all finite".
        d = scene.data
        self._period = config.control_period_steps
        self._qpos = d.qpos
        self._ctrl = d.ctrl
        self._arm_ctrl = run_view(d.ctrl, ix.arm_act)
        self._spindle_act = ix.spindle_act
        self._actuator_force = d.actuator_force
        self._arm_qvel = run_view(d.qvel, ix.arm_dof)
        self._arm_qpos = run_view(d.qpos, ix.arm_qpos)
        self._warn_number = d.warning.number
        self._warn_seen = self._warn_number.copy()
        # The IK tick's joint limits (``kernels.ik_apply``): the largest step and speed whose
        # rounded ratio to its limit is <= 1 (``ratio_bound``), and the limits' reciprocals.
        inv_speed = (1.0 / self.kin.max_speed).tolist()
        inv_step = (1.0 / (self.kin.max_speed * self.dt)).tolist()
        self._limits = np.array(
            [
                [ratio_bound(k) for k in inv_step],
                inv_step,
                [ratio_bound(k) for k in inv_speed],
                inv_speed,
            ]
        )
        self._lam_eye = config.ik_damping**2 * np.eye(6)
        self._pinv_work = np.empty(PINV_WORK)
        self._pinv_ints = np.zeros(PINV_INTS, dtype=np.int64)
        self._outside = outside_test(self.kin.lower.tolist(), self.kin.upper.tolist())
        self._slow = within_test(config.settle_joint_speed)
        # Safety: the protective-stop level, how many physics steps of a period are checked
        # before its last, and why the last motion stopped (FAULT / FORCE_LIMIT).
        self._trip_n = config.protective_stop_n
        self._substeps = self._period - 1 if config.safety_every_physics_step else 0
        self._persist = self._persist_default = config.protective_stop_steps
        self._trip_context = ""
        self._over = 0  # consecutive checks above the protective-stop level
        self.stop_reason = ""
        self._spindle_cut: np.ndarray | None = None  # the torque range a protective stop cut

    # --- state -----------------------------------------------------------------------------
    @property
    def last_wrench(self) -> np.ndarray:
        """The F/T sample of the last tick [Fx, Fy, Fz, Tx, Ty, Tz] (N, N·m, sensor frame)."""
        return self._wrench

    @last_wrench.setter
    def last_wrench(self, wrench: np.ndarray) -> None:
        self._wrench = wrench
        self._wrench_list = wrench.tolist()  # the same numbers as floats, for the tick's math

    def sync(self) -> None:
        """Take the current joint state as the reference (after a reset or a protective stop)."""
        d, ix = self.scene.data, self._ix
        self.q_ref = d.qpos[ix.arm_qpos].copy()
        self.spindle_ref = float(d.qpos[ix.spindle_qpos])
        self._warnings = self.scene.warning_count()
        self._warn_seen[:] = self._warn_number
        self.ft.reset_filter()
        self._over = 0
        self._restore_spindle()
        # A non-finite reading left by an F/T dropout must not feed the next motion's
        # admittance (it would turn every reference, and so data.ctrl, into NaN).
        if not np.isfinite(self.last_wrench).all():
            self.last_wrench = np.zeros(6)
        self._command(np.zeros(6), 0.0)

    def joint_positions(self) -> np.ndarray:
        return self.scene.data.qpos[self._ix.arm_qpos].copy()

    def spindle_angle(self) -> float:
        return float(self.scene.data.qpos[self._ix.spindle_qpos])

    def measured_tcp(self) -> tuple[float, float, float, float]:
        """Nominal TCP from the measured joint angles (what the robot believes)."""
        q = self._arm_qpos  # a view when the arm's joints are consecutive (tcp_pose copies it)
        return self.kin.tcp_pose(self.joint_positions() if q is None else q)

    def reference_tcp(self) -> tuple[float, float, float, float]:
        return self.kin.tcp_pose(self.q_ref)

    # --- low level -------------------------------------------------------------------------
    def _command(self, qd_ref: np.ndarray, spin_rate: float) -> None:
        spindle = self.spindle_ref + self._spin_ff * spin_rate
        ctrl = self._arm_ctrl
        if ctrl is None:
            self._ctrl[self._ix.arm_act] = self.q_ref + self._ff * qd_ref
            self._ctrl[self._spindle_act] = spindle
        else:
            servo_command(
                self.q_ref, self._ff, qd_ref, ctrl, self._ctrl, self._spindle_act, spindle
            )

    def _set_spindle_torque_limit(self, limit: float) -> None:
        self._spindle_cut = None  # a commanded limit supersedes one a protective stop cut
        lim = min(float(limit), self._spin_max_torque)
        self.scene.model.actuator_forcerange[self._ix.spindle_act] = (-lim, lim)

    def _tick(self) -> Stop | None:
        """Step the physics one control period; return FAULT / FORCE_LIMIT if safety trips
        (``stop_reason`` then says why).

        Safety, in this order after every physics step (``safety_every_physics_step``; else
        after the period's last): a MuJoCo warning or a non-finite state is a FAULT; the raw
        contact force above ``protective_stop_n`` a FORCE_LIMIT. After the last step the F/T
        filter advances and the sensor is read (a non-finite reading is a FAULT)."""
        scene, ft = self.scene, self.ft
        if self._substeps:
            stop = scene.step_checked(self._period, self._substep_check)
            if stop is not None:
                return stop
        else:
            scene.step(self._period)
        fault = self._sim_fault()
        if fault is not None:
            return fault
        self._wrench = w = ft.update_read(self.dt)
        self._wrench_list = wl = w.tolist()
        w0, w1, w2, w3, w4, w5 = wl
        # x - x is 0 for every finite x and NaN for inf or NaN: the sum is 0 iff all are finite.
        if (w0 - w0) + (w1 - w1) + (w2 - w2) + (w3 - w3) + (w4 - w4) + (w5 - w5) != 0.0:
            self.stop_reason = "F/T sensor dropout: non-finite wrench reading"
            return Stop.FAULT
        f = ft.last_raw_force_n()
        if f > self._trip_n:
            self._over += 1
            if self._over >= self._persist:
                return self._force_stop(f)
        else:
            self._over = 0
        return None

    def _substep_check(self) -> Stop | None:
        """The safety check after a physics step inside a tick (``Scene.step_checked``): the
        raw contact force above the protective-stop level for ``_persist`` consecutive steps
        is a FORCE_LIMIT (or the FAULT the state shows); None otherwise."""
        f = self.ft.raw_force_n()
        if f > self._trip_n:  # (False for NaN: a NaN state is found by the tick's checks)
            self._over += 1
            if self._over >= self._persist:
                return self._sim_fault() or self._force_stop(f)
        else:
            self._over = 0
        return None

    def _sim_fault(self) -> Stop | None:
        """FAULT (with ``stop_reason``) when a MuJoCo warning counter grew since the last check
        or the state is not finite, else None."""
        # The warning counters are summed only when they changed (unchanged counters,
        # unchanged sum): the same test as comparing the sum every tick.
        state = state_fault(self._warn_number, self._warn_seen, self._qpos)
        if state == WARNINGS_CHANGED:
            self._warn_seen[:] = self._warn_number
            n = self.scene.warning_count()
            if n != self._warnings:
                self._warnings = n
                self.stop_reason = f"simulator fault: MuJoCo warnings {self.scene.warnings()}"
                return Stop.FAULT
            state = state_fault(self._warn_number, self._warn_seen, self._qpos)
        # (MuJoCo flags bad velocities and accelerations through its warning counters.)
        if state == NOT_FINITE:
            self.stop_reason = "simulator fault: non-finite state (NaN / Inf in qpos)"
            return Stop.FAULT
        return None

    def _force_stop(self, force: float) -> Stop:
        """FORCE_LIMIT (or COLLISION, when a motion's lowered level tripped on a force below
        the normal protective-stop level: a touch, not an overload), with ``stop_reason``."""
        normal = self.config.protective_stop_n
        if self._trip_n < normal and force <= normal:
            self.stop_reason = (
                f"protective stop on contact: force {force:.1f} N > {self._trip_n:.1f} N "
                f"({self._trip_context or 'lowered stop level'})"
            )
            return Stop.COLLISION
        self.stop_reason = (
            f"protective stop: contact force {force:.1f} N > {normal:.1f} N (force cap "
            f"{self.config.force_cap_n:.0f} N less the stopping margin)"
        )
        return Stop.FORCE_LIMIT

    def _force_magnitude(self) -> float:
        fx, fy, fz = self._wrench_list[:3]
        return math.sqrt(fx * fx + fy * fy + fz * fz)

    def _protective_stop(self) -> None:
        """Hold the arm where it is (references = measured joints) and cut the spindle's
        torque, as a protective stop removes tool power: a socket wound up against a head
        must not keep pressing on it. The next motion restores the torque range."""
        self.sync()
        rng = self.scene.model.actuator_forcerange
        act = self._ix.spindle_act
        self._spindle_cut = rng[act].copy()
        rng[act] = (0.0, 0.0)

    def _restore_spindle(self) -> None:
        """Give the spindle back the torque range a protective stop cut (if one did)."""
        if self._spindle_cut is not None:
            self.scene.model.actuator_forcerange[self._ix.spindle_act] = self._spindle_cut
            self._spindle_cut = None

    def _ik_track(
        self,
        px: float,
        py: float,
        pz: float,
        yaw_des: float,
        tick: int,
        jinv: np.ndarray | None,
        v_ff: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Advance q_ref towards the pose (px, py, pz) m, ``yaw_des`` rad; return (joint
        velocity feed-forward, Jacobian pseudo-inverse used).

        The feed-forward is the path's own twist ``v_ff`` (linear m/s, angular rad/s) mapped
        to the joints, never the finite difference of q_ref: differencing the admittance and
        IK corrections would kick the servos' damping with every noisy force sample."""
        full = jinv is None or tick % self.config.jacobian_refresh_ticks == 0
        with_ff = v_ff is not None
        q, qd = np.empty(6), np.empty(6)
        if full:
            # Full step: fresh Jacobian and the true pose error of the reference.
            jac, e = self.kin.pose_error_view(self.q_ref, px, py, pz, yaw_des)
            jinv = np.empty((6, 6))  # kept for the ticks until the next refresh
            damped_pinv(jac, self._lam_eye, self._pinv_work, self._pinv_ints, jinv)
            last = self._ik_last
            last[0], last[1], last[2], last[3] = px, py, pz, yaw_des
            ik_full(
                jinv,
                self.q_ref,
                e,
                v_ff if with_ff else self._zeros6,
                with_ff,
                self._limits,
                self._dq,
                q,
                qd,
            )
            if self._outside(q.tolist()):
                q = np.clip(q, self.kin.lower, self.kin.upper)
        else:
            # In between: map only the change of the desired pose (quasi-Newton); whatever
            # this leaves is removed at the next full step.
            ik_between(
                jinv,
                self.q_ref,
                self._ik_last,
                px,
                py,
                pz,
                yaw_des,
                v_ff if with_ff else self._zeros6,
                with_ff,
                self._limits,
                self._dq,
                q,
                qd,
            )
        self.q_ref = q
        return (qd if with_ff else self._zeros6), jinv

    def _yield_laterally(
        self,
        offset: list[float],
        yaw: float,
        along: tuple[float, float] | None,
        yaw_cs: tuple[float, float] | None = None,
    ) -> None:
        """Update the lateral admittance ``offset`` (m, world x/y, in place) towards the
        measured horizontal force / stiffness, except along ``along`` (a probe stays stiff in
        its own direction and feels what it pushes against; None: yield in every direction).
        ``yaw_cs``: (cos, sin) of ``yaw`` when the caller has them.

        Plain float arithmetic, element by element, as numpy's would be (the one dot product
        as numpy's BLAS sums two elements: ``joint_checks.dot2``)."""
        cfg = self.config
        c, s = yaw_cs or (math.cos(yaw), math.sin(yaw))
        fx, fy = self._wrench_list[:2]  # sensor frame: turned by yaw
        wx, wy = c * fx - s * fy, s * fx + c * fy
        if along is not None:
            a0, a1 = along
            dot = dot2(wx, wy, a0, a1)
            wx, wy = wx - dot * a0, wy - dot * a1
        k = cfg.guard_lateral_stiffness_n_m
        wx, wy = wx / k, wy / k
        g = cfg.guard_lateral_filter
        ox = offset[0] + g * (wx - offset[0])
        oy = offset[1] + g * (wy - offset[1])
        norm = math.hypot(ox, oy)
        if norm > cfg.guard_max_lateral_m:
            shrink = cfg.guard_max_lateral_m / norm
            ox, oy = ox * shrink, oy * shrink
        offset[0], offset[1] = ox, oy

    def _log(self, log: MotionLog, tick: int, force_mag: float) -> None:
        log.max_force = max(log.max_force, force_mag)
        if tick % self._log_every == 0:
            log.wrench.append(self._wrench.copy())
            log.tcp.append(self.measured_tcp())

    def _at_rest(self) -> bool:
        qvel = self._arm_qvel
        if qvel is None:
            qvel = self.scene.data.qvel[self._ix.arm_dof]
        # Every |qd| <= the settle speed (False for a NaN, as numpy's max would make it).
        return self._slow(qvel.tolist())

    def _settled(self, p_goal: np.ndarray, yaw_goal: float) -> bool:
        cfg = self.config
        if not self._at_rest():
            return False
        x, y, z, yaw = self.measured_tcp()
        err = math.dist((x, y, z), p_goal)
        return err < cfg.position_tolerance_m and abs(wrap_angle(yaw - yaw_goal)) < (
            cfg.yaw_tolerance_rad
        )

    # --- motions ---------------------------------------------------------------------------
    def move_linear(
        self,
        target: tuple[float, float, float, float],
        speed: float,
        force_threshold: float | None = None,
        spin_rate: float = 0.0,
        stop_force_n: float | None = None,
        stop_context: str = "",
    ) -> tuple[Stop, MotionLog]:
        """Straight-line move of the nominal TCP to ``target`` (x, y, z, yaw); see
        ``_move_linear``. ``stop_force_n``: a lower protective-stop level for this motion
        (tripping on one raw reading above it, not ``protective_stop_steps``), e.g. a free move
        in a reduced-speed zone where nothing is meant to be touched; ``stop_context`` names
        it in the stop's message."""
        if stop_force_n is not None:
            if not (0.0 < stop_force_n <= self.config.protective_stop_n):
                raise ValueError(
                    f"stop_force_n {stop_force_n} must lie in (0, {self.config.protective_stop_n}]"
                )
            self._trip_n, self._persist = float(stop_force_n), 1
            self._trip_context = stop_context
        try:
            return self._move_linear(target, speed, force_threshold, spin_rate)
        finally:
            self._trip_n, self._persist = self.config.protective_stop_n, self._persist_default
            self._trip_context = ""

    def _move_linear(
        self,
        target: tuple[float, float, float, float],
        speed: float,
        force_threshold: float | None,
        spin_rate: float,
    ) -> tuple[Stop, MotionLog]:
        """Straight-line move of the nominal TCP to ``target`` (x, y, z, yaw).

        Without ``force_threshold`` it ends REACHED once the measured TCP has settled on the
        target. With one, it is a guarded move: CONTACT as soon as the measured contact force
        magnitude exceeds the threshold (the references stay where they were, so the tool keeps
        pressing with about that force), REACHED when the path is done and the arm at rest
        first; the lateral admittance is on across the direction of travel. With ``spin_rate``
        (rad/s) the spindle turns with the insert torque limit. Either way FORCE_LIMIT / FAULT /
        TIMEOUT can end it.
        """
        cfg = self.config
        guarded = force_threshold is not None
        compliant = guarded
        spinning = spin_rate != 0.0
        x0, y0, z0, yaw0 = self.reference_tcp()
        p_goal = np.array(target[:3], dtype=float)
        yaw_goal = float(target[3])
        path = LinearPath(
            np.array([x0, y0, z0]),
            yaw0,
            p_goal,
            yaw_goal,
            min(speed, cfg.max_speed_m_s),
            cfg.accel_m_s2,
            cfg.yaw_speed_rad_s,
        )
        yaw_goal = path.yaw0 + path.dyaw  # unwrapped goal, so the wrist turns the short way
        log = MotionLog.empty()
        self._restore_spindle()
        if spinning:
            self._set_spindle_torque_limit(cfg.insert_torque_limit_nm)
        spin_limit = min(cfg.insert_torque_limit_nm, self._spin_max_torque)
        stall_ticks = max(1, round(cfg.stall_time_s / self.dt))
        saturated = 0
        act = self._ix.spindle_act
        actuator_force = self._actuator_force
        offset = [0.0, 0.0]
        # Horizontal part of the path's unit direction (zero for a vertical move, unit for a
        # horizontal one): the admittance does not yield along it.
        hn = float(np.linalg.norm(path.delta))
        along = tuple((path.delta[:2] / hn).tolist()) if hn > 0.0 else None
        jinv = None
        t = 0.0
        tick = 0
        t_end = path.duration + cfg.settle_timeout_s
        stop = Stop.TIMEOUT
        # The path evaluated in floats, element by element (what path.at does in numpy).
        dt = self.dt
        x0, y0, z0 = path.p0.tolist()
        dx, dy, dz = path.delta.tolist()
        yaw0, dyaw = path.yaw0, path.dyaw
        s_at = path.s
        v_ff = np.zeros(6)
        while t < t_end:
            s1, s2 = s_at(t + dt), s_at(t + 2.0 * dt)
            px, py, pz, yaw_des = x0 + s1 * dx, y0 + s1 * dy, z0 + s1 * dz, yaw0 + s1 * dyaw
            v_ff[0] = (x0 + s2 * dx - px) / dt
            v_ff[1] = (y0 + s2 * dy - py) / dt
            v_ff[2] = (z0 + s2 * dz - pz) / dt
            v_ff[5] = (yaw0 + s2 * dyaw - yaw_des) / dt
            if compliant:
                self._yield_laterally(offset, yaw_des, along)
                px, py = px + offset[0], py + offset[1]
            qd, jinv = self._ik_track(px, py, pz, yaw_des, tick, jinv, v_ff)
            if spinning:
                self.spindle_ref += spin_rate * self.dt
            self._command(qd, spin_rate if spinning else 0.0)
            fault = self._tick()
            t += self.dt
            tick += 1
            if fault is not None:
                stop = fault
                log.message = self.stop_reason
                break
            f = self._force_magnitude()
            self._log(log, tick, f)
            if guarded and f > force_threshold:
                stop = Stop.CONTACT
                log.message = f"contact: {f:.1f} N > threshold {force_threshold} N"
                break
            if spinning:
                torque = abs(float(actuator_force[act]))
                log.max_torque = max(log.max_torque, torque)
                saturated = saturated + 1 if torque >= 0.98 * spin_limit else 0
                if saturated >= stall_ticks:
                    # The socket found a stop (the hex engaged a seated screw, or it jams):
                    # stop spinning, like a slipping clutch, and keep lowering.
                    spinning = False
                    self.spindle_ref = self.spindle_angle()
                    log.message = "spindle stalled at the insert torque limit; spin stopped"
            if t >= path.duration:
                if guarded and self._at_rest():
                    # In contact the arm cannot sit exactly on the target (it deflects
                    # under load): a guarded move has arrived when its path is done and
                    # the arm is at rest.
                    stop = Stop.REACHED
                    break
                if not guarded and self._settled(p_goal, yaw_goal):
                    stop = Stop.REACHED
                    break
        if stop in (Stop.FORCE_LIMIT, Stop.FAULT, Stop.COLLISION):
            self._protective_stop()
        else:
            if stop is Stop.TIMEOUT:
                log.message = "target not reached within the settle timeout"
            # Freeze: joints hold q_ref, spindle stops where it is (no wind-up after a stall).
            self.spindle_ref = self.spindle_angle()
            self._command(np.zeros(6), 0.0)
        return stop, log

    def rotate_spindle(
        self, angle: float, speed: float, torque_limit: float
    ) -> tuple[Stop, MotionLog, float]:
        """Turn the socket by ``angle`` (rad, + = counter-clockwise from above) at ``speed``
        (rad/s) with the spindle torque limited to ``torque_limit`` (N·m), the TCP x/y held
        (yielding to lateral forces like a guarded move) and its axial force regulated to
        ``spindle_press_n`` (the arm follows a screw that backs out).

        Returns (stop, log, angle actually turned). TORQUE_LIMIT when the motor torque sat at
        its limit for ``stall_time_s``; REACHED when the angle was turned.
        """
        cfg = self.config
        self._set_spindle_torque_limit(torque_limit)
        limit = min(torque_limit, self._spin_max_torque)
        start = self.spindle_angle()
        self.spindle_ref = start
        goal = start + angle
        rate = math.copysign(speed, angle) if angle != 0.0 else 0.0
        cur_rate = 0.0
        x0, y0, z0, yaw0 = self.reference_tcp()
        hold_z = z0
        offset = [0.0, 0.0]
        log = MotionLog.empty()
        actuator_force, act = self._actuator_force, self._ix.spindle_act
        stall_ticks = max(1, round(cfg.stall_time_s / self.dt))
        saturated = 0
        t, tick = 0.0, 0
        t_end = abs(angle) / speed + speed / cfg.spindle_accel_rad_s2 + cfg.settle_timeout_s
        stop = Stop.TIMEOUT
        jinv = None
        # Loop constants, each computed as the expressions below would compute it every tick.
        dt = self.dt
        speed_abs, direction = abs(rate), math.copysign(1.0, rate)
        accel_dt = cfg.spindle_accel_rad_s2 * dt
        two_accel = 2.0 * cfg.spindle_accel_rad_s2
        admittance, press = cfg.spindle_admittance, cfg.spindle_press_n
        vz_max = cfg.spindle_max_axial_speed
        z_hi, z_lo = z0 + cfg.spindle_max_rise_m, z0 - cfg.spindle_max_sink_m
        tolerance = cfg.spindle_tolerance_rad
        saturation = 0.98 * limit
        qpos, spindle_qpos = self._qpos, self._ix.spindle_qpos
        yaw_cs = (math.cos(yaw0), math.sin(yaw0))
        while t < t_end:
            # Spindle reference: trapezoidal speed profile to the goal, then hold (an abrupt
            # stop at full speed would slam a loose screw against the socket's flats).
            if rate != 0.0:
                remaining = (goal - self.spindle_ref) * direction
                v = min(
                    speed_abs,
                    abs(cur_rate) + accel_dt,
                    math.sqrt(two_accel * max(remaining, 0.0)),
                )
                step = v * dt
                if step >= remaining:
                    self.spindle_ref, cur_rate, rate = goal, 0.0, 0.0
                else:
                    self.spindle_ref += math.copysign(step, rate)
                    cur_rate = math.copysign(v, rate)
            else:
                cur_rate = 0.0
            # Axial admittance: rise when pushed harder than the press force, sink when less.
            vz = admittance * (self._wrench_list[2] - press)
            vz = max(-vz_max, min(vz_max, vz))
            hold_z = min(z_hi, max(z_lo, hold_z + vz * dt))
            # Lateral admittance too: the socket centres itself on the screw it turns (and
            # a socket searching for the hex angle can slide onto the head's axis).
            self._yield_laterally(offset, yaw0, None, yaw_cs)
            qd, jinv = self._ik_track(x0 + offset[0], y0 + offset[1], hold_z, yaw0, tick, jinv)
            self._command(qd, cur_rate)
            fault = self._tick()
            t += dt
            tick += 1
            if fault is not None:
                stop = fault
                log.message = self.stop_reason
                break
            torque = abs(float(actuator_force[act]))
            if torque > log.max_torque:
                log.max_torque = torque
            self._log(log, tick, self._force_magnitude())
            saturated = saturated + 1 if torque >= saturation else 0
            if saturated >= stall_ticks:
                stop = Stop.TORQUE_LIMIT
                log.message = f"spindle stalled at its torque limit {limit:.2f} N·m"
                break
            if cur_rate == 0.0 and abs(float(qpos[spindle_qpos]) - goal) < tolerance:
                stop = Stop.REACHED
                break
        turned = self.spindle_angle() - start
        if stop in (Stop.FORCE_LIMIT, Stop.FAULT):
            self._protective_stop()
        else:
            if stop is Stop.TIMEOUT:
                log.message = "spindle did not reach its angle in time"
            self.spindle_ref = self.spindle_angle()
            self._command(np.zeros(6), 0.0)
        return stop, log, turned

    def move_joints(self, q_goal: np.ndarray, max_speed_fraction: float = 0.5) -> Stop:
        """Joint-space move (home): linear interpolation at a fraction of the joint speeds."""
        self._restore_spindle()
        q0 = self.q_ref.copy()
        dq = np.asarray(q_goal, dtype=float) - q0
        vmax = self.kin.max_speed * max_speed_fraction
        duration = max(float(np.max(np.abs(dq) / vmax)), self.dt)
        t = 0.0
        while t < duration + self.config.settle_timeout_s:
            s = min(1.0, (t + self.dt) / duration)
            # Smoothstep keeps the start and end velocities zero.
            w = s * s * (3.0 - 2.0 * s)
            q_new = q0 + w * dq
            qd = (q_new - self.q_ref) / self.dt
            self.q_ref = q_new
            self._command(qd, 0.0)
            fault = self._tick()
            t += self.dt
            if fault is not None:
                self._protective_stop()
                return fault
            d = self.scene.data
            if s >= 1.0 and np.abs(d.qvel[self._ix.arm_dof]).max() < self.config.settle_joint_speed:
                return Stop.REACHED
        return Stop.TIMEOUT

    def hold(self, duration: float) -> Stop | None:
        """Keep the current references for ``duration`` s (let the arm settle)."""
        t = 0.0
        self._command(np.zeros(6), 0.0)
        while t < duration:
            fault = self._tick()
            t += self.dt
            if fault is not None:
                self._protective_stop()
                return fault
        return None
