"""Sensor records the contact primitives leave behind, and the motion programs that make them.

Force perception learns from these records, never from a simulator's internals: every field is
something a real cell measures too (commanded offsets, TCP poses from the arm's kinematics,
readings of the wrist F/T sensor, the spindle's own angle). Frames and units follow
``nesytamp.execution.backend``: world = pack frame (z up, metres), the tool axis points down,
wrenches ``[Fx, Fy, Fz, Tx, Ty, Tz]`` (N, N·m) in the sensor frame whose x/y axes are the world's
rotated by the TCP yaw (``sensor_to_world`` undoes that), ``Fz > 0`` = the tool is pushed up.

Records are frozen; each validates shapes and finiteness in ``__post_init__`` and raises
``ValueError`` naming the field. ``to_arrays()`` / ``from_arrays()`` convert a record to the
plain ``(arrays, meta)`` pair the sensor store keeps (``nesytamp.perception.store``) and back;
``KIND`` is the store's kind for the record.

The motion programs (``run_force_probe``, ``run_insert``, ``run_push_test``, ``run_unscrew``)
use only ``RobotBackend`` methods, so they run unchanged on the twin and on a real cell. A
motion that ends other than the program expects raises ``ProbeMotionError`` carrying the
backend's result; the calling primitive turns it into a FAILED outcome (FAULT when the status is
``MotionStatus.FAULT``). Their default parameters are starting points to be tuned on the twin.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from nesytamp.errors import NesytampError
from nesytamp.execution.backend import (
    MotionResult,
    MotionStatus,
    RGBDFrame,
    RobotBackend,
    SpindleResult,
    TcpPose,
)

# ---------------------------------------------------------------------------------------------
# validation helpers


def _array(owner: str, name: str, value: Any, shape: tuple[int | None, ...], dtype=float):
    """``value`` as a read-only array of ``shape`` (None = any length), finite if numeric."""
    try:
        arr = np.array(value, dtype=dtype, copy=True)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{owner}.{name}: not convertible to {np.dtype(dtype)}: {exc}") from None
    if arr.ndim != len(shape) or any(
        want is not None and got != want for got, want in zip(arr.shape, shape, strict=True)
    ):
        want = "(" + ", ".join("*" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{owner}.{name}: shape must be {want}, got {arr.shape}")
    if arr.dtype.kind == "f" and not np.isfinite(arr).all():
        raise ValueError(f"{owner}.{name}: contains NaN or Inf")
    arr.setflags(write=False)
    return arr


def _pose4(owner: str, name: str, value: Any) -> tuple[float, float, float, float]:
    arr = _array(owner, name, value, (4,))
    return (float(arr[0]), float(arr[1]), float(arr[2]), float(arr[3]))


def _isfinite(value: Any) -> bool:
    """``math.isfinite``, but False (not a TypeError) for anything that is not a real number
    (None, a string, an array of several values): the validators then raise their ValueError."""
    try:
        return math.isfinite(value)
    except TypeError:
        return False


def _texts(value: Any) -> tuple[str, ...]:
    """``value`` as a tuple of strings; () when it is not iterable (the caller's length check
    then raises the ValueError naming the field)."""
    try:
        return tuple(str(s) for s in value)
    except TypeError:
        return ()


def _tcp_array(tcp: TcpPose) -> np.ndarray:
    return np.array([tcp.x, tcp.y, tcp.z, tcp.yaw], dtype=float)


def sensor_to_world(wrench: np.ndarray, yaw: np.ndarray | float) -> np.ndarray:
    """Rotate wrenches ``(..., 6)`` from the sensor frame into world axes, given the TCP yaw
    (rad, broadcastable to ``wrench[..., 0]``) when each was read. z components are unchanged
    (the tool axis is vertical)."""
    w = np.asarray(wrench, dtype=float)
    c, s = np.cos(yaw), np.sin(yaw)
    out = w.copy()
    for i in (0, 3):  # (Fx, Fy) and (Tx, Ty)
        out[..., i] = c * w[..., i] - s * w[..., i + 1]
        out[..., i + 1] = s * w[..., i] + c * w[..., i + 1]
    return out


# ---------------------------------------------------------------------------------------------
# vision


@dataclass(frozen=True)
class VisionCapture:
    """One wrist RGB-D frame with the poses it was taken from.

    ``tcp`` is the socket-tip pose (world, from the arm's kinematics) when the frame was
    captured; vision models predict the screw pose *relative to it* (see
    ``nesytamp.perception.features``). ``camera_pose`` is the camera's believed world pose
    ``[x, y, z, qw, qx, qy, qz]`` (position m, unit quaternion) = TCP composed with the nominal
    mounting, when the backend reports it, else ``None``: the believed pose does not include an
    unknown extrinsic displacement, which is exactly what learning has to absorb.
    """

    KIND: ClassVar[str] = "rgbd"

    frame: RGBDFrame
    tcp: TcpPose
    camera_pose: tuple[float, ...] | None = None

    def __post_init__(self) -> None:
        rgb = np.asarray(self.frame.rgb)
        depth = np.asarray(self.frame.depth)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(
                f"VisionCapture.frame.rgb: must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}"
            )
        if depth.shape != rgb.shape[:2]:
            raise ValueError(
                f"VisionCapture.frame.depth: shape {depth.shape} differs from rgb {rgb.shape[:2]}"
            )
        if depth.dtype.kind not in "biuf" or not np.isfinite(depth).all():
            raise ValueError("VisionCapture.frame.depth: not numbers, or contains NaN or Inf")
        for name in ("fx", "fy", "cx", "cy", "stamp_s"):
            if not _isfinite(getattr(self.frame, name)):
                raise ValueError(f"VisionCapture.frame.{name}: not finite")
        _pose4("VisionCapture", "tcp", _tcp_array(self.tcp))
        if self.camera_pose is not None:
            cam = _array("VisionCapture", "camera_pose", self.camera_pose, (7,))
            object.__setattr__(self, "camera_pose", tuple(float(v) for v in cam))

    def to_arrays(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        f = self.frame
        arrays = {
            "rgb": np.ascontiguousarray(f.rgb, dtype=np.uint8),
            "depth": np.ascontiguousarray(f.depth, dtype=np.float32),
        }
        meta = {
            "tcp": [self.tcp.x, self.tcp.y, self.tcp.z, self.tcp.yaw],
            "camera_pose": None if self.camera_pose is None else list(self.camera_pose),
            "intrinsics": [float(f.fx), float(f.fy), float(f.cx), float(f.cy)],
            "stamp_s": float(f.stamp_s),
        }
        return arrays, meta

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any]):
        fx, fy, cx, cy = meta["intrinsics"]
        frame = RGBDFrame(arrays["rgb"], arrays["depth"], fx, fy, cx, cy, meta["stamp_s"])
        cam = meta.get("camera_pose")
        return cls(frame, TcpPose(*meta["tcp"]), None if cam is None else tuple(cam))


# ---------------------------------------------------------------------------------------------
# force probing (Mate_force)

TOUCH_TOP, TOUCH_SIDE = 0, 1  # ForceProbe.touch_kind codes


@dataclass(frozen=True)
class ForceProbe:
    """Exploratory contacts around a pose estimate: what the force pose estimator reads.

    Each touch k is one force-guarded straight motion that stops on contact: ``start[k]`` (TCP
    [x, y, z, yaw], world) where it began, ``direction[k]`` (unit 3-vector, world) where it
    headed, ``contact_tcp[k]`` where it stopped, ``contact_wrench[k]`` (6,) the F/T reading
    right after the stop (sensor frame), ``contacted[k]`` whether it stopped on contact (False:
    it reached its target without touching anything), ``touch_kind[k]`` ``TOUCH_TOP`` (a
    vertical touch onto the head top: its stop height is the head's top) or ``TOUCH_SIDE`` (a
    horizontal touch from beside the head towards its axis: the socket's outer wall stops on the
    head's flank, so opposite side touches bracket the head: their stop positions' midpoint is
    the head axis along that line, whatever the sizes of head and socket).
    ``wrench_window`` (K, W, 6) keeps the last W wrench samples of each touch up to the stop
    (zero-padded at the front; W may be 0). ``center`` [x, y, z, θ] is the estimate the probe
    was built around (the model predicts the screw relative to it). Touches are stored in the
    program's order, which the force model relies on (see ``run_force_probe``).
    """

    KIND: ClassVar[str] = "force_probe"

    center: tuple[float, float, float, float]
    touch_kind: np.ndarray
    start: np.ndarray
    direction: np.ndarray
    contact_tcp: np.ndarray
    contact_wrench: np.ndarray
    contacted: np.ndarray
    wrench_window: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 6)))
    force_threshold_n: float = 4.0

    def __post_init__(self) -> None:
        n = "ForceProbe"
        object.__setattr__(self, "center", _pose4(n, "center", self.center))
        kinds = _array(n, "touch_kind", self.touch_kind, (None,), np.int8)
        k = kinds.shape[0]
        if k < 1:
            raise ValueError(f"{n}.touch_kind: needs at least one touch, got 0")
        if not np.isin(kinds, (TOUCH_TOP, TOUCH_SIDE)).all():
            raise ValueError(f"{n}.touch_kind: codes must be {TOUCH_TOP} or {TOUCH_SIDE}")
        object.__setattr__(self, "touch_kind", kinds)
        object.__setattr__(self, "start", _array(n, "start", self.start, (k, 4)))
        direction = _array(n, "direction", self.direction, (k, 3))
        if not np.allclose(np.linalg.norm(direction, axis=1), 1.0, atol=1e-6):
            raise ValueError(f"{n}.direction: rows must be unit vectors")
        object.__setattr__(self, "direction", direction)
        object.__setattr__(self, "contact_tcp", _array(n, "contact_tcp", self.contact_tcp, (k, 4)))
        object.__setattr__(
            self, "contact_wrench", _array(n, "contact_wrench", self.contact_wrench, (k, 6))
        )
        object.__setattr__(self, "contacted", _array(n, "contacted", self.contacted, (k,), bool))
        window = np.asarray(self.wrench_window)
        if window.size == 0 and window.shape[:1] != (k,):
            window = np.zeros((k, 0, 6))
        object.__setattr__(self, "wrench_window", _array(n, "wrench_window", window, (k, None, 6)))
        if not (_isfinite(self.force_threshold_n) and self.force_threshold_n > 0):
            raise ValueError(f"{n}.force_threshold_n: must be > 0, got {self.force_threshold_n}")

    @property
    def n_touches(self) -> int:
        return int(self.touch_kind.shape[0])

    @property
    def reference(self) -> tuple[float, float, float, float]:
        """The point the force model measures from, [x, y, z, θ] world: the centre's x, y and
        θ, and the height where the first top touch stopped on the head (the centre's z if no
        top touch made contact). The stop is a direct measurement of the head top (within
        ~0.1 mm on the twin) whatever the centre's error in z, so the model only learns the
        small residual; relative to the centre it had to extrapolate once vision's height was
        off by more than the ±8 mm it was trained on (+0.9 mm bias at 10 mm off)."""
        stop = self.top_stop
        z = self.center[2] if stop is None else float(stop[2])
        return (self.center[0], self.center[1], z, self.center[3])

    @property
    def top_stop(self) -> np.ndarray | None:
        """Where the first top touch that made contact stopped: TCP [x, y, z, yaw], world
        (None if no top touch made contact)."""
        tops = np.flatnonzero((self.touch_kind == TOUCH_TOP) & self.contacted)
        return self.contact_tcp[tops[0]] if tops.size else None

    def to_arrays(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        arrays = {
            "touch_kind": np.asarray(self.touch_kind),
            "start": np.asarray(self.start),
            "direction": np.asarray(self.direction),
            "contact_tcp": np.asarray(self.contact_tcp),
            "contact_wrench": np.asarray(self.contact_wrench),
            "contacted": np.asarray(self.contacted),
            "wrench_window": np.asarray(self.wrench_window),
        }
        meta = {
            "center": list(self.center),
            "reference": list(self.reference),
            "force_threshold_n": self.force_threshold_n,
        }
        return arrays, meta

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any]):
        return cls(
            center=tuple(meta["center"]),
            touch_kind=arrays["touch_kind"],
            start=arrays["start"],
            direction=arrays["direction"],
            contact_tcp=arrays["contact_tcp"],
            contact_wrench=arrays["contact_wrench"],
            contacted=arrays["contacted"],
            wrench_window=arrays["wrench_window"],
            force_threshold_n=float(meta["force_threshold_n"]),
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
    c0 = _pose4("run_force_probe", "center", center)
    yaw = c0[3] + cfg.yaw_offset_rad
    phi = float(rng.uniform(-cfg.axis_jitter_rad, cfg.axis_jitter_rad))
    axes = [np.array([math.cos(phi), math.sin(phi)]), np.array([-math.sin(phi), math.cos(phi)])]
    rows: list[tuple[int, np.ndarray, np.ndarray, MotionResult, np.ndarray]] = []

    def touch(kind: int, name: str, begin: TcpPose, target: TcpPose) -> MotionResult:
        res = _require(
            name, backend.guarded_move(target, cfg.force_threshold_n, cfg.touch_speed_m_s)
        )
        d = target.xyz - begin.xyz
        rows.append((kind, _tcp_array(begin), d / np.linalg.norm(d), res, backend.read_wrench()))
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
        contact_tcp=np.array([_tcp_array(r[3].tcp) for r in rows]),
        contact_wrench=np.array([np.asarray(r[4], float) for r in rows]),
        contacted=np.array([r[3].status is MotionStatus.CONTACT for r in rows]),
        wrench_window=np.array([_window(r[3].wrench_log, cfg.window) for r in rows]).reshape(
            k, cfg.window, 6
        ),
        force_threshold_n=cfg.force_threshold_n,
    )


# ---------------------------------------------------------------------------------------------
# Insert and the lateral push test (socketed)

PUSH_DIRECTIONS = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])


@dataclass(frozen=True)
class PushTest:
    """Lateral pushes from a rest pose: the engagement test of the paper group's cell.

    From ``origin`` (TCP [x, y, z, yaw], after a small lift, see ``run_push_test``) the tool
    was pushed by a guarded move ``distance_m``
    along each of ``PUSH_DIRECTIONS`` (+x, -x, +y, -y, world) and back. An engaged socket is
    held by the hex head: the push stops on its force threshold almost at once with a large
    lateral reaction (the group's rule: > 10 N both ways); a socket resting on the head or the
    cover slides the whole distance with little resistance.

    - ``wrench`` (4, 6): the F/T reading at the end of each push (sensor frame);
    - ``max_force_n`` (4,): the peak contact force magnitude during the push;
    - ``reached`` (4, 4): the TCP where each push ended;
    - ``statuses``: each push's ``MotionStatus`` value (``contact``: stopped by resistance).
    """

    origin: tuple[float, float, float, float]
    distance_m: float
    wrench: np.ndarray
    max_force_n: np.ndarray
    reached: np.ndarray
    statuses: tuple[str, ...]

    def __post_init__(self) -> None:
        n = "PushTest"
        object.__setattr__(self, "origin", _pose4(n, "origin", self.origin))
        if not (_isfinite(self.distance_m) and self.distance_m > 0):
            raise ValueError(f"{n}.distance_m: must be > 0, got {self.distance_m}")
        object.__setattr__(self, "wrench", _array(n, "wrench", self.wrench, (4, 6)))
        object.__setattr__(self, "max_force_n", _array(n, "max_force_n", self.max_force_n, (4,)))
        object.__setattr__(self, "reached", _array(n, "reached", self.reached, (4, 4)))
        statuses = _texts(self.statuses)
        known = {s.value for s in MotionStatus}
        if len(statuses) != 4 or not set(statuses) <= known:
            raise ValueError(f"{n}.statuses: need 4 of {sorted(known)}, got {statuses}")
        object.__setattr__(self, "statuses", statuses)

    def resistance_n(self) -> np.ndarray:
        """(4,) lateral reaction against each push direction, N (world axes): positive when the
        tool is pushed back, as by an engaged head."""
        world = sensor_to_world(self.wrench, self.reached[:, 3])
        return -np.einsum("ij,ij->i", world[:, :2], PUSH_DIRECTIONS)

    def paper_rule_engaged(self, threshold_n: float = 10.0) -> bool:
        """The paper group's rule: engaged when the lateral reaction exceeds ``threshold_n``
        in both senses of both axes. A reference baseline, not the learned classifier."""
        return bool((self.resistance_n() > threshold_n).all())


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
        reached.append(_tcp_array(res.tcp))
        statuses.append(res.status.value)
        _require(f"push {i} return", backend.guarded_move(origin, force_threshold_n, speed_m_s))
    # Back down to where the insertion left the socket, so the test changes nothing.
    _require("push reseat", backend.guarded_move(seated, force_threshold_n, speed_m_s))
    return PushTest(
        origin=tuple(_tcp_array(origin)),
        distance_m=distance_m,
        wrench=np.array(wrenches),
        max_force_n=np.array(forces, dtype=float),
        reached=np.array(reached),
        statuses=tuple(statuses),
    )


# phase codes of InsertRecord.phase
PHASE_DESCENT, PHASE_TURN, PHASE_SEAT = 0, 1, 2


@dataclass(frozen=True)
class InsertRecord:
    """What Insert sensed: the input of the ``socketed`` classifier.

    - ``target`` [x, y, z, θ]: the world pose estimate the tool was aligned to (z = head top);
    - ``start_tcp`` (4,): TCP where the touch began; ``descent_tcp`` (4,): where it stopped;
      ``final_tcp`` (4,): where Insert ended (after seating, before the push test);
    - ``descent_status``: how the touch ended (``contact`` / ``reached``);
    - ``turn_angle_rad`` / ``turn_max_torque_nm`` / ``turn_status``: the angle-finding turn
      (angle actually turned, peak torque, ``torque_limit`` = the socket caught the head);
      ``""`` status if a program variant made no turn;
    - ``wrench_log`` (T, 6), ``tcp_log`` (T, 4): the backend's logs of touch, turn and seat,
      concatenated; ``phase`` (T,) int8: ``PHASE_DESCENT``, ``PHASE_TURN`` or ``PHASE_SEAT``;
    - ``spin_rad``: total socket rotation during Insert, rad;
    - ``push``: the lateral push test made after the insertion (``None`` only if the caller
      skipped it; the socketed classifier needs it).
    """

    KIND: ClassVar[str] = "insert"

    target: tuple[float, float, float, float]
    start_tcp: np.ndarray
    descent_tcp: np.ndarray
    final_tcp: np.ndarray
    descent_status: str
    turn_angle_rad: float
    turn_max_torque_nm: float
    turn_status: str
    wrench_log: np.ndarray
    tcp_log: np.ndarray
    phase: np.ndarray
    spin_rad: float
    push: PushTest | None

    def __post_init__(self) -> None:
        n = "InsertRecord"
        object.__setattr__(self, "target", _pose4(n, "target", self.target))
        for name in ("start_tcp", "descent_tcp", "final_tcp"):
            object.__setattr__(self, name, _array(n, name, getattr(self, name), (4,)))
        known = {s.value for s in MotionStatus}
        if self.descent_status not in known:
            raise ValueError(f"{n}.descent_status: {self.descent_status!r} not in {sorted(known)}")
        if self.turn_status not in known | {""}:
            raise ValueError(f"{n}.turn_status: {self.turn_status!r} not in {sorted(known)}")
        for name in ("turn_angle_rad", "turn_max_torque_nm", "spin_rad"):
            if not _isfinite(getattr(self, name)):
                raise ValueError(f"{n}.{name}: not finite")
        wl = _array(n, "wrench_log", np.asarray(self.wrench_log).reshape(-1, 6), (None, 6))
        t = wl.shape[0]
        object.__setattr__(self, "wrench_log", wl)
        tl = _array(n, "tcp_log", np.asarray(self.tcp_log).reshape(-1, 4), (t, 4))
        object.__setattr__(self, "tcp_log", tl)
        object.__setattr__(self, "phase", _array(n, "phase", self.phase, (t,), np.int8))

    def to_arrays(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        arrays = {
            "start_tcp": np.asarray(self.start_tcp),
            "descent_tcp": np.asarray(self.descent_tcp),
            "final_tcp": np.asarray(self.final_tcp),
            "wrench_log": np.asarray(self.wrench_log),
            "tcp_log": np.asarray(self.tcp_log),
            "phase": np.asarray(self.phase),
        }
        meta: dict[str, Any] = {
            "target": list(self.target),
            "descent_status": self.descent_status,
            "turn_angle_rad": self.turn_angle_rad,
            "turn_max_torque_nm": self.turn_max_torque_nm,
            "turn_status": self.turn_status,
            "spin_rad": self.spin_rad,
            "push": None,
        }
        if self.push is not None:
            p = self.push
            arrays |= {
                "push_wrench": p.wrench,
                "push_max_force_n": p.max_force_n,
                "push_reached": p.reached,
            }
            meta["push"] = {
                "origin": list(p.origin),
                "distance_m": p.distance_m,
                "statuses": list(p.statuses),
            }
        return arrays, meta

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any]):
        push = None
        if meta.get("push") is not None:
            pm = meta["push"]
            push = PushTest(
                origin=tuple(pm["origin"]),
                distance_m=float(pm["distance_m"]),
                wrench=arrays["push_wrench"],
                max_force_n=arrays["push_max_force_n"],
                reached=arrays["push_reached"],
                statuses=tuple(pm["statuses"]),
            )
        return cls(
            target=tuple(meta["target"]),
            start_tcp=arrays["start_tcp"],
            descent_tcp=arrays["descent_tcp"],
            final_tcp=arrays["final_tcp"],
            descent_status=meta["descent_status"],
            turn_angle_rad=float(meta["turn_angle_rad"]),
            turn_max_torque_nm=float(meta["turn_max_torque_nm"]),
            turn_status=meta["turn_status"],
            wrench_log=arrays["wrench_log"],
            tcp_log=arrays["tcp_log"],
            phase=arrays["phase"],
            spin_rad=float(meta["spin_rad"]),
            push=push,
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
    p = _pose4("run_insert", "pose", pose)
    x, y, z, th = p
    yaw = th - cfg.lead_rad
    above = TcpPose(x, y, z + cfg.clearance_m, yaw)
    _require("insert approach", backend.move_tcp(above, cfg.travel_speed_m_s))
    start = _tcp_array(backend.tcp_pose())
    bottom = TcpPose(x, y, z - cfg.depth_m, yaw)
    touch = _require(
        "insert touch", backend.guarded_move(bottom, cfg.touch_force_n, cfg.touch_speed_m_s)
    )
    parts = [(*_logs("insert touch", touch), PHASE_DESCENT)]
    descent = _tcp_array(touch.tcp)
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
    final = _tcp_array(backend.tcp_pose())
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


@dataclass(frozen=True)
class UnscrewRecord:
    """What Disassemble sensed, step by spindle step: the input of ``disassembled``.

    For spindle step i (N >= 1 steps, each a ``rotate_spindle`` call):
    - ``angle`` (N,) rad: cumulative angle actually turned at the end of the step;
    - ``torque`` (N,) N·m: the peak resisting torque during the step;
    - ``travel`` (N,) m: cumulative axial travel of the tool (positive = up) since the start;
    - ``statuses``: the step's ``MotionStatus`` value.
    A screw that backs out shows a breakaway peak, then a running torque while ``travel`` grows
    by one pitch per turn; once free of its thread the torque drops and the travel stops.
    ``wrench_log`` (T, 6) / ``tcp_log`` (T, 4) keep the backend's dense logs when it gave any.
    """

    KIND: ClassVar[str] = "unscrew"

    angle: np.ndarray
    torque: np.ndarray
    travel: np.ndarray
    statuses: tuple[str, ...]
    wrench_log: np.ndarray = field(default_factory=lambda: np.zeros((0, 6)))
    tcp_log: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))

    def __post_init__(self) -> None:
        n = "UnscrewRecord"
        angle = _array(n, "angle", self.angle, (None,))
        steps = angle.shape[0]
        if steps < 1:
            raise ValueError(f"{n}.angle: needs at least one step, got 0")
        object.__setattr__(self, "angle", angle)
        object.__setattr__(self, "torque", _array(n, "torque", self.torque, (steps,)))
        object.__setattr__(self, "travel", _array(n, "travel", self.travel, (steps,)))
        statuses = _texts(self.statuses)
        known = {s.value for s in MotionStatus}
        if len(statuses) != steps or not set(statuses) <= known:
            raise ValueError(f"{n}.statuses: need {steps} of {sorted(known)}, got {statuses}")
        object.__setattr__(self, "statuses", statuses)
        wl = _array(n, "wrench_log", np.asarray(self.wrench_log).reshape(-1, 6), (None, 6))
        object.__setattr__(self, "wrench_log", wl)
        tl = np.asarray(self.tcp_log).reshape(-1, 4)
        object.__setattr__(self, "tcp_log", _array(n, "tcp_log", tl, (wl.shape[0], 4)))

    @property
    def n_steps(self) -> int:
        return int(self.angle.shape[0])

    def to_arrays(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        arrays = {
            "angle": np.asarray(self.angle),
            "torque": np.asarray(self.torque),
            "travel": np.asarray(self.travel),
            "wrench_log": np.asarray(self.wrench_log),
            "tcp_log": np.asarray(self.tcp_log),
        }
        return arrays, {"statuses": list(self.statuses)}

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any]):
        return cls(
            angle=arrays["angle"],
            torque=arrays["torque"],
            travel=arrays["travel"],
            statuses=tuple(meta["statuses"]),
            wrench_log=arrays["wrench_log"],
            tcp_log=arrays["tcp_log"],
        )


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
