"""``nesytamp decompose``: the figures per configuration over the seeds all of them finished,
and the differences between configurations one mechanism apart."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from nesytamp.experiments.decomposition import (
    CONFIGURATIONS,
    DecompositionError,
    RunFigures,
    decompose,
    figures_json,
    load_figures,
)


def _run(d: Path, replans: list[int], failed: int = 0, promoted: int = 0) -> None:
    d.mkdir(parents=True)
    tasks = [
        {"status": "success", "replans": r, "iteration": 0 if i < 2 else 1}
        for i, r in enumerate(replans)
    ]
    tasks += [{"status": "failed", "replans": 10, "iteration": 1} for _ in range(failed)]
    (d / "tasks.jsonl").write_text("".join(json.dumps(t) + "\n" for t in tasks))
    (d / "updates.json").write_text(json.dumps([{"status": "promoted"}] * promoted))
    (d / "config.json").write_text(json.dumps({"config": {"n_th": 10}}))
    (d / "complete.json").write_text("{}")  # fmt: skip


def test_the_table_and_the_steps(tmp_path: Path) -> None:
    for k, (name, _) in enumerate(CONFIGURATIONS):
        for seed in (100, 101):
            _run(tmp_path / "all" / name / f"seed{seed}", [k, k, 0, 0], promoted=k % 3)
    _run(tmp_path / "all" / "paper" / "seed102", [9, 9, 9, 9])  # not every configuration has it
    text, _ = decompose(tmp_path)
    assert "seeds 100, 101 (every configuration finished, every figure kept)" in text
    # paper: n̄ = (0 + 0 + 0 + 0) / 4; improved (k = 5): (5 + 5 + 0 + 0) / 4 = 2.5
    assert "| `improved` | " in text and "| 2.500 [2.50, 2.50] |" in text
    assert "mean over seeds 100, 101: 0.000 → 2.500 (gain -2.500)" in text
    assert (
        "(`paper` → `improved_primitives`): -1.500 [-1.500, -1.500], 60 % of the gain; fewer "
        "replans at 0 of 2 seeds" in text
    )
    assert "| 101 | 0.000 | 0.500 | 1.000 | 1.500 | 2.000 | 2.500 |" in text


def test_a_failed_task_counts_n_th(tmp_path: Path) -> None:
    for name, _ in CONFIGURATIONS:
        _run(tmp_path / "all" / name / "seed0", [0, 0, 0], failed=1)
    assert "| 0 | 2.500 | 2.500 |" in decompose(tmp_path)[0]  # (0 + 0 + 0 + 10) / 4


def test_no_common_seed_is_an_error(tmp_path: Path) -> None:
    _run(tmp_path / "all" / "paper" / "seed0", [1])
    with pytest.raises(DecompositionError, match="no seed has a finished run of every"):
        decompose(tmp_path)


def _insert_step(value: bool, ref: str, ok: bool | None = None) -> dict:
    check = None if ok is None else {"expected": {}, "observed": {"socketed": {}}, "ok": ok}
    pre = {"target_aim": {"value": value, "input_ref": ref}}
    return {"primitive": "Insert", "preconditions": pre, "effect_check": check}


def test_the_veto_is_graded_against_the_truth_log(tmp_path: Path) -> None:
    from nesytamp.experiments.decomposition import veto_figures

    d = tmp_path / "run"
    d.mkdir()
    traces = [
        {"steps": [_insert_step(False, "a"), _insert_step(True, "b", ok=False)]},
        {"steps": [_insert_step(True, "c", ok=True), {"primitive": "Move", "preconditions": {}}]},
    ]
    (d / "traces.jsonl").write_text("".join(json.dumps(t) + "\n" for t in traces))
    truth = [["a", "target_aim", True], ["b", "target_aim", False], ["c", "target_aim", True]]
    (d / "truth.json").write_text(json.dumps({"predicates": truth, "poses": {}}))
    f = veto_figures(d)
    # 3 checks over 2 tasks; "a" refused although aimed; "b" let go although not aimed and force
    # found the socket off
    assert (f.checks, f.refused, f.refused_aimed) == (1.5, 0.5, 0.5)
    assert (f.passed_unaimed, f.mismatches) == (0.5, 0.5)
    assert veto_figures(tmp_path / "none") is None


def test_figures_json_carries_the_runs_over(tmp_path: Path) -> None:
    """A table made from the figures an earlier decompose kept is the table of the runs."""
    for k, (name, _) in enumerate(CONFIGURATIONS):
        _run(tmp_path / "all" / name / "seed5", [k, 1, 0], promoted=1)
    text, runs = decompose(tmp_path)
    kept = tmp_path / "figures.json"
    kept.write_text(figures_json(runs, "all"))
    again = load_figures(kept, "all")
    assert again == runs
    assert decompose(None, "all", again)[0] == text
    assert load_figures(kept, "coarse") == {}  # another scenario's runs are not taken


def test_seeds_with_only_nbar_join_the_differences_not_the_table(tmp_path: Path) -> None:
    for k, (name, _) in enumerate(CONFIGURATIONS):
        _run(tmp_path / "all" / name / "seed1", [k, k], promoted=0)
    # seed 0 kept only n̄, and a stale entry for seed 1 that its run directory replaces
    earlier = {(name, 0): RunFigures({"nbar": 2.0 * k}, None, None) for k, (name, _) in
               enumerate(CONFIGURATIONS)}  # fmt: skip
    earlier[("paper", 1)] = RunFigures({"nbar": 99.0}, None, None)
    text, runs = decompose(tmp_path, "all", earlier)
    assert "seeds 1 (every configuration finished, every figure kept)" in text
    # paper: (0 + 0) / 2 = 0 from seed 1's run; improved: (10 + 5) / 2 over seeds 0 and 1
    assert "mean over seeds 0, 1: 0.000 → 7.500 (gain -7.500)" in text
    assert "| 0 | 0.000 | 2.000 |" in text and "| 1 | 0.000 | 1.000 |" in text
    assert runs[("paper", 1)].figures["nbar"] == 0.0


def test_only_nbar_everywhere_says_the_table_is_not_drawn() -> None:
    earlier = {(name, 3): RunFigures({"nbar": 1.0}, None, "v1") for name, _ in CONFIGURATIONS}
    text, _ = decompose(None, "all", earlier)
    assert "the table of all figures is not drawn" in text
    assert "| 3 | 1.000 | 1.000 |" in text


def test_a_malformed_figures_file_is_named(tmp_path: Path) -> None:
    bad = tmp_path / "figures.json"
    bad.write_text(json.dumps({"runs": [{"configuration": "paper", "seed": 1}]}))
    with pytest.raises(DecompositionError, match=r"runs\[0\]: needs configuration, seed"):
        load_figures(bad, "all")
    bad.write_text(json.dumps({"runs": [{"configuration": "nope", "seed": 1, "figures": {}}]}))
    with pytest.raises(DecompositionError, match="unknown configuration 'nope'"):
        load_figures(bad, "all")
    entry = {"configuration": "paper", "seed": 1, "figures": {"nbar": 1.0, "speed": 2.0}}
    bad.write_text(json.dumps({"runs": [entry]}))
    with pytest.raises(DecompositionError, match="speed"):
        load_figures(bad, "all")
    entry = {"configuration": "paper", "seed": 1, "figures": {"nbar": "1.0"}}
    bad.write_text(json.dumps({"runs": [entry]}))
    with pytest.raises(DecompositionError, match="not a number"):
        load_figures(bad, "all")
    bad.write_text("{")
    with pytest.raises(DecompositionError, match="not JSON"):
        load_figures(bad, "all")


def test_the_command_writes_the_table_and_its_figures(tmp_path: Path) -> None:
    from typer.testing import CliRunner

    from nesytamp.cli import app

    for k, (name, _) in enumerate(CONFIGURATIONS):
        _run(tmp_path / "b1" / "all" / name / "seed1", [k, 0])
        _run(tmp_path / "b2" / "all" / name / "seed2", [0, k])
    out = tmp_path / "out"
    out.mkdir()
    runner = CliRunner()
    first = runner.invoke(app, ["decompose", str(tmp_path / "b1"), "--out", str(out)])
    assert first.exit_code == 0, first.output
    second = runner.invoke(
        app,
        ["decompose", str(tmp_path / "b2"), "--out", str(out), "--previous",
         str(out / "figures.json")],
    )  # fmt: skip
    assert second.exit_code == 0, second.output
    assert "seeds 1, 2 (every configuration finished" in (out / "decomposition.md").read_text()
    assert {s for _, s in load_figures(out / "figures.json", "all")} == {1, 2}
    # another scenario's entries survive a rewrite of the file
    kept = json.loads((out / "figures.json").read_text())
    kept["runs"].append(
        {
            "scenario": "coarse",
            "configuration": "paper",
            "seed": 9,
            "figures": {"nbar": 1.0},
            "veto": None,
            "code_version": None,
        }
    )
    (out / "figures.json").write_text(json.dumps(kept))
    third = runner.invoke(
        app, ["decompose", "--previous", str(out / "figures.json"), "--out", str(out)]
    )
    assert third.exit_code == 0, third.output
    assert set(load_figures(out / "figures.json", "coarse")) == {("paper", 9)}
    neither = runner.invoke(app, ["decompose"])
    assert neither.exit_code == 2 and "give a batch directory" in neither.output
