"""``Twin``: the whole digital twin, assembled and seeded, with its parts kept apart.

    twin = Twin.create(seed=7)                 # or layout=..., disturbance=preset("all")
    task = twin.new_task(0)                    # TaskSpec: screw id + the layout's coarse pose
    run_task_loop(task, backend=twin.task_backend)  # the framework: Protocol methods only
    twin.oracle.is_removed(task.screw_id)      # graded truth, for evaluation and labels only

What the framework may receive: ``twin.task_backend`` (a ``BackendView``: the ``RobotBackend``
methods and nothing else) and the ``TaskSpec``. What it must never receive: ``twin.oracle``
(``PackOracle``: true screw poses, engagement, removal), ``twin.scene``, ``twin.schedule`` and
``twin.backend`` (the full ``MujocoBackend``, whose scene exposes the model's truth; for the
twin's own tools), and the twin itself.

Randomness: one ``seed`` drives everything of a run through independent streams: the F/T noise,
the camera noise (both drawn afresh for every task from the seed and the task index, so a task
senses the same whatever ran before it), and the disturbance schedule
(``DisturbanceSchedule(config, seed)``). The pack
itself (hex angles, placement jitter) is seeded by ``PackLayout.pack_seed``. Same seed, same
layout, same commands → bit-identical trajectories, wrenches and images.

Tasks: ``new_task(i)`` resets the physics (arm at home and at rest, a freshly fastened pack:
every task removes one screw from a fully seated pack; the clock keeps running), applies the
disturbances of task ``i`` (lighting, camera displacement, tool wear, the pack moved off its
drawing: coarse-pose noise is physical, see ``disturbances``; the F/T noise level, on the
sensor) and returns the task with the layout's nominal pose as its coarse pose.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import mujoco
import numpy as np

from nesytamp.execution.backend import MotionStatus, TcpPose
from nesytamp.execution.context import TaskSpec
from nesytamp.sim.backend import BackendLimits, BackendView, MujocoBackend, WorkspaceLimits
from nesytamp.sim.control_config import ControllerConfig, Stop
from nesytamp.sim.controller import CellController
from nesytamp.sim.disturbances import (
    DisturbanceConfig,
    DisturbanceSchedule,
    DisturbanceState,
    apply_disturbance,
)
from nesytamp.sim.oracles import PackOracle
from nesytamp.sim.pack import PackLayout
from nesytamp.sim.rendering import CameraNoise, CameraRenderer
from nesytamp.sim.scene import Scene, SceneConfig
from nesytamp.sim.sensors import ForceTorqueSensor, FtNoise
from nesytamp.sim.ur10e import TOOL_DOWN_SEED

# Home: the socket tip 200 mm above the cover's centre, tool down, yaw 0.
HOME_HEIGHT_M = 0.20

_FT_STREAM, _CAMERA_STREAM = 1, 2


@dataclass(frozen=True)
class TwinConfig:
    """Everything a twin is built from except the seed (typed, validated by each part)."""

    scene: SceneConfig = field(default_factory=SceneConfig)
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    ft_noise: FtNoise = field(default_factory=FtNoise)
    camera_noise: CameraNoise = field(default_factory=CameraNoise)
    limits: BackendLimits = field(default_factory=BackendLimits)
    disturbance: DisturbanceConfig = field(default_factory=DisturbanceConfig)


class Twin:
    """Scene + backend + oracle + disturbance schedule of one seeded run."""

    def __init__(self, config: TwinConfig, seed: int) -> None:
        if isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0:
            raise ValueError(f"seed must be an int >= 0, got {seed!r}")
        # Before anything is built (the camera holds a GL context): the limits must fit the
        # controller and tool they guard.
        config.limits.check_against(config.controller, config.scene.spindle)
        self.config = config
        self.seed = int(seed)
        self.scene = Scene(config.scene)
        self.layout = config.scene.layout
        streams = np.random.SeedSequence([self.seed, 0xCE11]).spawn(3)
        ft_rng = np.random.default_rng(streams[_FT_STREAM])
        cam_rng = np.random.default_rng(streams[_CAMERA_STREAM])
        self._ft = ForceTorqueSensor(self.scene, config.ft_noise, ft_rng)
        self._controller = CellController(self.scene, self._ft, config.controller)
        self.home_q = self._home_configuration()
        cam = config.scene.camera
        self._camera = CameraRenderer(self.scene.model, "wrist_cam", cam.height, cam.width)
        self.backend = MujocoBackend(
            scene=self.scene,
            controller=self._controller,
            ft=self._ft,
            camera=self._camera,
            camera_noise=config.camera_noise,
            workspace=WorkspaceLimits.around(self.layout),
            rng=cam_rng,
            limits=config.limits,
        )
        self.task_backend = BackendView(self.backend)
        self.oracle = PackOracle(self.scene.model, self.scene.data, self.layout)
        self.schedule = DisturbanceSchedule(config.disturbance, self.seed)
        self.disturbance: DisturbanceState = DisturbanceState.nominal()
        # Record the model's nominal values before anything is disturbed.
        apply_disturbance(self.scene.model, self.disturbance)
        self.reset()

    @classmethod
    def create(
        cls,
        seed: int,
        layout: PackLayout | None = None,
        disturbance: DisturbanceConfig | None = None,
        config: TwinConfig | None = None,
    ) -> Twin:
        """A twin with ``layout`` (default ``PackLayout()``) and ``disturbance`` (default none)
        overriding the corresponding fields of ``config``."""
        config = config or TwinConfig()
        if layout is not None:
            config = replace(config, scene=replace(config.scene, layout=layout))
        if disturbance is not None:
            config = replace(config, disturbance=disturbance)
        return cls(config, seed)

    # --- set-up ----------------------------------------------------------------------------
    def _home_configuration(self) -> np.ndarray:
        lay = self.layout
        target = np.array([lay.centre_x, lay.centre_y, lay.cover_top_z + HOME_HEIGHT_M])
        q = self._controller.kin.solve(target, 0.0, np.array(TOOL_DOWN_SEED))
        if q is None:
            raise ValueError(
                f"no tool-down home pose above the pack at {target.tolist()}: "
                "the layout is out of the arm's reach from its base"
            )
        return q

    @property
    def home_pose(self) -> tuple[float, float, float, float]:
        """(x, y, z, yaw) of the TCP at home."""
        return self._controller.kin.tcp_pose(self.home_q)

    def reset(self) -> None:
        """Back to the start: physics state reset (clock 0, screws seated, arm at home at
        rest), faults cleared. Disturbances in force stay in force."""
        self.scene.reset(self.home_q)
        self.backend.clear_fault()

    def home(self) -> MotionStatus:
        """Joint-space move to the home configuration (lifting straight up first when the
        tool is low over the pack, so it never sweeps across the screws)."""
        if self.backend.faulted:
            return MotionStatus.FAULT
        ctl = self._controller
        x, y, z, yaw = ctl.reference_tcp()
        clear = self.layout.cover_top_z + 0.05
        if z < clear:
            stop, _ = ctl.move_linear((x, y, clear, yaw), 0.1)
            if stop not in (Stop.REACHED, Stop.TIMEOUT):
                return MotionStatus(stop.value)
        stop = ctl.move_joints(self.home_q)
        return MotionStatus(stop.value)

    def place_tool(self, tcp: TcpPose) -> None:
        """Teleport the arm, at rest, so that its nominal TCP is at ``tcp`` (tool down).

        For data generation and tests only (a real cell cannot do this): no time passes and
        nothing is simulated on the way. Raises ``ValueError`` when no tool-down joint solution
        exists. The tool must not end up inside the pack (the caller's responsibility)."""
        ctl = self._controller
        q = ctl.kin.solve(tcp.xyz, tcp.yaw, ctl.joint_positions())
        if q is None:
            raise ValueError(f"no tool-down joint solution for {tcp}")
        d, ix = self.scene.data, self.scene.index
        d.qpos[ix.arm_qpos] = q
        d.qvel[ix.arm_dof] = 0.0
        mujoco.mj_forward(self.scene.model, d)
        self.scene.mechanics.after_step(self.scene.model, d)
        ctl.sync()

    def reset_pack(self) -> None:
        """Put every screw back, seated (homes the arm first so the socket is clear)."""
        if float(np.linalg.norm(self._controller.joint_positions() - self.home_q)) > 1e-3:
            self.home()
        self.scene.reset_pack()

    def new_task(self, task_index: int, screw_id: str | None = None) -> TaskSpec:
        """Set up task ``task_index`` (see the module docstring) and return its ``TaskSpec``.

        ``screw_id`` defaults to the pack's screws in turn (task i → screw i mod n)."""
        if isinstance(task_index, bool) or not isinstance(task_index, int) or task_index < 0:
            raise ValueError(f"task_index must be an int >= 0, got {task_index!r}")
        ids = self.layout.screw_ids
        sid = ids[task_index % len(ids)] if screw_id is None else screw_id
        if sid not in ids:
            raise KeyError(f"unknown screw {sid!r}; this pack has {list(ids)}")
        # A fresh start for every task: arm at home at rest, every screw seated, whatever the
        # previous task left behind (a wedged socket, a loose screw); the clock runs on.
        clock = self.scene.time
        self.reset()
        self.scene.data.time = clock
        # Sensor noise from streams of this task alone: task i senses the same whatever ran
        # before it, so one task of a run can be replayed on its own (``nesytamp task``).
        streams = np.random.SeedSequence([self.seed, 0xCE11, task_index]).spawn(3)
        self._ft.reseed(np.random.default_rng(streams[_FT_STREAM]))
        self.backend.rng = np.random.default_rng(streams[_CAMERA_STREAM])
        self.disturbance = self.schedule.at(task_index)
        apply_disturbance(self.scene.model, self.disturbance)
        self._ft.set_noise_scale(self.disturbance.ft_noise_scale)
        mujoco.mj_forward(self.scene.model, self.scene.data)
        self.scene.mechanics.after_step(self.scene.model, self.scene.data)
        self._controller.sync()
        return TaskSpec(
            task_id=f"task{task_index:05d}",
            screw_id=sid,
            coarse_pose=self.layout.nominal_pose(sid),
        )

    def close(self) -> None:
        """Free the GL context of the wrist camera."""
        self._camera.close()
