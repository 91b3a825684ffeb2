"""Ground truth of the twin: where the screws really are and how the socket sits on them.

For pretraining labels, evaluation and tests only. The framework's task loop and backward
learning flow never get a ``PackOracle`` (the backend does not hold one); they must work from
what the robot senses.

Conventions: world frame, metres, radians. A screw pose is [x, y, z, θ] of the centre of the
head's top face; θ is the head's hex angle about +z (flat normal from the world +x axis)
reduced to its hex-symmetric representative in [-30°, 30°). Everything is read from the live
simulation state (``data.xpos``, ``data.site_xpos`` ...), so it stays true under tool wear,
camera displacement or a pack that sits off its drawing.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

from nesytamp.cad import socket_for, wrap_hex_angle
from nesytamp.domain.predicates import ScrewRelation
from nesytamp.sim.mechanics import RELEASE_TOLERANCE
from nesytamp.sim.pack import PackLayout

# Engagement slack beyond the rigid-geometry limits, for contact penetration under load.
LATERAL_SLACK = 1.0e-4  # m
ANGULAR_SLACK = math.radians(1.0)
# The socket axis must be this close to vertical for its flats to bear on the head's flats.
MAX_TILT = math.radians(3.0)


def _yaw(xmat: np.ndarray) -> float:
    m = np.asarray(xmat).reshape(3, 3)
    return math.atan2(m[1, 0], m[0, 0])


class PackOracle:
    """Named truth queries on one compiled model with a pack built from ``layout`` and a tool
    carrying the site ``socket_tip`` (any tool: the arm's or the test rig's)."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, layout: PackLayout) -> None:
        self.model = model
        self.data = data
        self.layout = layout
        self.socket = socket_for(layout.screw)
        try:
            self._body = {s: model.body(f"screw_{s}").id for s in layout.screw_ids}
            self._lift = {s: model.joint(f"screw_{s}_lift").qposadr[0] for s in layout.screw_ids}
            self._eq = {s: model.equality(f"screw_{s}_thread").id for s in layout.screw_ids}
            self._tip = model.site("socket_tip").id
        except KeyError as err:
            raise KeyError(f"model lacks the pack or the socket tip: {err}") from None

    def _body_id(self, screw_id: str) -> int:
        try:
            return self._body[screw_id]
        except KeyError:
            raise KeyError(
                f"unknown screw {screw_id!r}; this pack has {list(self.layout.screw_ids)}"
            ) from None

    def screw_pose(self, screw_id: str) -> tuple[float, float, float, float]:
        """True [x, y, z, θ] of the screw's head top centre in the world (θ in [-30°, 30°))."""
        b = self._body_id(screw_id)
        x, y, z = (float(v) for v in self.data.xpos[b])
        return (x, y, z, wrap_hex_angle(_yaw(self.data.xmat[b])))

    def socket_offset(self, screw_id: str) -> tuple[float, float, float]:
        """(dx, dy, dθ) of the live socket tip relative to the screw axis: world-frame lateral
        offset (m) and the socket's hex angle minus the head's, in [-30°, 30°) (rad)."""
        b = self._body_id(screw_id)
        tip = self.data.site_xpos[self._tip]
        axis = self.data.xpos[b]
        dth = wrap_hex_angle(_yaw(self.data.site_xmat[self._tip]) - _yaw(self.data.xmat[b]))
        return (float(tip[0] - axis[0]), float(tip[1] - axis[1]), dth)

    def insertion(self, screw_id: str) -> float:
        """How far the head's top is above the socket mouth (m): > 0 once the head is inside."""
        b = self._body_id(screw_id)
        return float(self.data.xpos[b][2] - self.data.site_xpos[self._tip][2])

    def socket_tilt(self) -> float:
        """Angle (rad) between the socket's axis and the vertical."""
        zz = float(self.data.site_xmat[self._tip].reshape(3, 3)[2, 2])
        return math.acos(max(-1.0, min(1.0, zz)))

    def is_engaged(self, screw_id: str) -> bool:
        """True when the head sits in the socket's straight bore deep enough for the flats to
        transmit torque: insertion >= ``engage_depth``, lateral offset within the bore's play
        (clearance / cos 30°, the worst direction), hex angle within the angular window, socket
        axis within 3° of vertical (each with a small slack for contact penetration)."""
        sock = self.socket
        dx, dy, dth = self.socket_offset(screw_id)
        lateral_play = sock.clearance / math.cos(math.pi / 6.0) + LATERAL_SLACK
        return (
            self.insertion(screw_id) >= sock.engage_depth
            and math.hypot(dx, dy) <= lateral_play
            and abs(dth) <= sock.angular_window + ANGULAR_SLACK
            and self.socket_tilt() <= MAX_TILT
        )

    def relation(self, screw_id: str) -> ScrewRelation:
        """The live socket relative to ``screw_id``, as the neural predicates' truth is judged
        from it (``nesytamp.domain.predicates``)."""
        dx, dy, _ = self.socket_offset(screw_id)
        return ScrewRelation(
            tip_offset_m=math.hypot(dx, dy),
            tip_height_m=-self.insertion(screw_id),
            capture_tolerance_m=self.socket.capture_tolerance,
            engaged=self.is_engaged(screw_id),
            removed=self.is_removed(screw_id),
        )

    def unscrew_travel(self, screw_id: str) -> float:
        """Axial distance (m) the screw has backed out of its seat (its lift joint)."""
        self._body_id(screw_id)
        return float(self.data.qpos[self._lift[screw_id]])

    def is_removed(self, screw_id: str) -> bool:
        """True once the screw has backed out its whole thread length: its lift reached the
        thread length, or the mechanics released its thread (which they do at that point, and
        which stays so while the loose screw is pressed back onto the end of its thread)."""
        self._body_id(screw_id)
        threshold = self.layout.screw.thread_length - RELEASE_TOLERANCE
        released = not bool(self.data.eq_active[self._eq[screw_id]])
        return released or self.unscrew_travel(screw_id) >= threshold
