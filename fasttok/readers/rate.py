"""Control-rate detection from message timestamps.

Timestamps come in seconds (float64) or integer nanoseconds (int64); every
function here converts to float64 seconds first. The pipeline for one log:

1. :func:`choose_stamps` picks header stamps when every message has one and
   they are non-decreasing, else the log (receive) time.
2. :func:`clean_timestamps` sorts (stable) when the sequence is not monotonic
   and drops exact duplicate timestamps (the first message at a time wins).
3. :func:`estimate_rate` reports the median-diff rate and the count/span rate,
   snaps to a standard rate within 2 % (else to the nearest integer Hz within
   2 %, with a warning that says so, so 90, 300 or 333 Hz logs get a whole
   number of steps per 400 ms), warns when the two disagree by more than 2 %,
   and splits the sequence into segments at gaps longer than
   ``gap_factor`` × the median period.

:func:`analyze` runs 2–3 and returns a :class:`RateEstimate` plus the index
array (into the original order) of the kept, sorted samples.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

STANDARD_RATES_HZ: tuple[float, ...] = (
    1, 2, 5, 10, 15, 20, 25, 30, 40, 50, 60, 80, 100, 120, 125, 200, 250, 400, 500, 1000,
)
"""Rates (Hz) a detected rate snaps to when within ``SNAP_TOLERANCE``."""

SNAP_TOLERANCE = 0.02
"""Relative tolerance for snapping and for the two estimates to agree."""


@dataclass
class RateEstimate:
    """What the timestamps of one log say about its control rate.

    ``fps``: the chosen rate in Hz (None with fewer than 2 distinct stamps).
    ``fps_source``: a printable sentence on how it was found.
    ``median_rate_hz``: 1 / median period within segments.
    ``count_rate_hz``: (samples − 1) / span, summed over segments (gaps excluded).
    ``snapped``: ``fps`` is a standard rate, or the nearest integer Hz, within 2 % of an estimate.
    ``snapped_to``: ``"standard"`` or ``"integer"`` when snapped, else None.
    ``n_gaps``: splits made at gaps (segments − 1).
    ``n_duplicates``: samples dropped for repeating the previous timestamp.
    ``n_nonmonotonic``: places where a stamp is earlier than its predecessor.
    ``segments``: [start, stop) sample indices into the cleaned sequence.
    ``period_s``: the median period in seconds.
    """

    fps: float | None
    fps_source: str
    median_rate_hz: float | None
    count_rate_hz: float | None
    snapped: bool
    n_gaps: int
    n_duplicates: int
    n_nonmonotonic: int
    warnings: list[str] = field(default_factory=list)
    segments: list[tuple[int, int]] = field(default_factory=list)
    period_s: float | None = None
    snapped_to: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        d = asdict(self)
        d["segments"] = [list(s) for s in self.segments]
        return d


def to_seconds(stamps: np.ndarray) -> np.ndarray:
    """(N,) float64 seconds from (N,) float seconds or integer nanoseconds."""
    a = np.asarray(stamps)
    if a.dtype.kind in "iu":
        return a.astype(np.float64) * 1e-9
    return a.astype(np.float64, copy=False)


def choose_stamps(
    header_ns: np.ndarray | None, log_ns: np.ndarray
) -> tuple[np.ndarray, str, list[str]]:
    """Pick the timestamps to time a topic by: (stamps (N,) int64 ns, label, warnings).

    Header stamps win when present on every message (non-zero) and
    non-decreasing; otherwise log time is used (with a warning when header
    stamps were there but unusable).
    """
    warnings: list[str] = []
    log_ns = np.asarray(log_ns, dtype=np.int64)
    if header_ns is not None and len(header_ns) == len(log_ns) and len(log_ns) > 0:
        h = np.asarray(header_ns, dtype=np.int64)
        if np.all(h > 0):
            if np.all(np.diff(h) >= 0):
                return h, "header stamps", warnings
            warnings.append("header stamps are not monotonic; timing by log time instead")
    return log_ns, "log time", warnings


def clean_timestamps(stamps: np.ndarray) -> tuple[np.ndarray, int, int]:
    """Sort and de-duplicate: (index (M,) int64 into ``stamps``, n_duplicates, n_nonmonotonic).

    ``stamps[index]`` is strictly increasing. The sort is stable, so among equal
    stamps the first in the original order is kept.
    """
    t = np.asarray(stamps)
    n = len(t)
    if n == 0:
        return np.zeros(0, dtype=np.int64), 0, 0
    d = np.diff(t)
    n_nonmono = int(np.count_nonzero(d < 0))
    order = np.argsort(t, kind="stable") if n_nonmono else np.arange(n, dtype=np.int64)
    ts = t[order]
    keep = np.ones(n, dtype=bool)
    keep[1:] = ts[1:] != ts[:-1]
    n_dup = int(n - np.count_nonzero(keep))
    return order[keep].astype(np.int64, copy=False), n_dup, n_nonmono


def snap_rate(rate_hz: float, tolerance: float = SNAP_TOLERANCE) -> float | None:
    """The standard rate within ``tolerance`` (relative) of ``rate_hz``, or None."""
    best = min(STANDARD_RATES_HZ, key=lambda r: abs(rate_hz - r) / r)
    return float(best) if abs(rate_hz - best) / best <= tolerance else None


def snap_integer(rate_hz: float, tolerance: float = SNAP_TOLERANCE) -> float | None:
    """The nearest whole number of Hz when within ``tolerance`` (relative) of ``rate_hz``, or None."""
    nearest = round(rate_hz)
    return float(nearest) if nearest >= 1 and abs(rate_hz - nearest) / nearest <= tolerance else None


def estimate_rate(
    stamps_s: np.ndarray,
    *,
    gap_factor: float = 5.0,
    source: str = "timestamps",
    n_duplicates: int = 0,
    n_nonmonotonic: int = 0,
) -> RateEstimate:
    """Estimate the rate of strictly increasing (N,) stamps in seconds and split at gaps.

    A gap is a period longer than ``gap_factor`` × the median period; each gap
    starts a new segment. ``source`` names the stamps in ``fps_source``.
    """
    t = to_seconds(stamps_s)
    n = len(t)
    warnings: list[str] = []
    if n < 2:
        warnings.append(f"only {n} timestamp(s) on the topic: the control rate is unknown (pass --fps)")
        return RateEstimate(None, "unknown", None, None, False, 0, n_duplicates, n_nonmonotonic,
                            warnings, [(0, n)] if n else [], None)
    d = np.diff(t)
    period = float(np.median(d))
    if not period > 0:
        warnings.append("timestamps do not advance: the control rate is unknown (pass --fps)")
        return RateEstimate(None, "unknown", None, None, False, 0, n_duplicates, n_nonmonotonic,
                            warnings, [(0, n)], None)
    gap_at = np.flatnonzero(d > gap_factor * period)  # gap between sample i and i+1
    starts = np.concatenate([[0], gap_at + 1])
    stops = np.concatenate([gap_at + 1, [n]])
    segments = [(int(a), int(b)) for a, b in zip(starts, stops)]
    inner = np.ones(n - 1, dtype=bool)
    inner[gap_at] = False
    if inner.any():
        period = float(np.median(d[inner]))
        count_rate = float(np.count_nonzero(inner) / d[inner].sum())
    else:  # every period is a "gap" (cannot happen with a median threshold, kept for safety)
        count_rate = 1.0 / period
    median_rate = 1.0 / period

    snapped_to = snap_rate(median_rate)
    basis = "median period"
    if snapped_to is None:
        snapped_to = snap_rate(count_rate)
        basis = "count/span"
    snap_kind = "standard" if snapped_to is not None else None
    if snapped_to is None:
        snapped_to, basis = snap_integer(median_rate), "median period"
        snap_kind = "integer" if snapped_to is not None else None
    if snapped_to is not None:
        fps = snapped_to
        measured = f"1/median period = {median_rate:.4g} Hz" if basis == "median period" else f"count/span = {count_rate:.4g} Hz"
        if snap_kind == "integer":
            how = f"{source}, {measured}, not a standard rate: snapped to the nearest integer, {fps:g} Hz"
            warnings.append(f"{measured} ({source}) is not a standard rate; using the nearest integer rate, "
                            f"{fps:g} Hz (pass --fps to set the rate)")
        else:
            how = f"{source}, {measured}, snapped to {fps:g} Hz"
    else:
        fps = float(f"{median_rate:.6g}")
        how = f"{source}, 1/median period = {fps:g} Hz (no standard or integer rate within 2 %)"
    if abs(median_rate - count_rate) / max(median_rate, count_rate) > SNAP_TOLERANCE:
        warnings.append(
            f"rate estimates disagree: 1/median period = {median_rate:.4g} Hz, "
            f"count/span = {count_rate:.4g} Hz (the messages are not evenly spaced); using {fps:g} Hz"
        )
    if n_nonmonotonic:
        warnings.append(f"{n_nonmonotonic} non-monotonic timestamp(s) ({source}): messages sorted by time")
    if n_duplicates:
        warnings.append(f"dropped {n_duplicates} message(s) with a duplicate timestamp ({source})")
    return RateEstimate(
        fps=fps,
        fps_source=how,
        median_rate_hz=median_rate,
        count_rate_hz=count_rate,
        snapped=snapped_to is not None,
        n_gaps=len(segments) - 1,
        n_duplicates=n_duplicates,
        n_nonmonotonic=n_nonmonotonic,
        warnings=warnings,
        segments=segments,
        period_s=period,
        snapped_to=snap_kind,
    )


def analyze(
    stamps: np.ndarray, *, gap_factor: float = 5.0, source: str = "timestamps"
) -> tuple[RateEstimate, np.ndarray]:
    """Clean (sort, de-duplicate) and estimate: (estimate, index (M,) into ``stamps``).

    ``stamps``: (N,) float64 seconds or int64 ns, in message order. The
    estimate's ``segments`` index the cleaned sequence ``stamps[index]``.
    """
    if gap_factor <= 1.0:
        from fasttok.errors import InputError

        raise InputError(f"gap factor must be > 1, got {gap_factor}")
    index, n_dup, n_nonmono = clean_timestamps(np.asarray(stamps))
    est = estimate_rate(
        np.asarray(stamps)[index],
        gap_factor=gap_factor,
        source=source,
        n_duplicates=n_dup,
        n_nonmonotonic=n_nonmono,
    )
    return est, index
