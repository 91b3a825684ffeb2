"""The screw-removal tool on the UR10e flange: F/T sensor, spindle, socket, wrist RGB-D camera.

Stack along the tool axis, from the flange down (all bodies welded except the spindle):

- ``ft_sensor`` (an ATI Axia80-like 6-axis sensor, Ø82 x 35 mm, 0.3 kg);
- ``tool_housing`` (spindle motor and gearbox, Ø70 x 120 mm, 1.2 kg). Its top face is the
  sensor's measuring plane: site ``ft_site`` there carries the MuJoCo sensors ``ft_force`` and
  ``ft_torque``, which report the interaction between the housing and everything above it, i.e.
  the wrench the tool below the sensor exerts (contacts + its own weight and inertia);
- ``spindle`` on a spring-loaded slide ``spindle_float`` (6 mm of axial travel, 4 N preload,
  3 kN/m: the socket yields upwards when pressed harder than the preload, as on industrial
  screwdriving units) with hinge ``spindle`` about the tool axis (positive = counter-clockwise
  seen from above when the tool points down = the unscrewing sense), driven by the servo
  ``spindle_servo`` whose torque limit the controller sets per command;
- ``socket``: the hex socket, built by the pack's ``add_socket`` (site ``socket_tip``);
- ``wrist_cam_mount`` beside the spindle, carrying camera ``wrist_cam`` (RealSense D405-like).

Tool frame: every body below the flange is turned by 180° about the flange's x axis, so its z
axis points back up the tool (up, when the tool points down) and its x axis is the flange's x.
With the tool pointing down at yaw 0 the ``ft_site`` axes are the world axes (the convention of
``nesytamp.execution.backend``), and the socket's hex angle in the world is yaw + spindle angle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

from nesytamp.cad import SocketSpec
from nesytamp.sim.geometry import add_socket
from nesytamp.sim.ur10e import ARM_CONAFFINITY, ARM_CONTYPE

FT_LENGTH = 0.035
HOUSING_LENGTH = 0.12
SHAFT_LENGTH = 0.04
TOOL_RGBA = (0.20, 0.21, 0.23, 1.0)
CAMERA_RGBA = (0.12, 0.12, 0.13, 1.0)


@dataclass(frozen=True)
class CameraSpec:
    """Wrist camera: image size, vertical field of view and where it sits on the tool.

    The D405 has an 87° x 58° field of view and works from 7 cm; with square images the vertical
    58° is kept. ``lateral_m`` is the offset of the optical centre from the tool axis (along the
    tool's +x), ``above_tip_m`` its height above the socket tip, and the optical axis passes
    through the tool axis ``look_below_tip_m`` below the socket tip, where the screw head is at
    the approach height of a Move (the socket tip 20-40 mm above the head).
    """

    width: int = 128
    height: int = 128
    fovy_deg: float = 58.0
    lateral_m: float = 0.06
    above_tip_m: float = 0.06
    look_below_tip_m: float = 0.03

    def __post_init__(self) -> None:
        if not (16 <= self.width <= 1024 and 16 <= self.height <= 1024):
            raise ValueError(f"camera image {self.width}x{self.height} outside 16..1024 px")
        if not (10.0 <= self.fovy_deg <= 120.0):
            raise ValueError(f"camera fovy {self.fovy_deg}° outside 10..120°")
        if self.lateral_m <= 0.03 or self.above_tip_m <= 0.0:
            raise ValueError("camera must sit beside the spindle (lateral > 30 mm) above the tip")

    @property
    def fy(self) -> float:
        """Focal length in pixels (square pixels): (H/2) / tan(fovy/2)."""
        return 0.5 * self.height / math.tan(math.radians(self.fovy_deg) / 2.0)

    @property
    def fx(self) -> float:
        return self.fy

    @property
    def cx(self) -> float:
        """Principal point, pixel-centre convention (pixel (0, 0) is centred at (0, 0))."""
        return 0.5 * (self.width - 1)

    @property
    def cy(self) -> float:
        return 0.5 * (self.height - 1)


@dataclass(frozen=True)
class SpindleSpec:
    """The spindle drive: reflected inertia, servo gains and the hardware torque ceiling.

    A position servo on a ramped reference angle (a velocity loop with position hold): stiff
    enough to keep the commanded speed under the thread's running torque, soft enough (with the
    armature) to stay stable at a 1 ms step under implicitfast.
    """

    armature: float = 0.002  # kg·m², reflected motor inertia through the gearbox
    damping: float = 0.01  # N·m·s/rad, bearing friction
    kp: float = 150.0  # N·m/rad
    kv: float = 1.0  # N·m·s/rad
    max_torque_nm: float = 15.0  # the drive's absolute ceiling
    max_speed_rad_s: float = 20.0  # ~190 rpm at the socket
    float_travel_m: float = 0.006  # spring-loaded axial travel of the spindle
    float_stiffness_n_m: float = 3000.0
    float_preload_n: float = 4.0  # the socket does not yield below this axial force
    float_damping: float = 20.0  # N·s/m

    def __post_init__(self) -> None:
        for name in ("armature", "kp", "kv", "max_torque_nm", "max_speed_rad_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"SpindleSpec.{name} must be positive, got {v}")


def _contact_bits(g: mujoco.MjsGeom) -> None:
    g.contype = ARM_CONTYPE
    g.conaffinity = ARM_CONAFFINITY


def _look_at_quat(forward: np.ndarray, up_hint: np.ndarray) -> list[float]:
    """Quaternion of a MuJoCo camera (looks along its -z, image up = +y) looking ``forward``."""
    z = -forward / np.linalg.norm(forward)
    x = np.cross(up_hint, z)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, np.column_stack([x, y, z]).ravel())
    return q.tolist()


def add_tool(
    flange_body: mujoco.MjsBody,
    flange_pos: list[float],
    flange_quat: list[float],
    socket: SocketSpec,
    camera: CameraSpec,
    spindle: SpindleSpec,
    spec: mujoco.MjSpec,
) -> float:
    """Add the tool below the flange frame (``flange_pos``/``flange_quat`` in ``flange_body``)
    and return the nominal TCP offset: the distance (m) from the flange to the socket tip
    along the tool axis. That nominal figure is what the controller uses for ever after, even
    when tool wear moves the true socket."""
    # Tool frame = flange frame turned 180° about x (z back up the tool).
    q_flip = np.zeros(4)
    mujoco.mju_mulQuat(q_flip, np.array(flange_quat), np.array([0.0, 1.0, 0.0, 0.0]))
    ft = flange_body.add_body(name="ft_sensor", pos=flange_pos, quat=q_flip.tolist())
    ft.gravcomp = 1.0
    ft.mass, ft.ipos, ft.explicitinertial = 0.3, [0, 0, -FT_LENGTH / 2], True
    ft.inertia = [3e-4, 3e-4, 5e-4]
    g = ft.add_geom(
        name="ft_sensor_geom",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[0.041, FT_LENGTH / 2],
        pos=[0, 0, -FT_LENGTH / 2],
        rgba=[0.55, 0.56, 0.58, 1.0],
        density=0.0,
    )
    _contact_bits(g)

    housing = ft.add_body(name="tool_housing", pos=[0, 0, -FT_LENGTH])
    housing.gravcomp = 1.0
    housing.mass, housing.ipos, housing.explicitinertial = 1.2, [0, 0, -HOUSING_LENGTH / 2], True
    housing.inertia = [1.6e-3, 1.6e-3, 7e-4]
    housing.add_site(name="ft_site", pos=[0, 0, 0], size=[0.004, 0, 0], rgba=[1, 0.5, 0, 0])
    g = housing.add_geom(
        name="tool_housing_geom",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[0.035, HOUSING_LENGTH / 2],
        pos=[0, 0, -HOUSING_LENGTH / 2],
        rgba=list(TOOL_RGBA),
        density=0.0,
    )
    _contact_bits(g)

    spin = housing.add_body(name="spindle", pos=[0, 0, -HOUSING_LENGTH])
    spin.gravcomp = 1.0
    spin.mass, spin.ipos, spin.explicitinertial = 0.12, [0, 0, -SHAFT_LENGTH / 2], True
    spin.inertia = [2e-5, 2e-5, 1e-5]
    # Spring-loaded float: the spindle slides up into the housing against a preloaded spring
    # (as on industrial screwdriving units), so the socket meets a head or the cover with its
    # own few hundred grams instead of the arm's ~15 kg, and presses with a gentle, known force.
    spin.add_joint(
        name="spindle_float",
        type=mujoco.mjtJoint.mjJNT_SLIDE,
        axis=[0.0, 0.0, 1.0],
        range=[0.0, spindle.float_travel_m],
        limited=mujoco.mjtLimited.mjLIMITED_TRUE,
        stiffness=spindle.float_stiffness_n_m,
        springref=-spindle.float_preload_n / spindle.float_stiffness_n_m,
        damping=spindle.float_damping,
        armature=0.05,
        solref_limit=[0.002, 1.0],
    )
    spin.add_joint(
        name="spindle",
        type=mujoco.mjtJoint.mjJNT_HINGE,
        axis=[0.0, 0.0, 1.0],
        armature=spindle.armature,
        damping=spindle.damping,
    )
    g = spin.add_geom(
        name="spindle_shaft",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[0.011, SHAFT_LENGTH / 2],
        pos=[0, 0, -SHAFT_LENGTH / 2],
        rgba=[0.45, 0.46, 0.48, 1.0],
        density=0.0,
    )
    _contact_bits(g)
    act = spec.add_actuator(
        name="spindle_servo", target="spindle", trntype=mujoco.mjtTrn.mjTRN_JOINT
    )
    act.gaintype = mujoco.mjtGain.mjGAIN_FIXED
    act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
    act.gainprm = [spindle.kp] + [0.0] * 9
    act.biasprm = [0.0, -spindle.kp, -spindle.kv] + [0.0] * 7
    act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
    act.forcerange = [-spindle.max_torque_nm, spindle.max_torque_nm]

    sock = spin.add_body(name="socket", pos=[0, 0, -SHAFT_LENGTH])
    sock.gravcomp = 1.0
    add_socket(sock, socket)

    # Camera beside the spindle, looking at the tool axis below the socket tip.
    tip_z = -(FT_LENGTH + HOUSING_LENGTH + SHAFT_LENGTH + socket.length)  # in ft_sensor frame
    cam_z_housing = tip_z + FT_LENGTH + camera.above_tip_m  # in tool_housing frame
    mount = housing.add_body(name="wrist_cam_mount", pos=[camera.lateral_m, 0.0, cam_z_housing])
    mount.gravcomp = 1.0
    mount.mass, mount.explicitinertial = 0.06, True
    mount.inertia = [1e-5, 1e-5, 1e-5]
    look = np.array([-camera.lateral_m, 0.0, -(camera.above_tip_m + camera.look_below_tip_m)])
    cam_quat = _look_at_quat(look, np.array([1.0, 0.0, 0.0]))
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, np.array(cam_quat))
    back = rot.reshape(3, 3)[:, 2]  # the camera's +z points backwards, away from the scene
    # The D405 body (42 x 42 x 23 mm) sits behind the lens, so the camera never sees itself.
    g = mount.add_geom(
        name="wrist_cam_body",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.021, 0.021, 0.0115],
        pos=(0.0125 * back).tolist(),
        quat=cam_quat,
        rgba=list(CAMERA_RGBA),
        density=0.0,
    )
    _contact_bits(g)
    # Bracket from the housing to the camera, above the camera body.
    g = mount.add_geom(
        name="wrist_cam_bracket",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.5 * (camera.lateral_m - 0.03), 0.008, 0.004],
        pos=[-0.5 * (camera.lateral_m - 0.03), 0.0, 0.03],
        rgba=list(TOOL_RGBA),
        density=0.0,
    )
    _contact_bits(g)
    mount.add_camera(name="wrist_cam", pos=[0.0, 0.0, 0.0], quat=cam_quat, fovy=camera.fovy_deg)
    return -tip_z
