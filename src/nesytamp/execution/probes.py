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
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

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


@dataclass(frozen=True)
class ForceProbe:
    """Exploratory touches around a pose estimate: what the force pose estimator reads.

    For touch k (K >= 1 touches), the tool was placed above ``center`` shifted by
    ``offsets[k] = (dx, dy)`` (m, world axes) at yaw ``center θ + yaw_offset`` and lowered by a
    force-guarded move. Touching down near the screw, the socket's rim lands on the head or on the
    cover: the contact height ``contact_tcp[k, 2]`` says which, and the wrench at contact gives
    the contact point's lever arm (``T = r × F``: for a vertical push ``rx = -Ty/Fz``,
    ``ry = Tx/Fz``, relative to the sensor axis), i.e. on which side the head lies.

    Fields:
    - ``center`` [x, y, z, θ]: the world pose estimate the touches were placed around;
    - ``offsets`` (K, 2) m: commanded lateral offsets from ``center``;
    - ``contact_tcp`` (K, 4) [x, y, z, yaw]: the TCP where each descent stopped;
    - ``contact_wrench`` (K, 6): the F/T reading right after the stop (sensor frame);
    - ``contacted`` (K,) bool: the descent stopped on contact (False: it reached its lowest
      point without touching anything);
    - ``wrench_window`` (K, W, 6): the last W wrench samples of each descent up to the stop,
      zero-padded at the front when the backend logged fewer (W may be 0);
    - ``force_threshold_n``: the guarded moves' stop threshold.
    """

    KIND: ClassVar[str] = "force_probe"

    center: tuple[float, float, float, float]
    offsets: np.ndarray
    contact_tcp: np.ndarray
    contact_wrench: np.ndarray
    contacted: np.ndarray
    wrench_window: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 6)))
    force_threshold_n: float = 5.0

    def __post_init__(self) -> None:
        n = "ForceProbe"
        object.__setattr__(self, "center", _pose4(n, "center", self.center))
        offsets = _array(n, "offsets", self.offsets, (None, 2))
        k = offsets.shape[0]
        if k < 1:
            raise ValueError(f"{n}.offsets: needs at least one touch, got 0")
        object.__setattr__(self, "offsets", offsets)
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
        return int(self.offsets.shape[0])

    @property
    def contact_z(self) -> np.ndarray:
        """(K,) TCP z (m, world) at each stop."""
        return self.contact_tcp[:, 2]

    def to_arrays(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        arrays = {
            "offsets": np.asarray(self.offsets),
            "contact_tcp": np.asarray(self.contact_tcp),
            "contact_wrench": np.asarray(self.contact_wrench),
            "contacted": np.asarray(self.contacted),
            "wrench_window": np.asarray(self.wrench_window),
        }
        meta = {"center": list(self.center), "force_threshold_n": self.force_threshold_n}
        return arrays, meta

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any]):
        return cls(
            center=tuple(meta["center"]),
            offsets=arrays["offsets"],
            contact_tcp=arrays["contact_tcp"],
            contact_wrench=arrays["contact_wrench"],
            contacted=arrays["contacted"],
            wrench_window=arrays["wrench_window"],
            force_threshold_n=float(meta["force_threshold_n"]),
        )


class ProbeMotionError(RuntimeError):
    """A motion inside a probing program ended in a way the program cannot continue from.

    ``step`` names the motion (e.g. ``"touch 3 descent"``), ``status`` the backend's
    ``MotionStatus`` and ``result`` the full ``MotionResult`` / ``SpindleResult``. A primitive
    maps it to a FAILED outcome, or FAULT when ``status is MotionStatus.FAULT``.
    """

    def __init__(self, step: str, result: MotionResult | SpindleResult) -> None:
        self.step = step
        self.status = result.status
        self.result = result
        super().__init__(f"{step}: motion ended with {result.status.value}: {result.message}")


def _require(step: str, result, allowed: tuple[MotionStatus, ...]):
    if result.status not in allowed:
        raise ProbeMotionError(step, result)
    return result


def _window(log: np.ndarray, width: int) -> np.ndarray:
    log = np.asarray(log, dtype=float).reshape(-1, 6)[-width:] if width else np.zeros((0, 6))
    out = np.zeros((width, 6))
    if len(log):
        out[width - len(log) :] = log
    return out


def run_force_probe(
    backend: RobotBackend,
    center: Sequence[float],
    rng: np.random.Generator,
    n_touches: int = 6,
    radius_m: float = 0.0025,
    clearance_m: float = 0.004,
    depth_m: float = 0.006,
    force_threshold_n: float = 5.0,
    descent_speed_m_s: float = 0.005,
    travel_speed_m_s: float = 0.05,
    yaw_offset_rad: float = math.pi / 6,
    window: int = 16,
) -> ForceProbe:
    """Touch down ``n_touches`` times around ``center`` = [x, y, z, θ] (world, z = estimated
    head top) and record each contact.

    Each touch: move to ``clearance_m`` above the centre shifted by an offset drawn uniformly
    over the disc of ``radius_m`` (from ``rng``), at yaw ``θ + yaw_offset_rad`` (30° by default:
    the socket then sits half a hex step off the estimated head angle, so it lands *on* the head
    rather than dropping over it and every touch reads a rim contact); lower by a guarded move to
    ``depth_m`` below the centre, stopping at ``force_threshold_n``; read the wrench; go back up
    to the clearance height. The tool ends above the last touch point.
    """
    c = _pose4("run_force_probe", "center", center)
    if n_touches < 1 or not (radius_m >= 0 and clearance_m > 0 and depth_m > 0):
        raise ValueError(
            f"run_force_probe: need n_touches >= 1, radius_m >= 0, clearance_m > 0, depth_m > 0; "
            f"got {n_touches}, {radius_m}, {clearance_m}, {depth_m}"
        )
    r = radius_m * np.sqrt(rng.uniform(size=n_touches))
    phi = rng.uniform(0.0, 2.0 * math.pi, size=n_touches)
    offsets = np.stack([r * np.cos(phi), r * np.sin(phi)], axis=1)
    yaw = c[3] + yaw_offset_rad
    tcps, wrenches, contacted, windows = [], [], [], []
    for k, (dx, dy) in enumerate(offsets):
        x, y = c[0] + float(dx), c[1] + float(dy)
        above = TcpPose(x, y, c[2] + clearance_m, yaw)
        _require(f"touch {k} approach", backend.move_tcp(above, travel_speed_m_s), _OK)
        res = _require(
            f"touch {k} descent",
            backend.guarded_move(
                TcpPose(x, y, c[2] - depth_m, yaw), force_threshold_n, descent_speed_m_s
            ),
            _OK,
        )
        wrenches.append(np.asarray(backend.read_wrench(), dtype=float))
        tcps.append(_tcp_array(res.tcp))
        contacted.append(res.status is MotionStatus.CONTACT)
        windows.append(_window(res.wrench_log, window))
        _require(f"touch {k} retract", backend.move_tcp(above, travel_speed_m_s), _OK)
    return ForceProbe(
        center=c,
        offsets=offsets,
        contact_tcp=np.array(tcps),
        contact_wrench=np.array(wrenches),
        contacted=np.array(contacted),
        wrench_window=np.array(windows).reshape(n_touches, window, 6),
        force_threshold_n=force_threshold_n,
    )


_OK = (MotionStatus.REACHED, MotionStatus.CONTACT)

# ---------------------------------------------------------------------------------------------
# Insert and the lateral push test (socketed)

PUSH_DIRECTIONS = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])


@dataclass(frozen=True)
class PushTest:
    """Lateral pushes from a rest pose: the engagement test of the paper group's cell.

    From ``origin`` (TCP [x, y, z, yaw]) the tool was commanded ``distance_m`` along each of
    ``PUSH_DIRECTIONS`` (+x, -x, +y, -y, world) and back. An engaged socket is held by the hex
    head, so the arm meets a large lateral reaction (the group's rule: > 10 N both ways); a
    socket resting on the head or the cover slides with little resistance.

    - ``wrench`` (4, 6): the F/T reading at the end of each push (sensor frame);
    - ``max_force_n`` (4,): the peak contact force magnitude the backend reported for the push;
    - ``reached`` (4, 4): the TCP where each push ended;
    - ``statuses``: each push's ``MotionStatus`` value (FORCE_LIMIT / TIMEOUT are ordinary here:
      the head stopped the push).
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
        """The paper group's rule: engaged when the lateral reaction exceeds ``threshold_n`` in
        both senses of both axes. A reference baseline, not the learned classifier."""
        return bool((self.resistance_n() > threshold_n).all())


def run_push_test(
    backend: RobotBackend, distance_m: float = 0.001, speed_m_s: float = 0.002
) -> PushTest:
    """Push ±``distance_m`` in world x and y from the current TCP and return after each."""
    origin = backend.tcp_pose()
    wrenches, forces, reached, statuses = [], [], [], []
    for i, (ux, uy) in enumerate(PUSH_DIRECTIONS):
        res = backend.move_tcp(origin.offset(dx=ux * distance_m, dy=uy * distance_m), speed_m_s)
        if res.status in (MotionStatus.FAULT, MotionStatus.WORKSPACE):
            raise ProbeMotionError(f"push {i}", res)
        wrenches.append(np.asarray(backend.read_wrench(), dtype=float))
        forces.append(res.max_force_n)
        reached.append(_tcp_array(res.tcp))
        statuses.append(res.status.value)
        back = backend.move_tcp(origin, speed_m_s)
        if back.status in (MotionStatus.FAULT, MotionStatus.WORKSPACE):
            raise ProbeMotionError(f"push {i} return", back)
    return PushTest(
        origin=tuple(_tcp_array(origin)),
        distance_m=distance_m,
        wrench=np.array(wrenches),
        max_force_n=np.array(forces, dtype=float),
        reached=np.array(reached),
        statuses=tuple(statuses),
    )


# phase codes of InsertRecord.phase
PHASE_DESCENT, PHASE_TURN, PHASE_STEP = 0, 1, 2


@dataclass(frozen=True)
class InsertRecord:
    """What Insert sensed: the input of the ``socketed`` classifier.

    - ``target`` [x, y, z, θ]: the world pose estimate the tool was aligned to (z = head top);
    - ``start_tcp`` / ``final_tcp`` (4,): TCP where the descent began / where Insert ended;
    - ``wrench_log`` (T, 6), ``tcp_log`` (T, 4): the backend's logs of every motion of the
      insertion, concatenated in order; ``phase`` (T,) int8 says which motion each sample came
      from (``PHASE_DESCENT`` spinning descent to first contact, ``PHASE_TURN`` a spindle step,
      ``PHASE_STEP`` a guarded step down);
    - ``spin_rad``: total spindle rotation commanded (rad);
    - ``push``: the lateral push test made after the insertion (``None`` only if the caller
      skipped it; the socketed classifier needs it).
    """

    KIND: ClassVar[str] = "insert"

    target: tuple[float, float, float, float]
    start_tcp: np.ndarray
    final_tcp: np.ndarray
    wrench_log: np.ndarray
    tcp_log: np.ndarray
    phase: np.ndarray
    spin_rad: float
    push: PushTest | None

    def __post_init__(self) -> None:
        n = "InsertRecord"
        object.__setattr__(self, "target", _pose4(n, "target", self.target))
        object.__setattr__(self, "start_tcp", _array(n, "start_tcp", self.start_tcp, (4,)))
        object.__setattr__(self, "final_tcp", _array(n, "final_tcp", self.final_tcp, (4,)))
        wl = _array(n, "wrench_log", np.asarray(self.wrench_log).reshape(-1, 6), (None, 6))
        t = wl.shape[0]
        object.__setattr__(self, "wrench_log", wl)
        tl = _array(n, "tcp_log", np.asarray(self.tcp_log).reshape(-1, 4), (t, 4))
        object.__setattr__(self, "tcp_log", tl)
        object.__setattr__(self, "phase", _array(n, "phase", self.phase, (t,), np.int8))
        if not _isfinite(self.spin_rad):
            raise ValueError(f"{n}.spin_rad: not finite")

    def to_arrays(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        arrays = {
            "start_tcp": np.asarray(self.start_tcp),
            "final_tcp": np.asarray(self.final_tcp),
            "wrench_log": np.asarray(self.wrench_log),
            "tcp_log": np.asarray(self.tcp_log),
            "phase": np.asarray(self.phase),
        }
        meta: dict[str, Any] = {"target": list(self.target), "spin_rad": self.spin_rad}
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
            final_tcp=arrays["final_tcp"],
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


def run_insert(
    backend: RobotBackend,
    pose: Sequence[float],
    clearance_m: float = 0.003,
    depth_m: float = 0.008,
    force_threshold_n: float = 12.0,
    descent_speed_m_s: float = 0.004,
    spin_rad_s: float = 2.0,
    n_steps: int = 4,
    step_turn_rad: float = math.radians(10.0),
    step_depth_m: float = 0.001,
    turn_torque_limit_nm: float = 2.0,
    travel_speed_m_s: float = 0.05,
    push: bool = True,
    push_distance_m: float = 0.001,
) -> InsertRecord:
    """Insert at ``pose`` = [x, y, z, θ] (world, z = estimated head top).

    Move to ``clearance_m`` above the pose at yaw θ; lower with a guarded move to ``depth_m``
    below the head top while spinning at ``spin_rad_s`` (the hex drops in at a matching angle
    modulo 60°); then ``n_steps`` times turn the socket by ``step_turn_rad`` and step down
    ``step_depth_m`` (guarded), as the paper group's Insert turns 40° in 10° steps descending
    1 mm a step; finally, if ``push``, run the lateral push test. The tool is left where the
    insertion ended (pressing lightly on whatever it stands on).
    """
    p = _pose4("run_insert", "pose", pose)
    x, y, z, yaw = p
    above = TcpPose(x, y, z + clearance_m, yaw)
    _require("insert approach", backend.move_tcp(above, travel_speed_m_s), _OK)
    start = _tcp_array(backend.tcp_pose())
    bottom = TcpPose(x, y, z - depth_m, yaw)
    parts: list[tuple[np.ndarray, np.ndarray, int]] = []
    res = _require(
        "insert descent",
        backend.guarded_move(bottom, force_threshold_n, descent_speed_m_s, spin_rad_s),
        _OK,
    )
    parts.append((*_logs("insert descent", res), PHASE_DESCENT))
    spin = spin_rad_s * res.duration_s
    for i in range(n_steps):
        turn = backend.rotate_spindle(step_turn_rad, spin_rad_s, turn_torque_limit_nm)
        # A stalled turn is information (the socket may be gripping the head), not a failure.
        _require(f"insert turn {i}", turn, (*_OK, MotionStatus.TORQUE_LIMIT))
        parts.append((*_logs(f"insert turn {i}", turn), PHASE_TURN))
        spin += turn.angle_rad
        here = backend.tcp_pose()
        down = TcpPose(here.x, here.y, max(here.z - step_depth_m, bottom.z), here.yaw)
        step = _require(
            f"insert step {i}",
            backend.guarded_move(down, force_threshold_n, descent_speed_m_s),
            _OK,
        )
        parts.append((*_logs(f"insert step {i}", step), PHASE_STEP))
    push_test = run_push_test(backend, push_distance_m) if push else None
    return InsertRecord(
        target=p,
        start_tcp=start,
        final_tcp=_tcp_array(backend.tcp_pose()),
        wrench_log=np.concatenate([w for w, _, _ in parts]),
        tcp_log=np.concatenate([t for _, t, _ in parts]),
        phase=np.concatenate([np.full(len(w), ph, np.int8) for w, _, ph in parts]),
        spin_rad=float(spin),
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
) -> UnscrewRecord:
    """Turn the socket counter-clockwise by ``total_angle_rad`` in steps of ``step_rad``.

    Stops early after a step that ended on the torque limit (a seized screw, or a socket that
    is not on the head and cannot transmit torque does not stall, so it simply keeps turning).
    Axial travel is measured from the arm's kinematics (TCP z), so it does not depend on the
    backend filling ``SpindleResult.axial_travel_m`` the same way a real cell would.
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
