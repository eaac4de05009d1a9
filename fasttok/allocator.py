"""Keep a training process's large buffers in glibc's heap instead of mapping them afresh every step.

XLA's CPU runtime allocates and frees its ≈ 100 MB temporary buffer once per jitted training step. With
glibc's defaults each such block is ``mmap``-ed, so every step faults all its pages in again (8M minor
faults and a third of the process CPU as system time in a 300-step ``small`` finetune). One arena, no
``mmap`` for large blocks and a high trim threshold let the freed block be reused as it is: the same
losses bit for bit, 8–28 % less process CPU, 0.1–0.25 GB more peak RSS (``benchmarks/finetune.py
--malloc-ab``). :func:`tune_for_training` sets that through ``mallopt`` at run time; it must run before
the threads that would create more arenas (call it before importing JAX). The ``fasttok finetune``
console command calls it first thing; in-process calls (``fasttok_cli.app.main(argv)``) do not, since
the setting stays with the process: it keeps freed memory for reuse instead of returning it.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

# mallopt parameters (glibc malloc.h)
M_TRIM_THRESHOLD, M_TOP_PAD, M_MMAP_MAX, M_ARENA_MAX = -1, -2, -4, -8
SETTINGS = ((M_ARENA_MAX, 1), (M_MMAP_MAX, 0), (M_TRIM_THRESHOLD, 2**31 - 1), (M_TOP_PAD, 256 << 20))
OPT_OUT = "FASTTOK_MALLOC_TUNE"
"""Set to ``0`` to leave the allocator alone (e.g. to compare, or where memory is tighter than CPU)."""


def tune_for_training() -> bool:
    """Apply :data:`SETTINGS` with glibc's ``mallopt``; True when all were set.

    A no-op (False) off Linux/glibc, when ``FASTTOK_MALLOC_TUNE=0``, or when the user already tunes malloc
    through any ``MALLOC_*`` environment variable (theirs win).
    """
    if not sys.platform.startswith("linux") or os.environ.get(OPT_OUT, "1") == "0":
        return False
    if any(k.startswith("MALLOC_") for k in os.environ):
        return False
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        mallopt = libc.mallopt
    except (OSError, AttributeError):  # musl and others: no mallopt
        return False
    mallopt.argtypes, mallopt.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
    return all(mallopt(param, value) == 1 for param, value in SETTINGS)
