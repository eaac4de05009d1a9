"""Fixed-layout CDR messages decoded with numpy: a template message, proven, then one array operation per chunk.

Robot command topics repeat one message shape: a ``Float64MultiArray`` with
the same layout and length, a ``JointState`` with the same names. For such
messages, the values an :class:`~fasttok.readers.extract.Extractor` reads are
one contiguous little-endian float64 (or float32) window of the payload, and
the header stamp is an (int32 sec, uint32 nanosec) window; every other byte is
the same in every message.

:func:`find_layout` learns this from one template payload, using the
reference decoder (rosbags / ``mcap_ros2``) as the judge: the template's row
must appear exactly once in its bytes, and a copy of the template with probe
values written into those windows must decode, through the reference, to
exactly the probe values (so the windows map to the row positionally, in
order). :func:`decode_rows` then accepts a block of payloads only when each
has the template's length and equals it byte for byte outside the windows —
such a payload decodes, by the reference, to the template with its own window
values — and reads the windows with numpy (bit-identical: NaN payloads kept).
Otherwise it returns None and the caller decodes those messages the reference
way. Times are int64 ns.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

_DTYPES = ("<f8", "<f4")


@dataclass(frozen=True)
class Layout:
    """Where a template's values and stamp lie: all in bytes of the payload (CDR encapsulation header included)."""

    template: np.ndarray  # (L,) uint8
    value_at: int
    dtype: str  # "<f8" or "<f4"
    dims: int
    stamp_at: int | None  # the (int32 sec, uint32 nanosec) pair, None when the extractor reads no stamp
    fixed: np.ndarray  # (L,) bool: bytes that must equal the template's

    @property
    def length(self) -> int:
        return int(len(self.template))


def _row(extractor: Any, msg: Any) -> np.ndarray:
    """The (d,) float64 row :func:`~fasttok.readers.assemble.collect` stores for ``msg``."""
    row = np.empty((1, extractor.dims), dtype=np.float64)
    if extractor.fill is not None:
        extractor.fill(row, 0, msg)
    else:
        row[0] = extractor.fn(msg)
    return row[0]


def _unique(hay: bytes, needle: bytes) -> int | None:
    at = hay.find(needle)
    if at < 0 or hay.find(needle, at + 1) >= 0:
        return None
    return at


def find_layout(payload: bytes, decode: Callable[[bytes], Any], extractor: Any) -> Layout | None:
    """The layout of ``payload`` (one message of a CDR channel), or None when it is not provably fixed.

    ``decode``: the reference bytes → message function; ``extractor``: the topic's plan. Costs two reference
    decodes (the template and a probe copy).
    """
    d = int(extractor.dims)
    if d <= 0 or len(payload) < 4 or payload[0] != 0 or payload[1] != 1:  # little-endian plain CDR only
        return None
    try:
        msg = decode(payload)
        row = _row(extractor, msg)
        stamp = extractor.stamp(msg) if extractor.stamp is not None else None
    except Exception:  # noqa: BLE001 - not readable like the plan: the reference path reports it
        return None
    value_at = dtype = None
    for dt in _DTYPES:
        vals = row.astype(dt)
        if not np.array_equal(vals.astype(np.float64).view(np.uint64), row.view(np.uint64)):
            continue
        at = _unique(payload, vals.tobytes())
        if at is not None:
            value_at, dtype = at, dt
            break
    if value_at is None or dtype is None:
        return None
    width = d * np.dtype(dtype).itemsize
    fixed = np.ones(len(payload), dtype=bool)
    fixed[value_at : value_at + width] = False
    stamp_at = None
    if stamp is not None:
        sec, nsec = divmod(int(stamp), 1_000_000_000)
        if not -(1 << 31) <= sec < (1 << 31):
            return None
        at = _unique(payload, np.array([sec], "<i4").tobytes() + np.array([nsec], "<u4").tobytes())
        if at is None or (at < value_at + width and value_at < at + 8):
            return None
        stamp_at = at
        fixed[at : at + 8] = False
    probe = bytearray(payload)
    want = (np.arange(d, dtype=np.float64) * 0.75 + 1234.5).astype(dtype)
    probe[value_at : value_at + width] = want.tobytes()
    want_stamp = 123_456 * 1_000_000_000 + 789
    if stamp_at is not None:
        probe[stamp_at : stamp_at + 8] = np.array([123_456], "<i4").tobytes() + np.array([789], "<u4").tobytes()
    try:
        pmsg = decode(bytes(probe))
        prow = _row(extractor, pmsg)
        pstamp = extractor.stamp(pmsg) if extractor.stamp is not None else None
    except Exception:  # noqa: BLE001 - the windows are not what they seemed
        return None
    if not np.array_equal(prow.view(np.uint64), want.astype(np.float64).view(np.uint64)):
        return None
    if stamp_at is not None and pstamp != want_stamp:
        return None
    return Layout(np.frombuffer(payload, dtype=np.uint8).copy(), value_at, dtype, d, stamp_at, fixed)


def matches(layout: Layout, block: np.ndarray) -> bool:
    """Every payload row of ``block`` ((n, L) uint8) equals the template outside the value and stamp windows."""
    if block.shape[1] != layout.length:
        return False
    diff = block != layout.template
    return not diff[:, layout.fixed].any()


def decode_rows(layout: Layout, block: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
    """(values (n, d) float64, header stamps (n,) int64 ns or None) of a block that :func:`matches` the layout."""
    width = layout.dims * np.dtype(layout.dtype).itemsize
    raw = np.ascontiguousarray(block[:, layout.value_at : layout.value_at + width])
    values = raw.view(layout.dtype).astype(np.float64)
    stamps = None
    if layout.stamp_at is not None:
        s = np.ascontiguousarray(block[:, layout.stamp_at : layout.stamp_at + 8])
        sec = s[:, :4].copy().view("<i4")[:, 0].astype(np.int64)
        nsec = s[:, 4:].copy().view("<u4")[:, 0].astype(np.int64)
        stamps = sec * 1_000_000_000 + nsec
    return values, stamps
