"""A step range of one episode as a source of one episode, for readers that cannot seek inside an episode.

:func:`fasttok.readers.open_steps` uses the reader's own ``open_steps`` where
it has one (``.npy``: only the range's rows are read and checked); otherwise
:func:`cut_steps` cuts the opened episode's blocks to the range (the rows
before it are still read, so a long episode of such a format costs a read of
its prefix per range).
"""

from __future__ import annotations

from dataclasses import replace
from typing import Iterator

import numpy as np

from fasttok.episodes import EpisodeRecord, Episodes
from fasttok.errors import SourceError

_BLOCK_ROWS = 1 << 16
"""Rows per block when the whole range is wanted at once (``iter_factory``)."""


def cut_steps(episodes: Episodes, start: int, end: int) -> Episodes:
    """Rows [start, end) (steps; ``end`` cut at the episode's last step) of the one episode of ``episodes``.

    ``iter_blocks(n)`` yields the episode's own blocks of ``iter_blocks(n)``,
    cut to the range (so a range that starts at a multiple of n has blocks
    of n rows counted from its start). Records carry the same rows of the
    states, and the episode's task and id.
    """
    if episodes.count() != 1:
        raise SourceError(f"{episodes.source}: a step range needs one episode, not {episodes.count()}")
    if not 0 <= start < end:
        raise SourceError(f"{episodes.source}: bad step range [{start}, {end})")

    def blocks(max_rows: int) -> Iterator[tuple[int, np.ndarray]]:
        at = 0
        for _, block in episodes.iter_blocks(max_rows):
            lo, hi = max(start, at), min(end, at + len(block))
            if lo < hi:
                yield 0, block[lo - at : hi - at]
            at += len(block)
            if at >= end:
                break

    def whole() -> Iterator[np.ndarray]:
        parts = [b for _, b in blocks(_BLOCK_ROWS)]
        return iter([np.concatenate(parts) if parts else np.zeros((0, episodes.action_dim))])

    def records() -> Iterator[EpisodeRecord]:
        for rec in episodes.iter_records():
            states = None if rec.states is None else rec.states[start:end]
            yield replace(rec, actions=rec.actions[start:end], states=states)

    total = episodes.episode_lengths[0] if episodes.episode_lengths else None
    n = None if total is None else max(0, min(end, total) - start)
    return replace(episodes, iter_factory=whole, block_factory=blocks, record_factory=records, n_episodes=1,
                   n_steps=n, episode_lengths=None if n is None else (n,), selected=None,
                   metadata={**episodes.metadata, "subset": "steps", "steps": (start, end)})
