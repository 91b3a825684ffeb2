"""The single-modality ablations on the twin, with the tiny pretrained models: what each
variant may and may not sense, read back from the run's trace."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from nesytamp.execution.records import ForceProbe, VisionCapture
from nesytamp.experiments.closed_loop import ClosedLoopRun, RunConfig
from nesytamp.experiments.sensing import sensing_variant
from nesytamp.trace import StepKind, trace_from_dict
from nesytamp.values import Modality

VISION_PREDICATES = {"above_screw", "target_aim"}
FORCE_PREDICATES = {"socketed", "disassembled"}


def _run(pretrained: Path, out: Path, sensing: str):
    config = RunConfig(
        seed=0, scenario="coarse", max_tasks=1, n_th=3, sensing=sensing, pretrained=str(pretrained)
    )
    run = ClosedLoopRun(config, out)
    run.run()
    lines = (out / "traces.jsonl").read_text().splitlines()
    record = json.loads((out / "tasks.jsonl").read_text().splitlines()[0])
    return run, trace_from_dict(json.loads(lines[0])), record


def _perceived(trace) -> dict[str, set[Modality]]:
    """predicate -> modalities of the values the flow used for it that came from a sensor."""
    out: dict[str, set[Modality]] = {}
    for s in trace.steps:
        values = dict(s.preconditions)
        if s.effect_check is not None:
            values |= dict(s.effect_check.observed)
        for name, v in values.items():
            if v.input_ref is not None:
                out.setdefault(name, set()).add(v.modality)
    return out


def test_vision_only_senses_no_force_and_verifies_nothing(tiny_pretrained: Path, tmp_path: Path):
    run, trace, record = _run(tiny_pretrained, tmp_path / "v", "vision_only")
    meta = json.loads((tmp_path / "v" / "domain_vision_only.json").read_text())
    assert meta["verified_effects"] == {} and dict(run.domain.verified_effects) == {}
    assert run.domain.digest != sensing_variant("both").domain(tmp_path).digest
    perceived = _perceived(trace)
    assert not set(perceived) & FORCE_PREDICATES
    assert perceived, "vision predicates are still perceived"
    for s in trace.steps:
        if s.effect_check is not None:
            assert dict(s.effect_check.observed) == {}  # nothing cross-validated
        est = s.outcome.pose_estimate if s.outcome is not None else None
        if est is not None and s.primitive.startswith("Mate"):
            assert est.modality is Modality.VISION, s.primitive  # no force alignment at all
    assert trace.final_pose is None  # never force-confirmed
    if record["status"] == "success" and not record["removed"]:
        assert "oracle: screw NOT removed" in record["message"]  # the cost, graded


def test_force_only_aligns_by_force_and_never_uses_the_camera(
    tiny_pretrained: Path, tmp_path: Path
):
    run, trace, _ = _run(tiny_pretrained, tmp_path / "f", "force_only")
    assert dict(run.domain.verified_effects) == {"Insert": ("socketed",),
                                                 "Disassemble": ("disassembled",)}  # fmt: skip
    assert not set(_perceived(trace)) & VISION_PREDICATES
    mates = [
        s
        for s in trace.steps
        if s.kind is StepKind.EXECUTED
        and s.primitive.startswith("Mate")
        and s.outcome.pose_estimate
    ]
    assert {s.primitive for s in mates} >= {"Mate_vision"}
    assert all(s.outcome.pose_estimate.modality is Modality.FORCE for s in mates)
    kinds = {ref.split(":")[0] for ref in run.store.refs()}
    assert VisionCapture.KIND not in kinds and ForceProbe.KIND in kinds  # no frame was taken


def test_unknown_sensing_variant_lists_the_known_ones():
    with pytest.raises(KeyError, match="unknown sensing variant 'sonar'"):
        RunConfig(sensing="sonar")
