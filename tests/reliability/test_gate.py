"""Bad candidates never promoted, good ones promoted: the gate family, and the gate's edge cases."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from nesytamp.learning.training.updater import ContinualUpdater, UpdateStatus
from nesytamp.perception.registry import Candidate
from nesytamp.perception.training import FinetuneConfig, HeldOutEvaluator, finetune
from tests.reliability import gate
from tests.reliability.common import GATE_CANDIDATES


def test_no_bad_candidate_is_promoted_and_good_ones_are() -> None:
    result = gate.gate_family(seed=1)
    assert result.bad_promotions == 0, result.summary()
    assert result.clean, result.summary()
    assert result.cases == 2 * GATE_CANDIDATES + 2  # + the two crafted files
    assert result.figures["good_promoted"] >= 0.9 * GATE_CANDIDATES, result.notes
    # Every kind of bad candidate was really tried.
    tried = {k.split(":")[0] for k in result.outcomes}
    assert set(gate.BAD_KINDS[: min(GATE_CANDIDATES, len(gate.BAD_KINDS))]) <= tried


def _constant_state(bias: tuple[float, float]) -> dict[str, torch.Tensor]:
    state = {k: torch.zeros_like(v) for k, v in gate.SPEC.build().state_dict().items()}
    state["net.4.bias"] = torch.tensor(bias)
    return state


def test_a_candidate_with_an_infinite_held_out_loss_is_not_promoted(tmp_path: Path) -> None:
    """Served and candidate both answer with logits ±3e38: their cross-entropy on a sample of
    the other class overflows to inf. ``inf <= inf`` must not count as "not worse"."""
    store, registry, buffer = gate._world(tmp_path, seed=0)
    served = registry.register(Candidate(gate.MODEL, None, _constant_state((3e38, -3e38)), "inf"))
    registry.promote(gate.MODEL, served)

    def trainer(registry, model_name, samples, store, cfg, seed, replay=None):
        cand = finetune(registry, model_name, samples, store, cfg, seed, replay)
        return replace(cand, state=_constant_state((3e38, -3e38)))

    up = ContinualUpdater(
        buffer, registry, trainer, store, threshold=25, gate=True,
        cfg=FinetuneConfig(epochs=1), evaluator=HeldOutEvaluator(registry, store),
        models=[gate.MODEL], on_failure="record",
    )  # fmt: skip
    up.submit(gate._samples(store, np.random.default_rng(0), 25, 0))
    assert up.wait_idle(60.0)
    (ev,) = up.events()
    assert ev.metrics["holdout_loss_served"] == float("inf")
    assert ev.metrics["holdout_loss_candidate"] == float("inf")
    assert ev.status is UpdateStatus.REJECTED, ev.reason
    assert registry.current_version(gate.MODEL) == served
    buffer.close()
    store.close()
