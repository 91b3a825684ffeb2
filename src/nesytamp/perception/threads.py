"""``torch_threads``: torch's intra-op thread count for a block of code in the calling thread.

With torch's OpenMP backend the count belongs to the thread that sets it: another thread's
inference or training is not affected (tests/perception/test_threads.py; a thread starts from
the count last set in the process, taken at its first torch call). It matters for two
reasons. Speed: the task loop's networks are small, and one crop's convolutions split across
threads cost more than they gain (``registry.LoadedModel.forward``). Results: a backward pass
splits its sums by thread, so a fine-tune's weights depend on the thread count in their last
bits (measured: tests/perception/test_threads.py), while these models' forward passes give the
same outputs on one thread as on two (tests/perception/test_registry.py). A model update
therefore runs on a fixed count
(``training.FinetuneConfig.threads``, 1), not on whatever the host or a Ray worker
(``OMP_NUM_THREADS=1``) gives the process.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch


@contextmanager
def torch_threads(n: int | None) -> Iterator[None]:
    """Run the block on ``n`` intra-op threads (None: as the thread is), then give the calling
    thread its count back."""
    before = torch.get_num_threads()
    if n is None or n == before:
        yield
        return
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(before)
