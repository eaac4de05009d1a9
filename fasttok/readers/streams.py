"""What a topic's message pattern says before it is timed: re-sent duplicates, interleaved streams, publishers.

* :func:`resent_duplicates`: a message with the same stamp (header stamp when
  every message has one, else log time) and the same values as an earlier one
  is a re-send; its row is dropped and counted.
* :func:`interleave_evidence`: the numbers that show more than one stream on
  one topic (two publishers, e.g. teleop at 50 Hz plus a safety node at
  10 Hz): header stamps that go back in log-time order, and extra messages
  inside a regular period (an inter-arrival time under 0.75 × the median
  period followed by one that completes it — one publisher's jitter instead
  makes a short and a long interval adding up to *two* periods).
* :func:`publisher_summary`: counts and rates per publisher where the log
  records one (ROS1 ``callerid``).

Times are int64 nanoseconds in; the texts print milliseconds and Hz.
"""

from __future__ import annotations

from typing import Any, Sequence

import numpy as np

SHORT = 0.75
"""An inter-arrival time under this × the median period is short."""
COMPLETES = 0.15
"""A short interval plus the next complete the period when within this × the period of it."""
MIN_EXTRA = 3
MIN_EXTRA_SHARE = 0.01
"""Extra messages are reported from this many, and this share of the intervals, on."""


def resent_duplicates(values: np.ndarray, stamps: np.ndarray) -> np.ndarray:
    """Indices (K,) of messages repeating an earlier message's stamp and values (the earlier is kept).

    ``values`` (T, d), ``stamps`` (T,) int64 ns. Among messages with one stamp
    each is compared with the one before it in message order; NaN never equals.
    Only rows that share a stamp are read, so a memory-mapped ``values`` is not copied.
    """
    s = np.asarray(stamps)
    if len(s) < 2:
        return np.zeros(0, dtype=np.int64)
    order = np.argsort(s, kind="stable")
    ss = s[order]
    same = np.flatnonzero(ss[1:] == ss[:-1])
    if len(same) == 0:
        return np.zeros(0, dtype=np.int64)
    a, b = order[same], order[same + 1]
    equal = np.all(np.asarray(values[a]) == np.asarray(values[b]), axis=1)
    return np.sort(b[equal]).astype(np.int64)


def interleave_evidence(log_ns: np.ndarray, header_ns: np.ndarray | None) -> dict[str, Any] | None:
    """The numbers showing interleaved streams on one topic, or None when they show one regular stream.

    Returns {"stamps_back", "intervals", "period_ms", "extra_messages",
    "extra_spacing_ms", "text"}; ``text`` states the evidence (no advice).
    """
    t = np.sort(np.asarray(log_ns, dtype=np.int64), kind="stable")
    order = np.argsort(np.asarray(log_ns, dtype=np.int64), kind="stable")
    d = np.diff(t).astype(np.float64)
    back = 0
    if header_ns is not None and len(header_ns) == len(t):
        h = np.asarray(header_ns, dtype=np.int64)[order]
        if np.all(h > 0):
            back = int(np.count_nonzero(np.diff(h) < 0))
    n = len(d)
    extra_idx = np.zeros(0, dtype=np.int64)
    period = float(np.median(d)) if n else 0.0
    if n >= 10 and period > 0:
        pair = d[:-1] + d[1:]
        match = (d[:-1] < SHORT * period) & (np.abs(pair - period) <= COMPLETES * period)
        hits = np.flatnonzero(match)
        keep: list[int] = []
        for i in hits:  # non-overlapping: a message closes at most one split period
            if not keep or i > keep[-1] + 1:
                keep.append(int(i))
        extra_idx = np.asarray(keep, dtype=np.int64) + 1  # the message inside the period
    k = len(extra_idx)
    show_extra = k >= MIN_EXTRA and k >= MIN_EXTRA_SHARE * n
    show_back = back >= MIN_EXTRA and back >= MIN_EXTRA_SHARE * n
    if not (show_extra or show_back):
        return None
    parts = []
    if back:
        parts.append(f"header stamps go back {back} time(s) in log-time order")
    spacing = None
    if show_extra:
        extra_t = t[extra_idx]
        spacing = float(np.median(np.diff(extra_t))) if k > 1 else None
        text = (f"the median inter-arrival time is {period / 1e6:.1f} ms ({1e9 / period:.4g} Hz) and {k} of "
                f"{len(t)} messages fall inside such a period (an interval under {SHORT:g} × it that the next "
                f"interval completes)")
        if spacing:
            text += f", one every {spacing / 1e6:.1f} ms at the median ({1e9 / spacing:.4g} Hz)"
        parts.append(text)
    return {"stamps_back": back, "intervals": n, "period_ms": period / 1e6, "extra_messages": k,
            "extra_spacing_ms": spacing / 1e6 if spacing else None, "text": "; ".join(parts)}


def publisher_summary(pub_index: np.ndarray, log_ns: np.ndarray, names: Sequence[str]) -> list[dict[str, Any]]:
    """[{"name", "n_messages", "rate_hz"}] per publisher, most messages first.

    ``pub_index`` (N,) index into ``names`` per message, ``log_ns`` (N,) its
    log time; the rate is 1 / the median period of that publisher's messages
    (None with fewer than 2).
    """
    idx = np.asarray(pub_index)
    t = np.asarray(log_ns, dtype=np.int64)
    out: list[dict[str, Any]] = []
    for k, name in enumerate(names):
        tk = np.sort(t[idx == k])
        d = np.diff(tk)
        med = float(np.median(d)) if len(d) else 0.0
        out.append({"name": name, "n_messages": int(len(tk)), "rate_hz": (1e9 / med) if med > 0 else None})
    out.sort(key=lambda r: (-int(r["n_messages"]), str(r["name"])))
    return out


def publisher_text(pubs: Sequence[dict[str, Any]]) -> str:
    """``/teleop 500 msgs at 50 Hz, /safety 100 msgs at 10 Hz``."""
    return ", ".join(f"{p['name']} {p['n_messages']} msgs" + (f" at {p['rate_hz']:.4g} Hz" if p["rate_hz"] else "")
                     for p in pubs)
