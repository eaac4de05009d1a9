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
bytes come from :func:`token_bytes`, which follows the BPE's ByteLevel decoder
exactly.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from fasttok.bytelevel import unicode_to_bytes
from fasttok.errors import InputError


def token_bytes(tok) -> list[bytes]:
    """Raw bytes the BPE decoder produces for every token id (index = id), length V.

    Follows the ``ByteLevel`` decoder of ``tokenizers`` exactly: a vocab entry
    whose characters are all in the byte-level alphabet becomes those bytes;
    an entry with *any* character outside the alphabet is emitted as the UTF-8
    encoding of the whole entry (the decoder falls back per token, not per
    character). For entries made only of mapped characters, or only of
    unmapped ones, this equals :func:`fasttok.bytelevel.entry_bytes`.
    Ids missing from the vocab (holes) get ``b""``.
    """
    inverse = unicode_to_bytes()
    bpe = tok.bpe
    vocab = bpe.get_vocab(with_added_tokens=True)
    size = max(int(tok.vocab_size), (max(vocab.values()) + 1) if vocab else 0)
    out: list[bytes] = [b""] * size
    for entry, idx in vocab.items():
        mapped = [inverse.get(ch) for ch in entry]
        if all(b is not None for b in mapped):
            out[idx] = bytes(mapped)  # type: ignore[arg-type]
        else:
            out[idx] = entry.encode("utf-8", "surrogatepass")
    return out


def capacity_from_bytes(raw: Sequence[bytes]) -> np.ndarray:
    """C_v (V,) int32 from raw token bytes: the count of bytes outside 0x80–0xBF (vectorized)."""
    lengths = np.fromiter((len(b) for b in raw), dtype=np.int64, count=len(raw))
    if lengths.sum() == 0:
        return np.zeros(len(raw), dtype=np.int32)
    flat = np.frombuffer(b"".join(raw), dtype=np.uint8)
    lead = ((flat < 0x80) | (flat > 0xBF)).astype(np.int64)
    csum = np.concatenate([[0], np.cumsum(lead)])
    ends = np.cumsum(lengths)
    return (csum[ends] - csum[ends - lengths]).astype(np.int32)


def capacity_per_id(tok) -> np.ndarray:
    """C_v (V,) int32 for a :class:`fasttok.tokenizer.FastTokenizer` (decoder-faithful bytes)."""
    return capacity_from_bytes(token_bytes(tok))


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
