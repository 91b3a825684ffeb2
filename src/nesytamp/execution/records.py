"""Sensor records the contact primitives and Mate_vision leave behind, what perception reads.

Force perception learns from these records, never from a simulator's internals: every field is
something a real cell measures too (commanded offsets, TCP poses from the arm's kinematics,
readings of the wrist F/T sensor, the spindle's own angle). Frames and units follow
``nesytamp.execution.backend``: world = pack frame (z up, metres), the tool axis points down,
wrenches ``[Fx, Fy, Fz, Tx, Ty, Tz]`` (N, N·m) in the sensor frame whose x/y axes are the world's
rotated by the TCP yaw (``sensor_to_world`` undoes that), ``Fz > 0`` = the tool is pushed up.

Records are frozen; each validates shapes and finiteness in ``__post_init__`` and raises
``ValueError`` naming the field. ``to_arrays()`` / ``from_arrays()`` convert a record to the
plain ``(arrays, meta)`` pair the sensor store keeps (``nesytamp.perception.store``) and back;
``KIND`` is the store's kind for the record. The programs that make them are
``nesytamp.execution.probes``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from nesytamp.execution.backend import MotionStatus, RGBDFrame, TcpPose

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


def pose4(owner: str, name: str, value: Any) -> tuple[float, float, float, float]:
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


def tcp_array(tcp: TcpPose) -> np.ndarray:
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


# The arrays of this module's sensing records that hold F/T readings (N, N·m): what a compact
# sensor store rounds to float32 (``perception.store``); every other array is kept as sensed.
FT_ARRAYS = frozenset({"contact_wrench", "wrench_window", "wrench_log", "push_wrench"})

# ---------------------------------------------------------------------------------------------
# vision

# An rgbd record's meta key when its images are a square cut from the frame (a sensor store
# that keeps only the pixels the vision models read, ``perception.store``): [top, left, frame
# height, frame width] (px). Without it, the images are the whole frame.
STORED_WINDOW = "stored_window"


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
        pose4("VisionCapture", "tcp", tcp_array(self.tcp))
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
        """The capture of a stored record; a cut one (``STORED_WINDOW``) is a frame of its
        window's size, its principal point moved with the cut (the same camera rays)."""
        fx, fy, cx, cy = meta["intrinsics"]
        window = meta.get(STORED_WINDOW)
        if window is not None:
            cx, cy = cx - float(window[1]), cy - float(window[0])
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
        object.__setattr__(self, "center", pose4(n, "center", self.center))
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
        object.__setattr__(self, "origin", pose4(n, "origin", self.origin))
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
        object.__setattr__(self, "target", pose4(n, "target", self.target))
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
