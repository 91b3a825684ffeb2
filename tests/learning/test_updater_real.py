"""The continual updater on the real perception stack: SensorStore, ModelRegistry, finetune,
HeldOutEvaluator, with the small ``socketed`` classifier (an MLP over Insert force features) on
synthetic Insert records."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest
import torch

from nesytamp.domain import load_domain
from nesytamp.learning.buffer import SampleBuffer
from nesytamp.learning.samples import Sample, model_kinds
from nesytamp.learning.training.updater import (
    UpdateFailedError,
    UpdateStatus,
    perception_updater,
)
from nesytamp.perception.registry import ModelRegistry
from nesytamp.perception.specs import MODEL_SPECS
from nesytamp.perception.store import SensorStore
from nesytamp.perception.training import (
    ArrayDataset,
    FinetuneConfig,
    TrainConfig,
    candidate_from_training,
    train,
)
from tests.perception import synth

MODELS = model_kinds(load_domain().neural())
SPEC = MODEL_SPECS["socketed"]
RULE = "paper.flip_lowest_confidence"


@dataclass
class World:
    store: SensorStore
    registry: ModelRegistry
    buffer: SampleBuffer
    rng: np.random.Generator

    def samples(self, n: int, wrong: bool = False, start: int = 0) -> list[Sample]:
        """``n`` socketed samples on fresh synthetic Insert records; ``wrong``: inverted labels."""
        out = []
        for i in range(n):
            engaged = bool(self.rng.integers(0, 2))
            ref = self.store.put_record(synth.insert_record(self.rng, engaged))
            label = float(engaged != wrong)
            out.append(Sample("socketed", ref, (label,), RULE, f"t{start + i}", "v0001"))
        return out

    def close(self) -> None:
        self.buffer.close()
        self.store.close()


def make_world(root: Path, seed: int = 0) -> World:
    """A store, a registry serving a weakly pretrained ``socketed`` v0001, an empty buffer."""
    rng = np.random.default_rng(seed)
    labels = rng.integers(0, 2, 24)
    x = np.stack([SPEC.featurise(*synth.insert_record(rng, bool(y)).to_arrays()) for y in labels])
    data = ArrayDataset(x, labels.astype(np.int64))
    cfg = TrainConfig(epochs=2, batch_size=16)  # weak on purpose: updates have work to do
    module, metrics = train("socketed", data, cfg, seed=seed)
    registry = ModelRegistry(root / "models")
    version = registry.register(candidate_from_training("socketed", module, data, metrics, cfg, 0))
    registry.promote("socketed", version)
    store = SensorStore(root / "store.sqlite")
    return World(store, registry, SampleBuffer(root / "buffer.sqlite", MODELS), rng)


@pytest.fixture
def world(tmp_path: Path):
    w = make_world(tmp_path)
    yield w
    w.close()


def test_task_loop_is_not_blocked_and_the_swap_is_atomic(world: World) -> None:
    up = perception_updater(
        world.buffer, world.registry, world.store, cfg=FinetuneConfig(epochs=60), seed=3
    )
    # At most 75 + 74 samples: however slow the machine, a second update can never trigger.
    stream = world.samples(149)
    probe = SPEC.featurise(*synth.insert_record(world.rng, True).to_arrays())

    seen: list[str] = []  # versions an inference thread saw, in order
    stop = threading.Event()

    def infer() -> None:
        while not stop.is_set():
            served = world.registry.current("socketed")
            p = served.proba(probe)  # a complete model: weights and version belong together
            assert p.shape == (2,) and abs(p.sum() - 1) < 1e-9
            if not seen or seen[-1] != served.version:
                seen.append(served.version)

    reader = threading.Thread(target=infer)
    reader.start()
    returns: list[tuple[float, bool]] = []  # (when on_task_end returned, update running then)
    try:
        for i, sample in enumerate(stream):
            world.registry.current("socketed").proba(probe)  # the task's own perception
            up.submit([sample])
            returns.append((time.perf_counter(), bool(up.running())))
            if i == 73:
                assert up.running() == () and up.iteration == 0  # 74 pending: not yet
            if i == 74:
                assert up.running() == ("socketed",)  # the 75th triggers
            if i > 74 and not up.running():
                break
        assert up.wait_idle(60.0)
        # Give the reader the chance to see the promoted version: on a loaded machine it may
        # not have been scheduled between the promotion and here.
        deadline = time.perf_counter() + 30.0
        while (not seen or seen[-1] != "v0002") and time.perf_counter() < deadline:
            time.sleep(0.01)
    finally:
        stop.set()
        reader.join()

    (event,) = up.events()
    assert event.status is UpdateStatus.PROMOTED and event.n_samples == 75
    assert up.iteration == 1
    during = [t for t, running in returns if running]
    gaps = np.diff(during)
    # Tasks kept completing while the update trained; no call waited for the update.
    assert len(during) >= 5, (
        f"only {len(during)} tasks ran during a {event.duration_s:.2f} s update"
    )
    assert gaps.max() < 0.5 * event.duration_s
    assert seen[0] == "v0001" and seen[-1] == "v0002" and seen == ["v0001", "v0002"]

    # Lineage: in the registry's card and in the buffer, with the consumed samples.
    card = world.registry.card("socketed", "v0002")
    assert card.parent_version == "v0001"
    assert card.lineage["train_sample_ids"] == list(event.train_ids)
    assert card.lineage["rule_mix"] == {RULE: 75}
    assert card.lineage["gate"]["enabled"] is False
    assert [c.version for c in world.registry.history("socketed")] == ["v0002", "v0001"]
    (rec,) = world.buffer.updates("socketed")
    assert rec.version == "v0002" and rec.consumed_ids == event.train_ids
    assert {s.consumed_by_version for s in world.buffer.all("socketed")[:75]} == {"v0002"}
    assert world.buffer.count_pending("socketed") == len(returns) - 75
    assert rec.metrics["loss_after"] < rec.metrics["loss_before"]


def test_gate_with_the_real_evaluator(world: World) -> None:
    up = perception_updater(world.buffer, world.registry, world.store, threshold=75, gate=True)
    # Training samples (ids not multiples of 5) carry inverted labels, the held-out ones true
    # labels: the candidate learns the wrong thing and is worse on held-out data.
    batch = world.samples(75)
    for k, s in enumerate(batch, start=1):  # a fresh buffer numbers its samples 1, 2, ...
        label = s.label if k % 5 == 0 else (1.0 - s.label[0],)
        assert world.buffer.append(Sample(s.model, s.input_ref, label, RULE, s.task_id)) == k
    up.on_task_end()
    assert up.wait_idle(60.0)
    ev = up.events()[-1]
    assert ev.status is UpdateStatus.REJECTED, ev.reason
    assert ev.metrics["holdout_loss_candidate"] > ev.metrics["holdout_loss_served"]
    assert world.registry.current_version("socketed") == "v0001"
    assert world.registry.versions("socketed") == ["v0001", "v0002"]  # kept, not served
    assert world.registry.card("socketed", "v0002").lineage["gate"]["accepted"] is False
    assert up.iteration == 0

    # Correct labels: the candidate is not worse and is promoted.
    up.submit(world.samples(75, start=100))
    assert up.wait_idle(60.0)
    ev = up.events()[-1]
    assert ev.status is UpdateStatus.PROMOTED, ev.reason
    assert world.registry.current_version("socketed") == "v0003"
    assert world.registry.card("socketed", "v0003").parent_version == "v0001"
    assert up.iteration == 1


def test_background_failure_in_the_real_trainer_is_surfaced(world: World) -> None:
    up = perception_updater(world.buffer, world.registry, world.store, threshold=3)
    good = world.samples(2)
    lost = Sample("socketed", "insert:000000000000000000000000", (1.0,), RULE, "t9")
    up.submit([*good, lost])
    with pytest.raises(UpdateFailedError, match="is not in the store") as info:
        up.wait_idle(60.0)
    assert isinstance(info.value.__cause__, KeyError)
    assert info.value.event.status is UpdateStatus.FAILED
    assert world.registry.versions("socketed") == ["v0001"]
    assert world.buffer.count_pending("socketed") == 3


def test_same_seed_same_candidate(tmp_path: Path) -> None:
    weights = []
    for run in range(2):
        w = make_world(tmp_path / str(run), seed=5)
        up = perception_updater(
            w.buffer, w.registry, w.store, threshold=20, cfg=FinetuneConfig(epochs=5), seed=11
        )
        up.submit(w.samples(20))
        assert up.wait_idle(60.0)
        weights.append(w.registry.load("socketed", "v0002").module.state_dict())
        w.close()
    assert all(torch.equal(v, weights[1][k]) for k, v in weights[0].items())
