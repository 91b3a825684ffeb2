"""The UR10e arm, authored from Universal Robots' published kinematics and dynamics.

Kinematics are UR's standard Denavit-Hartenberg parameters of the UR10e (metres, radians):

    joint   d          a          alpha
    1       0.1807     0          +pi/2
    2       0          -0.6127    0
    3       0          -0.57155   0
    4       0.17415    0          +pi/2
    5       0.11985    0          -pi/2
    6       0.11655    0          0

Masses and centres of mass are UR's published link parameters (centres of mass given in each
link's DH frame). Inertia tensors are not published per link; they are approximated here by the
solid cylinders the collision geometry uses. Joint limits are UR's (±2π, elbow ±π), velocity
limits 120°/s (base, shoulder) and 180°/s (elbow, wrists), torque limits 330/330/150/56/56/56 N·m.

MuJoCo frames: body ``<link>`` carries the hinge of joint i about its local z at its origin; its
frame is DH frame i-1 turned by q_i. The fixed transform to the next body is the rest of the DH
step, Tz(d_i) · Tx(a_i) · Rx(alpha_i). The flange (site ``flange``) is DH frame 6: its z axis
points out of the tool flange. Collision geometry is capsules and cylinders only.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import mujoco
import numpy as np

# --- published figures ----------------------------------------------------------------------
DH_D = (0.1807, 0.0, 0.0, 0.17415, 0.11985, 0.11655)
DH_A = (0.0, -0.6127, -0.57155, 0.0, 0.0, 0.0)
DH_ALPHA = (math.pi / 2, 0.0, 0.0, math.pi / 2, -math.pi / 2, 0.0)
LINK_MASS = (7.369, 13.051, 3.989, 2.1, 1.98, 0.615)
# Centre of mass of link i in DH frame i (UR's published dynamics parameters).
LINK_COM = (
    (0.021, -0.027, 0.0),
    (0.38, 0.0, 0.158),
    (0.24, 0.0, 0.068),
    (0.0, 0.007, 0.018),
    (0.0, 0.007, 0.018),
    (0.0, 0.0, -0.026),
)
JOINT_NAMES = (
    "shoulder_pan",
    "shoulder_lift",
    "elbow",
    "wrist_1",
    "wrist_2",
    "wrist_3",
)
LINK_NAMES = (
    "shoulder_link",
    "upper_arm_link",
    "forearm_link",
    "wrist_1_link",
    "wrist_2_link",
    "wrist_3_link",
)
JOINT_RANGE = (
    (-2 * math.pi, 2 * math.pi),
    (-2 * math.pi, 2 * math.pi),
    (-math.pi, math.pi),
    (-2 * math.pi, 2 * math.pi),
    (-2 * math.pi, 2 * math.pi),
    (-2 * math.pi, 2 * math.pi),
)
MAX_JOINT_SPEED = tuple(math.radians(v) for v in (120.0, 120.0, 180.0, 180.0, 180.0, 180.0))
MAX_JOINT_TORQUE = (330.0, 330.0, 150.0, 56.0, 56.0, 56.0)

# A configuration with the tool pointing straight down, the forearm above the table and the
# wrist in front of the base (used as the start of the IK search for a home pose).
TOOL_DOWN_SEED = (0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0)

# Contact bits: arm and tool housings collide with the world and the pack (bit 0 of their
# conaffinity) but not with each other (their contype is bit 1), so the capsules that overlap at
# the joints never touch.
ARM_CONTYPE = 2
ARM_CONAFFINITY = 1

ARM_RGBA = (0.78, 0.80, 0.82, 1.0)
JOINT_RGBA = (0.25, 0.45, 0.70, 1.0)


@dataclass(frozen=True)
class ServoGains:
    """Joint position servos (N·m/rad, N·m·s/rad) and drive inertia (kg·m²) per joint.

    kp sets the arm's stiffness against contact: with these the socket tip holds 20-27 kN/m
    laterally over the pack (measured with 20 N pushes), so a 1 mm push gives tens of newtons
    (as the socketed check needs) while a 10 N contact deflects it by ~0.5 mm; axially the
    tool's spring-loaded spindle (3 kN/m above its preload) is the softer element. kv is near
    critical damping of each joint's link inertia plus ``armature`` (the reflected rotor
    inertia through the ~100:1 harmonic drives, which also keeps the light wrist joints from
    ringing).
    """

    kp: tuple[float, ...] = (40000.0, 40000.0, 20000.0, 4000.0, 4000.0, 4000.0)
    kv: tuple[float, ...] = (2000.0, 2000.0, 800.0, 120.0, 120.0, 120.0)
    armature: tuple[float, ...] = (2.0, 2.0, 1.0, 0.3, 0.3, 0.3)
    damping: tuple[float, ...] = (5.0, 5.0, 3.0, 1.0, 1.0, 1.0)

    def __post_init__(self) -> None:
        for name in ("kp", "kv", "armature", "damping"):
            vals = getattr(self, name)
            if len(vals) != 6 or not all(math.isfinite(v) and v >= 0.0 for v in vals):
                raise ValueError(f"ServoGains.{name} must be 6 finite non-negative numbers")


def _rx_quat(angle: float) -> list[float]:
    return [math.cos(angle / 2), math.sin(angle / 2), 0.0, 0.0]


def _dh_fixed(i: int) -> tuple[np.ndarray, np.ndarray]:
    """Pose of DH frame i in body i's frame (the part of the DH step after the joint)."""
    pos = np.array([DH_A[i], 0.0, DH_D[i]])
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, np.array(_rx_quat(DH_ALPHA[i])))
    return pos, rot.reshape(3, 3)


def _cylinder_inertia(mass: float, radius: float, length: float, axis: int) -> list[float]:
    along = 0.5 * mass * radius**2
    across = mass * (3 * radius**2 + length**2) / 12.0
    inertia = [across, across, across]
    inertia[axis] = along
    return inertia


# Approximate inertia (diagonal, body frame) per link: the cylinder that carries the mass.
_LINK_INERTIA_SHAPE = (
    (0.075, 0.18, 2),
    (0.060, 0.61, 0),
    (0.045, 0.57, 0),
    (0.045, 0.12, 2),
    (0.045, 0.12, 2),
    (0.040, 0.05, 2),
)


def _geom(body: mujoco.MjsBody, name: str, kind: str, size, **kw) -> mujoco.MjsGeom:
    gtype = {
        "capsule": mujoco.mjtGeom.mjGEOM_CAPSULE,
        "cylinder": mujoco.mjtGeom.mjGEOM_CYLINDER,
    }[kind]
    g = body.add_geom(name=name, type=gtype, size=list(size), **kw)
    g.contype = ARM_CONTYPE
    g.conaffinity = ARM_CONAFFINITY
    g.density = 0.0  # masses are explicit (published), geoms carry none
    return g


def add_ur10e(
    spec: mujoco.MjSpec,
    base_pos: tuple[float, float, float],
    base_yaw: float = 0.0,
    gains: ServoGains | None = None,
) -> mujoco.MjsBody:
    """Add the UR10e to ``spec`` with its base frame at ``base_pos`` (world, m) turned by
    ``base_yaw`` about world z; return the wrist-3 body, whose site ``flange`` is the tool flange.

    Adds joints ``JOINT_NAMES``, one position servo per joint (actuators ``<joint>_servo``,
    torque-limited to UR's figures, gravity compensation routed through the actuators as on the
    real controller), and site ``flange``. Every arm body has gravity compensation.
    """
    if spec.compiler.degree:
        raise ValueError("add_ur10e: the spec must use radians (spec.compiler.degree = False)")
    gains = gains or ServoGains()
    base = spec.worldbody.add_body(
        name="ur_base",
        pos=list(base_pos),
        quat=[math.cos(base_yaw / 2), 0, 0, math.sin(base_yaw / 2)],
    )
    _geom(
        base, "ur_base_geom", "cylinder", (0.075, 0.045), pos=[0, 0, 0.045], rgba=list(JOINT_RGBA)
    )
    parent = base
    parent_pos = np.zeros(3)
    parent_quat = [1.0, 0.0, 0.0, 0.0]
    for i in range(6):
        body = parent.add_body(name=LINK_NAMES[i], pos=parent_pos.tolist(), quat=parent_quat)
        fixed_pos, fixed_rot = _dh_fixed(i)
        com = fixed_pos + fixed_rot @ np.array(LINK_COM[i])
        body.mass = LINK_MASS[i]
        body.ipos = com.tolist()
        radius, length, axis = _LINK_INERTIA_SHAPE[i]
        body.inertia = _cylinder_inertia(LINK_MASS[i], radius, length, axis)
        body.explicitinertial = True
        body.gravcomp = 1.0
        lo, hi = JOINT_RANGE[i]
        body.add_joint(
            name=JOINT_NAMES[i],
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0.0, 0.0, 1.0],
            range=[lo, hi],
            limited=mujoco.mjtLimited.mjLIMITED_TRUE,
            armature=gains.armature[i],
            damping=gains.damping[i],
            actgravcomp=True,
        )
        _add_link_geoms(body, i)
        act = spec.add_actuator(
            name=f"{JOINT_NAMES[i]}_servo",
            target=JOINT_NAMES[i],
            trntype=mujoco.mjtTrn.mjTRN_JOINT,
        )
        # Position servo: force = kp·(ctrl − q) − kv·q̇. The controller feeds velocity forward
        # through ctrl (ctrl = q_ref + kv/kp·q̇_ref), so it tracks moving references without lag.
        act.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        act.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        act.gainprm = [gains.kp[i]] + [0.0] * 9
        act.biasprm = [0.0, -gains.kp[i], -gains.kv[i]] + [0.0] * 7
        act.forcelimited = mujoco.mjtLimited.mjLIMITED_TRUE
        act.forcerange = [-MAX_JOINT_TORQUE[i], MAX_JOINT_TORQUE[i]]
        act.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
        parent = body
        parent_pos = fixed_pos
        parent_quat = _rx_quat(DH_ALPHA[i])
    # The flange is DH frame 6, at the end of the wrist-3 link.
    parent.add_site(name="flange", pos=parent_pos.tolist(), quat=parent_quat, size=[0.005, 0, 0])
    return parent


def _add_link_geoms(body: mujoco.MjsBody, i: int) -> None:
    """Capsules and cylinders roughly the size of the UR10e's links and joint housings."""
    arm = {"rgba": list(ARM_RGBA)}
    hous = {"rgba": list(JOINT_RGBA)}
    if i == 0:  # shoulder: vertical column, then the housing of joint 2 (axis along -y here)
        _geom(body, "shoulder_col", "cylinder", (0.075, 0.06), pos=[0, 0, 0.12], **hous)
        _geom(
            body,
            "shoulder_hous",
            "cylinder",
            (0.075, 0.09),
            pos=[0, -0.04, DH_D[0]],
            quat=_rx_quat(math.pi / 2),
            **hous,
        )
    elif i == 1:  # upper arm: tube along -x at the shoulder offset
        _geom(
            body,
            "upper_arm_tube",
            "capsule",
            (0.06, 0.0),
            fromto=[-0.08, 0, 0.176, DH_A[1] + 0.08, 0, 0.176],
            **arm,
        )
        _geom(body, "elbow_hous", "cylinder", (0.065, 0.075), pos=[DH_A[1], 0, 0.11], **hous)
    elif i == 2:  # forearm: tube along -x at the elbow offset, wrist-1 housing at its end
        _geom(
            body,
            "forearm_tube",
            "capsule",
            (0.048, 0.0),
            fromto=[-0.06, 0, 0.045, DH_A[2] + 0.06, 0, 0.045],
            **arm,
        )
        _geom(body, "wrist1_hous", "cylinder", (0.048, 0.07), pos=[DH_A[2], 0, 0.12], **hous)
    elif i == 3:  # wrist 1: housing of joint 5 (axis along -y here)
        _geom(
            body,
            "wrist2_hous",
            "cylinder",
            (0.046, 0.06),
            pos=[0, -0.01, DH_D[3]],
            quat=_rx_quat(math.pi / 2),
            **hous,
        )
    elif i == 4:  # wrist 2: housing of joint 6 (axis along +y here)
        _geom(
            body,
            "wrist3_hous",
            "cylinder",
            (0.046, 0.055),
            pos=[0, 0.01, DH_D[4]],
            quat=_rx_quat(-math.pi / 2),
            **hous,
        )
    else:  # wrist 3: the flange disc
        _geom(body, "flange_disc", "cylinder", (0.045, 0.02), pos=[0, 0, DH_D[5] - 0.02], **arm)


def dh_forward(q: np.ndarray) -> np.ndarray:
    """Flange pose (4x4, base frame) from UR's DH parameters: the reference the MJCF is
    checked against in the tests."""
    t = np.eye(4)
    for i in range(6):
        ct, st = math.cos(q[i]), math.sin(q[i])
        ca, sa = math.cos(DH_ALPHA[i]), math.sin(DH_ALPHA[i])
        step = np.array(
            [
                [ct, -st * ca, st * sa, DH_A[i] * ct],
                [st, ct * ca, -ct * sa, DH_A[i] * st],
                [0.0, sa, ca, DH_D[i]],
                [0.0, 0.0, 0.0, 1.0],
            ]
        )
        t = t @ step
    return t
