"""C_v and the paper's capacity table T_DP (the "capacity-only" constraint).

Definitions (C = m·d, the number of coefficients a chunk needs):

* ``C_v`` (V,) int32: for each token id, the number of its raw bytes that are
  not UTF-8 continuation bytes (0x80–0xBF), i.e. the coefficients whose
  character *starts* inside the token.
* ``T_DP`` (B+1, C+1) bool: ``T_DP[i, c]`` is True when a remaining capacity
  of ``c`` coefficients can be filled exactly with at most ``i`` tokens.

The paper's mask at 0-based decode step ``j`` (``j`` tokens emitted, ``acc``
capacity used) allows token ``v`` iff ``acc + C_v ≤ C`` and
``T_DP[B − j − 1, C − acc − C_v]``; EOS only when ``acc == C``. A token's raw
bytes and its C_v come from the tokenizer's byte view
(:mod:`fasttok.tokenizer.vocab`, the one place the C_v rule lives), which
follows the BPE's ByteLevel decoder exactly.
"""

from __future__ import annotations

import numpy as np

from fasttok.errors import InputError
from fasttok.tokenizer.vocab import capacity_from_bytes

__all__ = ["build_dp_table", "capacity_from_bytes", "capacity_per_id", "min_tokens_capacity", "token_bytes"]


def token_bytes(tok) -> list[bytes]:
    """Raw bytes the BPE decoder produces for every token id (index = id), length V (a new list).

    The tokenizer's :meth:`~fasttok.tokenizer.FastTokenizer.id_bytes`; ids
    missing from the vocab get ``b""``.
    """
    return list(tok.id_bytes())


def capacity_per_id(tok) -> np.ndarray:
    """C_v (V,) int32 for a :class:`fasttok.tokenizer.FastTokenizer`: its :meth:`capacity_per_id`."""
    return tok.capacity_per_id()


def build_dp_table(C_v: np.ndarray, B: int, C: int) -> np.ndarray:
    """The paper's T_DP (B+1, C+1) bool, built the vectorized way.

    First the exact-step table ``T'[i, c]`` (capacity ``c`` filled with exactly
    ``i`` tokens), one step per row from the distinct C_v values (a single
    gather per row, no loop over tokens), then ``T = cumulative OR over i``.
    """
    if B < 0 or C < 0:
        raise InputError(f"B and C must be non-negative, got B={B}, C={C}")
    values = np.unique(np.asarray(C_v, dtype=np.int64))
    values = values[values <= C]
    exact = np.zeros((B + 1, C + 1), dtype=bool)
    exact[0, 0] = True
    if values.size and B > 0:
        pad = int(values.max())
        # column index into [False]*pad + row: remaining c reached from c - value
        idx = pad + np.arange(C + 1)[None, :] - values[:, None]  # (D, C+1)
        padded = np.zeros(pad + C + 1, dtype=bool)
        for i in range(1, B + 1):
            padded[pad:] = exact[i - 1]
            exact[i] = padded[idx].any(axis=0)
    return np.logical_or.accumulate(exact, axis=0)


def min_tokens_capacity(C_v: np.ndarray, C: int) -> int | None:
    """Fewest tokens whose C_v sum to exactly ``C`` (None if impossible): the smallest feasible B."""
    values = np.unique(np.asarray(C_v, dtype=np.int64))
    values = values[(values > 0) & (values <= C)]
    if C == 0:
        return 0
    if values.size == 0:
        return None
    big = np.iinfo(np.int64).max // 4
    best = np.full(C + 1, big, dtype=np.int64)
    best[0] = 0
    # one relaxation per token count: at most C rounds, each vectorized over (D, C+1)
    idx = np.arange(C + 1)[None, :] - values[:, None]
    ok = idx >= 0
    for _ in range(C):
        cand = np.where(ok, best[np.clip(idx, 0, None)] + 1, big).min(axis=0)
        new = np.minimum(best, cand)
        if np.array_equal(new, best):
            break
        best = new
    return None if best[C] >= big else int(best[C])
