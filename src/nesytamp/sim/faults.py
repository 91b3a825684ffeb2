"""Fault injection on the twin: the faults a disassembly cell must survive, struck during a task.

    with FaultInjector(twin, FaultPlan(FaultKind.FT_DROPOUT, at_s=4.0), task.screw_id) as f:
        trace = flow.run(ctx)          # the framework sees only what the robot would see
    f.fired                            # did the fault strike before the task ended?

Each kind acts on the twin the way the fault acts on a real cell; the framework is told nothing
and must find out from what it senses (the twin's tools, like ``disturbances``; the injector
reads the model's truth to know *when* to strike, the framework never):

- ``SEIZED_SCREW``: the task's screw needs ``seized_breakaway_nm`` to break loose (corrosion,
  thread-locker), above the tool's torque limit (Disassemble's 10 N·m); from the start, and it
  counts as struck once the spindle pushes it past its normal breakaway torque.
- ``CAM_OUT``: once the screw has turned ``cam_out_turns``, its head is stripped: the socket
  loses its grip (the head's contacts with it are switched off), drops onto the cover and
  turns there, the screw left half out of its thread.
- ``FT_DROPOUT``: from ``at_s`` after the task's start the wrist F/T sensor returns NaN (a
  dropped packet stream, a broken cable).
- ``CAMERA_DROPOUT``: from the ``frame``-th frame of the task on, the wrist camera delivers
  nothing.
- ``SUDDEN_CONTACT``: something hits the moving tool: from the first physics step after
  ``at_s`` at which the tool travels faster than 20 mm/s (in free motion: a blow on a socket
  held by a screw head goes into the head, and the wrist sensor cannot feel it), a horizontal
  force of ``contact_force_n`` on the tool housing for ``contact_duration_s``.

``FaultInjector`` installs one fault for one task (after ``Twin.new_task``) and removes it on
exit, leaving the twin as it was (the physics state a fault left behind is the task's).
Scene observers run it, one per physics step: unlike other observers, it changes the state, on
purpose.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import mujoco
import numpy as np

from nesytamp.sim.dropouts import DroppingCamera, DroppingForceTorque

if TYPE_CHECKING:
    from nesytamp.sim.twin import Twin


class FaultKind(enum.StrEnum):
    SEIZED_SCREW = "seized_screw"
    CAM_OUT = "cam_out"
    FT_DROPOUT = "ft_dropout"
    CAMERA_DROPOUT = "camera_dropout"
    SUDDEN_CONTACT = "sudden_contact"


@dataclass(frozen=True)
class FaultPlan:
    """One fault and when it strikes (see the module docstring). Times are simulated seconds
    after the injector was installed (the task's start)."""

    kind: FaultKind
    at_s: float = 1.0
    frame: int = 0
    seized_breakaway_nm: float = 14.0
    cam_out_turns: float = 2.0
    contact_force_n: float = 120.0
    contact_duration_s: float = 0.05
    contact_direction_rad: float = 0.0

    def __post_init__(self) -> None:
        FaultKind(self.kind)  # ValueError naming the kinds
        for name in (
            "at_s",
            "seized_breakaway_nm",
            "cam_out_turns",
            "contact_force_n",
            "contact_duration_s",
        ):
            v = getattr(self, name)
            if isinstance(v, bool) or not (isinstance(v, int | float) and math.isfinite(v)):
                raise ValueError(f"FaultPlan.{name} must be a finite number, got {v!r}")
            if v < 0.0 or (v == 0.0 and name != "at_s"):
                raise ValueError(f"FaultPlan.{name} must be > 0, got {v}")
        if isinstance(self.frame, bool) or not isinstance(self.frame, int) or self.frame < 0:
            raise ValueError(f"FaultPlan.frame must be an int >= 0, got {self.frame!r}")


class FaultInjector:
    """Installs ``plan`` on ``twin`` for the task of screw ``screw_id``; a context manager.
    ``fired`` / ``fired_at_s``: whether (and at what simulated time) the fault struck."""

    def __init__(self, twin: Twin, plan: FaultPlan, screw_id: str) -> None:
        self.twin = twin
        self.plan = plan
        self.screw_id = screw_id
        self.fired = False
        self.fired_at_s: float | None = None
        self._undo: list[Any] = []
        self._installed = False
        self._vel = np.zeros(6)

    # --- installing ------------------------------------------------------------------------
    def __enter__(self) -> FaultInjector:
        self.install()
        return self

    def __exit__(self, *exc: object) -> None:
        self.remove()

    def install(self) -> None:
        if self._installed:
            raise RuntimeError("FaultInjector is already installed")
        self._installed = True
        twin, kind = self.twin, self.plan.kind
        self._t0 = twin.scene.time
        if kind is FaultKind.CAMERA_DROPOUT:
            backend = twin.backend
            camera = DroppingCamera(backend.camera, self.plan.frame, self._strike)
            backend.camera = camera
            self._undo.append(lambda: setattr(backend, "camera", camera._real))
        else:
            if kind is FaultKind.SEIZED_SCREW:
                mech = twin.scene.mechanics
                before = self._normal_breakaway = mech.breakaway(self.screw_id)
                mech.set_breakaway(self.screw_id, self.plan.seized_breakaway_nm)
                self._undo.append(lambda: mech.set_breakaway(self.screw_id, before))
            elif kind is FaultKind.FT_DROPOUT:
                backend, ctl = twin.backend, twin.backend.controller
                sensor = DroppingForceTorque(ctl.ft)
                ctl.ft = backend.ft = sensor  # type: ignore[assignment]
                self._sensor = sensor
                self._undo.append(lambda: _set_sensor(backend, sensor._real))
            elif kind is FaultKind.CAM_OUT:
                model = twin.scene.model
                self._head = [model.geom(f"screw_{self.screw_id}_head{i}").id for i in range(3)]
                bits = (
                    model.geom_contype[self._head].copy(),
                    model.geom_conaffinity[self._head].copy(),
                )
                self._rot = model.joint(f"screw_{self.screw_id}_rot").qposadr[0]
                self._undo.append(lambda: _set_contacts(model, self._head, *bits))
            twin.scene.add_observer(1, self._observe)
            self._undo.append(lambda: twin.scene.remove_observer(self._observe))

    def remove(self) -> None:
        """Undo everything ``install`` did (in reverse order)."""
        while self._undo:
            self._undo.pop()()
        xfrc = self.twin.scene.data.xfrc_applied
        xfrc[self.twin.scene.index.tool_housing_body] = 0.0
        self._installed = False

    # --- striking --------------------------------------------------------------------------
    def _strike(self) -> None:
        if not self.fired:
            self.fired = True
            self.fired_at_s = self.twin.scene.time

    def _observe(self, scene: Any) -> None:
        plan, t = self.plan, scene.time - self._t0
        kind = plan.kind
        if kind is FaultKind.SEIZED_SCREW:
            act = scene.index.spindle_act
            if not self.fired and abs(scene.data.actuator_force[act]) >= self._normal_breakaway:
                self._strike()
        elif kind is FaultKind.FT_DROPOUT:
            if t >= plan.at_s and not self._sensor.dropped:
                self._sensor.drop()
                self._strike()
        elif kind is FaultKind.SUDDEN_CONTACT:
            body = scene.index.tool_housing_body
            if not self.fired and t >= plan.at_s:
                mujoco.mj_objectVelocity(
                    scene.model, scene.data, mujoco.mjtObj.mjOBJ_BODY, body, self._vel, 0
                )
                v = self._vel[3:]  # linear velocity (m/s) of the housing, world frame
                if float(np.dot(v, v)) > _MOVING_M_S**2:
                    self._strike()
            on = self.fired and scene.time < self.fired_at_s + plan.contact_duration_s
            if on:
                c, s = math.cos(plan.contact_direction_rad), math.sin(plan.contact_direction_rad)
                scene.data.xfrc_applied[body, :3] = (plan.contact_force_n * c,
                                                     plan.contact_force_n * s, 0.0)  # fmt: skip
            elif self.fired:
                scene.data.xfrc_applied[body] = 0.0
        elif (
            kind is FaultKind.CAM_OUT
            and not self.fired
            and scene.data.qpos[self._rot] >= 2.0 * math.pi * plan.cam_out_turns
        ):
            _set_contacts(scene.model, self._head, 0, 0)
            self._strike()


_MOVING_M_S = 0.02  # a sudden contact strikes the tool once it travels faster than this


def _set_contacts(model: Any, geoms: list[int], contype: Any, conaffinity: Any) -> None:
    model.geom_contype[geoms] = contype
    model.geom_conaffinity[geoms] = conaffinity


def _set_sensor(backend: Any, sensor: Any) -> None:
    backend.ft = backend.controller.ft = sensor
