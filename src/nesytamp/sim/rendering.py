"""Offscreen rendering of the cell: the wrist RGB-D camera and the external demo camera.

Rendering runs on MuJoCo's OpenGL renderer (``MUJOCO_GL=egl`` here, Mesa in software); shadow
maps are off in the model (``visual.quality.shadowsize = 0``).

Depth: MuJoCo renders with a reversed-Z perspective depth buffer whose clip planes are
``vis.map.znear · stat.extent`` and ``vis.map.zfar · stat.extent`` (5 mm and 6 m in this cell).
``mujoco.Renderer`` undoes the projection in float64, d = d_coef / (z_buffer + c_coef), which
gives the metric distance along the optical axis (z-depth, not the ray length) in metres;
pixels that hit nothing come back at the far plane and are set to 0 here, as a RealSense reports
"no depth". The pinhole model of the result is the usual one: a point at camera coordinates
(X right, Y down, Z forward, metres) lands at u = fx·X/Z + cx, v = fy·Y/Z + cy with the
intrinsics of ``tool.CameraSpec`` (row 0 of the image is its top).

Sensor noise (seeded): depth gets Gaussian noise growing with the square of the distance like a
stereo camera's (σ = ``depth_noise_per_m2``·Z², D405: ~0.05 mm at 7 cm, ~0.2 mm at 15 cm), RGB a
small Gaussian read noise; both may be set to 0.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np


@dataclass(frozen=True)
class CameraNoise:
    """depth_noise_per_m2: σ of the depth noise is this times Z² (1/m); rgb_sigma: σ of the
    RGB read noise in 8-bit levels."""

    depth_noise_per_m2: float = 0.01
    rgb_sigma: float = 1.5

    def __post_init__(self) -> None:
        for v in (self.depth_noise_per_m2, self.rgb_sigma):
            if not (math.isfinite(v) and v >= 0.0):
                raise ValueError(f"CameraNoise: values must be finite and >= 0, got {v}")


class CameraRenderer:
    """Renders one named camera of a model at a fixed size (one GL context per instance)."""

    def __init__(self, model: mujoco.MjModel, camera: str, height: int, width: int) -> None:
        self.model = model
        self.camera_id = model.camera(camera).id
        self.height, self.width = height, width
        try:
            self._renderer = mujoco.Renderer(model, height=height, width=width)
        except mujoco.FatalError as err:
            raise RuntimeError(
                "offscreen rendering needs MUJOCO_GL=egl (or osmesa) in the environment before "
                "mujoco is first imported (importing nesytamp.sim first sets it): "
                f"{err}"
            ) from err
        self._far = float(model.vis.map.zfar * model.stat.extent)

    def rgb(self, data: mujoco.MjData) -> np.ndarray:
        """(H, W, 3) uint8 image of the current state."""
        r = self._renderer
        r.disable_depth_rendering()
        r.update_scene(data, camera=self.camera_id)
        return r.render().copy()

    def rgbd(self, data: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """RGB (H, W, 3) uint8 and metric z-depth (H, W) float32 in metres, 0 = no return."""
        r = self._renderer
        r.disable_depth_rendering()
        r.update_scene(data, camera=self.camera_id)
        rgb = r.render().copy()
        r.enable_depth_rendering()
        depth = r.render().astype(np.float32, copy=True)
        r.disable_depth_rendering()
        depth[depth >= 0.999 * self._far] = 0.0
        return rgb, depth

    def close(self) -> None:
        self._renderer.close()


def add_noise(
    rgb: np.ndarray, depth: np.ndarray, noise: CameraNoise, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Apply the camera's sensor noise (returns new arrays; 0-depth pixels stay 0)."""
    if noise.rgb_sigma > 0.0:
        noisy = rgb.astype(np.float32) + rng.normal(0.0, noise.rgb_sigma, rgb.shape)
        rgb = np.clip(np.rint(noisy), 0, 255).astype(np.uint8)
    if noise.depth_noise_per_m2 > 0.0:
        sigma = noise.depth_noise_per_m2 * depth.astype(np.float64) ** 2
        noisy_d = depth + (sigma * rng.standard_normal(depth.shape)).astype(np.float32)
        depth = np.where(depth > 0.0, noisy_d, 0.0).astype(np.float32)
    return rgb, depth


def colorize_depth(depth: np.ndarray, near: float | None = None, far: float | None = None):
    """Depth (m) as an RGB uint8 image for people (turbo-like ramp; black = no return)."""
    valid = depth > 0
    if not valid.any():
        return np.zeros((*depth.shape, 3), dtype=np.uint8)
    lo = float(depth[valid].min()) if near is None else near
    hi = float(depth[valid].max()) if far is None else far
    t = np.clip((depth - lo) / max(hi - lo, 1e-9), 0.0, 1.0)
    # A simple perceptual ramp: blue (near) → green → yellow → red (far).
    r = np.clip(1.5 - np.abs(4.0 * t - 3.0), 0, 1)
    g = np.clip(1.5 - np.abs(4.0 * t - 2.0), 0, 1)
    b = np.clip(1.5 - np.abs(4.0 * t - 1.0), 0, 1)
    img = (np.stack([r, g, b], axis=-1) * 255).astype(np.uint8)
    img[~valid] = 0
    return img
