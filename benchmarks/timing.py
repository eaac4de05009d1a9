"""The benchmarks' one timing loop: best wall-clock seconds of a few runs (load and cache effects shrink it)."""

from __future__ import annotations

import time
from typing import Callable, TypeVar

T = TypeVar("T")


def best_of(fn: Callable[[], T], repeat: int = 3) -> tuple[float, T]:
    """(the best wall seconds over ``repeat`` runs of ``fn()``, at least one, the last run's result)."""
    best = float("inf")
    out = fn_result = None
    for _ in range(max(1, int(repeat))):
        t0 = time.perf_counter()
        fn_result = fn()
        best = min(best, time.perf_counter() - t0)
        out = fn_result
    return best, out  # type: ignore[return-value]  # set by the first run
