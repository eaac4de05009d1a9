"""The benchmarks' timing helpers: best wall-clock seconds of a few runs, a paced loop, the load line."""

from __future__ import annotations

import os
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


def load_line() -> str:
    """``load average (1, 5, 15 min): …`` for a benchmark's first and last line (timings are indicative under load)."""
    return f"load average (1, 5, 15 min): {', '.join(f'{x:.2f}' for x in os.getloadavg())}"


class Pacer:
    """A loop paced at ``period`` seconds: :meth:`wait` sleeps to the next deadline (a sleep, never a spin: a
    spinning loop holds the GIL other threads need) and says whether the period overran; a late period is not
    made up by shortening the next."""

    def __init__(self, period: float) -> None:
        self.period = float(period)
        self.deadline = time.perf_counter() + self.period
        self.overruns = 0

    def wait(self) -> bool:
        now = time.perf_counter()
        late = now > self.deadline
        if late:
            self.overruns += 1
            self.deadline = now
        else:
            time.sleep(self.deadline - now)
        self.deadline += self.period
        return late
