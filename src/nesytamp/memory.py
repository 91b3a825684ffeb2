"""Keep the C heap from growing with every background update (glibc only).

glibc's malloc gives each new thread that allocates under contention an arena of its own (up
to 8 per core) and keeps what an arena once held. Every continual update runs on a new thread
(``learning.updater``) and fine-tunes with torch, so each update could leave a new arena at its
peak behind: in a 160-task improved-mode run with 9 updates, RSS grew 125 MB after the first
update with the default arenas and 19 MB with at most 2 (``MALLOC_ARENA_MAX=2``), and the
2,000-task long run climbed ~290 MB over its first 15 updates, then stayed flat
(docs/reliability.md). Capping the arenas keeps the heap bounded whatever the number of updates.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os

M_ARENA_MAX = -8  # glibc's mallopt parameter number (malloc.h)
DEFAULT_ARENAS = 2


def limit_malloc_arenas(n: int = DEFAULT_ARENAS) -> bool:
    """Cap glibc's malloc arenas at ``n`` for the rest of the process (arenas already made stay).

    Call it before the threads whose allocations it should bound are started. A
    ``MALLOC_ARENA_MAX`` set in the environment is the user's choice and is left alone. Returns
    True when the cap is in force (set here or by the environment), False where the C library
    has no ``mallopt`` (not glibc): nothing is changed there.
    """
    if n < 1:
        raise ValueError(f"limit_malloc_arenas: n must be >= 1, got {n}")
    if os.environ.get("MALLOC_ARENA_MAX"):
        return True
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    except OSError:
        return False
    mallopt = getattr(libc, "mallopt", None)
    if mallopt is None:
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    mallopt.restype = ctypes.c_int
    return mallopt(M_ARENA_MAX, n) == 1
