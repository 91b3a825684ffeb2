"""The one interface between the framework and a robot cell: ``RobotBackend``.

The MuJoCo digital twin (``nesytamp.sim.MujocoBackend``) implements it; a real UR10e cell
implements the same methods over its drivers. Nothing above this interface knows which it has.

Frames and units, everywhere in this interface:
- world frame = the pack frame: z up, metres; the cover's top surface is a plane of constant z;
- the tool axis points straight down (-z of the world). A TCP pose is therefore 4-DOF,
  ``TcpPose(x, y, z, yaw)``: the socket tip's centre in metres and the rotation of the tool
  about its axis in radians (the same convention as a screw pose [x, y, z, θ]);
- wrenches are [Fx, Fy, Fz, Tx, Ty, Tz] in N and N·m, in the F/T sensor frame, whose axes are
  aligned with the world's when yaw = 0; Fz > 0 means the tool is pushed up (contact below);
- spindle angles are radians, positive = counter-clockwise seen from above (the unscrewing sense).

``nesytamp check-backend MODULE:FACTORY`` runs this contract against a backend
(``nesytamp.execution.conformance``; docs/backends.md).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np

from nesytamp.errors import NesytampError


@dataclass(frozen=True)
class TcpPose:
    """Socket-tip pose, world frame: position (m) and yaw about the vertical tool axis (rad)."""

    x: float
    y: float
    z: float
    yaw: float = 0.0

    @property
    def xyz(self) -> np.ndarray:
        return np.array([self.x, self.y, self.z])

    def offset(self, dx: float = 0.0, dy: float = 0.0, dz: float = 0.0, dyaw: float = 0.0):
        return TcpPose(self.x + dx, self.y + dy, self.z + dz, self.yaw + dyaw)


class MotionStatus(enum.StrEnum):
    """Why a motion ended. Only ``REACHED`` and ``CONTACT`` are ordinary endings."""

    REACHED = "reached"  # the target was reached
    CONTACT = "contact"  # a guarded move stopped on its force threshold (the expected stop)
    FORCE_LIMIT = "force_limit"  # protective stop: the contact force neared the cap
    # A free move met something where it did not expect to (the twin: in its reduced-speed
    # zone over the pack) and stopped on it, far below the cap; nothing was overloaded.
    COLLISION = "collision"
    TORQUE_LIMIT = "torque_limit"  # the spindle stalled at its torque limit
    WORKSPACE = "workspace"  # the target lies outside the workspace; nothing was commanded
    TIMEOUT = "timeout"  # the target was not reached in the allowed time
    FAULT = "fault"  # sensor dropout, simulator instability (NaN, warnings), or invalid input


@dataclass(frozen=True)
class MotionResult:
    """Outcome of one motion command.

    ``wrench_log`` (T, 6) and ``tcp_log`` (T, 4: x, y, z, yaw) are sensor samples recorded
    during the motion at ``log_rate_hz``; they are what force perception learns from.
    """

    status: MotionStatus
    tcp: TcpPose
    duration_s: float
    max_force_n: float
    message: str = ""
    wrench_log: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    tcp_log: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))

    @property
    def ok(self) -> bool:
        return self.status in (MotionStatus.REACHED, MotionStatus.CONTACT)


@dataclass(frozen=True)
class SpindleResult:
    """Outcome of a spindle rotation: angle actually turned (rad), peak torque (N·m), and the
    axial travel of the tool along its axis during the turn (m, positive = up)."""

    status: MotionStatus
    angle_rad: float
    max_torque_nm: float
    axial_travel_m: float
    duration_s: float
    message: str = ""
    wrench_log: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    tcp_log: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))

    @property
    def ok(self) -> bool:
        return self.status in (MotionStatus.REACHED, MotionStatus.CONTACT)


@dataclass(frozen=True)
class RGBDFrame:
    """One wrist-camera frame. ``rgb`` (H, W, 3) uint8; ``depth`` (H, W) float32, metric
    metres along the optical axis (0 where nothing was hit). Intrinsics in pixels."""

    rgb: np.ndarray
    depth: np.ndarray
    fx: float
    fy: float
    cx: float
    cy: float
    stamp_s: float


class SensorFault(NesytampError, RuntimeError):
    """A sensor gave no valid data: a camera frame that did not arrive (or arrived empty,
    black, with non-finite depth), an F/T reading that is not finite. Raised by
    ``RobotBackend.capture_rgbd`` / ``read_wrench`` instead of returning a stale or invalid
    sample; the task must stop in a safe state (the forward flow records it as faulted).
    ``sensor`` names the device (``"camera"``, ``"force_torque"``)."""

    def __init__(self, sensor: str, message: str) -> None:
        super().__init__(message)
        self.sensor = sensor


# The sensors a ``SensorFault`` can name.
SENSORS = ("camera", "force_torque")


@dataclass(frozen=True)
class BackendCapabilities:
    """What a backend declares about itself, so that a conformance check knows what it may
    test (``nesytamp check-backend``); each field must be true of the backend.

    ``deterministic``: two backends built by the same factory call, given the same command
    sequence, return identical results (readings, frames and motion results, bit for bit).
    A real cell is not; a seeded simulator can be.
    ``sensor_faults``: the sensors (names of ``SENSORS``) whose dropout the backend can strike
    on request through ``SensorFaultInjection.inject_sensor_fault``: a simulator's or a test
    rig's facility, never a production cell's.
    """

    deterministic: bool = False
    sensor_faults: frozenset[str] = frozenset()

    def __post_init__(self) -> None:
        if not isinstance(self.deterministic, bool):
            raise ValueError(
                f"BackendCapabilities.deterministic must be a bool, got {self.deterministic!r}"
            )
        if not isinstance(self.sensor_faults, frozenset):
            raise ValueError("BackendCapabilities.sensor_faults must be a frozenset of names")
        unknown = sorted(self.sensor_faults - set(SENSORS))
        if unknown:
            raise ValueError(
                f"BackendCapabilities.sensor_faults: unknown sensors {unknown}; known: "
                f"{list(SENSORS)}"
            )


@runtime_checkable
class SensorFaultInjection(Protocol):
    """A backend that can strike a sensor dropout on request (those its
    ``capabilities.sensor_faults`` name)."""

    def inject_sensor_fault(self, sensor: str) -> None:
        """From now on, for the backend's life, ``sensor`` gives no valid data: the method
        reading it raises ``SensorFault(sensor, ...)``. ``ValueError`` for a sensor not in
        ``capabilities.sensor_faults``."""
        ...


@runtime_checkable
class RobotBackend(Protocol):
    """What the primitives may ask of a robot cell. All methods block until done.

    A method never raises for an ordinary outcome (contact, limit, timeout): it returns a result
    whose status says why it stopped. It raises ``ValueError`` only for malformed arguments
    (NaN, wrong shape) or commands outside the cell's safety limits, before anything is
    commanded, and ``SensorFault`` when a sensor gave no valid data.

    ``capabilities`` declares what the backend is (``BackendCapabilities``): what a
    conformance check may rely on.
    """

    capabilities: BackendCapabilities

    def tcp_pose(self) -> TcpPose:
        """Current socket-tip pose (from the arm's forward kinematics)."""
        ...

    def joint_positions(self) -> np.ndarray:
        """Current joint angles, shape (6,), radians."""
        ...

    def move_tcp(self, target: TcpPose, speed_m_s: float = 0.1) -> MotionResult:
        """Straight-line Cartesian move of the socket tip; stops on the force cap."""
        ...

    def guarded_move(
        self,
        target: TcpPose,
        force_threshold_n: float,
        speed_m_s: float = 0.01,
        spin_rad_s: float = 0.0,
    ) -> MotionResult:
        """Move towards ``target`` and stop with ``CONTACT`` as soon as the contact force
        magnitude exceeds ``force_threshold_n``; optionally spin the socket while moving
        (how Insert finds the hex angle). Reaching the target without contact gives REACHED."""
        ...

    def rotate_spindle(
        self, angle_rad: float, speed_rad_s: float = 3.0, torque_limit_nm: float = 10.0
    ) -> SpindleResult:
        """Turn the socket by ``angle_rad`` (positive = counter-clockwise = unscrewing); the
        arm complies axially so an engaged screw can back out. Stops with TORQUE_LIMIT when the
        resisting torque exceeds ``torque_limit_nm``."""
        ...

    def read_wrench(self) -> np.ndarray:
        """Current F/T reading, shape (6,), with sensor noise; ``SensorFault`` if the sensor
        gives no finite reading."""
        ...

    def capture_rgbd(self) -> RGBDFrame:
        """One frame from the wrist RGB-D camera; ``SensorFault`` if none arrived (or an
        empty / black one), never a stale frame."""
        ...

    def time_s(self) -> float:
        """Robot (or simulation) clock in seconds: what 'real time' means for this cell."""
        ...
