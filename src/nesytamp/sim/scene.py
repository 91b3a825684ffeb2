"""The cell as one MuJoCo model: table, UR10e, tool, lights, cameras and the battery pack.

``Scene`` owns the compiled model and its data, and is the one place that steps the physics:
``Scene.step`` runs ``mj_step`` and then the pack's ``PackMechanics.after_step`` hook. Everything
else (controller, backend, oracles) reads the same ``model``/``data`` and never steps itself.

World frame: z up, metres; the table top is z = 0 (the pack's convention); the robot base sits
on the table at ``SceneConfig.base_pos`` and faces +x, towards the pack.

Physics: timestep 1 ms with ``implicitfast`` (the stiff servos and the pack's steel contact
solref of 0.002 s are stable at this step; a scripted removal at 0.5 ms gives the same outcome
and peak forces within ~2 N, at half the speed; at 2 ms MuJoCo softens every 2 ms time constant
to two steps, and the unscrewing torque drops by 16 %: ``benchmarks/bench_timestep.py``),
pyramidal friction cones (MuJoCo's default, as the pack's own rig uses; elliptic cones doubled
the contact cost for no change in outcome).

Sleeping screws: inside ``Scene.step`` MuJoCo's sleeping is on (``mjENBL_SLEEP``), so a screw at
rest that nothing touches (every screw but the one the socket works on) is put to sleep after a
few steps below ``opt.sleep_tolerance`` and costs nothing: no kinematics, collision tests,
constraint rows (joint limits, thread, breakaway friction) or integration. A screw at rest with
nothing touching it has no force that could move it (its hinge is held by friction, its slide
by its lower limit), so its state is exactly what stepping it would keep, up to the sub-µm
settling of the soft limit that sleeping freezes. Contact with an awake body (the socket)
wakes it in the same step, before the constraints are made. The arm and tool never sleep
(actuated tree, and ``mjSLEEP_NEVER`` on its root). Outside ``step`` the flag is off, so every
``mj_forward`` a caller makes after changing the model or state by hand (a reset, a disturbance
moving the pack, a teleport) wakes every tree and recomputes every position: sleeping is a
cost saving of the stepping alone, invisible to everything else.

Only the pack, the arm and the tool collide: the floor and the table are drawn but have no
collision geometry. Nothing can reach them (the pack is welded to the world, the screws are on
joints, and ``WorkspaceLimits`` keeps the TCP over the pack at >= 60 mm above the table, where
no part of the arm or tool comes within 2 cm of it: tests/sim/test_cell_sleep.py), and a collidable
geom on the world body would make MuJoCo pair the world with every moving body at every step
(~6 % of the step time).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import mujoco
import numpy as np

from nesytamp.cad import socket_for
from nesytamp.sim.mechanics import PackMechanics
from nesytamp.sim.pack import PackLayout, build_pack
from nesytamp.sim.tool import CameraSpec, SpindleSpec, add_tool
from nesytamp.sim.ur10e import JOINT_NAMES, LINK_NAMES, ServoGains, add_ur10e

TIMESTEP = 0.001  # s
_NO_SENSORS = int(mujoco.mjtDisableBit.mjDSBL_SENSOR)
_SLEEP = int(mujoco.mjtEnableBit.mjENBL_SLEEP)
JOINT_BODY_ROOT = LINK_NAMES[0]  # the arm's first moving body: the root of its kinematic tree


@dataclass(frozen=True)
class SceneConfig:
    """What the cell is made of and where things stand.

    base_pos / base_yaw: the robot base on the table (world, m / rad). The default yaw π turns
    the base so the arm reaches along +x, to the pack whose centre ``PackLayout`` puts 0.55 m in
    front of it: every screw is then 0.51-0.61 m from the base axis with the tool pointing
    down, well inside the UR10e's 1.3 m reach and away from its wrist singularities.
    """

    layout: PackLayout = field(default_factory=PackLayout)
    base_pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    base_yaw: float = math.pi
    camera: CameraSpec = field(default_factory=CameraSpec)
    spindle: SpindleSpec = field(default_factory=SpindleSpec)
    gains: ServoGains = field(default_factory=ServoGains)
    timestep: float = TIMESTEP
    external_camera_size: tuple[int, int] = (480, 640)  # (height, width) for the demo camera

    def __post_init__(self) -> None:
        if not all(math.isfinite(v) for v in (*self.base_pos, self.base_yaw)):
            raise ValueError("SceneConfig: base pose must be finite")
        if not (1e-4 <= self.timestep <= 2e-3):
            raise ValueError(f"SceneConfig: timestep {self.timestep} s outside [0.1, 2] ms")


def _add_cell(spec: mujoco.MjSpec, config: SceneConfig) -> None:
    """Options, visual quality, table, lights and the external camera."""
    spec.modelname = "nesytamp_cell"
    spec.compiler.degree = False  # every angle in this package is in radians
    spec.option.timestep = config.timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.option.cone = mujoco.mjtCone.mjCONE_PYRAMIDAL
    # Software rendering: no shadow maps (the default 4096² map costs ~35 ms a frame).
    spec.visual.quality.shadowsize = 0
    spec.visual.quality.offsamples = 4
    h, w = config.external_camera_size
    spec.visual.global_.offwidth = max(w, config.camera.width, 640)
    spec.visual.global_.offheight = max(h, config.camera.height, 480)
    # Depth range: clip planes are fractions of the model extent; fix the extent so that the near
    # plane is 5 mm (the wrist camera sees the head from ~60 mm) and the far plane 6 m.
    spec.stat.extent = 2.0
    spec.visual.map.znear = 0.0025
    spec.visual.map.zfar = 3.0
    # A weak headlight only: the scene's lighting is key + fill (the disturbance targets).
    spec.visual.headlight.ambient = [0.15, 0.15, 0.15]
    spec.visual.headlight.diffuse = [0.05, 0.05, 0.05]
    spec.visual.headlight.specular = [0.0, 0.0, 0.0]

    world = spec.worldbody
    # Drawn, never collided with (see the module docstring): contype = conaffinity = 0.
    world.add_geom(
        name="floor",
        type=mujoco.mjtGeom.mjGEOM_PLANE,
        size=[3.0, 3.0, 0.05],
        pos=[0.0, 0.0, -0.75],
        rgba=[0.42, 0.43, 0.45, 1.0],
        contype=0,
        conaffinity=0,
    )
    world.add_geom(
        name="table",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.7, 0.6, 0.02],
        pos=[0.35, 0.0, -0.02],
        rgba=[0.62, 0.58, 0.52, 1.0],
        contype=0,
        conaffinity=0,
    )
    cx, cy = config.layout.centre_x, config.layout.centre_y
    key = world.add_light(
        name="key_light",
        pos=[cx - 0.3, cy - 0.4, 1.4],
        dir=[0.25, 0.3, -1.0],
        diffuse=[0.75, 0.75, 0.72],
        specular=[0.3, 0.3, 0.3],
        ambient=[0.1, 0.1, 0.1],
        castshadow=False,
    )
    key.type = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
    world.add_light(
        name="fill_light",
        pos=[cx + 0.5, cy + 0.6, 1.0],
        dir=[-0.4, -0.5, -1.0],
        diffuse=[0.35, 0.36, 0.4],
        specular=[0.05, 0.05, 0.05],
        castshadow=False,
        cutoff=70.0,
        attenuation=[1.0, 0.0, 0.0],
    )
    eye = np.array([cx + 0.55, cy - 0.75, 0.55])
    target = np.array([cx - 0.15, cy, 0.16])
    fwd = target - eye
    z = -fwd / np.linalg.norm(fwd)
    x = np.cross([0.0, 0.0, 1.0], z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, np.column_stack([x, y, z]).ravel())
    world.add_camera(name="scene_cam", pos=eye.tolist(), quat=quat.tolist(), fovy=50.0)


def build_cell_spec(config: SceneConfig) -> tuple[mujoco.MjSpec, float]:
    """The whole cell as an MjSpec, and the nominal TCP offset (flange to socket tip, m)."""
    spec = mujoco.MjSpec()
    _add_cell(spec, config)
    wrist3 = add_ur10e(spec, config.base_pos, config.base_yaw, config.gains)
    flange = next(s for s in wrist3.sites if s.name == "flange")
    offset = add_tool(
        wrist3,
        list(flange.pos),
        list(flange.quat),
        socket_for(config.layout.screw),
        config.camera,
        config.spindle,
        spec,
    )
    for name, kind in (
        ("ft_force", mujoco.mjtSensor.mjSENS_FORCE),
        ("ft_torque", mujoco.mjtSensor.mjSENS_TORQUE),
    ):
        spec.add_sensor(name=name, type=kind, objtype=mujoco.mjtObj.mjOBJ_SITE, objname="ft_site")
    build_pack(spec, config.layout)
    _exclude_heads_from_cover(spec, config.layout)
    # The arm's tree never sleeps (it is actuated, which MuJoCo's automatic policy also reads
    # as "never"; said here so that no later default can put a servoed arm to sleep).
    spec.body(JOINT_BODY_ROOT).sleep = mujoco.mjtSleepPolicy.mjSLEEP_NEVER
    return spec, offset


def _exclude_heads_from_cover(spec: mujoco.MjSpec, layout: PackLayout) -> None:
    """Keep MuJoCo from colliding each seated head with the cover it sits on.

    The pack is welded to the world, and MuJoCo's parent-child filter does not apply to children
    of world-welded bodies, so every head would rest on the cover with ~12 contacts (96 for the
    pack), a third of the step time, while the thread's joint limit already holds the screw.
    """
    existing = {(e.bodyname1, e.bodyname2) for e in spec.excludes}
    for sid in layout.screw_ids:
        pair = ("pack", f"screw_{sid}")
        if pair not in existing and pair[::-1] not in existing:
            spec.add_exclude(bodyname1=pair[0], bodyname2=pair[1])


@dataclass(frozen=True)
class CellIndex:
    """Addresses into qpos/qvel/ctrl/sensordata of the named parts, resolved once."""

    arm_qpos: np.ndarray
    arm_dof: np.ndarray
    arm_act: np.ndarray
    spindle_qpos: int
    spindle_dof: int
    spindle_act: int
    ft_force: int
    ft_torque: int
    flange_site: int
    flange_body: int
    tool_housing_body: int
    socket_body: int
    socket_tip_site: int
    wrist_cam: int
    scene_cam: int

    @classmethod
    def resolve(cls, model: mujoco.MjModel) -> CellIndex:
        joints = [model.joint(n) for n in JOINT_NAMES]
        spindle = model.joint("spindle")
        return cls(
            arm_qpos=np.array([j.qposadr[0] for j in joints]),
            arm_dof=np.array([j.dofadr[0] for j in joints]),
            arm_act=np.array([model.actuator(f"{n}_servo").id for n in JOINT_NAMES]),
            spindle_qpos=int(spindle.qposadr[0]),
            spindle_dof=int(spindle.dofadr[0]),
            spindle_act=model.actuator("spindle_servo").id,
            ft_force=int(model.sensor("ft_force").adr[0]),
            ft_torque=int(model.sensor("ft_torque").adr[0]),
            flange_site=model.site("flange").id,
            flange_body=int(model.site("flange").bodyid[0]),
            tool_housing_body=model.body("tool_housing").id,
            socket_body=model.body("socket").id,
            socket_tip_site=model.site("socket_tip").id,
            wrist_cam=model.camera("wrist_cam").id,
            scene_cam=model.camera("scene_cam").id,
        )


class Scene:
    """The compiled cell: ``model``, ``data``, the pack's mechanics hook and named addresses.

    ``nominal_tcp_offset`` (m) is the flange-to-socket-tip distance along the tool axis as
    built; it never changes, even when a disturbance moves the true socket (tool wear).
    """

    def __init__(self, config: SceneConfig | None = None) -> None:
        self.config = config or SceneConfig()
        self.spec, self.nominal_tcp_offset = build_cell_spec(self.config)
        self.model = self.spec.compile()
        self.data = mujoco.MjData(self.model)
        self._opt = self.model.opt  # the model's own options (a view), for step()
        self.index = CellIndex.resolve(self.model)
        self.layout = self.config.layout
        self.mechanics = PackMechanics(self.model, self.data, self.layout)
        self._observers: list[tuple[int, Callable[[Scene], None]]] = []
        self._steps = 0
        mujoco.mj_forward(self.model, self.data)

    @property
    def timestep(self) -> float:
        return float(self.model.opt.timestep)

    @property
    def time(self) -> float:
        return float(self.data.time)

    @property
    def steps_taken(self) -> int:
        """Physics steps taken since the scene was built (``step`` and ``step_checked``)."""
        return self._steps

    def step(self, n: int = 1) -> None:
        """Advance the physics by ``n`` steps, running the pack's mechanics after each (and
        the observers, if any, every their period), with sleeping on (module docstring).

        Without observers, the steps before the last run with MuJoCo's sensor stage disabled:
        ``mj_step`` evaluates the sensors (here the F/T sensor, whose force and torque need a
        full pass over the bodies and contacts) on the state it starts from, nothing in the
        dynamics reads them, and the next step overwrites them; so only the last step's are
        ever seen, and the trajectory is bit for bit the same."""
        model, data, hook = self.model, self.data, self.mechanics.after_step
        opt = self._opt
        enable = opt.enableflags
        opt.enableflags = enable | _SLEEP
        try:
            if not self._observers:
                step = mujoco.mj_step
                flags = opt.disableflags
                if n > 1 and not flags & _NO_SENSORS:
                    opt.disableflags = flags | _NO_SENSORS
                    try:
                        if n == 2:  # the controller's period: no loop
                            step(model, data)
                            hook(model, data)
                        else:
                            for _ in range(n - 1):
                                step(model, data)
                                hook(model, data)
                    finally:
                        opt.disableflags = flags
                    step(model, data)
                    hook(model, data)
                else:
                    for _ in range(n):
                        step(model, data)
                        hook(model, data)
                self._steps += n
                return
            for _ in range(n):
                mujoco.mj_step(model, data)
                hook(model, data)
                self._steps += 1
                for period, fn in self._observers:
                    if self._steps % period == 0:
                        fn(self)
        finally:
            opt.enableflags = enable

    def step_checked(self, n: int, check: Callable[[], object]) -> object:
        """``step(n)`` that calls ``check()`` after every step but the last (on the state just
        stepped, sensors evaluated) and stops as soon as it returns something other than None,
        returning that; None when all ``n`` steps ran. The controller's per-physics-step safety
        check: one call (and one switch of the sleeping flag) per control tick instead of one
        per physics step."""
        if self._observers:  # observers run per step anyway: no saving to be had
            for _ in range(n - 1):
                self.step(1)
                out = check()
                if out is not None:
                    return out
            self.step(1)
            return None
        model, data, hook, step = self.model, self.data, self.mechanics.after_step, mujoco.mj_step
        opt = self._opt
        enable = opt.enableflags
        opt.enableflags = enable | _SLEEP
        try:
            for _ in range(n - 1):
                step(model, data)
                hook(model, data)
                self._steps += 1
                out = check()
                if out is not None:
                    return out
            step(model, data)
            hook(model, data)
            self._steps += 1
        finally:
            opt.enableflags = enable
        return None

    def add_observer(self, period_steps: int, fn: Callable[[Scene], None]) -> None:
        """Call ``fn(scene)`` every ``period_steps`` physics steps (e.g. to film the demo).
        Observers must not change the state."""
        if period_steps < 1:
            raise ValueError(f"observer period must be >= 1 step, got {period_steps}")
        self._observers.append((int(period_steps), fn))

    def remove_observer(self, fn: Callable[[Scene], None]) -> None:
        """Stop calling ``fn`` (every registration of it); ``ValueError`` if it was not one."""
        kept = [(p, f) for p, f in self._observers if f != fn]
        if len(kept) == len(self._observers):
            raise ValueError("not an observer of this scene")
        self._observers[:] = kept

    def clear_observers(self) -> None:
        self._observers.clear()

    def reset(self, arm_q: np.ndarray) -> None:
        """Reset the whole cell to its initial state (screws seated, clock 0) with the arm at
        ``arm_q`` (rad), at rest."""
        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self.index.arm_qpos] = arm_q
        self.data.ctrl[self.index.arm_act] = arm_q
        mujoco.mj_forward(self.model, self.data)
        self.mechanics.after_step(self.model, self.data)

    def reset_pack(self) -> None:
        """Put every screw back, seated at its place (the tool must be clear of the pack)."""
        for sid in self.layout.screw_ids:
            for suffix in ("rot", "lift"):
                j = self.model.joint(f"screw_{sid}_{suffix}")
                self.data.qpos[j.qposadr[0]] = 0.0
                self.data.qvel[j.dofadr[0]] = 0.0
        mujoco.mj_forward(self.model, self.data)
        self.mechanics.after_step(self.model, self.data)

    def warning_count(self) -> int:
        """Sum of all MuJoCo warning counters since the last reset (0 = healthy)."""
        return int(self.data.warning.number.sum())

    def warnings(self) -> dict[str, int]:
        """Non-zero warning counters by name."""
        out = {}
        for name, member in mujoco.mjtWarning.__members__.items():
            if name == "mjNWARNING":
                continue
            n = int(self.data.warning[int(member)].number)
            if n:
                out[name] = n
        return out
