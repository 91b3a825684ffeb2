"""A task's telemetry: the continuous record of where the tool was and what the F/T sensor read.

The sensor records of ``execution.records`` keep what perception reads; they say nothing about
the free moves between them, nor when each step ran. ``TelemetryBackend`` wraps the task's
``RobotBackend`` and keeps, from what every call returns (it never commands or reads anything
itself, so it cannot change what the robot does or the noise it draws):

- the TCP pose and wrench samples of each motion's logs (``MotionResult.tcp_log`` /
  ``wrench_log``), decimated to ``rate_hz`` (default 50 Hz), plus every ``read_wrench``;
- each call: its method, when it started and ended (robot clock) and its status;
- when each step of the forward flow ran (``StepClock``, a flow hook: the robot time right
  after the step's precondition check and right after its effect check).

``TelemetryBackend.record()`` gives them as a ``TelemetryRecord``, which the harness stores in
the sensor store like any sensor record (kind ``telemetry``, with the task's id: the retention
policy drops it with the task's other unreferenced records). Times are seconds of the backend's
clock (``RobotBackend.time_s``) since the task started; poses and wrenches follow
``execution.backend`` (world frame, metres, radians; wrench in the sensor frame, N and N·m).

Telemetry is for viewing, never for perception, so it is kept at fixed steps: times in 1 µs,
positions in 1 µm, yaw in 1 µrad, forces in 0.01 N, torques in 0.1 mN·m (``QUANTA``; a 20th and
a 50th of the twin's F/T noise σ, 0.2 N and 5 mN·m); stored as integer differences between
successive samples (``DIFFERENCES``: second differences of the TCP, whose moves are smooth, 15 %
smaller than first ones; first differences of the rest), which the store's compression shrinks
to about 8 kB a 17 s task.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np

from nesytamp.execution.backend import (
    MotionResult,
    RGBDFrame,
    RobotBackend,
    SpindleResult,
    TcpPose,
)

TELEMETRY_HZ = 50.0  # samples per second of robot time: enough to see a contact, ~1/2 the logs


# The step each stored column is kept in (module docstring): s; m, m, m, rad; N, N, N, N·m x 3.
QUANTA = {
    "t": np.array([1e-6]),
    "tcp": np.array([1e-6, 1e-6, 1e-6, 1e-6]),
    "wrench": np.array([1e-2, 1e-2, 1e-2, 1e-4, 1e-4, 1e-4]),
    "calls": np.array([1e-6, 1e-6]),
    "steps": np.array([1e-6, 1e-6]),
}


# How many times each column is differenced down its rows before it is stored (module
# docstring); a record stored without ``differences`` in its meta took 1 of each.
DIFFERENCES = {"t": 1, "tcp": 2, "wrench": 1, "calls": 1, "steps": 1}


def _steps(owner: str, name: str, value: Any, width: int | None) -> np.ndarray:
    """``value`` as float64 rows rounded to ``QUANTA[name]`` (read-only)."""
    arr = np.asarray(value, dtype=np.float64)
    arr = arr.reshape(-1) if width is None else arr.reshape(-1, width)
    if not np.isfinite(arr).all():
        raise ValueError(f"{owner}.{name}: contains NaN or Inf")
    quantum = QUANTA[name] if width is not None else QUANTA[name][0]
    arr = _counts(arr, quantum) * quantum
    arr.setflags(write=False)
    return arr


def _counts(arr: np.ndarray, quantum: np.ndarray | float) -> np.ndarray:
    counts = np.rint(arr / quantum)
    # Below 2^59 steps, a second difference (at most four times as large) still zigzags
    # within int64 (2^59 µm is 5.8e8 km: no real value comes near).
    if np.abs(counts).max(initial=0) >= 2**59:
        raise ValueError("telemetry value beyond its integer range")
    return counts.astype(np.int64)


def _pack(arr: np.ndarray, quantum: np.ndarray | float, order: int) -> np.ndarray:
    """Integer steps of ``arr`` (rounded to ``quantum``), differenced ``order`` times down the
    rows (each row minus the row before), zigzagged (0, -1, 1, -2 ... -> 0, 1, 2, 3 ...) so that
    small steps of either sign have zero high bytes; uint32 when they fit, else uint64."""
    d = _counts(arr, quantum)
    for _ in range(order):
        d = np.diff(d, axis=0, prepend=np.zeros_like(d[:1]))
    z = ((d << 1) ^ (d >> 63)).astype(np.uint64)
    return z.astype(np.uint32) if z.max(initial=0) < 2**32 else z


def _unpack(packed: np.ndarray, quantum: np.ndarray | float, order: int) -> np.ndarray:
    z = np.asarray(packed).astype(np.uint64)
    d = (z >> np.uint64(1)).astype(np.int64) ^ -(z & np.uint64(1)).astype(np.int64)
    for _ in range(order):
        d = np.cumsum(d, axis=0)
    return d * quantum


@dataclass(frozen=True)
class TelemetryRecord:
    """One task's telemetry (module docstring).

    Every array is float64 held at its ``QUANTA`` step (rounded on construction).

    - ``start_s``: the backend clock when the task started (s);
    - ``t`` (T,): sample times, s since ``start_s``; ``tcp`` (T, 4): TCP [x, y, z, yaw];
      ``wrench`` (T, 6): F/T reading [Fx, Fy, Fz, Tx, Ty, Tz];
    - ``calls`` (C, 2): start and end of each backend call, s since ``start_s``;
      ``call_names`` (C,): ``"<method>:<status>"`` (status ``""`` for a read);
    - ``steps`` (S, 2): for step k of the trace, the time right after its precondition check
      (when its primitive starts) and right after its effect check (when it ended).
    """

    KIND: ClassVar[str] = "telemetry"

    start_s: float
    t: np.ndarray
    tcp: np.ndarray
    wrench: np.ndarray
    calls: np.ndarray
    call_names: tuple[str, ...]
    steps: np.ndarray

    def __post_init__(self) -> None:
        n = "TelemetryRecord"
        if not np.isfinite(self.start_s):
            raise ValueError(f"{n}.start_s: not finite")
        t = _steps(n, "t", self.t, None)
        object.__setattr__(self, "t", t)
        for name, width in (("tcp", 4), ("wrench", 6)):
            arr = _steps(n, name, getattr(self, name), width)
            if arr.shape[0] != t.shape[0]:
                raise ValueError(f"{n}.{name}: {arr.shape[0]} rows for {t.shape[0]} times")
            object.__setattr__(self, name, arr)
        calls = _steps(n, "calls", self.calls, 2)
        names = tuple(str(c) for c in self.call_names)
        if len(names) != calls.shape[0]:
            raise ValueError(f"{n}.call_names: {len(names)} names for {calls.shape[0]} calls")
        object.__setattr__(self, "calls", calls)
        object.__setattr__(self, "call_names", names)
        object.__setattr__(self, "steps", _steps(n, "steps", self.steps, 2))

    def to_arrays(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Each array as its integer steps, differenced down the rows ``DIFFERENCES`` times
        (``from_arrays`` inverts it exactly)."""
        arrays = {
            f"{k}_steps": _pack(getattr(self, k), QUANTA[k], n) for k, n in DIFFERENCES.items()
        }
        meta = {"start_s": float(self.start_s), "call_names": list(self.call_names)}
        return arrays, meta | {"differences": dict(DIFFERENCES)}

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any]):
        orders = meta.get("differences", dict.fromkeys(DIFFERENCES, 1))
        get = lambda k, q: _unpack(arrays[f"{k}_steps"], q, int(orders[k]))  # noqa: E731
        return cls(
            start_s=float(meta["start_s"]),
            t=get("t", QUANTA["t"][0]),
            tcp=get("tcp", QUANTA["tcp"]),
            wrench=get("wrench", QUANTA["wrench"]),
            calls=get("calls", QUANTA["calls"]),
            call_names=tuple(meta["call_names"]),
            steps=get("steps", QUANTA["steps"]),
        )


class TelemetryBackend:
    """A ``RobotBackend`` that passes every call to ``backend`` and keeps its telemetry.

    Every other attribute is the wrapped backend's. ``begin()`` starts a task's record (the
    clock's zero), ``record()`` returns what was kept since. Methods, arguments and results
    are the wrapped backend's exactly: a call that raises (invalid input, ``SensorFault``)
    raises the same and is not kept.
    """

    def __init__(self, backend: RobotBackend, rate_hz: float = TELEMETRY_HZ) -> None:
        if not (np.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"TelemetryBackend.rate_hz must be > 0, got {rate_hz}")
        self.backend = backend
        self.rate_hz = float(rate_hz)
        self.begin()

    def __getattr__(self, name: str) -> Any:
        # Only reached for what this class does not define: the wrapped backend's attributes.
        if name == "backend":  # not yet set (unpickling, copying): not the wrapped one's
            raise AttributeError(name)
        return getattr(self.backend, name)

    def __repr__(self) -> str:
        return f"TelemetryBackend({self.backend!r}, rate_hz={self.rate_hz:g})"

    # ----------------------------------------------------------------- the record

    def begin(self) -> None:
        """Start a new task's record: the clock's zero is now."""
        self._start = float(self.backend.time_s())
        self._t: list[np.ndarray] = []
        self._tcp: list[np.ndarray] = []
        self._wrench: list[np.ndarray] = []
        self._calls: list[tuple[float, float]] = []
        self._names: list[str] = []
        self._steps: list[list[float]] = []

    def mark_step_start(self) -> None:
        """A step's precondition check is done; its primitive starts now."""
        now = self.backend.time_s() - self._start
        self._steps.append([now, now])

    def mark_step_end(self) -> None:
        """The step that started last has ended (after its effect check)."""
        if not self._steps:
            raise RuntimeError("TelemetryBackend.mark_step_end: no step started")
        self._steps[-1][1] = self.backend.time_s() - self._start

    def record(self) -> TelemetryRecord:
        """What was kept since ``begin()``, samples in time order."""
        cat = lambda parts, w: np.concatenate(parts) if parts else np.zeros((0, w))  # noqa: E731
        t = np.concatenate(self._t) if self._t else np.zeros(0)
        order = np.argsort(t, kind="stable")
        return TelemetryRecord(
            start_s=self._start,
            t=t[order],
            tcp=cat(self._tcp, 4)[order],
            wrench=cat(self._wrench, 6)[order],
            calls=np.array(self._calls, dtype=float).reshape(-1, 2),
            call_names=tuple(self._names),
            steps=np.array(self._steps, dtype=float).reshape(-1, 2),
        )

    def _keep(self, t0: float, result: MotionResult | SpindleResult, name: str) -> None:
        t1 = self.backend.time_s() - self._start
        self._calls.append((t0, t1))
        self._names.append(f"{name}:{result.status}")
        wl = np.asarray(result.wrench_log, dtype=float).reshape(-1, 6)
        tl = np.asarray(result.tcp_log, dtype=float).reshape(-1, 4)
        n = min(len(wl), len(tl))
        if n == 0:
            return
        # The logs are taken at a fixed rate from the motion's start: sample i at the end of
        # the i-th of n equal intervals of the call; keep every stride-th.
        span = max(t1 - t0, 0.0)
        stride = max(1, round(n / (span * self.rate_hz))) if span > 0 else n
        idx = np.arange(stride - 1, n, stride)
        self._t.append(t0 + (idx + 1) * (span / n))
        self._tcp.append(tl[idx])
        self._wrench.append(wl[idx])

    def _motion(self, name: str, call: Callable[..., Any], *args: Any) -> Any:
        t0 = self.backend.time_s() - self._start
        result = call(*args)
        self._keep(t0, result, name)
        return result

    # ----------------------------------------------------------------- RobotBackend

    def tcp_pose(self) -> TcpPose:
        return self.backend.tcp_pose()

    def joint_positions(self) -> np.ndarray:
        return self.backend.joint_positions()

    def move_tcp(self, target: TcpPose, speed_m_s: float = 0.1) -> MotionResult:
        return self._motion("move_tcp", self.backend.move_tcp, target, speed_m_s)

    def guarded_move(
        self,
        target: TcpPose,
        force_threshold_n: float,
        speed_m_s: float = 0.01,
        spin_rad_s: float = 0.0,
    ) -> MotionResult:
        return self._motion(
            "guarded_move",
            self.backend.guarded_move,
            target,
            force_threshold_n,
            speed_m_s,
            spin_rad_s,
        )

    def rotate_spindle(
        self, angle_rad: float, speed_rad_s: float = 3.0, torque_limit_nm: float = 10.0
    ) -> SpindleResult:
        return self._motion(
            "rotate_spindle", self.backend.rotate_spindle, angle_rad, speed_rad_s, torque_limit_nm
        )

    def read_wrench(self) -> np.ndarray:
        wrench = self.backend.read_wrench()
        now = self.backend.time_s() - self._start
        self._calls.append((now, now))
        self._names.append("read_wrench:")
        tcp = self.backend.tcp_pose()  # kinematics only: no noise is drawn
        self._t.append(np.array([now]))
        self._tcp.append(np.array([[tcp.x, tcp.y, tcp.z, tcp.yaw]]))
        self._wrench.append(np.asarray(wrench, dtype=float).reshape(1, 6))
        return wrench

    def capture_rgbd(self) -> RGBDFrame:
        frame = self.backend.capture_rgbd()
        now = self.backend.time_s() - self._start
        self._calls.append((now, now))
        self._names.append("capture_rgbd:")
        return frame

    def time_s(self) -> float:
        return self.backend.time_s()


class StepClock:
    """A flow hook marking when each step ran on a ``TelemetryBackend`` (module docstring)."""

    def __init__(self, telemetry: TelemetryBackend) -> None:
        self.telemetry = telemetry

    def after_preconditions(self, primitive: str, values: Any, ctx: Any) -> None:
        self.telemetry.mark_step_start()

    def after_step(self, record: Any, ctx: Any) -> None:
        self.telemetry.mark_step_end()

    def after_task(self, trace: Any, ctx: Any) -> None:
        """Nothing: the harness takes the record (``TelemetryBackend.record``)."""
