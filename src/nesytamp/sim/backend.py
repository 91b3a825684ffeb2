"""``MujocoBackend``: the digital twin behind ``nesytamp.execution.backend.RobotBackend``.

What the framework may receive: the ``RobotBackend`` methods only. ``MujocoBackend`` itself
holds the scene, the controller, the sensors and the wrist camera (for the twin's own tools:
data generation, benchmarks, tests), and through the scene a determined caller could read the
model's truth; so the task loop gets ``Twin.task_backend``, a ``BackendView`` that exposes the
Protocol's methods and nothing else. The pack's oracles live on ``Twin.oracle``, a separate
object the task loop is never given.

Argument checking happens before anything is commanded: malformed arguments (wrong type, NaN,
non-positive speed ...) and guarded moves outside the envelope that keeps the contact force
below the cap (``BackendLimits``) raise ``ValueError`` naming the limit; a target outside
the workspace box (or one the arm cannot reach with the tool pointing down) returns a result with
status WORKSPACE and leaves every actuator untouched. Ordinary endings are results, never
exceptions. After a FAULT (simulator instability) the backend refuses motions with FAULT until
``reset`` (the real robot would need a restart too).

Capabilities (``RobotBackend.capabilities``): the twin is deterministic (same seed, same
commands, same results: ``Twin``), and ``MujocoBackend.inject_sensor_fault`` strikes an F/T or
camera dropout at once; the task loop's ``BackendView`` offers no fault injection.

Timing: every method that moves advances the simulation clock (``time_s``); ``capture_rgbd``
holds the arm still for one frame period (1/30 s) and renders the state at its end, as a
camera running at 30 fps would; ``read_wrench`` and ``tcp_pose`` take no time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields, replace

import numpy as np

from nesytamp.execution.backend import (
    BackendCapabilities,
    MotionResult,
    MotionStatus,
    RGBDFrame,
    SensorFault,
    SpindleResult,
    TcpPose,
)
from nesytamp.sim.control_config import ControllerConfig, Stop
from nesytamp.sim.controller import CellController, MotionLog
from nesytamp.sim.dropouts import DroppingCamera, DroppingForceTorque
from nesytamp.sim.pack import PackLayout
from nesytamp.sim.rendering import CameraNoise, CameraRenderer, add_noise
from nesytamp.sim.scene import Scene
from nesytamp.sim.sensors import ForceTorqueSensor
from nesytamp.sim.tool import SpindleSpec

_STATUS = {
    Stop.REACHED: MotionStatus.REACHED,
    Stop.CONTACT: MotionStatus.CONTACT,
    Stop.FORCE_LIMIT: MotionStatus.FORCE_LIMIT,
    Stop.TORQUE_LIMIT: MotionStatus.TORQUE_LIMIT,
    Stop.TIMEOUT: MotionStatus.TIMEOUT,
    Stop.FAULT: MotionStatus.FAULT,
    Stop.COLLISION: MotionStatus.COLLISION,
}
# Endings after which the backend refuses motions until the twin is reset: a simulator or
# sensor fault, and a protective stop (a UR needs one acknowledged before it moves again).
_LATCHING = (MotionStatus.FAULT, MotionStatus.FORCE_LIMIT)


@dataclass(frozen=True)
class WorkspaceLimits:
    """An axis-aligned box (world frame, m) the TCP target must lie in, and a yaw range."""

    x: tuple[float, float]
    y: tuple[float, float]
    z: tuple[float, float]
    yaw: tuple[float, float] = (-math.pi, math.pi)

    def __post_init__(self) -> None:
        for name in ("x", "y", "z", "yaw"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ValueError(f"WorkspaceLimits.{name} must be a finite interval lo < hi")

    @classmethod
    def around(
        cls, layout: PackLayout, margin_xy: float = 0.08, below: float = 0.02, above: float = 0.4
    ) -> WorkspaceLimits:
        """The box over the pack's cover: its footprint grown by ``margin_xy``, from ``below``
        under the cover top (guarded moves aim below a surface: the force probe's top touch
        searches down to 12 mm under an estimate that may itself be low) to ``above`` it."""
        sx, sy = layout.cover_size
        return cls(
            x=(layout.centre_x - 0.5 * sx - margin_xy, layout.centre_x + 0.5 * sx + margin_xy),
            y=(layout.centre_y - 0.5 * sy - margin_xy, layout.centre_y + 0.5 * sy + margin_xy),
            z=(layout.cover_top_z - below, layout.cover_top_z + above),
        )

    def violation(self, pose: TcpPose) -> str | None:
        """Why ``pose`` lies outside, or None if inside."""
        for name, value in (("x", pose.x), ("y", pose.y), ("z", pose.z), ("yaw", pose.yaw)):
            lo, hi = getattr(self, name)
            if not (lo <= value <= hi):
                return f"{name}={value:.4f} outside [{lo:.4f}, {hi:.4f}]"
        return None


@dataclass(frozen=True)
class BackendLimits:
    """Limits on command arguments (beyond them a call raises ``ValueError`` naming the limit)
    and the reduced-speed zone over the pack: together they keep the contact force at the tool
    below the controller's force cap (``ControllerConfig.force_cap_n``, 60 N).

    Why these figures (measured on the twin's M6 pack, contact force from MuJoCo's contact
    solution at every physics step; ``make reliability``, families "force cap"):

    - guarded moves *along* the tool axis may go up to ``max_guarded_speed_m_s``: the socket
      meets a head or the cover on the spindle's spring (4 N preload, 3 kN/m, 6 mm of travel,
      so 22 N at its end), and the impact of the socket's own mass peaked at 48 N at 50 mm/s;
    - *across* the axis nothing is sprung: a lateral touch's impact grows with speed by about
      4 N per mm/s (23 N at 5 mm/s, 42 N at 10, 67 N at 15), hence
      ``max_guarded_lateral_speed_m_s`` on the horizontal component of a guarded move;
    - a threshold up to ``compliant_threshold_n`` stops the move while the spring still has
      travel left. Above it the spring bottoms out, and its end stop is a rigid impact that grew
      from 30 N at 5 mm/s to over 80 N at 30 mm/s: thresholds up to ``max_guarded_threshold_n``
      are accepted only at ``press_speed_m_s`` or slower (the peak is then the threshold plus
      about 2 N), and none above it (it must stay below the controller's protective stop);
    - an unguarded move (``move_tcp``) that reaches below ``zone_clearance_m`` over the highest
      head top (the reduced-speed zone, as a UR's reduced mode near a safety plane) runs at no
      more than ``zone_speed_m_s`` and makes a protective stop on a contact force above
      ``zone_contact_n`` (raw F/T, every physics step): in the zone nothing is meant to be
      touched by a free move, and 10 N stops it on the spring, long before its end. A rise
      straight up (within ``lift_tolerance_m`` horizontally) cannot run into the pack and keeps
      its speed (the tool may be pressing on a head when it leaves).
    """

    max_speed_m_s: float = 0.5
    # --- guarded moves ---
    max_guarded_speed_m_s: float = 0.05
    max_guarded_lateral_speed_m_s: float = 0.01
    compliant_threshold_n: float = 20.0
    max_guarded_threshold_n: float = 40.0
    press_speed_m_s: float = 0.005
    # --- the reduced-speed zone over the pack (unguarded moves) ---
    zone_clearance_m: float = 0.0015
    zone_speed_m_s: float = 0.01
    zone_contact_n: float = 10.0
    lift_tolerance_m: float = 0.002
    # --- spindle, camera ---
    max_spin_rad_s: float = 20.0
    frame_period_s: float = 1.0 / 30.0

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ValueError(f"BackendLimits.{f.name} must be a finite number, got {v!r}")
            if v <= 0.0:
                raise ValueError(f"BackendLimits.{f.name} must be > 0, got {v}")
        if not (self.compliant_threshold_n <= self.max_guarded_threshold_n):
            raise ValueError("BackendLimits: compliant_threshold_n above max_guarded_threshold_n")
        if not (
            self.press_speed_m_s <= self.max_guarded_speed_m_s
            and self.max_guarded_lateral_speed_m_s <= self.max_guarded_speed_m_s
            and self.zone_speed_m_s <= self.max_speed_m_s
        ):
            raise ValueError(
                "BackendLimits: the press, lateral and zone speeds must not exceed the speeds "
                "they restrict"
            )

    def check_against(self, controller: ControllerConfig, spindle: SpindleSpec) -> None:
        """``ValueError`` when the limits do not fit the controller and tool they guard: every
        accepted guarded threshold must lie below the protective stop, and the compliant
        threshold and the zone's contact stop within the spindle spring's force range."""
        stop = controller.protective_stop_n
        if self.max_guarded_threshold_n >= stop:
            raise ValueError(
                f"BackendLimits.max_guarded_threshold_n {self.max_guarded_threshold_n} N must lie "
                f"below the protective stop {stop} N"
            )
        spring_end = spindle.float_preload_n + spindle.float_stiffness_n_m * spindle.float_travel_m
        for name in ("compliant_threshold_n", "zone_contact_n"):
            if getattr(self, name) >= spring_end:
                raise ValueError(
                    f"BackendLimits.{name} {getattr(self, name)} N must lie below the spindle "
                    f"spring's end-of-travel force {spring_end:.1f} N"
                )


@dataclass
class _Health:
    fault: str | None = None


@dataclass
class MujocoBackend:
    """``RobotBackend`` on the MuJoCo cell. Build it through ``Twin.create``."""

    scene: Scene
    controller: CellController
    ft: ForceTorqueSensor
    camera: CameraRenderer
    camera_noise: CameraNoise
    workspace: WorkspaceLimits
    rng: np.random.Generator
    limits: BackendLimits = field(default_factory=BackendLimits)
    _health: _Health = field(default_factory=_Health)

    def __post_init__(self) -> None:
        self.limits.check_against(self.controller.config, self.scene.config.spindle)
        lay = self.scene.layout
        # The reduced-speed zone: everything below this height over the pack (its highest
        # surfaces are the seated head tops, every screw of a pack being of one size).
        self.zone_top_z = lay.cover_top_z + lay.screw.head_height + self.limits.zone_clearance_m

    capabilities = BackendCapabilities(
        deterministic=True, sensor_faults=frozenset({"camera", "force_torque"})
    )

    def inject_sensor_fault(self, sensor: str) -> None:
        """``SensorFaultInjection.inject_sensor_fault``: from now on the F/T sensor reads NaN
        (``"force_torque"``: ``read_wrench`` raises ``SensorFault``, a motion ends with FAULT) or
        the camera delivers nothing (``"camera"``: ``capture_rgbd`` raises ``SensorFault``).
        Not undone by ``Twin.reset``: a twin under a struck fault is for that check only
        (``faults.FaultInjector`` strikes and removes them around a task)."""
        if sensor == "force_torque":
            dropping = DroppingForceTorque(self.controller.ft)
            self.controller.ft = self.ft = dropping  # type: ignore[assignment]
            dropping.drop()
        elif sensor == "camera":
            self.camera = DroppingCamera(self.camera, frame=0)  # type: ignore[assignment]
        else:
            raise ValueError(
                f"no fault injection for sensor {sensor!r}; this backend strikes "
                f"{sorted(self.capabilities.sensor_faults)}"
            )

    # --- state -----------------------------------------------------------------------------
    def tcp_pose(self) -> TcpPose:
        x, y, z, yaw = self.controller.measured_tcp()
        return TcpPose(x, y, z, yaw)

    def joint_positions(self) -> np.ndarray:
        return self.controller.joint_positions()

    def spindle_angle(self) -> float:
        """Spindle encoder (rad, + = counter-clockwise seen from above). Not part of the
        Protocol: the socket's hex angle in the world is ``tcp_pose().yaw + spindle_angle()``."""
        return self.controller.spindle_angle()

    def time_s(self) -> float:
        return self.scene.time

    def read_wrench(self) -> np.ndarray:
        """``RobotBackend.read_wrench``; a non-finite reading (an F/T dropout) faults the
        backend and raises ``SensorFault``."""
        w = self.ft.read()
        if not np.isfinite(w).all():
            self._health.fault = "F/T sensor dropout: non-finite wrench reading"
            raise SensorFault("force_torque", self._health.fault)
        return w

    @property
    def faulted(self) -> str | None:
        """Why the backend is faulted (None when healthy)."""
        return self._health.fault

    def clear_fault(self) -> None:
        """Called by ``Twin.reset`` after the simulation state was reset."""
        self._health.fault = None
        self.controller.sync()

    # --- argument checks -------------------------------------------------------------------
    @staticmethod
    def _number(name: str, value: object, positive: bool = False) -> float:
        if isinstance(value, bool) or not isinstance(value, (int, float, np.floating)):
            raise ValueError(f"{name} must be a number, got {type(value).__name__}")
        v = float(value)
        if not math.isfinite(v):
            raise ValueError(f"{name} must be finite, got {v}")
        if positive and v <= 0.0:
            raise ValueError(f"{name} must be > 0, got {v}")
        return v

    def _pose(self, target: object) -> TcpPose:
        if not isinstance(target, TcpPose):
            raise ValueError(f"target must be a TcpPose, got {type(target).__name__}")
        for name in ("x", "y", "z", "yaw"):
            self._number(f"target.{name}", getattr(target, name))
        return target

    def _refuse(self, target: TcpPose) -> str | None:
        """Why a target cannot be commanded (outside the box or unreachable), else None."""
        why = self.workspace.violation(target)
        if why is not None:
            return f"target outside the workspace: {why}"
        q = self.controller.kin.solve(target.xyz, target.yaw, self.controller.q_ref)
        if q is None:
            return "target not reachable with the tool pointing down"
        return None

    # --- results ---------------------------------------------------------------------------
    def _motion_result(self, stop: Stop, log: MotionLog, t0: float) -> MotionResult:
        status = _STATUS[stop]
        if status in _LATCHING:
            if not log.message:
                log.message = f"simulator fault: {self.scene.warnings() or 'non-finite state'}"
            self._health.fault = log.message
        return MotionResult(
            status=status,
            tcp=self.tcp_pose(),
            duration_s=self.scene.time - t0,
            max_force_n=log.max_force,
            message=log.message,
            wrench_log=log.wrench_array(),
            tcp_log=log.tcp_array(),
        )

    def _early(self, status: MotionStatus, message: str) -> MotionResult:
        return MotionResult(status, self.tcp_pose(), 0.0, 0.0, message)

    def _fault_message(self) -> str:
        return f"backend is faulted ({self._health.fault}); reset the twin"

    # --- motions ---------------------------------------------------------------------------
    def in_reduced_zone(self, target: TcpPose) -> bool:
        """Whether a free move from the current reference to ``target`` reaches into the
        reduced-speed zone over the pack (see ``BackendLimits``), a rise straight up excepted.
        Not part of the Protocol."""
        x0, y0, z0, _ = self.controller.reference_tcp()
        if min(z0, target.z) >= self.zone_top_z:
            return False
        if target.z >= z0:
            mx, my, _, _ = self.controller.measured_tcp()
            sideways = min(math.hypot(target.x - x0, target.y - y0),
                           math.hypot(target.x - mx, target.y - my))  # fmt: skip
            if sideways <= self.limits.lift_tolerance_m:
                return False
        return True

    def move_tcp(self, target: TcpPose, speed_m_s: float = 0.1) -> MotionResult:
        """``RobotBackend.move_tcp``. In the reduced-speed zone over the pack the move runs at
        ``min(speed_m_s, zone_speed_m_s)`` and makes a protective stop (FORCE_LIMIT) on a
        contact force above ``zone_contact_n`` (see ``BackendLimits``); the result's message
        says so."""
        target = self._pose(target)
        speed = self._number("speed_m_s", speed_m_s, positive=True)
        if speed > self.limits.max_speed_m_s:
            raise ValueError(f"speed_m_s {speed} above the limit {self.limits.max_speed_m_s}")
        if self._health.fault:
            return self._early(MotionStatus.FAULT, self._fault_message())
        why = self._refuse(target)
        if why is not None:
            return self._early(MotionStatus.WORKSPACE, why)
        t0 = self.scene.time
        goal = (target.x, target.y, target.z, target.yaw)
        if not self.in_reduced_zone(target):
            stop, log = self.controller.move_linear(goal, speed)
            return self._motion_result(stop, log, t0)
        lim = self.limits
        stop, log = self.controller.move_linear(
            goal,
            min(speed, lim.zone_speed_m_s),
            stop_force_n=lim.zone_contact_n,
            stop_context="reduced-speed zone over the pack",
        )
        if not log.message:
            log.message = (
                f"reduced-speed zone over the pack: {min(speed, lim.zone_speed_m_s) * 1e3:.0f} "
                f"mm/s, protective stop above {lim.zone_contact_n:.0f} N"
            )
        return self._motion_result(stop, log, t0)

    def guarded_move(
        self,
        target: TcpPose,
        force_threshold_n: float,
        speed_m_s: float = 0.01,
        spin_rad_s: float = 0.0,
    ) -> MotionResult:
        """``RobotBackend.guarded_move`` within the guarded-move envelope of ``BackendLimits``
        (speed along and across the tool axis, threshold by speed); a command outside it
        raises ``ValueError`` naming the limit, before anything moves."""
        target = self._pose(target)
        threshold = self._number("force_threshold_n", force_threshold_n, positive=True)
        speed = self._number("speed_m_s", speed_m_s, positive=True)
        self._check_guarded(target, threshold, speed)
        spin = self._number("spin_rad_s", spin_rad_s)
        if abs(spin) > self.limits.max_spin_rad_s:
            raise ValueError(f"spin_rad_s {spin} above the limit {self.limits.max_spin_rad_s}")
        if self._health.fault:
            return self._early(MotionStatus.FAULT, self._fault_message())
        why = self._refuse(target)
        if why is not None:
            return self._early(MotionStatus.WORKSPACE, why)
        t0 = self.scene.time
        stop, log = self.controller.move_linear(
            (target.x, target.y, target.z, target.yaw),
            speed,
            force_threshold=threshold,
            spin_rate=spin,
        )
        return self._motion_result(stop, log, t0)

    def _check_guarded(self, target: TcpPose, threshold: float, speed: float) -> None:
        """``ValueError`` when a guarded move lies outside the envelope (``BackendLimits``)."""
        lim, cfg = self.limits, self.controller.config
        if threshold > lim.max_guarded_threshold_n:
            raise ValueError(
                f"force_threshold_n {threshold} N above the guarded-move limit "
                f"{lim.max_guarded_threshold_n} N (protective stop at "
                f"{cfg.protective_stop_n:.0f} N, force cap {cfg.force_cap_n:.0f} N)"
            )
        if speed > lim.max_guarded_speed_m_s:
            raise ValueError(f"guarded speed {speed} above the limit {lim.max_guarded_speed_m_s}")
        if threshold > lim.compliant_threshold_n and speed > lim.press_speed_m_s:
            raise ValueError(
                f"guarded speed {speed} m/s above the press speed {lim.press_speed_m_s} m/s "
                f"for a threshold above {lim.compliant_threshold_n} N (the spindle's spring "
                f"bottoms out: its end stop is rigid)"
            )
        x0, y0, z0, _ = self.controller.reference_tcp()
        length = math.dist((x0, y0, z0), (target.x, target.y, target.z))
        if length > 0.0:
            lateral = speed * math.hypot(target.x - x0, target.y - y0) / length
            if lateral > lim.max_guarded_lateral_speed_m_s * (1.0 + 1e-9):
                raise ValueError(
                    f"guarded speed across the tool axis {lateral:.4f} m/s above the limit "
                    f"{lim.max_guarded_lateral_speed_m_s} m/s (nothing is sprung sideways)"
                )

    def rotate_spindle(
        self, angle_rad: float, speed_rad_s: float = 3.0, torque_limit_nm: float = 10.0
    ) -> SpindleResult:
        angle = self._number("angle_rad", angle_rad)
        speed = self._number("speed_rad_s", speed_rad_s, positive=True)
        if speed > self.limits.max_spin_rad_s:
            raise ValueError(f"speed_rad_s {speed} above the limit {self.limits.max_spin_rad_s}")
        torque = self._number("torque_limit_nm", torque_limit_nm, positive=True)
        ceiling = self.scene.config.spindle.max_torque_nm
        if torque > ceiling:
            raise ValueError(f"torque_limit_nm {torque} above the spindle's {ceiling} N·m")
        if self._health.fault:
            return SpindleResult(MotionStatus.FAULT, 0.0, 0.0, 0.0, 0.0, self._fault_message())
        t0 = self.scene.time
        z0 = self.tcp_pose().z
        stop, log, turned = self.controller.rotate_spindle(angle, speed, torque)
        status = _STATUS[stop]
        if status in _LATCHING:
            if not log.message:  # say why, as _motion_result does
                log.message = f"simulator fault: {self.scene.warnings() or 'non-finite state'}"
            self._health.fault = log.message
        return SpindleResult(
            status=status,
            angle_rad=turned,
            max_torque_nm=log.max_torque,
            axial_travel_m=self.tcp_pose().z - z0,
            duration_s=self.scene.time - t0,
            message=log.message,
            wrench_log=log.wrench_array(),
            tcp_log=log.tcp_array(),
        )

    def capture_rgbd(self) -> RGBDFrame:
        """``RobotBackend.capture_rgbd``. ``SensorFault`` when the camera gives no valid frame
        (none, wrong shape or type, non-finite depth, no depth at all: a black frame) and when
        the backend is faulted (no frame of a cell in an unknown state); a protective stop
        while the arm holds still for the frame faults the backend (the frame itself stands)."""
        if self._health.fault:
            raise SensorFault("camera", f"no frame: {self._fault_message()}")
        stop = self.controller.hold(self.limits.frame_period_s)
        if stop is Stop.FAULT:
            self._health.fault = self.controller.stop_reason or "simulator fault"
            raise SensorFault("camera", f"no frame: {self._health.fault}")
        if stop is not None:
            self._health.fault = f"{self.controller.stop_reason} (while capturing a frame)"
        rgb, depth = self.camera.rgbd(self.scene.data)
        cam = self.scene.config.camera
        why = _invalid_frame(rgb, depth, (cam.height, cam.width))
        if why is not None:
            raise SensorFault("camera", f"camera frame dropout: {why}")
        rgb, depth = add_noise(rgb, depth, self.camera_noise, self.rng)
        return RGBDFrame(
            rgb=rgb,
            depth=depth,
            fx=cam.fx,
            fy=cam.fy,
            cx=cam.cx,
            cy=cam.cy,
            stamp_s=self.scene.time,
        )


def _invalid_frame(rgb: object, depth: object, shape: tuple[int, int]) -> str | None:
    """Why a rendered (rgb, depth) pair is not a frame, or None if it is one."""
    if not isinstance(rgb, np.ndarray) or not isinstance(depth, np.ndarray):
        return "no image arrived"
    if rgb.shape != (*shape, 3) or rgb.dtype != np.uint8 or depth.shape != shape:
        return f"rgb {rgb.shape} {rgb.dtype} / depth {depth.shape}, expected {shape}"
    if not np.isfinite(depth).all():
        return "depth contains NaN or Inf"
    if not (depth > 0.0).any():
        return "no depth at all (a black frame)"
    return None


def _forward(method):
    """A plain function calling ``method`` (a bound method would expose its ``__self__``)."""

    def call(*args, **kwargs):
        return method(*args, **kwargs)

    call.__doc__ = method.__doc__
    call.__name__ = method.__name__
    return call


class BackendView:
    """Only the ``RobotBackend`` methods of a backend, and no attribute that leads back to its
    internals: what the framework's task loop is handed (``Twin.task_backend``). Its
    ``capabilities`` are the backend's, without fault injection (the view offers none)."""

    __slots__ = (
        "capabilities",
        "capture_rgbd",
        "guarded_move",
        "joint_positions",
        "move_tcp",
        "read_wrench",
        "rotate_spindle",
        "tcp_pose",
        "time_s",
    )

    def __init__(self, backend: MujocoBackend) -> None:
        for name in self.__slots__[1:]:
            object.__setattr__(self, name, _forward(getattr(backend, name)))
        capabilities = replace(backend.capabilities, sensor_faults=frozenset())
        object.__setattr__(self, "capabilities", capabilities)

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError("BackendView is read-only")

    def __repr__(self) -> str:
        return "BackendView(RobotBackend of the MuJoCo twin)"
