"""Screw mechanics of the pack: breakaway, thread coupling and release, as a per-step hook.

Each screw is in one of three phases, decided from its joint state at every step (so the hook
has no hidden memory and survives ``mj_resetData`` or a restored state):

- ``SEATED`` (hinge angle below ``BREAKAWAY_ANGLE``): the hinge's dry friction (MuJoCo
  ``frictionloss``, a constraint solved with the contacts) is the breakaway torque. A socket
  pressing on the flats turns the screw only when the torque it transmits through contact
  exceeds it. Frictionloss rather than an applied counter-torque because it is static friction
  proper: it resists exactly what is applied, up to its bound, with no chatter.
- ``RUNNING`` (turned past ``BREAKAWAY_ANGLE``, lift below the thread length): the thread has
  cracked loose; the friction drops to the running torque and the equality keeps rotation and
  lift coupled by the pitch.
- ``RELEASED`` (lift reached the thread length): the thread equality is switched off
  (``data.eq_active``), the friction drops to a small bearing value, the hinge's armature to
  that of a loose screw (``RELEASED_ROT_ARMATURE``), and the lift's lower limit
  moves up to the thread length: the loose screw rests on the end of its thread (or rides in the
  socket) and no longer follows the thread.

A screw cannot be driven into the cover in any phase: both joints have a lower limit of 0, and
the cover does not collide with its own screws.

Cost: the hook runs after every physics step, so it first asks one question of all screws at
once: does every screw's (rot, lift) still lie in the box of joint values that its phase
classifies as that same phase, and is every thread equality switched as that phase wants? The
boxes are exactly the classification's inequalities (see ``_box``), so when the answer is yes the
per-screw update would change nothing, and it is skipped; otherwise the per-screw update runs as
before. The answer is one compiled call on views of ``qpos`` and ``eq_active``
(``sim.kernels.screws_unchanged``, well under a microsecond), against ~20 µs for the
per-screw loop.
"""

from __future__ import annotations

import enum
import math

import mujoco
import numpy as np

from nesytamp.sim.kernels import screws_unchanged
from nesytamp.sim.pack import FREE_TRAVEL, RELEASED_ROT_ARMATURE, ROT_ARMATURE, PackLayout

# Turning a seated screw this far means the torque exceeded breakaway: the joint's soft friction
# constraint lets a held screw creep by far less than this (see the breakaway test).
BREAKAWAY_ANGLE = math.radians(2.0)
# A screw counts as backed out when its lift is within this of the thread length (m).
RELEASE_TOLERANCE = 2e-5
# Friction of a free screw spinning in the socket or sitting in its hole (N·m).
LOOSE_FRICTION_NM = 0.01


class ScrewPhase(enum.StrEnum):
    SEATED = "seated"
    RUNNING = "running"
    RELEASED = "released"


class PackMechanics:
    """The pack's screw mechanics on one compiled model. Call ``after_step`` after every
    ``mj_step`` (CELL's scene does; so does the test rig)."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, layout: PackLayout) -> None:
        self.layout = layout
        screw = layout.screw
        self._thread = screw.thread_length
        self._release_at = screw.thread_length - RELEASE_TOLERANCE
        self._breakaway = screw.breakaway_torque_nm
        self._model = model
        self._running = screw.running_torque_nm
        self._free_range = (screw.thread_length, screw.thread_length + FREE_TRAVEL)
        self._seated_range = (0.0, screw.thread_length + FREE_TRAVEL)
        ids = layout.screw_ids
        try:
            rot = [model.joint(f"screw_{s}_rot") for s in ids]
            lift = [model.joint(f"screw_{s}_lift") for s in ids]
            eq = [model.equality(f"screw_{s}_thread").id for s in ids]
        except KeyError as err:
            raise KeyError(
                f"model has no pack for this layout ({err}); was build_pack used?"
            ) from None
        self._rot_qpos = np.array([j.qposadr[0] for j in rot])
        self._rot_dof = np.array([j.dofadr[0] for j in rot])
        self._lift_qpos = np.array([j.qposadr[0] for j in lift])
        self._lift_jnt = np.array([j.id for j in lift])
        self._eq = np.array(eq)
        self._phase = [ScrewPhase.SEATED] * len(ids)
        self._index = {s: i for i, s in enumerate(ids)}
        # Each screw's breakaway torque: the spec's, unless ``set_breakaway`` overrode it.
        self._breakaway_nm = [self._breakaway] * len(ids)
        # The fast check's operands: the joint values of all screws in one vector
        # [rot0, lift0, rot1, lift1, ...] (a view of qpos when they are contiguous, as
        # build_pack lays them out), the box bounds of each one's phase, and the thread
        # equalities' switches.
        self._data = data
        coords = np.column_stack([self._rot_qpos, self._lift_qpos]).ravel()
        self._coords = coords
        self._coords_view = _view(data.qpos, coords)
        self._eq_view = _view(data.eq_active, self._eq)
        self._views = self._coords_view is not None and self._eq_view is not None
        self._lo = np.empty(len(coords))
        self._hi = np.empty(len(coords))
        self._has_lo = False
        self._eq_want = np.zeros(len(self._eq), dtype=bool)
        # Lowest lift a released screw keeps as released (see _classify): lift >= release_at,
        # or lift > half the thread.
        self._released_from = min(self._release_at, math.nextafter(0.5 * self._thread, math.inf))
        self._apply_all(model, data)

    def set_breakaway(self, screw_id: str, torque_nm: float | None) -> None:
        """Give one screw another breakaway torque (N·m), e.g. a seized screw (corrosion,
        thread-locker: fault injection), or back its spec's with None; it acts at once on a
        seated screw, else from when the screw is next seated."""
        i = self._index_of(screw_id)
        if torque_nm is None:
            value = self._breakaway
        elif isinstance(torque_nm, bool) or not (
            isinstance(torque_nm, int | float) and math.isfinite(torque_nm) and torque_nm > 0.0
        ):
            raise ValueError(f"breakaway torque must be a finite number > 0, got {torque_nm!r}")
        else:
            value = float(torque_nm)
        self._breakaway_nm[i] = value
        if self._phase[i] is ScrewPhase.SEATED:
            self._model.dof_frictionloss[self._rot_dof[i]] = value

    def breakaway(self, screw_id: str) -> float:
        """The breakaway torque (N·m) screw ``screw_id`` has now."""
        return self._breakaway_nm[self._index_of(screw_id)]

    def phase(self, screw_id: str) -> ScrewPhase:
        """The phase the screw was in at the last step."""
        return self._phase[self._index_of(screw_id)]

    def _index_of(self, screw_id: str) -> int:
        try:
            return self._index[screw_id]
        except KeyError:
            raise KeyError(f"unknown screw {screw_id!r}; known: {list(self._index)}") from None

    def _classify(self, data: mujoco.MjData, i: int) -> ScrewPhase:
        lift = data.qpos[self._lift_qpos[i]]
        if lift >= self._release_at:
            return ScrewPhase.RELEASED
        # A released screw rests on its limit at the thread end, possibly a hair below it (soft
        # limit); only a state reset brings it far below, and then it is seated again.
        if self._phase[i] is ScrewPhase.RELEASED and lift > 0.5 * self._thread:
            return ScrewPhase.RELEASED
        if data.qpos[self._rot_qpos[i]] < BREAKAWAY_ANGLE:
            return ScrewPhase.SEATED
        return ScrewPhase.RUNNING

    def _enter(self, model: mujoco.MjModel, data: mujoco.MjData, i: int, ph: ScrewPhase) -> None:
        dof, jnt, eq = self._rot_dof[i], self._lift_jnt[i], self._eq[i]
        if ph is ScrewPhase.RELEASED:
            data.eq_active[eq] = 0
            model.dof_frictionloss[dof] = LOOSE_FRICTION_NM
            model.dof_armature[dof] = RELEASED_ROT_ARMATURE
            model.jnt_range[jnt] = self._free_range
        else:
            data.eq_active[eq] = 1
            model.dof_armature[dof] = ROT_ARMATURE
            model.jnt_range[jnt] = self._seated_range
            model.dof_frictionloss[dof] = (
                self._breakaway_nm[i] if ph is ScrewPhase.SEATED else self._running
            )
        self._phase[i] = ph

    def _apply_all(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        for i in range(len(self._phase)):
            self._enter(model, data, i, self._classify(data, i))
        self._box()

    def _box(self) -> None:
        """Bounds lo <= value < hi on each screw's (rot, lift) within which ``_classify``
        returns the phase it is in now, and the thread switches that phase wants.

        From ``_classify``: SEATED while lift < release_at and rot < BREAKAWAY_ANGLE; RUNNING
        while lift < release_at and rot >= BREAKAWAY_ANGLE; RELEASED while lift >= release_at
        or lift > thread/2 (i.e. lift >= ``_released_from``), whatever rot. A NaN falls outside
        every box, so it always takes the per-screw path."""
        inf = math.inf
        for i, ph in enumerate(self._phase):
            if ph is ScrewPhase.SEATED:
                rot, lift = (-inf, BREAKAWAY_ANGLE), (-inf, self._release_at)
            elif ph is ScrewPhase.RUNNING:
                rot, lift = (BREAKAWAY_ANGLE, inf), (-inf, self._release_at)
            else:
                rot, lift = (-inf, inf), (self._released_from, inf)
            self._lo[2 * i], self._hi[2 * i] = rot
            self._lo[2 * i + 1], self._hi[2 * i + 1] = lift
        self._has_lo = bool(np.isfinite(self._lo).any())
        self._eq_want = np.array([ph is not ScrewPhase.RELEASED for ph in self._phase], dtype=bool)

    def _unchanged(self, data: mujoco.MjData) -> bool:
        """True when the per-screw update would change nothing (see ``_box``): every value
        inside its box (``x < hi`` is False for NaN) and every thread switch as wanted."""
        x, eq = self._coords_view, self._eq_view
        if data is not self._data or x is None:  # another MjData of the model; scattered
            x = data.qpos[self._coords]
        if data is not self._data or eq is None:
            eq = data.eq_active[self._eq]
        return screws_unchanged(x, self._lo, self._hi, self._has_lo, eq, self._eq_want)

    def reset(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Re-derive every screw's phase from scratch. Call after ``mj_resetData`` or after
        restoring a saved state, before the next step: a screw released before the reset has
        its lift limit at the thread end, which would fling a re-seated screw upwards."""
        self._phase = [ScrewPhase.SEATED] * len(self._phase)
        self._apply_all(model, data)

    def after_step(self, model: mujoco.MjModel, data: mujoco.MjData) -> None:
        """Update every screw's phase from the state just stepped."""
        if data is self._data and self._views:  # _unchanged, on the views directly
            if screws_unchanged(
                self._coords_view, self._lo, self._hi, self._has_lo, self._eq_view, self._eq_want
            ):
                return
        elif self._unchanged(data):
            return
        changed = False
        for i, ph in enumerate(self._phase):
            new = self._classify(data, i)
            # A released screw stays released while its lift is held up by the moved limit;
            # if the state was reset below the thread, it is seated again.
            if new is not ph or data.eq_active[self._eq[i]] != (ph is not ScrewPhase.RELEASED):
                self._enter(model, data, i, new)
                changed = True
        if changed:
            self._box()


def _view(array: np.ndarray, index: np.ndarray) -> np.ndarray | None:
    """``array[index]`` as a view (which follows the array's later contents) when ``index`` is
    an evenly spaced increasing run, else None."""
    if len(index) == 0:
        return None
    step = int(index[1] - index[0]) if len(index) > 1 else 1
    if step < 1 or not np.array_equal(index, index[0] + step * np.arange(len(index))):
        return None
    return array[int(index[0]) : int(index[-1]) + 1 : step]
