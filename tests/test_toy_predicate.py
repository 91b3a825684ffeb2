"""A neural predicate added in one place (its definition, plus its PDDL line) is pretrained,
evaluated, perceived, graded and labelled with nothing else changed.

The toy predicate ``in_view`` (vision): the socket tip within 20 mm of the screw axis, at any
height. It joins ``above_screw`` in the PDDL (an effect of Move and both Mates, a precondition
of Insert, undone by Insert), so the loop perceives it before every Insert.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import pytest

os.environ.setdefault("MUJOCO_GL", "egl")

from nesytamp.domain.model import DEFAULT_METADATA, DEFAULT_PDDL
from nesytamp.domain.predicates import NeuralPredicate, TipRegion, registered
from nesytamp.values import Modality

TOY = NeuralPredicate(
    name="in_view",
    modality=Modality.VISION,
    doc="True when the socket tip is within 20 mm of the screw axis (the head is in view).",
    model="vision_region",
    data_sources=("vision", "vision_mount"),
    region=TipRegion(radius_m=0.020),
)


def toy_domain(directory: Path) -> Path:
    """The packaged PDDL with ``in_view`` declared and used as ``above_screw`` is, and the
    packaged metadata beside it (unchanged: a neural predicate needs no entry)."""
    text = DEFAULT_PDDL.read_text()
    edits = [
        ("    (above_screw)", "    (in_view)\n    (above_screw)"),
        (
            ":effect (and (near_screw) (above_screw)))",
            ":effect (and (near_screw) (above_screw) (in_view)))",
        ),
        (
            ":effect (and (pattern) (above_screw) (target_aim)))",
            ":effect (and (pattern) (above_screw) (target_aim) (in_view)))",
        ),
        (
            ":effect (and (not (pattern)) (above_screw) (target_aim)))",
            ":effect (and (not (pattern)) (above_screw) (target_aim) (in_view)))",
        ),
        (
            ":precondition (and (target_aim) (above_screw))",
            ":precondition (and (target_aim) (above_screw) (in_view))",
        ),
        (
            ":effect (and (socketed) (not (above_screw))))",
            ":effect (and (socketed) (not (above_screw)) (not (in_view))))",
        ),
    ]
    for old, new in edits:
        assert text.count(old) == 1, old
        text = text.replace(old, new)
    pddl = directory / "toy.pddl"
    pddl.write_text(text)
    meta = json.loads(DEFAULT_METADATA.read_text())
    meta["domain_file"] = pddl.name
    pddl.with_suffix(".json").write_text(json.dumps(meta))
    return pddl


@pytest.mark.slow
def test_a_toy_neural_predicate_runs_through_pretraining_evaluation_and_the_loop(tmp_path):
    import torch

    from nesytamp.domain import load_domain
    from nesytamp.experiments.closed_loop import ClosedLoopRun, RunConfig
    from nesytamp.perception.registry import Candidate, ModelRegistry
    from nesytamp.perception.shipped import install_shipped
    from nesytamp.perception.specs import MODEL_SPECS, TaskType, check_domain
    from nesytamp.perception.training import TrainConfig
    from nesytamp.pretraining.config import PretrainConfig
    from nesytamp.pretraining.evaluate import SCENARIOS, EvalConfig, evaluate_perception
    from nesytamp.pretraining.pretrain import pretrain
    from nesytamp.sim.disturbances import preset

    assert "in_view" not in MODEL_SPECS
    pre = tmp_path / "pretrained"
    install_shipped(pre)  # the shipped set, for the loop (the toy's model joins it below)
    with registered(TOY):
        # The definition alone gives the domain its neural predicate and perception its model.
        spec = MODEL_SPECS["in_view"]
        assert spec.task is TaskType.CLASSIFIER and spec.modality is Modality.VISION
        assert spec.architecture["rule"] == "radius" and spec.architecture["tau"] == [20.0]
        domain = load_domain(toy_domain(tmp_path))
        assert domain.info["in_view"].neural and "in_view" in domain.neural()
        check_domain(domain)

        # A tiny pretraining labels it on the vision frames and trains it with the rest.
        tiny = PretrainConfig(
            n_vision=32,
            n_probe=2,
            n_insert=2,
            n_unscrew=1,
            n_vision_mount=16,
            chunk={"vision": 16, "probe": 1, "insert": 1, "unscrew": 1, "vision_mount": 16},
            test_every=2,
            workers=1,
            train={n: TrainConfig(epochs=2, batch_size=8) for n in MODEL_SPECS},
        )
        result = pretrain(tmp_path / "tiny", tiny, seed=1)
        rows = [
            json.loads(x)
            for x in (tmp_path / "tiny/data/labels.jsonl").read_text().split("\n")
            if x
        ]
        toy_rows = [r for r in rows if "in_view" in r["labels"]]
        assert toy_rows and all(r["kind"] == "rgbd" for r in toy_rows)
        for r in toy_rows:  # the label is the definition's judgement of the frame's truth
            inside = r["truth"]["tip_offset_m"] <= 0.020
            assert r["labels"]["in_view"] == [float(inside)]
        assert result.versions["in_view"] == "v0001"

        # Its evaluation goes through the same scoring and report as the shipped predicates.
        tiny_models = ModelRegistry(tmp_path / "tiny/models")
        results = evaluate_perception(
            tiny_models,
            tmp_path / "eval",
            EvalConfig(n_vision=16, n_probe=1, n_insert=1, n_unscrew=1, workers=1),
            seed=2,
            scenarios=SCENARIOS[:1],
        )
        assert results["nominal"]["in_view"]["n"] > 0
        assert 0.0 <= results["nominal"]["in_view"]["accuracy"] <= 1.0

        # The loop: the shipped models, and the toy classifier beside them.
        served = ModelRegistry(pre / "models")
        state = tiny_models.current("in_view").module.state_dict()
        card = tiny_models.card("in_view", "v0001")
        v = served.register(
            Candidate(
                "in_view",
                None,
                {k: torch.as_tensor(t) for k, t in state.items()},
                card.training_data_hash,
                {},
                {"kind": "pretrain", "seed": 1},
            ),
            {"source": "pretrain", "seed": 1},
        )
        served.promote("in_view", v)
        config = RunConfig(
            seed=3,
            scenario="toy",
            # The camera knocked from the first task: Inserts fail, tasks replan and the
            # geometric rules relabel the failed Insert's vision preconditions.
            disturbance=dataclasses.replace(preset("all"), camera_onset_task=0),
            max_tasks=2,
            threshold=1000,
            mode="geometric",
            sync_updates=True,
            pretrained=str(pre),
            domain=str(tmp_path / "toy.pddl"),
        )
        run = ClosedLoopRun(config, tmp_path / "run")
        run.run()
        traces = [
            json.loads(x) for x in (tmp_path / "run/traces.jsonl").read_text().split("\n") if x
        ]
        perceived = [
            pv
            for t in traces
            for step in t["steps"]
            for name, pv in (step.get("preconditions") or {}).items()
            if name == "in_view" and pv.get("input_ref")
        ]
        assert perceived, "in_view was never perceived"
        graded = run.grading.hits.get("in_view")
        assert graded is not None and graded[1] == len(perceived)
        labelled = [s for s in run.buffer.all("in_view")]
        assert labelled, "in_view was never labelled"
        assert all(s.sample.source_rule == "geometric.predicate" for s in labelled)
        run.buffer.close()
    assert "in_view" not in MODEL_SPECS
