"""The ``.npy`` reader: a single (T, d) episode (no rate: ``--fps`` gives one).

The array is memory-mapped through its header offset
(:func:`fasttok.readers.rowfile.npy_array`), never loaded whole: a file cut
short is refused when opened (one line), and float64 rows are read-only
views of the mapping.
"""

from __future__ import annotations

from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from fasttok.episodes import Episodes
from fasttok.errors import SourceError
from fasttok.readers import ReaderSpec, ReadOptions
from fasttok.readers.arraytools import (
    _refuse_empty,
    select_dims,
)
from fasttok.readers.finite import NonFinite
from fasttok.readers.rowfile import CHECK_BLOCK_ROWS, iter_blocks, npy_array


def _open_npy(path: Path, options: ReadOptions, positions: Sequence[int] | None = None) -> Episodes:
    """The one episode of a ``.npy`` (``positions``: a shard, which can only be ``[0]``)."""
    arr = npy_array(path)
    if len(arr.shape) != 2:
        raise SourceError(
            f"{path}: shape {arr.shape}, expected one (T, d) episode",
            hint="save a 2-D array (a[:, None] for one dimension), or several episodes as .npz",
        )
    if not (np.issubdtype(arr.dtype, np.number) or arr.dtype == np.bool_):
        raise SourceError(f"{path}: holds {arr.dtype}, not numbers")
    t, d = arr.shape
    _refuse_empty(path, [t])
    if positions is not None and list(positions) != [0]:
        raise SourceError(f"{path}: holds one episode (position 0), not positions {list(positions)[:5]}")
    idx, names = select_dims(options.dims, d, [f"a{i}" for i in range(d)], str(path))

    def factory() -> Iterator[np.ndarray]:
        return arr.iter_ranges([(0, t)], idx)

    def blocks(max_rows: int) -> Iterator[tuple[int, np.ndarray]]:
        return iter_blocks(arr.iter_ranges, [(0, t)], max_rows, idx)

    nonfinite = NonFinite(str(path), options.strict)
    for _, a in blocks(CHECK_BLOCK_ROWS):  # a window at a time: a long episode is never in memory whole
        nonfinite.check(a, 0)
    ep = Episodes(
        source=str(path), fps=None, dim_names=names, iter_factory=factory, block_factory=blocks,
        n_episodes=1, n_steps=int(t), format="npy", episode_labels=(0,),
        metadata={} if positions is None else {"subset": "shard"},
    )
    return nonfinite.finish(ep)


SPEC = ReaderSpec("npy", lambda p: p.is_file() and p.suffix == ".npy", _open_npy, ".npy (one (T, d) episode)",
                  open_subset=_open_npy)
