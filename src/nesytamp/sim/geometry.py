"""The builders that turn the screw and socket geometry (``nesytamp.cad``) into MuJoCo geoms.

Frames as in ``nesytamp.cad``; the site ``socket_tip`` sits at the centre of the socket's mouth.
The socket is built from convex boxes only (six walls, six chamfer faces, six rim segments, a top
plate) so that MuJoCo's box-box collider gives multi-point contacts on every flat.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from nesytamp.cad import ScrewSpec, SocketSpec

# --- contact parameters of the steel parts (heads, socket) -----------------------------------
# A stiff, well-damped contact: the torque that breaks a screw loose (several N·m on a lever of
# a few mm) means kilonewton normal forces on the flats, which the default solref (0.02 s) lets
# sink by millimetres. 0.002 s is the stiffest time constant stable at a 1 ms timestep.
STEEL_SOLREF = (0.002, 1.0)
STEEL_SOLIMP = (0.95, 0.99, 0.0005, 0.5, 2.0)
# Lubricated steel on steel: low enough for the head to slide down a 30° chamfer.
STEEL_FRICTION = (0.25, 0.005, 0.0001)
SOCKET_RGBA = (0.62, 0.63, 0.66, 1.0)


def _yaw_quat(angle: float) -> list[float]:
    return [math.cos(angle / 2.0), 0.0, 0.0, math.sin(angle / 2.0)]


def _steel(geom: mujoco.MjsGeom) -> None:
    geom.solref = list(STEEL_SOLREF)
    geom.solimp = list(STEEL_SOLIMP)
    geom.friction = list(STEEL_FRICTION)


def add_socket(body: mujoco.MjsBody, socket: SocketSpec, rgba=SOCKET_RGBA) -> None:
    """Add the socket's collision geoms and the site ``socket_tip`` to ``body``.

    The socket hangs below the body origin: top plate at z ∈ [-(bore_depth+plate), -bore_depth]
    measured from the mouth, mouth at z = -socket.length, opening pointing -z. Geoms are named
    ``socket_wall{i}``, ``socket_chamfer{i}``, ``socket_rim{i}`` (i = 0..5, flat normal at i·60°),
    ``socket_plate`` and ``socket_shank``. Geom masses are set small (steel, ~30 g in total) so
    the tool's inertia is dominated by what the caller adds.
    """
    mouth = -socket.length
    a = socket.bore_apothem
    t = socket.wall_thickness
    w = socket.chamfer_width
    hc = socket.chamfer_height
    depth = socket.bore_depth
    density = 7800.0
    for i in range(6):
        phi = i * math.pi / 3.0
        c, s = math.cos(phi), math.sin(phi)
        # Straight wall: inner face at apothem a, from the chamfer top to the plate. Its length
        # reaches the outer corners, so neighbouring walls meet without gaps (the overhang lies
        # outside the bore, inside the neighbour's wall).
        half_len = (a + t) / math.sqrt(3.0)
        zc = mouth + 0.5 * (hc + depth)
        g = body.add_geom(
            name=f"socket_wall{i}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[0.5 * t, half_len, 0.5 * (depth - hc)],
            pos=[(a + 0.5 * t) * c, (a + 0.5 * t) * s, zc],
            quat=_yaw_quat(phi),
            rgba=list(rgba),
            density=density,
        )
        _steel(g)
        # Rim below the chamfer: the flat annulus the socket lands on when it misses the head.
        rim_t = t - w
        g = body.add_geom(
            name=f"socket_rim{i}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[0.5 * rim_t, half_len, 0.5 * hc],
            pos=[(a + w + 0.5 * rim_t) * c, (a + w + 0.5 * rim_t) * s, mouth + 0.5 * hc],
            quat=_yaw_quat(phi),
            rgba=list(rgba),
            density=density,
        )
        _steel(g)
        # Chamfer: a box whose inner face runs from (r=a+w, z=mouth) to (r=a, z=mouth+hc); its
        # material lies outwards-up of that face, so it never intrudes into the opening.
        face_len = math.hypot(w, hc)
        ct = min(t - w, 0.8 * t)  # thickness behind the face, buried in wall and rim
        tilt = socket.chamfer_angle  # the face leans outwards by this angle from vertical
        # Face midpoint, then move half the thickness along the outward face normal (cos, sin).
        r_mid = a + 0.5 * w
        z_mid = mouth + 0.5 * hc
        n_r, n_z = math.cos(tilt), math.sin(tilt)
        r_c = r_mid + 0.5 * ct * n_r
        z_c = z_mid + 0.5 * ct * n_z
        # Orientation: yaw by phi, then tilt about the box's local y (tangent) axis by -tilt so
        # its local x (thickness) axis points along (n_r, n_z).
        qy = [math.cos(-tilt / 2.0), 0.0, math.sin(-tilt / 2.0), 0.0]
        q = np.zeros(4)
        mujoco.mju_mulQuat(q, np.array(_yaw_quat(phi)), np.array(qy))
        g = body.add_geom(
            name=f"socket_chamfer{i}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[0.5 * ct, (a + w + ct) / math.sqrt(3.0), 0.5 * face_len],
            pos=[r_c * c, r_c * s, z_c],
            quat=q.tolist(),
            rgba=list(rgba),
            density=density,
        )
        _steel(g)
    plate_r = socket.outer_radius
    g = body.add_geom(
        name="socket_plate",
        type=mujoco.mjtGeom.mjGEOM_CYLINDER,
        size=[plate_r, 0.5 * socket.plate_thickness],
        pos=[0.0, 0.0, mouth + depth + 0.5 * socket.plate_thickness],
        rgba=list(rgba),
        density=density,
    )
    _steel(g)
    shank_len = socket.length - depth - socket.plate_thickness
    if shank_len > 1e-6:
        g = body.add_geom(
            name="socket_shank",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[0.75 * plate_r, 0.5 * shank_len],
            pos=[0.0, 0.0, -0.5 * shank_len],
            rgba=list(rgba),
            density=density,
        )
        _steel(g)
    body.add_site(
        name="socket_tip",
        pos=[0.0, 0.0, mouth],
        size=[0.001, 0.001, 0.001],
        rgba=[1.0, 0.2, 0.2, 0.0],
    )


def add_hex_head(
    body: mujoco.MjsBody,
    screw: ScrewSpec,
    name: str,
    rgba=(0.78, 0.79, 0.82, 1.0),
    material: str | None = None,
) -> None:
    """Add a hex head below ``body``'s origin (head top at z = 0, bottom at -head_height).

    The hexagonal prism is the union of three boxes, each spanning one pair of opposite flats
    (across_flats wide, one side length s/√3 long) and turned by 0°, 60°, 120°; their corners are
    exactly the hexagon's vertices. Geoms are named ``{name}0``, ``{name}1``, ``{name}2``; the mass
    is ``screw.mass_kg`` shared between them. ``material`` (a material name in the spec), if
    given, replaces ``rgba``.
    """
    s = screw.across_flats
    k = screw.head_height
    for i in range(3):
        g = body.add_geom(
            name=f"{name}{i}",
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[0.5 * s, 0.5 * s / math.sqrt(3.0), 0.5 * k],
            pos=[0.0, 0.0, -0.5 * k],
            quat=_yaw_quat(i * math.pi / 3.0),
            mass=screw.mass_kg / 3.0,
        )
        # A geom's own rgba would override its material's colour: set one or the other.
        if material is not None:
            g.material = material
        else:
            g.rgba = list(rgba)
        _steel(g)
