"""An exact decodability automaton: UTF-8 decoding state × allowed code points.

Counting lead bytes (C_v) is not enough for byte-level BPE: a lead byte
followed by an ASCII byte, a stray continuation byte, an overlong form or a
character outside the coefficient range all decode to U+FFFD or to a wrong
coefficient. This module builds the smallest-state automaton we need to rule
them out exactly.

A state is ``(k, intervals)``: ``k`` continuation bytes are still pending, and
the ``6·k`` payload bits they will carry must land in one of ``intervals``
(half-open-free, inclusive ``(lo, hi)`` pairs within ``[0, 64**k − 1]``), so
that the finished code point is allowed. ``IDLE = (0, ())`` (index 0) is "no
character pending"; ``DEAD`` (the last index) is the sink for any byte
sequence that can no longer decode to allowed characters only. Blocks that are
wholly allowed collapse into one state per ``k``, so the state count stays
small (a handful for FAST+).

The allowed code points are ``[a, b]`` (the tokenizer's coefficient range
minus ``min_token``) without the surrogates U+D800–DFFF and without U+FFFD
(which ``decode`` treats as a failure). Well-formedness (no overlongs, no
C0/C1/F5–FF, nothing above U+10FFFF) follows from intersecting each lead
byte's block with the code points of its encoded length.

Per token the automaton is compiled into ``next_state`` (V, S): the state
after feeding the token's bytes from each state. Every transition that does
not reach DEAD starts exactly ``C_v`` characters, so capacity and automaton
compose: a sequence is decodable iff it ends in IDLE with capacity exactly C.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np

from fasttok.errors import InputError

Intervals = tuple[tuple[int, int], ...]
StateKey = tuple[int, Intervals]

IDLE: StateKey = (0, ())
_DEAD_KEY: StateKey = (-1, ())
_LENGTH_RANGES = {1: (0x0, 0x7F), 2: (0x80, 0x7FF), 3: (0x800, 0xFFFF), 4: (0x10000, 0x10FFFF)}
SURROGATES = (0xD800, 0xDFFF)
REPLACEMENT = 0xFFFD
PAD_BYTE = 256
"""Column of :attr:`Utf8RangeAutomaton.byte_table` that leaves every state unchanged (padding)."""


def _intersect(ivs: Sequence[tuple[int, int]], lo: int, hi: int) -> list[tuple[int, int]]:
    out = []
    for a, b in ivs:
        a2, b2 = max(a, lo), min(b, hi)
        if a2 <= b2:
            out.append((a2, b2))
    return out


def _subtract(ivs: Sequence[tuple[int, int]], lo: int, hi: int) -> list[tuple[int, int]]:
    out = []
    for a, b in ivs:
        if b < lo or a > hi:
            out.append((a, b))
            continue
        if a < lo:
            out.append((a, lo - 1))
        if b > hi:
            out.append((hi + 1, b))
    return out


def allowed_code_points(code_lo: int, code_hi: int) -> list[tuple[int, int]]:
    """Code points a coefficient character may take: [code_lo, code_hi] minus surrogates and U+FFFD."""
    if code_lo > code_hi:
        return []
    ivs = [(max(0, code_lo), min(0x10FFFF, code_hi))]
    ivs = _subtract(ivs, *SURROGATES)
    ivs = _subtract(ivs, REPLACEMENT, REPLACEMENT)
    return [iv for iv in ivs if iv[0] <= iv[1]]


@dataclass
class Utf8RangeAutomaton:
    """The byte-level automaton for one allowed code-point set.

    ``states``: the state keys (index 0 IDLE, index S−1 DEAD).
    ``byte_table`` (S, 257) int32: next state per byte value; column 256 is
    the identity (padding). ``pending`` (S,) int32: continuation bytes still
    expected in each state (−1 for DEAD).
    """

    code_lo: int
    code_hi: int
    states: list[StateKey]
    byte_table: np.ndarray
    pending: np.ndarray

    @property
    def n_states(self) -> int:
        return len(self.states)

    @property
    def idle(self) -> int:
        return 0

    @property
    def dead(self) -> int:
        return len(self.states) - 1

    @classmethod
    def build(cls, code_lo: int, code_hi: int) -> "Utf8RangeAutomaton":
        """Breadth-first over the states reachable from IDLE by any byte."""
        allowed = allowed_code_points(code_lo, code_hi)
        index: dict[StateKey, int] = {IDLE: 0}
        order: list[StateKey] = [IDLE]
        rows: list[list[StateKey]] = []
        head = 0
        while head < len(order):
            key = order[head]
            head += 1
            row = [_step(key, x, allowed) for x in range(256)]
            for nxt in row:
                if nxt != _DEAD_KEY and nxt not in index:
                    index[nxt] = len(order)
                    order.append(nxt)
            rows.append(row)
        dead = len(order)
        states = order + [_DEAD_KEY]
        table = np.full((dead + 1, 257), dead, dtype=np.int32)
        for i, row in enumerate(rows):
            table[i, :256] = [dead if k == _DEAD_KEY else index[k] for k in row]
        table[:, PAD_BYTE] = np.arange(dead + 1, dtype=np.int32)
        pending = np.array([k for k, _ in order] + [-1], dtype=np.int32)
        return cls(code_lo=code_lo, code_hi=code_hi, states=states, byte_table=table, pending=pending)

    def run(self, data: bytes, state: int = 0) -> int:
        """State after feeding ``data`` from ``state`` (a scalar reference, for tests)."""
        for x in data:
            state = int(self.byte_table[state, x])
        return state

    def compile_tokens(self, raw: Sequence[bytes]) -> np.ndarray:
        """``next_state`` (V, S) int32: the state after each token's bytes, from every state.

        Vectorized over tokens and states; one gather per byte position.
        """
        v = len(raw)
        s = self.n_states
        lengths = np.fromiter((len(b) for b in raw), dtype=np.int64, count=v)
        order = np.argsort(-lengths, kind="stable")  # longest first: active rows form a prefix
        width = int(lengths.max()) if v else 0
        flat = np.frombuffer(b"".join(raw), dtype=np.uint8).astype(np.int64) if width else np.zeros(0, np.int64)
        starts = (np.cumsum(lengths) - lengths)[order]
        sorted_len = lengths[order]
        active = np.searchsorted(-sorted_len, -np.arange(width), side="left")  # rows with length > j
        state = np.broadcast_to(np.arange(s, dtype=np.int64), (v, s)).copy()
        for j in range(width):
            n = int(active[j])
            state[:n] = self.byte_table[state[:n], flat[starts[:n] + j][:, None]]
        out = np.empty_like(state)
        out[order] = state
        state = out
        return state.astype(np.int32)

    def describe(self) -> list[str]:
        """One human line per state (for manifests and debugging)."""
        out = []
        for i, (k, ivs) in enumerate(self.states):
            if i == 0:
                out.append("idle")
            elif i == self.dead:
                out.append("dead")
            else:
                full = ivs == ((0, 64**k - 1),)
                span = "any" if full else ",".join(f"{a:#x}-{b:#x}" for a, b in ivs)
                out.append(f"{k} pending, payload {span}")
        return out


def _step(key: StateKey, x: int, allowed: list[tuple[int, int]]) -> StateKey:
    k, ivs = key
    if k == 0:
        if x < 0x80:
            n, payload = 1, x
        elif 0xC0 <= x < 0xE0:
            n, payload = 2, x & 0x1F
        elif 0xE0 <= x < 0xF0:
            n, payload = 3, x & 0x0F
        elif 0xF0 <= x < 0xF8:
            n, payload = 4, x & 0x07
        else:
            return _DEAD_KEY
        rest = n - 1
        base = payload << (6 * rest)
        lo_len, hi_len = _LENGTH_RANGES[n]
        sub = _intersect(_intersect(allowed, lo_len, hi_len), base, base + 64**rest - 1)
    else:
        if not 0x80 <= x <= 0xBF:
            return _DEAD_KEY
        rest = k - 1
        base = (x & 0x3F) << (6 * rest)
        sub = _intersect(ivs, base, base + 64**rest - 1)
    if not sub:
        return _DEAD_KEY
    if rest == 0:
        return IDLE
    return (rest, tuple((a - base, b - base) for a, b in sub))


def transition_edges(
    next_state: np.ndarray, C_v: np.ndarray, C: int, dead: int
) -> tuple[np.ndarray, np.ndarray]:
    """Distinct token signatures: ``deltas`` (D,) and ``adjacency`` (D, S, S) bool.

    ``adjacency[d, s, t]`` is True when some token moves state ``s`` to ``t``
    (t not DEAD) while adding ``deltas[d]`` ≤ C coefficients. The finishing DP
    runs over these, not over V.
    """
    v, s = next_state.shape
    cv = np.asarray(C_v, dtype=np.int64)
    src = np.broadcast_to(np.arange(s), (v, s)).ravel()
    dst = next_state.astype(np.int64).ravel()
    dlt = np.repeat(cv, s)
    keep = (dst != dead) & (dlt <= C)
    src, dst, dlt = src[keep], dst[keep], dlt[keep]
    deltas, d_idx = np.unique(dlt, return_inverse=True)
    adjacency = np.zeros((deltas.size, s, s), dtype=bool)
    adjacency[d_idx, src, dst] = True
    return deltas, adjacency


def finish_steps(
    next_state: np.ndarray,
    C_v: np.ndarray,
    C: int,
    *,
    idle: int,
    dead: int,
    max_steps: int,
) -> np.ndarray:
    """Fewest tokens that finish from (state s, remaining capacity r): (S, C+1) int32, −1 if not within ``max_steps``.

    "Finish" = reach IDLE with remaining capacity 0. Backward breadth-first
    DP, one vectorized step per token count over the distinct signatures of
    :func:`transition_edges`; stops early once nothing new is reached.
    """
    if C < 0:
        raise InputError(f"capacity must be non-negative, got {C}")
    s = next_state.shape[1]
    deltas, adjacency = transition_edges(next_state, C_v, C, dead)
    dist = np.full((s, C + 1), -1, dtype=np.int32)
    reached = np.zeros((s, C + 1), dtype=bool)
    reached[idle, 0] = True
    dist[reached] = 0
    if deltas.size == 0:
        return dist
    pad = int(deltas.max())
    n_d = deltas.size
    # A[s, d*S + t]: from s, a token of signature (d, t) exists
    a_flat = adjacency.transpose(1, 0, 2).reshape(s, n_d * s).astype(np.float32)
    col = pad + np.arange(C + 1)[None, :] - deltas[:, None]  # (D, C+1) into the padded row
    padded = np.zeros((s, pad + C + 1), dtype=np.float32)
    for i in range(1, max_steps + 1):
        padded[:, pad:] = reached
        shifted = padded[:, col]  # (S_t, D, C+1): reached[t, r - delta_d]
        stacked = shifted.transpose(1, 0, 2).reshape(n_d * s, C + 1)
        new = reached | ((a_flat @ stacked) > 0)
        fresh = new & ~reached
        if not fresh.any():
            break
        dist[fresh] = i
        reached = new
    return dist


def finish_table(dist: np.ndarray, B: int) -> np.ndarray:
    """F (B+1, S, C+1) bool: ``F[i, s, r]`` = can finish within ``i`` tokens from (s, r)."""
    i = np.arange(B + 1, dtype=np.int32)[:, None, None]
    return (dist[None] >= 0) & (dist[None] <= i)
