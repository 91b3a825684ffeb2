"""A small test rig for the pack: a floating socket, independent of the arm.

The socket hangs from a carriage on three slides (``rig_x``, ``rig_y``, ``rig_z``, world axes)
and a hinge ``spindle`` about +z, all gravity-compensated. The slides are position servos with a
finite stiffness, which doubles as the lateral compliance of a floating socket (what lets the
chamfer centre the tool); ``rig_z`` is soft, so commanding it below the contact point presses
with ``stiffness_z × overshoot``; the spindle is a velocity servo with a torque limit. A force
sensor ``rig_force`` and torque sensor ``rig_torque`` at site ``rig_ft`` measure what the socket
transmits to the carriage (contact forces, from the engine), in the socket frame.

Used by the pack's tests and by anyone probing screw mechanics without the UR10e.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from nesytamp.cad import socket_for
from nesytamp.sim.geometry import add_socket
from nesytamp.sim.mechanics import PackMechanics
from nesytamp.sim.oracles import PackOracle
from nesytamp.sim.pack import PackLayout, build_pack

TIMESTEP = 0.001  # s, as agreed for the cell


@dataclass(frozen=True)
class RigConfig:
    """Servo gains of the rig. Stiffness in N/m (slides) and damping in N·s/m; the spindle's
    velocity gain in N·m·s/rad and its torque limit in N·m."""

    stiffness_xy: float = 3000.0
    damping_xy: float = 60.0
    stiffness_z: float = 2000.0
    damping_z: float = 60.0
    spindle_gain: float = 2.0
    spindle_torque_limit: float = 8.0
    carriage_mass: float = 0.5


def _look_at(forward: np.ndarray) -> list[float]:
    """Quaternion of a camera looking along ``forward`` (its -z axis), image x horizontal."""
    z = -forward / np.linalg.norm(forward)
    x = np.cross([0.0, 0.0, 1.0], z)
    if np.linalg.norm(x) < 1e-9:
        x = np.array([0.0, 1.0, 0.0])
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.column_stack([x, y, z]).ravel())
    return q.tolist()


def build_rig_spec(layout: PackLayout, rig: RigConfig = RigConfig()) -> mujoco.MjSpec:
    """An MjSpec with the pack of ``layout`` and the floating socket sized for its screw, the
    carriage starting 50 mm above the first screw's nominal pose."""
    spec = mujoco.MjSpec()
    spec.option.timestep = TIMESTEP
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    spec.visual.quality.shadowsize = 0
    spec.worldbody.add_geom(
        name="table", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[1, 1, 0.01], rgba=[0.5, 0.5, 0.5, 1]
    )
    spec.worldbody.add_light(name="key_light", pos=[0.3, -0.3, 1.0], dir=[0.3, 0.3, -1.0])
    spec.worldbody.add_light(name="fill_light", pos=[0.8, 0.4, 0.8], dir=[-0.3, -0.4, -1.0])
    build_pack(spec, layout)
    x0, y0, z0, _ = layout.nominal_pose(layout.screw_ids[0])
    sock = socket_for(layout.screw)
    base = [x0, y0, z0 + 0.05 + sock.length]
    parent = spec.worldbody.add_body(name="rig_base", pos=base)
    body = parent
    for axis_name, axis in (("rig_x", [1, 0, 0]), ("rig_y", [0, 1, 0]), ("rig_z", [0, 0, 1])):
        body = body.add_body(name=f"{axis_name}_carriage", gravcomp=1.0)
        body.add_joint(name=axis_name, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis, armature=0.01)
        body.add_geom(
            type=mujoco.mjtGeom.mjGEOM_SPHERE,
            size=[0.004],
            mass=rig.carriage_mass / 3.0,
            contype=0,
            conaffinity=0,
            group=3,
        )
    # A wrist camera on the carriage (it does not spin), 60 mm to the side and 60 mm above the
    # socket tip, looking at the tool axis 30 mm below the tip; for the disturbance tests.
    cam_z = -sock.length + 0.06
    look = np.array([-0.06, 0.0, -0.09])
    body.add_camera(name="wrist_cam", pos=[0.06, 0.0, cam_z], quat=_look_at(look), fovy=58.0)
    spin = body.add_body(name="spindle_body", gravcomp=1.0)
    spin.add_joint(name="spindle", type=mujoco.mjtJoint.mjJNT_HINGE, axis=[0, 0, 1], armature=1e-3)
    spin.add_geom(
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[0.01, 0.005],
        pos=[0, 0, 0.005],
        mass=0.05,
        contype=0,
        conaffinity=0,
        group=3,
    )
    spin.add_site(name="rig_ft", pos=[0, 0, 0])
    socket = spin.add_body(name="socket", gravcomp=1.0)
    add_socket(socket, sock)
    for name, kp, kv in (
        ("rig_x", rig.stiffness_xy, rig.damping_xy),
        ("rig_y", rig.stiffness_xy, rig.damping_xy),
        ("rig_z", rig.stiffness_z, rig.damping_z),
    ):
        act = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=kp, kv=kv)
    spd = spec.add_actuator(name="spindle", target="spindle", trntype=mujoco.mjtTrn.mjTRN_JOINT)
    spd.set_to_velocity(kv=rig.spindle_gain)
    spd.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
    spd.forcerange = [-rig.spindle_torque_limit, rig.spindle_torque_limit]
    spec.add_sensor(
        name="rig_force",
        type=mujoco.mjtSensor.mjSENS_FORCE,
        objtype=mujoco.mjtObj.mjOBJ_SITE,
        objname="rig_ft",
    )
    spec.add_sensor(
        name="rig_torque",
        type=mujoco.mjtSensor.mjSENS_TORQUE,
        objtype=mujoco.mjtObj.mjOBJ_SITE,
        objname="rig_ft",
    )
    return spec


class SocketRig:
    """The compiled rig with the pack's mechanics hooked after every step.

    Commands are in the world frame: ``tip_target`` is where the socket tip should go (m) and
    ``spin_rate`` the spindle velocity (rad/s). The rig does not know the screw: tests place it
    using the oracle.
    """

    def __init__(self, layout: PackLayout, rig: RigConfig = RigConfig()) -> None:
        self.layout = layout
        self.config = rig
        self.socket = socket_for(layout.screw)
        self.spec = build_rig_spec(layout, rig)
        self.model = self.spec.compile()
        self.data = mujoco.MjData(self.model)
        self.mechanics = PackMechanics(self.model, self.data, layout)
        self.oracle = PackOracle(self.model, self.data, layout)
        self._base = self.model.body("rig_base").pos.copy()
        self._tip_below_base = self.socket.length
        mujoco.mj_forward(self.model, self.data)

    def tip(self) -> np.ndarray:
        """World position of the live socket tip (m)."""
        return self.data.site("socket_tip").xpos.copy()

    def command(self, tip_target, spin_rate: float = 0.0) -> None:
        """Set the servo targets so the (nominal) socket tip goes to ``tip_target``."""
        x, y, z = (float(v) for v in tip_target)
        self.data.actuator("rig_x").ctrl[0] = x - self._base[0]
        self.data.actuator("rig_y").ctrl[0] = y - self._base[1]
        self.data.actuator("rig_z").ctrl[0] = z + self._tip_below_base - self._base[2]
        self.data.actuator("spindle").ctrl[0] = spin_rate

    def place(self, tip, yaw: float) -> None:
        """Teleport the carriage so the socket tip is at ``tip`` with spindle angle ``yaw``,
        at rest, and hold it there."""
        x, y, z = (float(v) for v in tip)
        self.data.joint("rig_x").qpos[0] = x - self._base[0]
        self.data.joint("rig_y").qpos[0] = y - self._base[1]
        self.data.joint("rig_z").qpos[0] = z + self._tip_below_base - self._base[2]
        self.data.joint("spindle").qpos[0] = yaw
        self.data.qvel[:] = 0.0
        self.command(tip)
        mujoco.mj_forward(self.model, self.data)

    def step(self, n: int = 1) -> None:
        for _ in range(n):
            mujoco.mj_step(self.model, self.data)
            self.mechanics.after_step(self.model, self.data)

    def force(self) -> np.ndarray:
        """Force (N) the socket transmits to the carriage, in the sensor (socket) frame."""
        return self.data.sensor("rig_force").data.copy()

    def torque(self) -> np.ndarray:
        """Torque (N·m) the socket transmits to the carriage, in the sensor (socket) frame."""
        return self.data.sensor("rig_torque").data.copy()

    def socket_contact_force(self) -> float:
        """Magnitude of the summed contact forces on the socket's geoms (N), world frame."""
        sock_body = self.model.body("socket").id
        total = np.zeros(3)
        f6 = np.zeros(6)
        for i in range(self.data.ncon):
            c = self.data.contact[i]
            b1 = self.model.geom_bodyid[c.geom1]
            b2 = self.model.geom_bodyid[c.geom2]
            if sock_body not in (b1, b2):
                continue
            mujoco.mj_contactForce(self.model, self.data, i, f6)
            f_world = c.frame.reshape(3, 3).T @ f6[:3]
            total += f_world if b2 == sock_body else -f_world
        return float(np.linalg.norm(total))

    def warnings(self) -> dict[str, int]:
        """Non-zero MuJoCo warning counters, by warning name."""
        out = {}
        for name, w in mujoco.mjtWarning.__members__.items():
            if name == "mjNWARNING":
                continue
            n = int(self.data.warning[int(w)].number)
            if n:
                out[name] = n
        return out


def spindle_angle_for(theta: float) -> float:
    """The spindle angle that aligns the socket's flats with a head at hex angle ``theta``."""
    return math.remainder(theta, math.pi / 3.0)
