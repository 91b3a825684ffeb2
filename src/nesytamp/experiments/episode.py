"""Film one task of a finished run: re-simulate it deterministically and record the external
camera ``scene_cam`` (the view of ``nesytamp sim demo``) into a small GIF.

Why tasks before the filmed one are re-run too: the twin's F/T and camera noise come from
generators seeded once per run and drawn as the run goes, so task i's noise depends on what
tasks 0..i-1 sensed. The replay therefore re-runs tasks 0..i in order, each with the model
versions it was served in the run (``tasks.jsonl`` ``served``, loaded from a copy of the run's
``models/`` registry), with learning off (nothing is trained; the versions are the run's own),
and films only task i. It runs the same harness (``ClosedLoopRun``: same domain variant,
primitives, perception, flow) in a temporary directory; the run directory is only read.
Filming does not change the physics (the scene steps identically with observers). The replayed
task is compared with the recorded one (status, replans, plans, oracle removal): ``matches``;
it can only be expected with the code version that made the run (both are kept).

``pick_episode`` chooses the earliest task with a replan that succeeded (the paper's worked
case shape: fail, replan, succeed), else the earliest with any replan, else task 0, so the
replay costs as few tasks as possible.
"""

from __future__ import annotations

import dataclasses
import shutil
import tempfile
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import imageio.v3 as iio
import numpy as np

from nesytamp.experiments.results import RunResults

MAX_GIF_BYTES = 2_000_000


@dataclass(frozen=True)
class EpisodeFilm:
    """What was filmed: ``path`` of the GIF, the task, the recorded and replayed outcomes."""

    path: Path
    task_index: int
    task_id: str
    frames: int
    bytes: int
    recorded: dict[str, Any]
    replayed: dict[str, Any]
    matches: bool
    replay_tasks: int
    wall_s: float
    code_version_run: str = ""
    code_version_replay: str = ""


def pick_episode(tasks: Sequence[dict[str, Any]]) -> int:
    """The index of the task to film (module docstring)."""
    for t in tasks:
        if t["replans"] > 0 and t["status"] == "success":
            return int(t["index"])
    for t in tasks:
        if t["replans"] > 0:
            return int(t["index"])
    if not tasks:
        raise ValueError("the run has no tasks to film")
    return int(tasks[0]["index"])


def _outcome(record: dict[str, Any]) -> dict[str, Any]:
    return {k: record[k] for k in ("status", "replans", "plans", "removed")}


class _Caption:
    """A FlowHook keeping a one-line caption of what the flow is doing (for the frames)."""

    def __init__(self, task_index: int) -> None:
        self.task_index = task_index
        self.text = f"task {task_index}"

    def after_preconditions(self, primitive: str, values: Any, ctx: Any) -> None:
        self.text = f"task {self.task_index}: {primitive}"

    def after_step(self, record: Any, ctx: Any) -> None:
        if record.outcome is None:
            what = "preconditions fail -> replan"
        elif record.effect_check is not None and not record.effect_check.ok:
            what = "verify failed -> replan"
        else:
            what = str(record.outcome.status)
        self.text = f"task {self.task_index}: n={record.replans_before} {record.primitive} {what}"

    def after_task(self, trace: Any, ctx: Any) -> None:
        self.text = f"task {self.task_index}: {trace.status} with n={trace.replans}"


def _captioned(rgb: np.ndarray, text: str) -> np.ndarray:
    from PIL import Image, ImageDraw

    img = Image.fromarray(rgb)
    strip = Image.new("RGB", (img.width, 14), (20, 20, 20))
    ImageDraw.Draw(strip).text((3, 1), text, fill=(235, 235, 235))
    out = Image.new("RGB", (img.width, img.height + strip.height))
    out.paste(img, (0, 0))
    out.paste(strip, (0, img.height))
    return np.asarray(out)


def _merge_repeats(frames: list[np.ndarray], ms: float) -> tuple[list[np.ndarray], list[float]]:
    """Consecutive identical frames (the robot standing still) as one frame shown as long:
    the GIF writer would merge them anyway, so the frame count written is the one returned."""
    kept: list[np.ndarray] = []
    durations: list[float] = []
    for f in frames:
        if kept and np.array_equal(kept[-1], f):
            durations[-1] += ms
        else:
            kept.append(f)
            durations.append(ms)
    return kept, durations


def _write_gif(path: Path, frames: list[np.ndarray], play_fps: float) -> tuple[int, int]:
    """Write the GIF, dropping every other frame (and halving the playback rate, so it still
    lasts as long) until it fits ``MAX_GIF_BYTES``; (bytes, frames written)."""
    while True:
        kept, durations = _merge_repeats(frames, 1000.0 / play_fps)
        iio.imwrite(path, np.stack(kept), duration=durations, loop=0)
        size = path.stat().st_size
        if size <= MAX_GIF_BYTES or len(kept) <= 8:
            return size, len(kept)
        frames, play_fps = frames[::2], play_fps / 2.0


def film_episode(
    run_dir: Path | str,
    out: Path | str,
    task_index: int | None = None,
    size: tuple[int, int] = (225, 300),
    max_frames: int = 100,
    play_fps: float = 8.0,
) -> EpisodeFilm:
    """Re-simulate task ``task_index`` (default ``pick_episode``) of the run in ``run_dir``
    and write its film to ``out`` (a ``.gif``); ``size`` = (height, width) of the frames,
    at most ``max_frames`` frames spread over the task's robot time, played at ``play_fps``."""
    from nesytamp.experiments.closed_loop import ClosedLoopRun
    from nesytamp.perception.checkpoint import code_version
    from nesytamp.sim.rendering import CameraRenderer

    t0 = time.perf_counter()
    results = RunResults.load(run_dir)
    by_index = {int(t["index"]): t for t in results.tasks}
    index = pick_episode(results.tasks) if task_index is None else task_index
    if index not in by_index:
        raise ValueError(f"{run_dir}: no task {index}; the run has tasks {sorted(by_index)}")
    missing = [i for i in range(index) if i not in by_index]
    if missing:
        raise ValueError(f"{run_dir}: tasks {missing} before {index} are not recorded")
    recorded = by_index[index]
    config = dataclasses.replace(results.run_config(), learning=False, sync_updates=False)
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="nesytamp-episode-") as tmp:
        pre = Path(tmp) / "pretrained"
        shutil.copytree(Path(run_dir) / "models", pre / "models")
        config = dataclasses.replace(config, pretrained=str(pre), max_tasks=index + 1)
        run = ClosedLoopRun(config, Path(tmp) / "replay")
        caption = _Caption(index)
        run.flow.hooks = (*run.flow.hooks, caption)
        scene = run.twin.scene
        camera = CameraRenderer(scene.model, "scene_cam", size[0], size[1])
        frames: list[np.ndarray] = []
        try:
            for k in range(index + 1):
                for name, version in by_index[k]["served"].items():
                    if version is not None and run.registry.current_version(name) != version:
                        run.registry.promote(name, version)
                if k == index:
                    sim_s = max(float(recorded["sim_s"]), 1e-3)
                    fps = min(play_fps, max_frames / sim_s)
                    period = max(1, round(1.0 / (fps * scene.timestep)))
                    film = lambda s: frames.append(_captioned(camera.rgb(s.data), caption.text))  # noqa: E731
                    film(scene)
                    scene.add_observer(period, film)
                replay = run.run_task(k)
            scene.clear_observers()
            frames.append(_captioned(camera.rgb(scene.data), caption.text))
        finally:
            camera.close()
            run.twin.close()
    replayed = _outcome(dataclasses.asdict(replay))
    size_b, n_frames = _write_gif(out, frames, play_fps)
    return EpisodeFilm(
        path=out,
        task_index=index,
        task_id=str(recorded["task_id"]),
        frames=n_frames,
        bytes=size_b,
        recorded=_outcome(recorded),
        replayed=replayed,
        matches=replayed == _outcome(recorded),
        replay_tasks=index + 1,
        wall_s=time.perf_counter() - t0,
        code_version_run=str(results.code_version),
        code_version_replay=str(code_version()),
    )


__all__ = ["EpisodeFilm", "film_episode", "pick_episode"]
