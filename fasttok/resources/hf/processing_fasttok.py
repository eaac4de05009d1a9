"""FAST action processor for ``transformers.AutoProcessor`` (written by fasttok).

fasttok copies this file into every tokenizer directory it saves, and
``processor_config.json`` points at it through ``auto_map``, so the directory
loads the way ``physical-intelligence/fast`` does::

    from transformers import AutoProcessor
    proc = AutoProcessor.from_pretrained(directory, trust_remote_code=True)
    ids = proc(chunks)                      # chunks (N, H, d) in [-1, 1] → N lists of ids
    actions = proc.decode(ids, time_horizon=H, action_dim=d)   # → (N, H, d)

It needs numpy, scipy and transformers only (fasttok need not be installed)
and gives the same ids and actions as ``fasttok.FastTokenizer.encode`` /
``decode``: orthonormal DCT-II over time, ``round(scale · coefficient)``,
coefficients outside the tokenizer's range clamped into it, one character
``chr(q − min_token)`` per coefficient (frequency by frequency, all d dims of
one frequency together), then the byte-level BPE of ``tokenizer.json``.
Decoding inverts it; a sequence that does not decode to exactly H·d valid
in-range coefficients gives a chunk of zeros (``return_valid=True`` says which).
Shapes: H time steps (control steps, not seconds), d action dimensions.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np
import scipy.fft
from transformers import ProcessorMixin

# Kept equal to fasttok.tokenizer.COEF_BOUND_MARGIN (this module cannot import fasttok; a test compares them).
_COEF_BOUND_MARGIN = 1e-5

SURROGATE_LO, SURROGATE_HI = 0xD800, 0xDFFF
REPLACEMENT_CHAR = 0xFFFD


class FasttokActionProcessor(ProcessorMixin):
    """A FAST tokenizer: BPE (the ``tokenizer``) plus the config's quantization keys."""

    def __init__(
        self,
        tokenizer: Any,
        scale: float = 10.0,
        min_token: int = 0,
        max_token: int | None = None,
        min_coefficient: int | None = None,
        time_horizon: int | None = None,
        action_dim: int | None = None,
        vocab_size: int | None = None,
    ) -> None:
        self.scale = scale
        self.min_token = int(min_token)
        self.max_token = None if max_token is None else int(max_token)
        self.min_coefficient = None if min_coefficient is None else int(min_coefficient)
        self.time_horizon = None if time_horizon is None else int(time_horizon)
        self.action_dim = None if action_dim is None else int(action_dim)
        super().__init__(tokenizer)
        self.vocab_size = int(vocab_size) if vocab_size is not None else len(self.tokenizer)

    # -------------------------------------------------------------- range
    def coef_range(self, horizon: int) -> tuple[int, int]:
        """Inclusive [lo, hi] of the quantized coefficients this tokenizer accepts at ``horizon`` steps.

        ``[max(min_token, min_coefficient), max_token]`` when the config has
        ``max_token``; otherwise |q| ≤ ⌊scale·√H + ½ + margin⌋ (the orthonormal DCT-II bound for
        inputs in [-1, 1], rounded half up with fasttok's relative margin) and q ≥ min_token.
        """
        if self.max_token is not None:
            low = self.min_token if self.min_coefficient is None else max(self.min_token, self.min_coefficient)
            return low, self.max_token
        x = float(self.scale) * math.sqrt(int(horizon))
        bound = int(math.floor(x + 0.5 + _COEF_BOUND_MARGIN * max(1.0, x)))
        return max(self.min_token, -bound), max(self.min_token, bound)

    # -------------------------------------------------------------- encode
    def __call__(self, action_chunk: Any) -> list[list[int]]:
        """Normalized chunks (N, H, d), or one (H, d), in [-1, 1] → one list of token ids per chunk."""
        x = np.asarray(action_chunk)
        if x.ndim == 2:
            x = x[None]
        if x.ndim != 3:
            raise ValueError(f"action chunks must be (N, H, d) or (H, d), got shape {x.shape}")
        if not np.issubdtype(x.dtype, np.floating):
            x = x.astype(np.float64)
        if not np.isfinite(x).all():
            raise ValueError("the action chunks hold NaN or inf")
        n, h, d = x.shape
        if n == 0:
            return []
        q = np.around(scipy.fft.dct(x, axis=1, norm="ortho") * self.scale).astype(np.int64)
        lo, hi = self.coef_range(h)
        codes = np.maximum(np.clip(q.reshape(n, h * d), lo, hi) - self.min_token, 0)
        if ((codes >= SURROGATE_LO) & (codes <= SURROGATE_HI)).any():
            raise ValueError("a coefficient maps to a UTF-16 surrogate character, which no tokenizer can encode")
        strings = ["".join(map(chr, row)) for row in codes.tolist()]
        encoded = self.tokenizer.backend_tokenizer.encode_batch(strings, add_special_tokens=False)
        return [list(e.ids) for e in encoded]

    # -------------------------------------------------------------- decode
    def decode(
        self,
        tokens: Sequence[Sequence[int]] | Sequence[int] | np.ndarray,
        *,
        time_horizon: int | None = None,
        action_dim: int | None = None,
        return_valid: bool = False,
    ) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
        """Token id lists → (N, H, d) normalized actions (float64); invalid sequences give zeros.

        ``time_horizon``/``action_dim`` default to the config's. With
        ``return_valid`` also returns the (N,) bool array of valid rows.
        """
        h = self.time_horizon if time_horizon is None else int(time_horizon)
        d = self.action_dim if action_dim is None else int(action_dim)
        if h is None or d is None:
            raise ValueError("decoding needs time_horizon and action_dim (pass them, or set them in the config)")
        seqs = _as_sequences(tokens)
        n, length = len(seqs), h * d
        lo, hi = self.coef_range(h)
        vocab = len(self.tokenizer)
        in_vocab = [not s or (min(s) >= 0 and max(s) < vocab) for s in seqs]
        texts = self.tokenizer.backend_tokenizer.decode_batch(
            [s if ok else [] for s, ok in zip(seqs, in_vocab)], skip_special_tokens=False
        )
        coefs = np.zeros((n, length), dtype=np.int64)
        valid = np.zeros(n, dtype=bool)
        for i, (text, ok) in enumerate(zip(texts, in_vocab)):
            if not ok or len(text) != length:
                continue
            codes = np.fromiter(map(ord, text), dtype=np.int64, count=length)
            q = codes + self.min_token
            if (codes == REPLACEMENT_CHAR).any() or (q < lo).any() or (q > hi).any():
                continue
            coefs[i] = q
            valid[i] = True
        actions = np.zeros((n, h, d), dtype=np.float64)
        if valid.any():
            actions[valid] = scipy.fft.idct(coefs[valid].reshape(-1, h, d) / float(self.scale), axis=1, norm="ortho")
        return (actions, valid) if return_valid else actions


def _as_sequences(tokens: Any) -> list[list[int]]:
    """One flat id list, a list of id lists, or a 1-D/2-D array → a list of int lists."""
    if isinstance(tokens, np.ndarray):
        return [tokens.tolist()] if tokens.ndim == 1 else [row.tolist() for row in tokens]
    tokens = list(tokens)
    if tokens and isinstance(tokens[0], (int, np.integer)):
        return [[int(t) for t in tokens]]
    return [[int(t) for t in s] for s in tokens]
