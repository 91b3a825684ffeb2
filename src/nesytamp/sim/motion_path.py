"""The reference path of a Cartesian motion: a straight TCP line with a trapezoidal speed
profile, yaw interpolated alongside (metres, radians, seconds)."""

from __future__ import annotations

import math

import numpy as np

from nesytamp.sim.kinematics import wrap_angle


class LinearPath:
    """Straight-line TCP path with a trapezoidal speed profile; yaw interpolated alongside."""

    def __init__(
        self, p0: np.ndarray, yaw0: float, p1: np.ndarray, yaw1: float, speed, accel, yaw_speed
    ) -> None:
        self.p0, self.delta = p0, p1 - p0
        self.yaw0, self.dyaw = yaw0, wrap_angle(yaw1 - yaw0)
        length = float(np.linalg.norm(self.delta))
        # Duration from the slower of translation and rotation, as a trapezoid in s ∈ [0, 1].
        t_lin = self._trapezoid_time(length, speed, accel)
        t_rot = self._trapezoid_time(abs(self.dyaw), yaw_speed, 4.0 * yaw_speed)
        self.duration = max(t_lin, t_rot, 1e-9)
        # Normalised profile: peak rate v and acceleration a in s-units over `duration`.
        self._ramp = min(0.5, (speed / accel) / self.duration) if length > 0 else 0.25
        self._ramp = max(self._ramp, 1e-6)
        self._vmax = 1.0 / (1.0 - self._ramp)  # peak ds/du so that the area is 1

    @staticmethod
    def _trapezoid_time(dist: float, v: float, a: float) -> float:
        if dist <= 0.0:
            return 0.0
        if dist < v * v / a:  # triangular profile
            return 2.0 * math.sqrt(dist / a)
        return dist / v + v / a

    def s(self, t: float) -> float:
        """Path parameter at time t (0..1), trapezoidal in time with ramp fraction r."""
        if t >= self.duration:
            return 1.0
        u, r, vmax = t / self.duration, self._ramp, self._vmax
        if u < r:
            return 0.5 * vmax * u * u / r
        if u > 1.0 - r:
            w = 1.0 - u
            return 1.0 - 0.5 * vmax * w * w / r
        return vmax * (u - 0.5 * r)

    def at(self, t: float) -> tuple[np.ndarray, float]:
        s = self.s(t)
        return self.p0 + s * self.delta, self.yaw0 + s * self.dyaw
