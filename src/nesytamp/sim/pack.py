"""The battery pack of the twin: a housing with a cover plate and a grid of hex screws.

World frame: z up, metres; the table is the plane z = 0. The pack body ``pack`` sits on the table
with its origin at ``(centre_x, centre_y, 0)``; the cover's top face is the plane
``z = cover_top_z``. Screws are vertical, numbered row by row ("s0" is the screw with the lowest
x and lowest y, ids increase along +y first, then along +x).

Each screw ``sK`` is a body ``screw_sK`` whose origin is the centre of its head's top face, with
two joints: the hinge ``screw_sK_rot`` about +z (positive = counter-clockwise seen from above =
unscrewing) and the slide ``screw_sK_lift`` along +z (the axial travel out of the thread). Both
read 0 for a seated screw and have a lower limit of 0: a screw cannot be driven deeper into the
cover. The joint equality ``screw_sK_thread`` couples them, lift = pitch/(2π)·rot, like a right-hand
thread; ``PackMechanics`` holds a seated screw by its breakaway torque and releases the coupling
once the screw has backed out its thread length.

A seated head rests on the cover but never collides with it: ``build_pack`` excludes every
screw/pack body pair from collision (MuJoCo's parent-child filter does not act on children of a
body welded to the world), so the joints' limits alone hold a screw, and the 12 box-box
contacts per seated head (a third of the step time) are never computed. The shank is a visual
geom inside the cover. The socket collides with both heads and cover.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from nesytamp.cad import M6, ScrewSpec
from nesytamp.sim.geometry import add_hex_head

# --- joint parameters of the screw -----------------------------------------------------------
# The screw itself weighs grams; armature gives its joints the effective inertia of a screw
# spinning in a thread (and keeps the implicit integrator well conditioned at 1 ms).
ROT_ARMATURE = 1e-3  # kg·m²
# Once the thread lets go, the screw is a few grams spinning in the socket, not a screw turning
# in a thread; its armature drops so (``PackMechanics``). With the threaded screw's 1e-3 a loose
# screw carried at 2 turns/s stores enough momentum to slam its corners into the socket's flats
# each time the spindle stops: 15-22 N on the tool after every release, and once in a measured
# comparison run a single-step contact impulse of ~7 kN that tripped the protective stop
# with the screw already out. At 1e-5 the force after release stays at the 8 N press force.
RELEASED_ROT_ARMATURE = 1e-5  # kg·m²
# Dry friction (breakaway, running torque) is MuJoCo's frictionloss, a soft constraint that lets
# a held joint creep at a speed ∝ (1 - d)/d · torque / (inertia · b). With d = 0.9999, the
# armature above and a 2 ms time constant, a screw held at 90 % of breakaway creeps < 0.05°/s.
FRICTION_SOLIMP = (0.9999, 0.9999, 0.001, 0.5, 2.0)
FRICTION_SOLREF = (0.002, 1.0)
LIFT_ARMATURE = 0.02  # kg
# Stiff coupling and limits: at breakaway the socket presses on the head with tens of newtons,
# which the default solref (0.02 s) would let sink into the thread by millimetres (see below).
THREAD_SOLREF = (0.002, 1.0)
THREAD_SOLIMP = (0.9999, 0.9999, 0.001, 0.5, 2.0)
LIMIT_SOLREF = (0.002, 1.0)
# MuJoCo scales a constraint's softness by a diagonal approximation that, for a joint equality,
# ignores the polynomial coefficient and adds the hinge's and the slide's inverse inertias: for a
# thread (coefficient pitch/2π ≈ 1.6e-4 m/rad) that is ~30x too soft. An impedance close to 1
# gives back a stiff thread (< 10 µm of play under 10 N) and stiff stops.
LIMIT_SOLIMP = (0.9999, 0.9999, 0.001, 0.5, 2.0)
# Room above the thread: a released screw can be lifted this far by the socket.
FREE_TRAVEL = 0.05  # m
# The hinge has no upper stop worth hitting: a released screw may spin freely.
ROT_UPPER = 1.0e4  # rad

# --- appearance: vision models learn from these renders -------------------------------------
HOUSING_RGBA = (0.10, 0.12, 0.15, 1.0)  # anodised housing, darker than the cover
COVER_RGBA = (0.22, 0.23, 0.25, 1.0)  # dark grey powder-coated cover
SEAT_RGBA = (0.05, 0.05, 0.06, 1.0)  # countersink ring around each hole: marks empty holes too
SCREW_RGBA = (0.66, 0.67, 0.70, 1.0)  # zinc-plated steel: bright, specular, below saturation


def _positive(name: str, value: float) -> None:
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"PackLayout: {name} must be positive and finite, got {value}")


@dataclass(frozen=True)
class PackLayout:
    """Where the pack and its screws are, and what kind of screw it uses.

    The defaults place a 2 x 4 grid of M6 screws, 80 mm apart, on a 300 x 220 mm cover whose top
    is 80 mm above the table, centred 0.55 m in front of the robot base (x) on its centre line
    (y = 0): well inside the UR10e's reach with the tool pointing down, and clear of its base.
    The nominal pose of a screw is where the layout (the pack's drawing) says it is: its hex
    angle is unknown to the drawing and given as 0. Where each screw really sits, and its hex
    angle, come from ``screw_placement`` (seeded by ``pack_seed``) and from the disturbances.

    rows x cols: screws along x and along y; spacing_x / spacing_y: grid pitch (m).
    centre_x / centre_y: the pack's (and the grid's) centre on the table (m).
    cover_top_z: height of the cover's top face above the table (m).
    cover_margin: cover extent beyond the outer screw axes (m).
    cover_thickness: the cover plate (m), on top of the housing.
    screw: the screw type; pack_seed: seeds the hex angles and placement jitter of this pack.
    placement_jitter: standard deviation (m) of each screw's position about its grid point (hole
    tolerances; 0 = exactly on the grid).
    """

    rows: int = 2
    cols: int = 4
    spacing_x: float = 0.08
    spacing_y: float = 0.08
    centre_x: float = 0.55
    centre_y: float = 0.0
    cover_top_z: float = 0.08
    cover_margin: float = 0.05
    cover_thickness: float = 0.006
    screw: ScrewSpec = M6
    pack_seed: int = 0
    placement_jitter: float = 0.0005
    screw_ids: tuple[str, ...] = field(init=False)

    def __post_init__(self) -> None:
        if self.rows < 1 or self.cols < 1 or self.rows * self.cols < 8:
            raise ValueError(f"PackLayout: need a grid of >= 8 screws, got {self.rows}x{self.cols}")
        for name in ("spacing_x", "spacing_y", "cover_top_z", "cover_margin", "cover_thickness"):
            _positive(name, getattr(self, name))
        for name in ("centre_x", "centre_y"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"PackLayout: {name} must be finite")
        if self.cover_thickness >= self.cover_top_z:
            raise ValueError("PackLayout: the cover must be thinner than the pack is high")
        if not (math.isfinite(self.placement_jitter) and self.placement_jitter >= 0.0):
            raise ValueError(
                f"PackLayout: placement_jitter must be >= 0, got {self.placement_jitter}"
            )
        clear = self.screw.across_flats * 2.5
        if min(self.spacing_x, self.spacing_y) < clear:
            raise ValueError(
                f"PackLayout: spacing below {clear:.3f} m leaves no room for the socket"
            )
        if self.cover_margin < self.screw.across_flats:
            raise ValueError("PackLayout: cover_margin must exceed the head size")
        if self.placement_jitter > 0.1 * min(self.spacing_x, self.spacing_y):
            raise ValueError("PackLayout: placement_jitter is out of proportion to the spacing")
        ids = tuple(f"s{k}" for k in range(self.rows * self.cols))
        object.__setattr__(self, "screw_ids", ids)

    @property
    def cover_size(self) -> tuple[float, float]:
        """Cover extent along x and y (m)."""
        return (
            (self.rows - 1) * self.spacing_x + 2.0 * self.cover_margin,
            (self.cols - 1) * self.spacing_y + 2.0 * self.cover_margin,
        )

    def grid_index(self, screw_id: str) -> tuple[int, int]:
        """(row, col) of a screw id; raises KeyError naming the valid ids."""
        if screw_id not in self.screw_ids:
            raise KeyError(f"unknown screw {screw_id!r}; this pack has {list(self.screw_ids)}")
        k = int(screw_id[1:])
        return divmod(k, self.cols)

    def grid_offset(self, screw_id: str) -> tuple[float, float]:
        """Grid point of a screw relative to the pack centre (m), in the pack frame."""
        r, c = self.grid_index(screw_id)
        return (
            (r - 0.5 * (self.rows - 1)) * self.spacing_x,
            (c - 0.5 * (self.cols - 1)) * self.spacing_y,
        )

    def nominal_pose(self, screw_id: str) -> tuple[float, float, float, float]:
        """[x, y, z, θ] in the world frame from the drawing: head top centre of a seated screw
        on its grid point, θ = 0 (the drawing does not know hex angles)."""
        ox, oy = self.grid_offset(screw_id)
        return (
            self.centre_x + ox,
            self.centre_y + oy,
            self.cover_top_z + self.screw.head_height,
            0.0,
        )


@dataclass(frozen=True)
class ScrewPlacement:
    """How one screw of a built pack really sits, relative to its grid point, in the pack frame:
    position error (m) and hex angle (rad, in [-30°, 30°))."""

    dx: float
    dy: float
    hex_angle: float


def screw_placement(layout: PackLayout) -> dict[str, ScrewPlacement]:
    """The per-pack placement of every screw, drawn from ``layout.pack_seed``.

    Hex angles are uniform (tightening stops a head at any angle); positions scatter about the
    grid with ``placement_jitter``. This is ground truth about the physical pack: the task loop
    must not use it (it gets nominal poses from the layout), only the builder and tests do.
    """
    rng = np.random.default_rng(np.random.SeedSequence([layout.pack_seed, 0x5C3E]))
    out: dict[str, ScrewPlacement] = {}
    for sid in layout.screw_ids:
        dx, dy = rng.normal(0.0, 1.0, size=2) * layout.placement_jitter
        angle = rng.uniform(-math.pi / 6.0, math.pi / 6.0)
        out[sid] = ScrewPlacement(float(dx), float(dy), float(angle))
    return out


def _yaw_quat(angle: float) -> list[float]:
    return [math.cos(angle / 2.0), 0.0, 0.0, math.sin(angle / 2.0)]


def build_pack(spec: mujoco.MjSpec, layout: PackLayout) -> None:
    """Add the pack to ``spec``: body ``pack`` (fixed to the world, origin on the table under the
    cover centre), geoms ``pack_housing`` and ``pack_cover`` (collision boxes), and per screw id
    ``sK`` a body ``screw_sK`` with joints ``screw_sK_rot`` / ``screw_sK_lift``, head geoms
    ``screw_sK_head0..2``, the visual shank ``screw_sK_shank``, a site ``screw_sK_axis`` at the
    head top centre, and the thread equality ``screw_sK_thread``.

    Also adds the materials ``pack_screw_steel`` and ``pack_cover_coat``. Names already present
    in ``spec`` raise ``ValueError`` (a second pack needs another spec).
    """
    if any(b.name == "pack" for b in spec.bodies):
        raise ValueError("build_pack: the spec already has a body named 'pack'")
    screw = layout.screw
    placement = screw_placement(layout)
    steel = spec.add_material(name="pack_screw_steel", rgba=list(SCREW_RGBA))
    steel.specular, steel.shininess, steel.metallic, steel.roughness = 0.8, 0.7, 1.0, 0.3
    coat = spec.add_material(name="pack_cover_coat", rgba=list(COVER_RGBA))
    coat.specular, coat.shininess, coat.metallic, coat.roughness = 0.15, 0.2, 0.0, 0.8
    pack = spec.worldbody.add_body(name="pack", pos=[layout.centre_x, layout.centre_y, 0.0])
    sx, sy = layout.cover_size
    top = layout.cover_top_z
    ct = layout.cover_thickness
    housing_h = top - ct
    pack.add_geom(
        name="pack_housing",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.5 * sx + 0.004, 0.5 * sy + 0.004, 0.5 * housing_h],
        pos=[0.0, 0.0, 0.5 * housing_h],
        rgba=list(HOUSING_RGBA),
    )
    cover = pack.add_geom(
        name="pack_cover",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.5 * sx, 0.5 * sy, 0.5 * ct],
        pos=[0.0, 0.0, top - 0.5 * ct],
        material="pack_cover_coat",
    )
    cover.solref = list(LIMIT_SOLREF)
    lift_per_rad = screw.lift_per_rad
    # Hinge ranges are read in the spec's angle unit (MjSpec defaults to degrees).
    rot_upper = math.degrees(ROT_UPPER) if spec.compiler.degree else ROT_UPPER
    for sid in layout.screw_ids:
        gx, gy = layout.grid_offset(sid)
        place = placement[sid]
        px, py = gx + place.dx, gy + place.dy
        # A dark countersink ring on the cover around the hole (visual only, flush with the
        # cover): it frames the bright head for vision and still marks the hole once empty.
        pack.add_geom(
            name=f"pack_seat_{sid}",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[0.75 * screw.across_flats, 0.00025],
            pos=[px, py, top - 0.00024],
            rgba=list(SEAT_RGBA),
            contype=0,
            conaffinity=0,
        )
        body = pack.add_body(
            name=f"screw_{sid}",
            pos=[px, py, top + screw.head_height],
            quat=_yaw_quat(place.hex_angle),
        )
        body.add_joint(
            name=f"screw_{sid}_rot",
            type=mujoco.mjtJoint.mjJNT_HINGE,
            axis=[0.0, 0.0, 1.0],
            range=[0.0, rot_upper],
            limited=mujoco.mjtLimited.mjLIMITED_TRUE,
            armature=ROT_ARMATURE,
            frictionloss=screw.breakaway_torque_nm,
            solref_limit=list(LIMIT_SOLREF),
            solimp_limit=list(LIMIT_SOLIMP),
            solref_friction=list(FRICTION_SOLREF),
            solimp_friction=list(FRICTION_SOLIMP),
        )
        body.add_joint(
            name=f"screw_{sid}_lift",
            type=mujoco.mjtJoint.mjJNT_SLIDE,
            axis=[0.0, 0.0, 1.0],
            range=[0.0, screw.thread_length + FREE_TRAVEL],
            limited=mujoco.mjtLimited.mjLIMITED_TRUE,
            armature=LIFT_ARMATURE,
            solref_limit=list(LIMIT_SOLREF),
            solimp_limit=list(LIMIT_SOLIMP),
        )
        add_hex_head(body, screw, f"screw_{sid}_head", material="pack_screw_steel")
        shank_len = screw.thread_length + 0.004
        body.add_geom(
            name=f"screw_{sid}_shank",
            type=mujoco.mjtGeom.mjGEOM_CYLINDER,
            size=[0.5 * screw.shank_diameter, 0.5 * shank_len],
            pos=[0.0, 0.0, -screw.head_height - 0.5 * shank_len],
            material="pack_screw_steel",
            contype=0,
            conaffinity=0,
            mass=0.0,
        )
        body.add_site(
            name=f"screw_{sid}_axis",
            pos=[0.0, 0.0, 0.0],
            size=[0.0005, 0.0005, 0.0005],
            rgba=[0.0, 1.0, 0.0, 0.0],
        )
        spec.add_exclude(bodyname1="pack", bodyname2=f"screw_{sid}")
        eq = spec.add_equality(
            name=f"screw_{sid}_thread",
            type=mujoco.mjtEq.mjEQ_JOINT,
            name1=f"screw_{sid}_lift",
            name2=f"screw_{sid}_rot",
            objtype=mujoco.mjtObj.mjOBJ_JOINT,
        )
        # polycoef: lift - lift0 = c0 + c1 (rot - rot0) + ...; a right-hand thread rises by
        # one pitch per counter-clockwise turn.
        data = np.zeros(len(eq.data))
        data[1] = lift_per_rad
        eq.data = data
        eq.solref = list(THREAD_SOLREF)
        eq.solimp = list(THREAD_SOLIMP)
