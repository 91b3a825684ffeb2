"""Model registry: versions with lineage, atomic promotion, restart, hot swap under load."""

from __future__ import annotations

import json
import threading

import numpy as np
import pytest
import torch

from nesytamp.perception.checkpoint import CheckpointError
from nesytamp.perception.registry import POINTER_FILE, Candidate, ModelRegistry, NoModelError
from nesytamp.perception.specs import MODEL_SPECS, UnknownModelError
from tests.perception import synth

NAME = "socketed"


def constant_candidate(logit: float, parent: str | None = None) -> Candidate:
    """A socketed classifier whose output is p1 = sigmoid(logit) for every input: all weights
    zero, the last bias (0, logit). Distinct logits make versions tell themselves apart."""
    torch.manual_seed(0)
    state = {k: torch.zeros_like(v) for k, v in MODEL_SPECS[NAME].build().state_dict().items()}
    last_bias = sorted(k for k in state if k.endswith("bias"))[-1]
    state[last_bias] = torch.tensor([0.0, logit])
    return Candidate(NAME, parent, state, training_data_hash=f"{logit}", metrics={"logit": logit})


def _x() -> np.ndarray:
    rec = synth.insert_record(np.random.default_rng(0))
    return MODEL_SPECS[NAME].featurise(*rec.to_arrays())


def test_register_promote_history_and_restart(tmp_path):
    reg = ModelRegistry(tmp_path)
    with pytest.raises(NoModelError, match="nesytamp pretrain"):
        reg.current(NAME)
    v1 = reg.register(constant_candidate(-1.0))
    v2 = reg.register(constant_candidate(2.0, parent=v1))
    assert (v1, v2) == ("v0001", "v0002")
    assert reg.versions(NAME) == [v1, v2]
    reg.promote(NAME, v2)
    served = reg.current(NAME)
    assert served.version == v2 and not served.module.training
    assert served.proba(_x())[1] == pytest.approx(1 / (1 + np.exp(-2.0)))
    assert [c.version for c in reg.history(NAME)] == [v2, v1]
    assert reg.history(NAME)[0].parent_version == v1

    restarted = ModelRegistry(tmp_path)
    assert restarted.current_version(NAME) == v2
    assert restarted.current(NAME).proba(_x())[1] == pytest.approx(served.proba(_x())[1])
    assert json.loads((tmp_path / NAME / POINTER_FILE).read_text())["version"] == v2


def test_unknown_parent_and_unknown_model_are_errors(tmp_path):
    reg = ModelRegistry(tmp_path)
    with pytest.raises(CheckpointError, match="parent 'v0007' is not a version"):
        reg.register(constant_candidate(0.0, parent="v0007"))
    with pytest.raises(
        UnknownModelError, match=r"unknown perception model 'gripper_open'; known: "
    ):
        reg.versions("gripper_open")


def test_promoting_a_corrupt_version_keeps_serving_the_old_one(tmp_path):
    reg = ModelRegistry(tmp_path)
    v1 = reg.register(constant_candidate(1.0))
    reg.promote(NAME, v1)
    v2 = reg.register(constant_candidate(3.0, parent=v1))
    weights = tmp_path / NAME / v2 / "weights.safetensors"
    weights.write_bytes(weights.read_bytes()[:-7])
    with pytest.raises(CheckpointError):
        reg.promote(NAME, v2)
    assert reg.current(NAME).version == v1
    assert ModelRegistry(tmp_path).current_version(NAME) == v1


def test_candidate_can_be_scored_before_registration(tmp_path):
    cand = constant_candidate(-3.0)
    lm = cand.loaded(MODEL_SPECS[NAME])
    assert lm.version == "candidate"
    assert lm.proba(_x())[1] == pytest.approx(1 / (1 + np.exp(3.0)))


def test_swap_under_concurrent_inference_never_serves_a_partial_model(tmp_path):
    """Readers run inference while a writer registers and promotes 40 versions. Every output
    must be exactly the constant of the version the reader was handed."""
    reg = ModelRegistry(tmp_path)
    logits = {}
    v = reg.register(constant_candidate(0.0))
    logits[v] = 0.0
    reg.promote(NAME, v)
    x = _x()
    errors: list[str] = []
    seen: set[str] = set()
    stop = threading.Event()
    n_inferences = [0]

    def reader() -> None:
        while not stop.is_set():
            try:
                model = reg.current(NAME)
                p1 = float(model.proba(x)[1])
                want = 1 / (1 + np.exp(-logits[model.version]))
                if abs(p1 - want) > 1e-6:
                    errors.append(f"{model.version}: p1={p1}, expected {want}")
                seen.add(model.version)
                n_inferences[0] += 1
            except Exception as exc:  # any exception is a failure of the swap
                errors.append(repr(exc))

    threads = [threading.Thread(target=reader) for _ in range(3)]
    for t in threads:
        t.start()
    parent = v
    for i in range(1, 41):
        logit = float(i % 9 - 4) + i / 100
        cand = constant_candidate(logit, parent=parent)
        v = reg.register(cand)
        logits[v] = logit
        reg.promote(NAME, v)
        parent = v
    stop.set()
    for t in threads:
        t.join()
    assert errors == []
    assert n_inferences[0] > 40
    assert len(seen) > 1  # readers did observe swaps
    assert reg.current(NAME).version == "v0041"
    assert len(reg.history(NAME)) == 41


@pytest.mark.parametrize("name", sorted(MODEL_SPECS))
def test_a_small_batch_runs_on_one_thread_with_the_same_outputs(name):
    from nesytamp.perception import registry

    spec = MODEL_SPECS[name]
    torch.manual_seed(1)
    candidate = Candidate(name, None, spec.build().state_dict(), training_data_hash="t")
    loaded = candidate.loaded(spec)
    x = torch.randn(registry.SMALL_BATCH, *spec.input_shape)
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    try:
        with torch.inference_mode():
            on_two = loaded.module(x).double().numpy()
            one_on_two = loaded.module(x[:1]).double().numpy()[0]
        seen = []
        real = torch.set_num_threads
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(torch, "set_num_threads", lambda n: (seen.append(n), real(n))[1])
            out = loaded.forward(x)
            single = loaded.forward(x[0])
        assert seen == [1, 2, 1, 2]  # one thread for the pass, the caller's count after it
        assert torch.get_num_threads() == 2
        assert out.tobytes() == on_two.tobytes()
        assert single.tobytes() == one_on_two.tobytes()
    finally:
        torch.set_num_threads(before)
