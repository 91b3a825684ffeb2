"""``nesytamp decompose``: the figures per configuration over the seeds all of them finished,
and the differences between configurations one mechanism apart."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from nesytamp.experiments.decomposition import CONFIGURATIONS, DecompositionError, decompose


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
    text = decompose(tmp_path)
    assert "seeds 100, 101 (every configuration finished)" in text
    # paper: n̄ = (0 + 0 + 0 + 0) / 4; improved (k = 5): (5 + 5 + 0 + 0) / 4 = 2.5
    assert "| `improved` | " in text and "| 2.500 [2.50, 2.50] |" in text
    assert "paper mode → improved mode: 0.000 → 2.500 (gain -2.500)" in text
    assert "(`paper` → `improved_primitives`): -1.500 (60 % of the gain)" in text
    assert "| 101 | 0.000 | 0.500 | 1.000 | 1.500 | 2.000 | 2.500 |" in text


def test_a_failed_task_counts_n_th(tmp_path: Path) -> None:
    for name, _ in CONFIGURATIONS:
        _run(tmp_path / "all" / name / "seed0", [0, 0, 0], failed=1)
    assert "| 0 | 2.500 | 2.500 |" in decompose(tmp_path)  # (0 + 0 + 0 + 10) / 4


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
