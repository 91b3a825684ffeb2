"""Where the geometric neural predicates hold, as a function of where the socket tip is.

One definition, used alike by the data generation that labels pretraining data, by the grading
that scores the loop, and by the geometric rules that relabel samples (which add their own
uncertainty around these boundaries). Positions are of the socket tip relative to the screw:
``offset_m`` its lateral distance from the screw axis, ``height_m`` its height above the top of
the head (metres).

- ``above_screw``: hovering over the head at approach height, not in contact: offset within
  ``ABOVE_RADIUS_M`` (inside the head's outline) and height within ``ABOVE_MIN_M`` ..
  ``ABOVE_MAX_M``;
- ``target_aim``: lowering would engage: offset within the socket's capture tolerance
  (``nesytamp.cad.SocketSpec.capture_tolerance``: 1.0 mm for M6);
- the vision pose model is trained and judged on frames from approach height, the tip
  ``APPROACH_MIN_M`` .. ``APPROACH_MAX_M`` above the head top, where Mate_vision looks from:
  closer, the head leaves the view; farther, a pixel spans too much.
"""

from __future__ import annotations

APPROACH_MIN_M = 0.010
APPROACH_MAX_M = 0.050
ABOVE_RADIUS_M = 0.005
ABOVE_MIN_M = 0.008
ABOVE_MAX_M = 0.060


def above_screw(offset_m: float, height_m: float) -> bool:
    """Whether a tip ``offset_m`` off the axis and ``height_m`` above the head is above it."""
    return offset_m <= ABOVE_RADIUS_M and ABOVE_MIN_M <= height_m <= ABOVE_MAX_M


def target_aim(offset_m: float, capture_tolerance_m: float) -> bool:
    """Whether a tip ``offset_m`` off the axis is aimed: within the capture tolerance."""
    return offset_m <= capture_tolerance_m


def at_approach_height(height_m: float) -> bool:
    """Whether a frame taken with the tip ``height_m`` above the head is one the vision pose
    model is trained and judged on."""
    return APPROACH_MIN_M <= height_m <= APPROACH_MAX_M
