"""What encoding and decoding return besides ids and actions: :class:`EncodeReport`, :class:`DecodeResult`."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np


@dataclass
class EncodeReport:
    """What one encode call clamped or found out of range (returned by ``encode_with_report``)."""

    n_chunks: int = 0
    n_coefficients: int = 0
    below_min: int = 0
    """coefficients below the range's low end (the reference clips these to min_token silently)."""
    above_max: int = 0
    """coefficients above the range's high end (the reference encodes them unseen)."""
    surrogates: int = 0
    """coefficients whose character falls in U+D800–U+DFFF (the reference raises TypeError)."""
    clamped_chunks: int = 0
    lost_bytes: int = 0
    """bytes the BPE dropped because the vocab has no symbol for them (counted with on_lost_bytes="count")."""
    lost_chunks: int = 0
    """chunks that lost at least one byte: they decode to fewer than H·d coefficients or to U+FFFD."""

    @property
    def clamped(self) -> int:
        return self.below_min + self.above_max + self.surrogates

    def to_dict(self) -> dict[str, int]:
        return {**asdict(self), "clamped": self.clamped}


@dataclass
class DecodeResult:
    """Decoded chunks.

    ``actions`` (N, H, d) normalized actions; rows whose ``valid`` is False are
    zeros (the documented fallback) and ``reasons`` says why each failed.
    ``coefficients`` (N, H, d) holds the quantized integer coefficients.
    """

    actions: np.ndarray
    valid: np.ndarray
    reasons: list[str | None] = field(default_factory=list)
    coefficients: np.ndarray | None = None

    @property
    def n_invalid(self) -> int:
        return int((~self.valid).sum())
