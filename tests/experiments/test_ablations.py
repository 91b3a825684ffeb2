from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from nesytamp.experiments.ablations import ABLATIONS, ablation, parse_ablations
from nesytamp.experiments.batch import BatchError, plan_runs
from nesytamp.experiments.closed_loop import RunConfig
from nesytamp.experiments.modes import MODES
from nesytamp.experiments.scenarios import load_scenario


def _diff(a: RunConfig, b: RunConfig) -> set[str]:
    return {f.name for f in dataclasses.fields(a) if getattr(a, f.name) != getattr(b, f.name)}


def test_registry_covers_the_ablations_and_every_backward_flow_mode():
    assert {"paper", "no_learning", "vision_only", "force_only"} <= set(ABLATIONS)
    assert set(MODES) <= set(ABLATIONS)  # each backward-flow mode is an ablation by its name
    assert ablation("full") is ABLATIONS["paper"]


def test_each_ablation_differs_from_paper_in_what_its_name_says():
    base = RunConfig(mode="improved", learning=False, max_tasks=9)  # options an ablation fixes
    paper = ablation("paper").apply(base)
    assert (paper.mode, paper.learning, paper.sensing, paper.max_tasks) == (
        "paper",
        True,
        "both",
        9,
    )
    expected = {
        "no_learning": {"learning"},
        "vision_only": {"sensing"},
        "force_only": {"sensing"},
        "geometric": {"mode"},
        "probabilistic": {"mode"},
        "improved": {"mode"},
    }
    for name, fields in expected.items():
        assert _diff(paper, ablation(name).apply(base)) == fields, name


def test_parse_all_aliases_and_unknown_names():
    assert [a.name for a in parse_ablations("all")] == list(ABLATIONS)
    assert [a.name for a in parse_ablations("improved, full,paper")] == ["improved", "paper"]
    with pytest.raises(KeyError, match=r"unknown ablation 'nope'; known: .*force_only"):
        parse_ablations("paper,nope")
    with pytest.raises(KeyError, match="no ablation named"):
        parse_ablations(" , ")


def test_plan_lays_runs_out_by_scenario_ablation_seed(tmp_path: Path):
    base = RunConfig(max_tasks=5)
    smoke, camera = load_scenario("smoke"), load_scenario("camera")
    specs = plan_runs(
        base, [smoke, camera], [0, 3], parse_ablations("paper,vision_only"), tmp_path,
        keep={"max_tasks"},
    )  # fmt: skip
    assert len(specs) == 8
    assert len({s.out for s in specs}) == 8
    s = next(s for s in specs if s.key == "smoke/vision_only/seed3")
    assert s.out == str(tmp_path / "smoke" / "vision_only" / "seed3")
    assert s.config.seed == 3 and s.config.sensing == "vision_only"
    assert s.config.max_tasks == 5  # set explicitly: the file's [run] max_tasks = 6 does not win
    assert s.config.threshold == smoke.run["threshold"]  # not set explicitly: the file's wins
    assert s.config.disturbance == smoke.disturbance and s.config.scenario == "smoke"
    c = next(s for s in specs if s.scenario == "camera")
    assert c.config.disturbance is None and c.config.scenario == "camera"  # a preset, by name


def test_a_single_run_goes_to_out_itself(tmp_path: Path):
    (spec,) = plan_runs(RunConfig(), [load_scenario("all")], [0], None, tmp_path)
    assert spec.out == str(tmp_path) and spec.key == "all/base/seed0"


def test_plan_refuses_repeated_seeds_or_scenarios(tmp_path: Path):
    sc = load_scenario("all")
    with pytest.raises(BatchError, match="seeds repeat"):
        plan_runs(RunConfig(), [sc], [1, 1], None, tmp_path)
    with pytest.raises(BatchError, match="share a name"):
        plan_runs(RunConfig(), [sc, sc], [1], None, tmp_path)
