"""What a conformance run may do: the safety options of ``nesytamp check-backend``.

Motion is off unless asked for (``allow_motion``); a run that moves needs a ``Workspace``, a
box every motion the checker commands stays inside (its targets lie in it and each move starts
inside it, so a straight move stays inside), and a guarded move presses only on a declared
``fixture``. Every length is in metres, world frame (``nesytamp.execution.backend``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from nesytamp.errors import NesytampError
from nesytamp.execution.backend import TcpPose


class ConformanceOptionError(NesytampError, ValueError):
    """Options a conformance run cannot start with (a malformed or inconsistent workspace or
    fixture, motion without a workspace); the message names the option."""


def _floats(option: str, text: str, count: int) -> tuple[float, ...]:
    parts = [p.strip() for p in text.split(",")]
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        values = ()
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise ConformanceOptionError(
            f"{option} takes {count} finite numbers separated by commas, got {text!r}"
        )
    return values


@dataclass(frozen=True)
class Workspace:
    """An axis-aligned box, world frame, metres: where the checker may move the TCP."""

    x: tuple[float, float]
    y: tuple[float, float]
    z: tuple[float, float]

    def __post_init__(self) -> None:
        for name in ("x", "y", "z"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(lo) and math.isfinite(hi) and lo < hi):
                raise ConformanceOptionError(
                    f"workspace: {name} must be a finite interval min < max, got [{lo}, {hi}]"
                )

    @classmethod
    def parse(cls, text: str) -> Workspace:
        """From ``"xmin,xmax,ymin,ymax,zmin,zmax"`` (metres)."""
        v = _floats("--workspace", text, 6)
        return cls((v[0], v[1]), (v[2], v[3]), (v[4], v[5]))

    def contains(self, pose: TcpPose) -> bool:
        """Whether the position of ``pose`` lies in the box (a non-finite one never does)."""
        return all(
            lo <= value <= hi
            for value, (lo, hi) in ((pose.x, self.x), (pose.y, self.y), (pose.z, self.z))
        )

    @property
    def centre(self) -> TcpPose:
        """The box's centre, yaw 0."""
        return TcpPose(sum(self.x) / 2.0, sum(self.y) / 2.0, sum(self.z) / 2.0, 0.0)

    def __str__(self) -> str:
        return ",".join(f"{v:g}" for v in (*self.x, *self.y, *self.z))


def parse_fixture(text: str) -> tuple[float, float, float]:
    """A fixture point from ``"x,y,z"`` (metres, world frame)."""
    x, y, z = _floats("--fixture", text, 3)
    return (x, y, z)


@dataclass(frozen=True)
class CheckOptions:
    """The options of one conformance run.

    ``fixture``: a point on a rigid, horizontal surface (world frame, m) that a guarded move
    may press down on with ``contact_threshold_n``; without one the contact check is skipped.
    The defaults keep every motion slow: free moves at ``speed_m_s``, guarded moves at
    ``guarded_speed_m_s`` (at 5 mm/s the twin's peak force exceeds its threshold by 0.2 N, a
    real tool's compliance by more; ``force_tolerance_n`` allows 5 N).
    """

    allow_motion: bool = False
    workspace: Workspace | None = None
    fixture: tuple[float, float, float] | None = None
    # --- how the checker moves ---
    speed_m_s: float = 0.02
    guarded_speed_m_s: float = 0.005
    contact_threshold_n: float = 10.0
    force_tolerance_n: float = 5.0
    # The guarded move starts approach_m above the fixture and aims overshoot_m below it.
    approach_m: float = 0.02
    overshoot_m: float = 0.01
    # --- a spindle turn in free air (no screw in the socket) ---
    spin_rad: float = 0.5
    spin_speed_rad_s: float = 2.0
    spin_torque_nm: float = 2.0

    MAX_SPEED_M_S = 0.1  # a checker's free move is never faster than this (reduced speed)

    def __post_init__(self) -> None:
        for name in (
            "speed_m_s",
            "guarded_speed_m_s",
            "contact_threshold_n",
            "force_tolerance_n",
            "approach_m",
            "overshoot_m",
            "spin_rad",
            "spin_speed_rad_s",
            "spin_torque_nm",
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | float) or not (math.isfinite(v)):
                raise ConformanceOptionError(f"{name} must be a finite number, got {v!r}")
            if v <= 0.0:
                raise ConformanceOptionError(f"{name} must be > 0, got {v}")
        if self.speed_m_s > self.MAX_SPEED_M_S or self.guarded_speed_m_s > self.speed_m_s:
            raise ConformanceOptionError(
                f"speed_m_s must be at most {self.MAX_SPEED_M_S} m/s and guarded_speed_m_s at "
                f"most speed_m_s, got {self.speed_m_s} and {self.guarded_speed_m_s}"
            )
        if self.allow_motion and self.workspace is None:
            raise ConformanceOptionError(
                "--allow-motion needs --workspace xmin,xmax,ymin,ymax,zmin,zmax (metres): the "
                "box every checker motion stays inside"
            )
        if self.fixture is not None and self.workspace is not None:
            for pose, what in (
                (self.approach(), f"{self.approach_m * 1e3:.0f} mm above the fixture"),
                (self.press_target(), f"{self.overshoot_m * 1e3:.0f} mm below the fixture"),
            ):
                if not self.workspace.contains(pose):
                    raise ConformanceOptionError(
                        f"--fixture {self.fixture}: the point {what} ({pose.x:g}, {pose.y:g}, "
                        f"{pose.z:g}) lies outside --workspace {self.workspace}"
                    )

    def approach(self) -> TcpPose:
        """Where the checker's motions start from: ``approach_m`` above the fixture, or the
        workspace's centre without one (yaw 0)."""
        if self.fixture is not None:
            x, y, z = self.fixture
            return TcpPose(x, y, z + self.approach_m, 0.0)
        if self.workspace is None:
            raise ConformanceOptionError("no workspace: the checker has nowhere to move")
        return self.workspace.centre

    def press_target(self) -> TcpPose:
        """The guarded move's target, ``overshoot_m`` below the fixture (it must stop before)."""
        if self.fixture is None:
            raise ConformanceOptionError("no fixture: nothing to press on")
        x, y, z = self.fixture
        return TcpPose(x, y, z - self.overshoot_m, 0.0)
