"""Sensor models of the tool: the 6-axis force/torque sensor at the flange.

The MuJoCo sensors ``ft_force``/``ft_torque`` at site ``ft_site`` report the wrench the body
above exerts on the tool housing (which carries everything below the sensor), in the site frame.
A real F/T sensor on a robot is zeroed with its payload configured (UR's "payload" setting), so
the reading here is

    wrench = static payload wrench − MuJoCo reading + Gaussian noise,

i.e. the wrench the *environment* exerts on the tool: zero in free space at rest, Fz > 0 when the
tool is pushed up by a contact below (with the tool pointing down and yaw 0 the site axes are the
world axes). The payload term is recomputed from the current pose (mass and centre of mass of
the sub-tree below the sensor, world gravity), so it holds at any orientation. Accelerating the
tool shows up as an inertial wrench of ~m·a (about 1.4 N at 1 m/s²), as on a real sensor.
Noise is white, seeded, with ATI Axia80-like standard deviations.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nesytamp.sim.scene import Scene


@dataclass(frozen=True)
class FtNoise:
    """Standard deviation of the F/T noise per axis: force (N) and torque (N·m)."""

    force_n: float = 0.2
    torque_nm: float = 0.005

    def __post_init__(self) -> None:
        for v in (self.force_n, self.torque_nm):
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"FtNoise: standard deviations must be >= 0, got {v}")


class ForceTorqueSensor:
    """Reads the tool's F/T sensor, payload-compensated, with seeded noise."""

    def __init__(self, scene: Scene, noise: FtNoise, rng: np.random.Generator) -> None:
        self._scene = scene
        self._rng = rng
        self._sigma = np.array([noise.force_n] * 3 + [noise.torque_nm] * 3)
        ix = scene.index
        self._body = ix.tool_housing_body
        self._site = scene.model.site("ft_site").id
        self._mass = float(scene.model.body_subtreemass[self._body])
        self._weight = tuple(float(v) for v in self._mass * scene.model.opt.gravity)
        if ix.ft_torque != ix.ft_force + 3:
            raise ValueError("ft_force and ft_torque must be consecutive sensors")
        self._ft = slice(ix.ft_force, ix.ft_force + 6)
        self._noise = np.zeros((0, 6))
        self._next = 0

    def exact(self) -> np.ndarray:
        """The noise-free contact wrench [Fx, Fy, Fz, Tx, Ty, Tz] (N, N·m), sensor frame."""
        d = self._scene.data
        r = d.site_xmat[self._site].reshape(3, 3)
        wx, wy, wz = self._weight  # world frame
        ax, ay, az = d.subtree_com[self._body] - d.site_xpos[self._site]
        # Holding the payload still, the flange supplies -weight and -(arm × weight); both
        # rotated into the sensor frame at once (row vectors times R = (Rᵀ v)ᵀ).
        static = (
            np.array([[wx, wy, wz], [ay * wz - az * wy, az * wx - ax * wz, ax * wy - ay * wx]]) @ r
        )
        return -static.ravel() - self._scene.data.sensordata[self._ft]

    def read(self) -> np.ndarray:
        """One noisy sample."""
        if self._next >= len(self._noise):
            # Draw noise in blocks: the same seeded stream, a fraction of the call overhead.
            self._noise = self._rng.standard_normal((512, 6)) * self._sigma
            self._next = 0
        n = self._noise[self._next]
        self._next += 1
        return self.exact() + n
