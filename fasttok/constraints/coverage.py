"""How many real chunks fit in B tokens: the share of canonical encodings of length ≤ B.

The paper picks B to cover 99 % of chunks (B = 11 on LIBERO, B = 20 on
DROID with FAST+ at 400 ms). :func:`token_lengths` normalizes the episodes
(with the tokenizer's ``norm_stats`` when it has them, else exact quantile
statistics of the source), cuts (m, d) chunks that never cross episode
boundaries, encodes them and records each encoding's length and Σ C_v
(which must equal m·d for every canonical encoding).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Iterable

import numpy as np

from fasttok.chunks import batched, normalized_windows
from fasttok.constraints.capacity import capacity_per_id
from fasttok.errors import InputError


@dataclass
class CoverageReport:
    """Token lengths of the canonical encodings of real chunks.

    ``length_counts[L]`` = number of chunks encoded in exactly L tokens.
    ``capacity_mismatches``: chunks whose Σ C_v ≠ m·d (0 for a sound C_v).
    ``not_admitted``: chunks of length ≤ B that the exact constraint would
    refuse (0 by construction; filled by :func:`check_admitted`).
    """

    n_chunks: int
    horizon_steps: int
    action_dim: int
    length_counts: np.ndarray
    clamped_coefficients: int = 0
    normalization_clipped: int = 0
    capacity_mismatches: int = 0
    nonfinite_chunks_dropped: int = 0
    norm_source: str = "tokenizer"
    not_admitted: int | None = None
    lengths: np.ndarray | None = field(default=None, repr=False)
    sequences: list[list[int]] | None = field(default=None, repr=False)

    def share(self, B: int) -> float:
        """Fraction of chunks whose encoding has at most B tokens."""
        if self.n_chunks == 0:
            return float("nan")
        return float(self.length_counts[: max(0, int(B)) + 1].sum() / self.n_chunks)

    def smallest_B(self, p: float) -> int:
        """Smallest B covering at least a fraction ``p`` of the chunks."""
        if not 0.0 < p <= 1.0:
            raise InputError(f"--auto-B needs a coverage in (0, 1], got {p}")
        if self.n_chunks == 0:
            raise InputError("no chunks to measure coverage on", hint="check the horizon against the episode lengths")
        cum = np.cumsum(self.length_counts)
        need = math.ceil(p * self.n_chunks - 1e-9)
        return int(np.searchsorted(cum, need, side="left"))

    def quantile(self, q: float) -> int:
        return self.smallest_B(q)

    def to_dict(self, B: int | None = None) -> dict[str, Any]:
        out: dict[str, Any] = {
            "n_chunks": self.n_chunks,
            "horizon_steps": self.horizon_steps,
            "action_dim": self.action_dim,
            "max_tokens": int(np.flatnonzero(self.length_counts).max()) if self.n_chunks else None,
            "suggested_B": {str(p): self.smallest_B(p) for p in (0.9, 0.95, 0.99, 1.0)} if self.n_chunks else {},
            "capacity_mismatches": self.capacity_mismatches,
            "clipped": {"normalization": self.normalization_clipped, "coefficients": self.clamped_coefficients},
            "nonfinite_chunks_dropped": self.nonfinite_chunks_dropped,
            "norm_source": self.norm_source,
        }
        if B is not None:
            out["B"] = int(B)
            out["share_within_B"] = self.share(B)
        if self.not_admitted is not None:
            out["not_admitted"] = self.not_admitted
        return out


def token_lengths(
    tok,
    episodes: Iterable[np.ndarray],
    horizon_steps: int,
    *,
    action_dim: int | None = None,
    norm_stats: Any = None,
    stride: int = 1,
    keep_sequences: bool = False,
) -> CoverageReport:
    """Encode every (m, d) window of ``episodes`` (robot units, (T_i, d) each) and count token lengths.

    ``norm_stats``: a :class:`fasttok.normalize.NormStats`; defaults to the
    tokenizer's, else exact quantile statistics of ``episodes`` (iterated
    twice, so pass a re-iterable such as :class:`fasttok.episodes.Episodes`
    or a list).
    """
    from fasttok.normalize import compute_norm_stats

    norm_source = "tokenizer"
    if norm_stats is None:
        norm_stats = getattr(tok, "norm_stats", None)
    if norm_stats is None:
        episodes = episodes if hasattr(episodes, "__len__") or hasattr(episodes, "iter_factory") else list(episodes)
        norm_stats = compute_norm_stats(episodes)
        norm_source = "source (exact quantiles)"
    C_v = capacity_per_id(tok).astype(np.int64)
    C = None
    counts = np.zeros(1, dtype=np.int64)
    n = clamped = clipped = mismatches = 0
    all_lengths: list[np.ndarray] = []
    kept: list[list[int]] = []

    dropped = 0

    def windows() -> Iterable[np.ndarray]:
        """Normalized windows per episode; windows holding NaN/inf are dropped (never stitched across them)."""
        nonlocal clipped, dropped
        for ep in episodes:
            a = np.asarray(ep, dtype=np.float64)
            if a.ndim != 2 or a.shape[0] < int(horizon_steps):
                continue
            w, c, drop = normalized_windows(a, int(horizon_steps), stride, norm_stats.normalize)
            clipped += c
            dropped += drop
            yield w

    for batch in batched(windows()):
        d = batch.shape[2]
        if action_dim is not None and d != action_dim:
            raise InputError(f"the source has {d} action dimension(s), the tables need {action_dim}", hint="use --dims or --action-dim")
        C = int(horizon_steps) * d
        seqs, report = tok.encode_with_report(batch)
        clamped += report.clamped
        lengths = np.fromiter((len(s) for s in seqs), dtype=np.int64, count=len(seqs))
        flat = np.fromiter((t for s in seqs for t in s), dtype=np.int64, count=int(lengths.sum()))
        sums = np.add.reduceat(C_v[flat], np.cumsum(lengths) - lengths) if flat.size else np.zeros(len(seqs), np.int64)
        sums[lengths == 0] = 0
        mismatches += int((sums != C).sum())
        if lengths.size:
            top = int(lengths.max())
            if top >= counts.size:
                counts = np.pad(counts, (0, top + 1 - counts.size))
            counts += np.bincount(lengths, minlength=counts.size)
        n += len(seqs)
        all_lengths.append(lengths)
        if keep_sequences:
            kept.extend(seqs)
    d_out = action_dim if action_dim is not None else (norm_stats.dim if hasattr(norm_stats, "dim") else 0)
    return CoverageReport(
        n_chunks=n,
        horizon_steps=int(horizon_steps),
        action_dim=int(d_out),
        length_counts=counts,
        clamped_coefficients=clamped,
        normalization_clipped=clipped,
        capacity_mismatches=mismatches,
        nonfinite_chunks_dropped=dropped,
        norm_source=norm_source,
        lengths=np.concatenate(all_lengths) if all_lengths else np.zeros(0, np.int64),
        sequences=kept if keep_sequences else None,
    )


def check_admitted(report: CoverageReport, tables, max_check: int = 200_000) -> int:
    """Count canonical encodings of length ≤ B that ``tables`` (in its mode) would refuse; stores it on the report.

    Needs ``report.sequences`` (``keep_sequences=True``); checks at most
    ``max_check`` distinct sequences.
    """
    if report.sequences is None:
        raise InputError("the coverage report kept no sequences (use keep_sequences=True)")
    unique = {tuple(s) for s in report.sequences if len(s) <= tables.B}
    seqs = [list(s) for s in list(unique)[:max_check]]
    refused = int((~tables.admits(seqs)).sum()) if seqs else 0
    report.not_admitted = refused
    return refused
