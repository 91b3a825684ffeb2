from __future__ import annotations

import pytest

from nesytamp.experiments.metrics import (
    PAPER_TABLE_IV,
    TaskOutcome,
    format_table,
    per_iteration,
    success_indicator,
)


def test_indicator_matches_the_paper_definition():
    assert success_indicator(0, 10) == 1
    assert success_indicator(9, 10) == 1
    assert success_indicator(10, 10) == 0


def test_sus_and_mean_replans_per_iteration():
    outcomes = [
        TaskOutcome(0, 0, True),
        TaskOutcome(0, 3, True),
        TaskOutcome(0, 10, False),
        TaskOutcome(1, 1, True),
        TaskOutcome(1, 2, False, faulted=True),  # a fault counts as a failure with n = n_th
    ]
    rows = per_iteration(outcomes, n_th=10)
    assert [r.iteration for r in rows] == [0, 1]
    assert rows[0].tasks == 3 and rows[0].sus == pytest.approx(2 / 3)
    assert rows[0].mean_replans == pytest.approx(13 / 3)
    assert rows[1].sus == 0.5 and rows[1].mean_replans == pytest.approx(5.5)
    assert rows[1].faulted == 1


def test_inconsistent_outcomes_are_refused():
    with pytest.raises(ValueError, match="inconsistent"):
        per_iteration([TaskOutcome(0, 10, True)], n_th=10)
    with pytest.raises(ValueError, match="replans"):
        per_iteration([TaskOutcome(0, 11, False)], n_th=10)


def test_table_shows_the_paper_beside_the_run():
    rows = per_iteration([TaskOutcome(0, 1, True)], n_th=10)
    text = format_table(rows)
    assert "| 0 | 1 | 100.00% | 1.000 | 131 | 81.68% | 3.389 |" in text
    assert PAPER_TABLE_IV[3] == (3, 39, 100.00, 1.128)


def test_the_footnote_names_the_settings_and_a_bound_that_stopped_the_run():
    from nesytamp.experiments.closed_loop import RunConfig
    from nesytamp.experiments.metrics import IterationRow, table_footnote

    rows = [IterationRow(0, 100, 0.8, 3.0, 0), IterationRow(1, 400, 0.9, 1.0, 0)]
    note = table_footnote(RunConfig(max_tasks=500, threshold=75), 500, rows)
    assert "seed 0" in note and "update threshold 75" in note and "n_th 10" in note
    assert "stopped at the bound of 500 tasks in iteration 1 (of 4 asked)" in note
    # A run that ended its iterations before the bound names no bound.
    assert "bound" not in table_footnote(RunConfig(max_tasks=600), 500, rows)
    frozen = table_footnote(RunConfig(learning=False, finetune="epochs_1"), 100, rows[:1])
    assert "paper, frozen mode" in frozen and "fine-tuning epochs_1" in frozen
