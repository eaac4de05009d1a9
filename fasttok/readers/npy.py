"""The ``.npy`` reader: a single (T, d) episode (no rate: ``--fps`` gives one)."""

from __future__ import annotations

from pathlib import Path
from typing import Iterator

import numpy as np

from fasttok.episodes import Episodes
from fasttok.errors import SourceError
from fasttok.readers import ReaderSpec, ReadOptions
from fasttok.readers.arraytools import (
    _refuse_empty,
    select_dims,
)
from fasttok.readers.finite import NonFinite


def _open_npy(path: Path, options: ReadOptions) -> Episodes:
    try:
        arr = np.load(path, mmap_mode="r", allow_pickle=False)
    except (ValueError, EOFError, OSError) as exc:  # EOFError: an empty or cut file
        why = str(exc) or "the file is empty or cut short"
        raise SourceError(f"cannot read {path} as .npy: {why}", hint="write it with numpy.save") from None
    if arr.ndim != 2:
        raise SourceError(
            f"{path}: shape {arr.shape}, expected one (T, d) episode",
            hint="save a 2-D array (a[:, None] for one dimension), or several episodes as .npz",
        )
    if not (np.issubdtype(arr.dtype, np.number) or arr.dtype == np.bool_):
        raise SourceError(f"{path}: holds {arr.dtype}, not numbers")
    t, d = arr.shape
    _refuse_empty(path, [t])
    idx, names = select_dims(options.dims, d, [f"a{i}" for i in range(d)], str(path))
    del arr

    def factory() -> Iterator[np.ndarray]:
        a = np.load(path, allow_pickle=False).astype(np.float64, copy=False)
        yield a if idx is None else a[:, idx]

    nonfinite = NonFinite(str(path), options.strict)
    for a in factory():
        nonfinite.check(a, 0)
    ep = Episodes(
        source=str(path), fps=None, dim_names=names, iter_factory=factory,
        n_episodes=1, n_steps=int(t), format="npy", episode_labels=(0,),
    )
    return nonfinite.finish(ep)


SPEC = ReaderSpec("npy", lambda p: p.is_file() and p.suffix == ".npy", _open_npy, ".npy (one (T, d) episode)")
