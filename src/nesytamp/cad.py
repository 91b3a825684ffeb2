"""What the robot knows of its screws and socket from CAD: the geometry both the twin and the
parts meant for a real cell need (the twin builds its geoms from it, the geometric rules and
the grading read the socket's capture tolerance from it). No MuJoCo here.

Frames and units: metres, radians. A screw's origin is the centre of the top face of its hex
head; the head extends below it (-z). A socket's origin is the top of the socket; the socket
extends below it and its opening (the mouth) points -z. Hex angle 0 means a pair of flats has
its normal along the body's +x axis, for heads and sockets alike, so a socket at yaw ψ fits a
head at angle θ when ψ ≡ θ (mod 60°).

How the socket captures a head (all figures follow from the dimensions, see ``SocketSpec``):

- the straight bore is a hexagon of ``inner_across_flats = across_flats + 2·clearance``; a head
  fits into it only when its centre is within ``fit_tolerance`` of the socket axis and its angle
  within ``angular_window`` of the socket's (modulo 60°);
- below the bore, a chamfer (lead-in) widens the mouth by ``chamfer_width`` on each flat, at
  ``chamfer_angle`` from the axis. A head whose centre is within ``capture_tolerance`` of the axis
  touches the chamfer, not the flat rim, and is pushed towards the axis as the socket descends.
  The push only centres the socket if the tool is laterally compliant (a floating socket or
  an impedance-controlled arm); a rigid tool captures only within ``fit_tolerance``;
- the mouth is wider than the head's corner circle, so a head at a wrong angle enters the chamfer
  and stops on it; turning the socket while pressing lightly then lets it drop into the bore.
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class ScrewSpec:
    """A hex-head screw as the twin models it.

    across_flats / head_height: the hex head (ISO 4017: M6 s=10, k=4; M8 s=13, k=5.3 mm).
    pitch: axial travel per turn (m). thread_length: engaged thread length; the screw is free
    once it has backed out this far. shank_diameter: nominal thread diameter (visual only).
    breakaway_torque_nm: torque needed to start turning a seated (tightened) screw.
    running_torque_nm: friction torque while the thread turns after breakaway.
    mass_kg: the screw's mass (steel, head + shank).
    """

    size: str
    across_flats: float
    head_height: float
    pitch: float
    thread_length: float
    breakaway_torque_nm: float
    running_torque_nm: float
    shank_diameter: float
    mass_kg: float

    def __post_init__(self) -> None:
        for name in ("across_flats", "head_height", "pitch", "thread_length", "shank_diameter"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(
                    f"ScrewSpec {self.size}: {name} must be a positive length, got {v}"
                )
        if self.shank_diameter >= self.across_flats:
            raise ValueError(f"ScrewSpec {self.size}: shank must be narrower than the head")
        if not (0.0 < self.running_torque_nm <= self.breakaway_torque_nm):
            raise ValueError(
                f"ScrewSpec {self.size}: need 0 < running torque ({self.running_torque_nm}) <= "
                f"breakaway torque ({self.breakaway_torque_nm})"
            )
        if not (math.isfinite(self.mass_kg) and self.mass_kg > 0.0):
            raise ValueError(f"ScrewSpec {self.size}: mass must be positive, got {self.mass_kg}")

    @property
    def corner_radius(self) -> float:
        """Radius of the head's corner circle (circumradius of the hexagon), m."""
        return self.across_flats / math.sqrt(3.0)

    @property
    def turns_to_release(self) -> float:
        """Turns needed to back the screw out of its whole thread length."""
        return self.thread_length / self.pitch

    @property
    def lift_per_rad(self) -> float:
        """Axial travel per radian of rotation (m/rad): pitch / 2π."""
        return self.pitch / (2.0 * math.pi)


# Breakaway torques: battery-pack cover screws are tightened to ~6 N·m (M6) and ~12 N·m (M8)
# (below the 8.8 steel figures of ~10 / 25 N·m, since the cover is aluminium); breakaway is
# taken as ~75 % of that, running torque as the prevailing thread friction (~0.1x).
M6 = ScrewSpec(
    size="M6",
    across_flats=0.010,
    head_height=0.004,
    pitch=0.001,
    thread_length=0.006,
    breakaway_torque_nm=4.5,
    running_torque_nm=0.4,
    shank_diameter=0.006,
    mass_kg=0.006,
)
M8 = ScrewSpec(
    size="M8",
    across_flats=0.013,
    head_height=0.0053,
    pitch=0.00125,
    thread_length=0.008,
    breakaway_torque_nm=9.0,
    running_torque_nm=0.8,
    shank_diameter=0.008,
    mass_kg=0.013,
)
SCREWS: dict[str, ScrewSpec] = {"M6": M6, "M8": M8}


@dataclass(frozen=True)
class SocketSpec:
    """A hex socket sized for one screw (use ``socket_for``).

    clearance: radial play per flat between head and bore (m).
    chamfer_width / chamfer_angle: the lead-in at the mouth, radial width per flat (m) and angle
    of its faces from the socket axis (rad).
    bore_depth: depth of the opening from the mouth to the top plate (m); deeper than the head
    plus the chamfer so a fully inserted head sits entirely in the straight bore.
    wall_thickness: radial wall thickness of the bore (m). plate_thickness: the closed top.
    length: mouth to body origin (m): where the site ``socket_tip`` sits (at z = -length).
    engage_depth: how far the head's top must be inside the mouth (m) for the flats to transmit
    torque: the chamfer height plus half the head height.
    """

    screw: ScrewSpec
    clearance: float
    chamfer_width: float
    chamfer_angle: float
    bore_depth: float
    wall_thickness: float
    plate_thickness: float
    length: float

    def __post_init__(self) -> None:
        if not (0.0 < self.clearance < 0.1 * self.screw.across_flats):
            raise ValueError(f"socket clearance {self.clearance} m is not a plausible fit")
        if not (0.0 < self.chamfer_width < self.wall_thickness):
            raise ValueError("socket chamfer must be narrower than the wall")
        if not (0.0 < self.chamfer_angle < math.pi / 2):
            raise ValueError("socket chamfer angle must lie in (0, 90°) from the axis")
        if self.bore_depth < self.screw.head_height + self.chamfer_height:
            raise ValueError("socket bore must hold the whole head above the chamfer")
        if self.length < self.bore_depth + self.plate_thickness:
            raise ValueError("socket length must cover the bore and the top plate")
        # The mouth must clear the head's corners at any angle, so a misaligned head can enter
        # the chamfer and be turned into place rather than sit on the rim.
        if self.mouth_apothem <= self.screw.corner_radius:
            raise ValueError("socket mouth too narrow to admit the head at an arbitrary angle")

    @property
    def inner_across_flats(self) -> float:
        """Across-flats size of the straight bore (m)."""
        return self.screw.across_flats + 2.0 * self.clearance

    @property
    def bore_apothem(self) -> float:
        """Distance from the axis to a flat of the straight bore (m)."""
        return 0.5 * self.inner_across_flats

    @property
    def mouth_apothem(self) -> float:
        """Distance from the axis to a flat at the mouth, the chamfer's widest point (m)."""
        return self.bore_apothem + self.chamfer_width

    @property
    def outer_apothem(self) -> float:
        """Distance from the axis to the outside of the socket wall (m)."""
        return self.bore_apothem + self.wall_thickness

    @property
    def outer_radius(self) -> float:
        """Radius of the socket's outer corner circle (m): its footprint."""
        return self.outer_apothem * 2.0 / math.sqrt(3.0)

    @property
    def chamfer_height(self) -> float:
        """Axial height of the lead-in (m)."""
        return self.chamfer_width / math.tan(self.chamfer_angle)

    @property
    def fit_tolerance(self) -> float:
        """Largest lateral offset (m) at which the head slides straight into the bore, in the
        worst direction (along a flat normal): the radial clearance."""
        return self.clearance

    @property
    def capture_tolerance(self) -> float:
        """Largest lateral offset (m), worst direction, at which the head meets the chamfer
        rather than the flat rim, so a compliant tool is guided onto it: clearance + chamfer."""
        return self.clearance + self.chamfer_width

    @property
    def angular_window(self) -> float:
        """Half-width (rad) of the hex-angle window within which a centred head enters the bore.

        A corner of the head lies at ``corner_radius`` and 30° from a flat normal; turned by δ
        it reaches ``corner_radius·cos(30° − δ)`` along that normal, which must stay within the
        bore apothem: δ ≤ 30° − acos(bore_apothem / corner_radius).
        """
        return math.pi / 6.0 - math.acos(self.bore_apothem / self.screw.corner_radius)

    @property
    def engage_depth(self) -> float:
        """Insertion (head top above the mouth, m) from which the flats transmit torque."""
        return self.chamfer_height + 0.5 * self.screw.head_height


def socket_for(screw: ScrewSpec) -> SocketSpec:
    """The socket the twin's tool uses for ``screw``.

    Clearance 0.15 mm per flat (a new 10 mm socket measures ~10.2-10.3 mm across flats); a
    lead-in at 30° from the axis, 0.85 mm wide for M6 (capture tolerance 1.0 mm) and 1.0 mm for
    M8 (1.15 mm); walls 1.6 mm (M6) and 2.0 mm (M8) as on 1/4" and 3/8" drive sockets; 30 / 36 mm
    long.
    """
    chamfer_angle = math.radians(30.0)
    clearance = 0.00015
    # The lead-in must also clear the head's corners (0.15 mm margin), so a misaligned head
    # enters it: that sets the width for M8 (1.0 mm); M6 keeps 0.85 mm.
    corner_gap = screw.corner_radius - 0.5 * screw.across_flats - clearance
    chamfer_width = max(0.00085, corner_gap + 0.00015)
    chamfer_height = chamfer_width / math.tan(chamfer_angle)
    bore_depth = screw.head_height + chamfer_height + 0.0005
    wall = 0.0016 if screw.across_flats <= 0.011 else 0.0020
    length = 0.030 if screw.across_flats <= 0.011 else 0.036
    return SocketSpec(
        screw=screw,
        clearance=clearance,
        chamfer_width=chamfer_width,
        chamfer_angle=chamfer_angle,
        bore_depth=bore_depth,
        wall_thickness=wall,
        plate_thickness=0.002,
        length=length,
    )


def wrap_hex_angle(angle: float) -> float:
    """Map an angle to the hex-symmetric representative in [-30°, 30°) (radians)."""
    sector = math.pi / 3.0
    return (angle + 0.5 * sector) % sector - 0.5 * sector
