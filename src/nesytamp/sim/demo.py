"""``nesytamp sim demo``: film a scripted removal for people.

Writes into ``out``:

- ``removal.gif`` (or ``removal.mp4`` when imageio-ffmpeg is installed): the external camera
  ``scene_cam`` filming the whole removal at ``fps`` frames per second of robot time;
- ``wrist_<stage>_rgb.png`` / ``wrist_<stage>_depth.png``: wrist RGB-D frames above the screw
  before the removal (``above``) and after it (``after``, the screw out in the socket; depth
  colour-mapped, near = blue, far = red, black = no return), enlarged 3x;
- ``summary.txt``: the steps, their robot times and peak forces, and what the oracle says.
"""

from __future__ import annotations

import importlib.util
import time
from dataclasses import dataclass
from pathlib import Path

import imageio.v3 as iio
import numpy as np

from nesytamp.execution.backend import RGBDFrame, TcpPose
from nesytamp.sim.disturbances import DisturbanceConfig
from nesytamp.sim.rendering import CameraRenderer, colorize_depth
from nesytamp.sim.scene import Scene
from nesytamp.sim.scripted import RemovalPlan, scripted_removal
from nesytamp.sim.twin import Twin


@dataclass(frozen=True)
class DemoResult:
    video: Path
    frames: int
    wrist_images: tuple[Path, ...]
    removed: bool
    sim_seconds: float
    wall_seconds: float


def _save_wrist(frame: RGBDFrame, out: Path, stage: str) -> tuple[Path, Path]:
    scale = np.ones((3, 3, 1), dtype=np.uint8)
    rgb_path = out / f"wrist_{stage}_rgb.png"
    depth_path = out / f"wrist_{stage}_depth.png"
    iio.imwrite(rgb_path, np.kron(frame.rgb, scale))
    iio.imwrite(depth_path, np.kron(colorize_depth(frame.depth), scale))
    return rgb_path, depth_path


def run_demo(
    out: Path,
    seed: int = 0,
    screw_id: str = "s1",
    fps: float = 10.0,
    size: tuple[int, int] = (360, 480),
    disturbance: DisturbanceConfig | None = None,
) -> DemoResult:
    """Film one scripted removal (from the oracle's screw pose) into ``out``."""
    if fps <= 0.0 or fps > 50.0:
        raise ValueError(f"fps must lie in (0, 50], got {fps}")
    out.mkdir(parents=True, exist_ok=True)
    t_wall = time.perf_counter()
    twin = Twin.create(seed=seed, disturbance=disturbance)
    camera = CameraRenderer(twin.scene.model, "scene_cam", size[0], size[1])
    frames: list[np.ndarray] = []
    try:
        task = twin.new_task(0, screw_id)
        b, oracle = twin.backend, twin.oracle

        def film(scene: Scene) -> None:
            frames.append(camera.rgb(scene.data))

        film(twin.scene)
        period = max(1, round(1.0 / (fps * twin.scene.timestep)))
        twin.scene.add_observer(period, film)
        pose = oracle.screw_pose(task.screw_id)
        plan = RemovalPlan()
        wrist: list[Path] = []
        x, y, z, th = pose
        above = TcpPose(x, y, z + plan.approach_height_m, th - plan.lead_angle_rad)
        b.move_tcp(above, plan.approach_speed_m_s)
        wrist += _save_wrist(b.capture_rgbd(), out, "above")
        report = scripted_removal(b, pose, plan)
        wrist += _save_wrist(b.capture_rgbd(), out, "after")
        twin.scene.clear_observers()
        removed = oracle.is_removed(task.screw_id)
        sim_seconds = b.time_s()
    finally:
        camera.close()
        twin.close()
    if importlib.util.find_spec("imageio_ffmpeg") is not None:
        video = out / "removal.mp4"
        iio.imwrite(video, np.stack(frames), fps=fps)
    else:
        video = out / "removal.gif"
        iio.imwrite(video, np.stack(frames), duration=1000.0 / fps, loop=0)
    wall = time.perf_counter() - t_wall
    lines = [f"screw {screw_id}, seed {seed}: removed={removed} (oracle)"]
    for name, res in report.steps:
        peak = getattr(res, "max_force_n", None)
        extra = (
            f"peak force {peak:.1f} N"
            if peak is not None
            else (f"peak torque {res.max_torque_nm:.2f} N·m, turned {res.angle_rad:.2f} rad")
        )
        lines.append(f"  {name:<11} {res.status.value:<13} {res.duration_s:6.2f} s  {extra}")
    lines.append(f"robot time {sim_seconds:.2f} s, wall time {wall:.1f} s (incl. filming)")
    (out / "summary.txt").write_text("\n".join(lines) + "\n")
    return DemoResult(video, len(frames), tuple(wrist), removed, sim_seconds, wall)
