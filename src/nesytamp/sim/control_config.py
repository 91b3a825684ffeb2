"""What the cell's motion controller is told and what it reports: its gains, limits and
tolerances (``ControllerConfig``, SI units) and why a motion ended (``Stop``). How it uses them:
``nesytamp.sim.controller``."""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass


class Stop(enum.StrEnum):
    """Why a controller motion ended (mapped 1:1 onto ``MotionStatus`` by the backend)."""

    REACHED = "reached"
    CONTACT = "contact"
    FORCE_LIMIT = "force_limit"
    TORQUE_LIMIT = "torque_limit"
    TIMEOUT = "timeout"
    FAULT = "fault"
    COLLISION = "collision"  # a lowered protective-stop level tripped below the normal one


@dataclass(frozen=True)
class ControllerConfig:
    """Gains, limits and tolerances of the controller (SI units)."""

    # --- timing ---
    control_period_steps: int = 2  # physics steps per tick: 500 Hz at the 1 ms step
    jacobian_refresh_ticks: int = 5  # Jacobian reused for this many ticks (quasi-Newton)
    ik_damping: float = 1e-3  # DLS damping (m): negligible away from singularities
    # --- Cartesian paths ---
    accel_m_s2: float = 0.5  # path acceleration (UR default tool acceleration is 1.2 m/s²)
    max_speed_m_s: float = 0.5
    yaw_speed_rad_s: float = 1.0
    # --- arrival ---
    position_tolerance_m: float = 5e-5  # measured TCP within 0.05 mm of the target
    yaw_tolerance_rad: float = 1e-3
    settle_joint_speed: float = 2e-3  # rad/s: all joints slower than this
    settle_timeout_s: float = 1.5
    # --- safety ---
    force_cap_n: float = 60.0  # the contact force at the tool must never exceed this
    # The protective stop trips this far below the cap, on the raw (unfiltered) F/T force held
    # for ``protective_stop_steps`` physics steps (a spike of a step or two is a rigid-body
    # impulse no stop can act on). 5 N and 3 steps: above every force the cell's own programs
    # hold for 3 steps, so they never trip it (the loop: 36 N in 80 tasks through the forward
    # flow with pretrained perception; pretraining's unscrews on heads the socket missed: 48 N
    # in 60 samples, where 2 steps at 45 N tripped 1 in 12), while what keeps contacts below the
    # cap is the backend's envelope (``BackendLimits``): docs/reliability.md, "force cap".
    protective_stop_margin_n: float = 5.0
    protective_stop_steps: int = 3  # consecutive physics steps above the level (1 ms each)
    # Check after every physics step (False: after each tick's last only, ~3 % less CPU time,
    # and a spike in a tick's first step goes unseen).
    safety_every_physics_step: bool = True
    # --- guarded moves ---
    guard_lateral_stiffness_n_m: float = 3000.0  # lateral admittance (guarded moves, turns)
    guard_lateral_filter: float = 0.05  # per-tick low-pass on the admittance offset
    guard_max_lateral_m: float = 0.001  # it yields at most this far: the capture tolerance
    insert_torque_limit_nm: float = 0.5  # spindle torque while spinning in a guarded move
    # --- spindle turns ---
    spindle_press_n: float = 8.0  # axial force held on the screw while turning
    spindle_admittance: float = 0.002  # m/s of axial yield per newton of force error
    spindle_max_axial_speed: float = 0.02  # m/s
    spindle_max_rise_m: float = 0.03  # the TCP rises at most this far during one turn command
    spindle_max_sink_m: float = 0.004  # ... and sinks at most this far
    spindle_accel_rad_s2: float = 60.0  # spindle speed ramps (0 → 2 turns/s in 0.2 s)
    stall_time_s: float = 0.1  # torque at its limit this long = stalled
    spindle_tolerance_rad: float = 0.02
    # --- logging ---
    log_rate_hz: float = 100.0

    def __post_init__(self) -> None:
        if self.control_period_steps < 1 or self.jacobian_refresh_ticks < 1:
            raise ValueError("ControllerConfig: periods must be >= 1")
        for name in (
            "accel_m_s2",
            "max_speed_m_s",
            "yaw_speed_rad_s",
            "position_tolerance_m",
            "settle_timeout_s",
            "force_cap_n",
            "guard_lateral_stiffness_n_m",
            "spindle_admittance",
            "stall_time_s",
            "spindle_accel_rad_s2",
            "log_rate_hz",
        ):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"ControllerConfig.{name} must be positive, got {v}")
        if not (0.0 < self.guard_lateral_filter <= 0.3):
            raise ValueError("ControllerConfig.guard_lateral_filter must lie in (0, 0.3]")
        k = self.protective_stop_steps
        if isinstance(k, bool) or not isinstance(k, int) or k < 1:
            raise ValueError(
                f"ControllerConfig.protective_stop_steps must be an int >= 1, got {k!r}"
            )
        m = self.protective_stop_margin_n
        if not (math.isfinite(m) and 0.0 <= m < self.force_cap_n):
            raise ValueError(
                f"ControllerConfig.protective_stop_margin_n must lie in [0, force_cap_n "
                f"{self.force_cap_n}), got {m}"
            )

    @property
    def protective_stop_n(self) -> float:
        """Raw contact force (N) above which the controller makes a protective stop."""
        return self.force_cap_n - self.protective_stop_margin_n
