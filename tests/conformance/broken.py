"""Backends that break exactly one clause of the ``RobotBackend`` contract each: wrappers
around the real twin backend that delegate everything else (``Wrapper``). The factories are
importable, for ``nesytamp check-backend tests.conformance.broken:<factory>``."""

from __future__ import annotations

import math
from dataclasses import replace
from typing import Any

import numpy as np

from nesytamp.execution.backend import SensorFault, TcpPose
from nesytamp.sim.conformance import twin_backend


class Wrapper:
    """Delegates every attribute to ``inner``; subclasses override what they break."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


class MillimetreTcp(Wrapper):
    """tcp_pose() in millimetres."""

    def tcp_pose(self) -> TcpPose:
        p = self.inner.tcp_pose()
        return TcpPose(p.x * 1e3, p.y * 1e3, p.z * 1e3, p.yaw)


class ThresholdIgnored(Wrapper):
    """guarded_move runs every valid guarded move to the twin's largest threshold (40 N)."""

    def guarded_move(self, target, force_threshold_n, speed_m_s=0.01, spin_rad_s=0.0):
        if isinstance(force_threshold_n, float) and force_threshold_n > 0.0:
            force_threshold_n = 40.0
        return self.inner.guarded_move(target, force_threshold_n, speed_m_s, spin_rad_s)


class UntypedSensorFault(Wrapper):
    """A sensor dropout raises RuntimeError instead of SensorFault."""

    def read_wrench(self) -> np.ndarray:
        try:
            return self.inner.read_wrench()
        except SensorFault as exc:
            raise RuntimeError(f"driver error: {exc}") from None

    def capture_rgbd(self):
        try:
            return self.inner.capture_rgbd()
        except SensorFault as exc:
            raise RuntimeError(f"driver error: {exc}") from None


class MovesOnInvalid(Wrapper):
    """move_tcp to a non-finite target moves 5 mm up instead of refusing."""

    def move_tcp(self, target, speed_m_s=0.1):
        if isinstance(target, TcpPose) and not all(
            math.isfinite(v) for v in (target.x, target.y, target.z, target.yaw)
        ):
            target = self.inner.tcp_pose().offset(dz=0.005)
        return self.inner.move_tcp(target, speed_m_s)


class NondeterministicWrench(Wrapper):
    """read_wrench adds noise from an unseeded generator; still declares determinism."""

    def __init__(self, inner: Any) -> None:
        super().__init__(inner)
        self._rng = np.random.default_rng()

    def read_wrench(self) -> np.ndarray:
        return self.inner.read_wrench() + self._rng.normal(0.0, 1e-6, 6)


class ThreeAxisWrench(Wrapper):
    """read_wrench returns the force only, shape (3,)."""

    def read_wrench(self) -> np.ndarray:
        return self.inner.read_wrench()[:3]


class SpindleStatusAsText(Wrapper):
    """rotate_spindle's status is a plain string, not a MotionStatus."""

    def rotate_spindle(self, *args, **kwargs):
        r = self.inner.rotate_spindle(*args, **kwargs)
        return replace(r, status=str(r.status.value))


class NoFaultInjection(Wrapper):
    """Declares sensor-fault injection (the twin's capabilities) but offers none."""

    def __getattr__(self, name: str) -> Any:
        if name == "inject_sensor_fault":
            raise AttributeError(name)
        return getattr(self.inner, name)


BROKEN = {
    MillimetreTcp: ("frames_units", "millimetres"),
    ThreeAxisWrench: ("frames_units", "shape (3,)"),
    ThresholdIgnored: ("guarded_contact", "threshold of 10 N"),
    UntypedSensorFault: ("sensor_faults", "raised RuntimeError"),
    NoFaultInjection: ("sensor_faults", "no inject_sensor_fault"),
    MovesOnInvalid: ("refuses_invalid", "the TCP moved"),
    NondeterministicWrench: ("determinism", "read_wrench"),
    SpindleStatusAsText: ("outcomes", "not a MotionStatus"),
}
"""Each broken backend: the one check it must fail, and a phrase of the reason."""


def millimetre_tcp() -> MillimetreTcp:
    return MillimetreTcp(twin_backend())


def not_a_backend() -> object:
    return object()
