"""``MujocoBackend``: the digital twin behind ``nesytamp.execution.backend.RobotBackend``.

What the framework may receive: the ``RobotBackend`` methods only. ``MujocoBackend`` itself
holds the scene, the controller, the sensors and the wrist camera (for the twin's own tools:
data generation, benchmarks, tests), and through the scene a determined caller could read the
model's truth; so the task loop gets ``Twin.task_backend``, a ``BackendView`` that exposes the
Protocol's methods and nothing else. The pack's oracles live on ``Twin.oracle``, a separate
object the task loop is never given.

Argument checking happens before anything is commanded: malformed arguments (wrong type, NaN,
non-positive speed, a threshold above the force cap ...) raise ``ValueError``; a target outside
the workspace box (or one the arm cannot reach with the tool pointing down) returns a result with
status WORKSPACE and leaves every actuator untouched. Ordinary endings are results, never
exceptions. After a FAULT (simulator instability) the backend refuses motions with FAULT until
``reset`` (the real robot would need a restart too).

Timing: every method that moves advances the simulation clock (``time_s``); ``capture_rgbd``
holds the arm still for one frame period (1/30 s) and renders the state at its end, as a
camera running at 30 fps would; ``read_wrench`` and ``tcp_pose`` take no time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from nesytamp.execution.backend import (
    MotionResult,
    MotionStatus,
    RGBDFrame,
    SpindleResult,
    TcpPose,
)
from nesytamp.sim.controller import CellController, MotionLog, Stop
from nesytamp.sim.pack import PackLayout
from nesytamp.sim.rendering import CameraNoise, CameraRenderer, add_noise
from nesytamp.sim.scene import Scene
from nesytamp.sim.sensors import ForceTorqueSensor

_STATUS = {
    Stop.REACHED: MotionStatus.REACHED,
    Stop.CONTACT: MotionStatus.CONTACT,
    Stop.FORCE_LIMIT: MotionStatus.FORCE_LIMIT,
    Stop.TORQUE_LIMIT: MotionStatus.TORQUE_LIMIT,
    Stop.TIMEOUT: MotionStatus.TIMEOUT,
    Stop.FAULT: MotionStatus.FAULT,
}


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
    """Limits on command arguments (beyond them a call raises ``ValueError``)."""

    max_speed_m_s: float = 0.5
    max_guarded_speed_m_s: float = 0.05
    max_spin_rad_s: float = 20.0
    frame_period_s: float = 1.0 / 30.0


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
        return self.ft.read()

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
        if status is MotionStatus.FAULT:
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
    def move_tcp(self, target: TcpPose, speed_m_s: float = 0.1) -> MotionResult:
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
        stop, log = self.controller.move_linear((target.x, target.y, target.z, target.yaw), speed)
        return self._motion_result(stop, log, t0)

    def guarded_move(
        self,
        target: TcpPose,
        force_threshold_n: float,
        speed_m_s: float = 0.01,
        spin_rad_s: float = 0.0,
    ) -> MotionResult:
        target = self._pose(target)
        threshold = self._number("force_threshold_n", force_threshold_n, positive=True)
        cap = self.controller.config.force_cap_n
        if threshold >= cap:
            raise ValueError(f"force_threshold_n {threshold} must be below the force cap {cap}")
        speed = self._number("speed_m_s", speed_m_s, positive=True)
        if speed > self.limits.max_guarded_speed_m_s:
            raise ValueError(
                f"guarded speed {speed} above the limit {self.limits.max_guarded_speed_m_s}"
            )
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
        if status is MotionStatus.FAULT:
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
        stop = self.controller.hold(self.limits.frame_period_s)
        if stop is Stop.FAULT:
            self._health.fault = "simulator fault while capturing a frame"
        rgb, depth = self.camera.rgbd(self.scene.data)
        rgb, depth = add_noise(rgb, depth, self.camera_noise, self.rng)
        cam = self.scene.config.camera
        return RGBDFrame(
            rgb=rgb,
            depth=depth,
            fx=cam.fx,
            fy=cam.fy,
            cx=cam.cx,
            cy=cam.cy,
            stamp_s=self.scene.time,
        )


def _forward(method):
    """A plain function calling ``method`` (a bound method would expose its ``__self__``)."""

    def call(*args, **kwargs):
        return method(*args, **kwargs)

    call.__doc__ = method.__doc__
    call.__name__ = method.__name__
    return call


class BackendView:
    """Only the ``RobotBackend`` methods of a backend, and no attribute that leads back to its
    internals: what the framework's task loop is handed (``Twin.task_backend``)."""

    __slots__ = (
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
        for name in self.__slots__:
            object.__setattr__(self, name, _forward(getattr(backend, name)))

    def __setattr__(self, name: str, value: object) -> None:
        raise AttributeError("BackendView is read-only")

    def __repr__(self) -> str:
        return "BackendView(RobotBackend of the MuJoCo twin)"
