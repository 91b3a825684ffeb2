"""Sensor models of the tool: the 6-axis force/torque sensor at the flange.

The MuJoCo sensors ``ft_force``/``ft_torque`` at site ``ft_site`` report the wrench the body
above exerts on the tool housing (which carries everything below the sensor), in the site frame.
A real F/T sensor on a robot is zeroed with its payload configured (UR's "payload" setting), so
the reading here is

    wrench = lowpass(static payload wrench − MuJoCo reading) + Gaussian noise,

i.e. the wrench the *environment* exerts on the tool: zero in free space at rest, Fz > 0 when the
tool is pushed up by a contact below (with the tool pointing down and yaw 0 the site axes are the
world axes). The payload term is recomputed from the current pose (mass and centre of mass of
the sub-tree below the sensor, world gravity), so it holds at any orientation. Accelerating the
tool shows up as an inertial wrench of ~m·a (about 1.4 N at 1 m/s²), as on a real sensor.
The low-pass is first order (``FtNoise.filter_time_constant_s``, 4 ms), advanced by the
controller at every control tick; noise is white, seeded, with ATI Axia80-like standard
deviations times ``noise_scale`` (1 nominally; the F/T-noise disturbance raises it, see
``set_noise_scale``), added after the filter.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from nesytamp.sim import kernels
from nesytamp.sim.scene import Scene


@dataclass(frozen=True)
class FtNoise:
    """Standard deviation of the F/T noise per axis: force (N) and torque (N·m)."""

    force_n: float = 0.2
    torque_nm: float = 0.005
    # Output low-pass, first order: 4 ms (40 Hz cutoff), as the filtered stream of an F/T
    # interface; it also stands in for the sensor's finite stiffness, which spreads the
    # sub-millisecond contact impulses of rigid steel parts over a few milliseconds.
    filter_time_constant_s: float = 0.004

    def __post_init__(self) -> None:
        for v in (self.force_n, self.torque_nm, self.filter_time_constant_s):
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
        self._tau = noise.filter_time_constant_s
        self.noise_scale = 1.0
        # Working memory of the compiled per-tick arithmetic (``sim.kernels``): the payload's
        # weight, the last contact wrench, the filter's state and gain, in one array.
        self._mem = np.zeros(kernels.SENSOR_MEMORY)
        self._mem[kernels.WEIGHT] = self._weight
        self._exact = self._mem[kernels.EXACT]
        self._gain_dt: float | None = None  # the dt whose gain ``_mem`` holds
        self._last_raw: float | None = None  # |F| of ``_exact``, once asked for
        self._bound: object = None

    def set_noise_scale(self, scale: float) -> None:
        """Multiply the noise standard deviations by ``scale`` (>= 0) from the next read on.
        The seeded noise stream is unchanged (scale 1 reads exactly the nominal samples)."""
        if isinstance(scale, bool) or not (
            isinstance(scale, int | float) and math.isfinite(scale) and scale >= 0.0
        ):
            raise ValueError(f"F/T noise scale must be a finite number >= 0, got {scale!r}")
        self.noise_scale = float(scale)

    def exact(self) -> np.ndarray:
        """The noise-free contact wrench [Fx, Fy, Fz, Tx, Ty, Tz] (N, N·m), sensor frame."""
        return self._exact_into().copy()

    def _bind(self, d) -> None:
        """Views of the simulation arrays ``_exact_into`` reads (valid while ``d`` lives)."""
        self._r = d.site_xmat[self._site].reshape(3, 3)
        self._com = d.subtree_com[self._body]
        self._pos = d.site_xpos[self._site]
        self._reading = d.sensordata[self._ft]
        self._bound = d

    def _exact_into(self) -> np.ndarray:
        """``exact()`` into the sensor's own buffer (overwritten by the next call)."""
        if self._scene.data is not self._bound:
            self._bind(self._scene.data)
        kernels.contact_wrench(self._r, self._com, self._pos, self._reading, self._mem)
        self._last_raw = None
        return self._exact

    def raw_force_n(self) -> float:
        """Magnitude (N) of the unfiltered, noise-free contact force of the state just stepped:
        the sensor's raw channel, as a safety function reads it (the force cap is checked on
        it after every physics step, without the 4 ms filter lag). Draws no noise, so reading
        it leaves the noise stream of ``read`` unchanged."""
        if self._scene.data is not self._bound:
            self._bind(self._scene.data)
        return kernels.raw_force(self._r, self._reading, self._mem)

    def last_raw_force_n(self) -> float:
        """``raw_force_n`` of the state the last ``update`` (or ``exact``) read."""
        if self._last_raw is None:
            fx, fy, fz = self._exact[:3].tolist()
            self._last_raw = math.sqrt(fx * fx + fy * fy + fz * fz)
        return self._last_raw

    def _set_gain(self, dt: float) -> None:
        """The filter's gain for a step of ``dt`` seconds into the working memory."""
        self._mem[kernels.GAIN] = 1.0 - math.exp(-dt / self._tau) if self._tau > 0.0 else 1.0
        self._gain_dt = dt

    def update(self, dt: float) -> None:
        """Advance the sensor's low-pass filter by ``dt`` seconds on the current physics
        wrench (the controller calls this once per control tick)."""
        if dt != self._gain_dt:
            self._set_gain(dt)
        if self._scene.data is not self._bound:
            self._bind(self._scene.data)
        kernels.filter_step(self._r, self._com, self._pos, self._reading, self._mem)
        self._last_raw = None

    def update_read(self, dt: float) -> np.ndarray:
        """``update(dt)`` then ``read()``, in one compiled call: the controller's tick."""
        if dt != self._gain_dt:
            self._set_gain(dt)
        if self._scene.data is not self._bound:
            self._bind(self._scene.data)
        row = self._next
        if row >= len(self._noise):
            self._draw_noise()
            row = 0
        self._next = row + 1
        out = np.empty(6)
        self._last_raw = kernels.step_and_read(
            self._r,
            self._com,
            self._pos,
            self._reading,
            self._mem,
            self._noise,
            row,
            self.noise_scale,
            out,
        )
        return out

    def reseed(self, rng: np.random.Generator) -> None:
        """Draw the noise from ``rng`` from now on (the twin gives every task its own stream)."""
        self._rng = rng
        self._noise = np.zeros((0, 6))
        self._next = 0

    def reset_filter(self) -> None:
        """Start the filter from the current physics wrench (after a reset or teleport)."""
        self._mem[kernels.FILTERED] = self._exact_into()

    def filtered(self) -> np.ndarray:
        """The filtered wrench without noise (for tests)."""
        return self._mem[kernels.FILTERED].copy()

    def _draw_noise(self) -> None:
        """The next block of the seeded noise stream: drawn in blocks, the same stream at a
        fraction of the call overhead."""
        self._noise = self._rng.standard_normal((512, 6)) * self._sigma
        self._next = 0

    def _next_noise(self) -> np.ndarray:
        """The next sample of the seeded noise stream (6,), as drawn (not yet scaled)."""
        if self._next >= len(self._noise):
            self._draw_noise()
        n = self._noise[self._next]
        self._next += 1
        return n

    def read(self) -> np.ndarray:
        """One sample of the sensor's output: the filtered wrench plus noise."""
        out = np.empty(6)
        kernels.noisy(self._mem, self._next_noise(), self.noise_scale, out)
        return out
