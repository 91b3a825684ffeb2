"""The fixed mmap threshold: without it glibc serves a large block from the heap once a block of
that size was freed (the dynamic threshold); with it, large blocks stay mmapped (returned to the
system on free). Each case runs in a fresh interpreter: the setting is process-wide."""

from __future__ import annotations

import platform
import subprocess
import sys

import pytest

from nesytamp.allocator import fix_mmap_threshold

pytestmark = pytest.mark.skipif(platform.libc_ver()[0] != "glibc", reason="glibc's malloc only")

# Allocate 8 MiB, free it, allocate 8 MiB again: print how many mmapped blocks hold it.
PROBE = """
import ctypes, sys
{setup}
NAMES = "arena ordblks smblks hblks hblkhd usmblks fsmblks uordblks fordblks keepcost"
class MI2(ctypes.Structure):
    _fields_ = [(n, ctypes.c_size_t) for n in NAMES.split()]
libc = ctypes.CDLL("libc.so.6")
libc.mallinfo2.restype = MI2
libc.malloc.restype = ctypes.c_void_p
libc.free.argtypes = (ctypes.c_void_p,)
before = libc.mallinfo2().hblks
libc.free(libc.malloc(8 << 20))
p = libc.malloc(8 << 20)
print(libc.mallinfo2().hblks - before)
libc.free(p)
"""


def _mmapped_after_reuse(setup: str) -> int:
    code = PROBE.format(setup=setup)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return int(out.stdout.strip())


def test_dynamic_threshold_moves_a_freed_size_to_the_heap_and_the_fix_keeps_it_mmapped():
    assert _mmapped_after_reuse("") == 0  # glibc's default: the second block is heap
    fixed = "from nesytamp.allocator import fix_mmap_threshold; assert fix_mmap_threshold()"
    assert _mmapped_after_reuse(fixed) == 1


def test_bad_threshold_is_refused():
    for bad in (0, -1, 64 << 20, 1.5, True):
        with pytest.raises(ValueError, match="mmap threshold"):
            fix_mmap_threshold(bad)
