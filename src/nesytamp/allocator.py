"""A fixed malloc mmap threshold, so a long run's memory stays flat across model updates.

glibc's malloc serves a request of at least ``M_MMAP_THRESHOLD`` bytes (128 KiB at start) with
its own ``mmap``, returned to the system on ``free``. But the threshold is dynamic: freeing such
a block raises the threshold to that block's size (up to 32 MiB). A fine-tune frees many
activation and gradient tensors of a few MiB, so after the first update blocks of that size come
from the heap instead, which fragments: each later update leaves a few tens of MB of free but
unreturnable heap behind (measured: docs/reliability.md, "Memory across updates").

Setting the threshold explicitly turns the dynamic adjustment off. It is done where a process
starts: the ``nesytamp`` command's entry (``nesytamp.cli.main``), each batch run as a Ray worker
(or the local batch) starts it (``experiments.batch.execute_run``), and a program that uses the
Python API calls ``fix_mmap_threshold()`` itself, first (README.md shows it). The Makefile sets
nothing; ``MALLOC_MMAP_THRESHOLD_=131072`` in the environment does the same from process start.
On a C library other than glibc nothing is changed and the call says so.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import platform
import threading

MMAP_THRESHOLD_BYTES = 128 * 1024
"""glibc's initial threshold, kept: large tensors are mmapped and given back when freed."""

_M_MMAP_THRESHOLD = -3  # mallopt parameter number, glibc's <malloc.h>
_lock = threading.Lock()
_done: bool | None = None


def fix_mmap_threshold(nbytes: int = MMAP_THRESHOLD_BYTES) -> bool:
    """Fix glibc's mmap threshold at ``nbytes`` for this process; True if it was set (now or
    by an earlier call), False on a C library without ``mallopt``. Idempotent."""
    global _done
    if isinstance(nbytes, bool) or not isinstance(nbytes, int) or not 0 < nbytes <= 32 << 20:
        raise ValueError(f"mmap threshold must be an int in (0, 32 MiB], got {nbytes!r}")
    with _lock:
        if _done is not None:
            return _done
        if platform.libc_ver()[0] != "glibc":
            _done = False
            return _done
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        libc.mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
        libc.mallopt.restype = ctypes.c_int
        _done = bool(libc.mallopt(_M_MMAP_THRESHOLD, nbytes))  # 1 on success
        return _done
