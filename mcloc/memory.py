"""Keep freed heap memory in the process instead of handing it back to the kernel at once (glibc only).

glibc's malloc returns the top of its heap to the kernel whenever more than ``M_TRIM_THRESHOLD`` bytes
(dynamically about twice the largest freed block) lie free there. A numpy loop whose temporaries are a
megabyte or more (a 16 x 100 x 100 float64 map is 1.28 MB) then gets fresh pages for every temporary and
pays a page fault for each 4 KiB of them; on this project's virtual machine that tripled the time of a
belief's normalization check (``perf/malloc_trim.py``). Fixed, larger thresholds keep that memory for reuse.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import platform

M_TRIM_THRESHOLD = -1
M_MMAP_THRESHOLD = -3

TRIM_BYTES = 256 << 20
"""Free memory kept at the top of the heap before glibc trims it."""
MMAP_BYTES = 32 << 20
"""Blocks at least this large are mapped on their own (and unmapped when freed); glibc's largest setting."""


@functools.cache
def _libc() -> ctypes.CDLL | None:
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return None
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    except OSError:
        return None


@functools.cache
def keep_freed_memory() -> bool:
    """Set glibc's trim and mmap thresholds for this process (and the processes it forks afterwards);
    True where they were set, False where the C library is not glibc. Idempotent."""
    libc = _libc()
    return libc is not None and bool(libc.mallopt(M_MMAP_THRESHOLD, MMAP_BYTES)) \
        and bool(libc.mallopt(M_TRIM_THRESHOLD, TRIM_BYTES))


def release_free_memory() -> bool:
    """Hand the heap's free pages back to the kernel now (``malloc_trim(0)``, glibc only); True where some
    were released.

    Called just before a fork: pages still mapped then are shared copy-on-write with the child, and each
    one the parent reuses afterwards is copied on its first write (a page fault and 4 KiB copied); pages
    released are mapped afresh instead, once, and then kept (:func:`keep_freed_memory`)."""
    libc = _libc()
    return bool(libc is not None and libc.malloc_trim(0))
