"""Simulator faults on the twin's backend, and the force cap (fast subset: ``SIM_CASES``)."""

from __future__ import annotations

from tests.reliability import sim_faults
from tests.reliability.common import SIM_CASES


def test_injected_faults_are_detected_within_one_control_step(twin) -> None:
    result = sim_faults.sim_fault_family(SIM_CASES, seed=1, twin=twin)
    assert result.clean, result.summary()
    assert result.faults >= SIM_CASES // 2, result.summary()  # most injections landed
    period = twin.backend.controller.config.control_period_steps
    assert 0 <= result.figures["max_detection_steps"] <= period


def test_guarded_moves_of_the_primitives_envelope_stay_below_the_force_cap(twin) -> None:
    result = sim_faults.force_cap_family(
        True, SIM_CASES, seed=1, twin=twin, envelope=sim_faults.PRIMITIVE_ENVELOPE
    )
    assert result.clean, result.summary()
    assert result.outcomes.get("contact", 0) > 0  # the moves really touched something
    assert 0 < result.figures["peak_n"] < result.figures["cap_n"]
