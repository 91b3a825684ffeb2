"""``perception.threads``: a thread count for a block, given back after, the calling thread's
own; and a fine-tune that makes the same weights whatever count its caller runs on."""

from __future__ import annotations

import threading

import numpy as np
import torch

from nesytamp.perception.specs import MODEL_SPECS
from nesytamp.perception.threads import torch_threads
from nesytamp.perception.training import ArrayDataset, FinetuneConfig, train
from tests.perception import synth


def test_the_count_holds_in_the_block_and_is_given_back():
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        with torch_threads(1):
            assert torch.get_num_threads() == 1
        assert torch.get_num_threads() == 2
        with torch_threads(None):
            assert torch.get_num_threads() == 2
        try:
            with torch_threads(1):
                raise KeyError("inside")
        except KeyError:
            pass
        assert torch.get_num_threads() == 2
    finally:
        torch.set_num_threads(before)


def test_another_threads_count_is_its_own():
    before = torch.get_num_threads()
    seen: list[int] = []
    inside, done = threading.Event(), threading.Event()

    def other() -> None:
        # A thread takes the process's last set count at its first torch call (here); after
        # that its count is its own.
        torch.get_num_threads()
        torch.set_num_threads(2)
        inside.set()
        done.wait(10)
        seen.append(torch.get_num_threads())

    try:
        t = threading.Thread(target=other)
        t.start()
        inside.wait(10)
        with torch_threads(1):
            assert torch.get_num_threads() == 1
            done.set()
            t.join(10)
        assert seen == [2]
    finally:
        torch.set_num_threads(before)


def _vision_data(n: int) -> ArrayDataset:
    rng = np.random.default_rng(4)
    spec = MODEL_SPECS["vision_pose"]
    xs = [spec.featurise(*synth.vision_capture(rng).to_arrays()) for _ in range(n)]
    return ArrayDataset(np.stack(xs), rng.normal(0, 1, (n, 5)).astype(np.float32))


def test_a_fine_tune_makes_the_same_weights_on_a_caller_of_any_count():
    # A backward pass splits its sums by thread: unpinned, a caller on 2 threads and one on 1
    # get weights that differ in their last bits. The fine-tune's own count (1) decides.
    data, cfg = _vision_data(32), FinetuneConfig(epochs=2).as_train_config()
    assert cfg.threads == 1
    before = torch.get_num_threads()
    states = []
    try:
        for caller in (2, 1):
            torch.set_num_threads(caller)
            module, _ = train("vision_pose", data, cfg, seed=3)
            assert torch.get_num_threads() == caller
            states.append(module.state_dict())
    finally:
        torch.set_num_threads(before)
    for k, v in states[0].items():
        assert torch.equal(v, states[1][k]), k
