"""Helpers shared by the array readers (npz, npy, parquet) and the LeRobot reader.

:func:`natural_key` (``episode_2`` before ``episode_10``), :func:`arrow_to_2d`
(an arrow column → (N, w) float64), :func:`select_dims` (``--dims`` → indices
and names), :func:`_refuse_empty` (a source of zero steps is an error).
"""

from __future__ import annotations

import re
from typing import Any, Sequence

import numpy as np

from fasttok.errors import SourceError

DEFAULT_KEYS = ("action",)
"""The feature/column read as actions when ``--key`` is not given."""


def natural_key(text: str) -> list[Any]:
    """Sort key that orders embedded integers numerically (``ep2`` < ``ep10``)."""
    return [int(part) if part.isdigit() else part for part in re.split(r"(\d+)", text)]


def arrow_to_2d(column: Any, name: str, where: str = "") -> np.ndarray:
    """A pyarrow (chunked) array → (n_rows, k) float64.

    Accepts ``list``, ``large_list``, ``fixed_size_list`` (nested lists are
    flattened row-major) and scalar numeric columns (k = 1). Raises
    :class:`SourceError` for nulls, non-numeric values or rows of varying
    length.
    """
    import pyarrow as pa
    import pyarrow.compute as pc

    arr = column.combine_chunks() if isinstance(column, pa.ChunkedArray) else column
    n = len(arr)
    where_txt = f" in {where}" if where else ""
    if arr.null_count:
        raise SourceError(f"column '{name}'{where_txt} has {arr.null_count} null row(s)", hint="fill or drop them first")
    width = 1
    values = arr
    while pa.types.is_list(values.type) or pa.types.is_large_list(values.type) or pa.types.is_fixed_size_list(values.type):
        if pa.types.is_fixed_size_list(values.type):
            k = values.type.list_size
        else:
            lengths = pc.list_value_length(values).to_numpy(zero_copy_only=False)
            if lengths.size and (lengths.min() != lengths.max()):
                raise SourceError(
                    f"column '{name}'{where_txt} has rows of varying dimension "
                    f"({int(lengths.min())}..{int(lengths.max())} values)",
                    hint="every row of an action column must have the same length",
                )
            k = int(lengths[0]) if lengths.size else 0
        values = values.flatten()
        if values.null_count:
            raise SourceError(f"column '{name}'{where_txt} has null values inside its lists", hint="fill or drop them first")
        width *= k
    t = values.type
    if not (pa.types.is_floating(t) or pa.types.is_integer(t) or pa.types.is_boolean(t)):
        raise SourceError(f"column '{name}'{where_txt} holds {t}, not numbers", hint="choose a numeric column with --key")
    flat = values.to_numpy(zero_copy_only=False).astype(np.float64, copy=False)
    if n == 0:
        return np.zeros((0, width), dtype=np.float64)
    return flat.reshape(n, width)


def select_dims(dims: Sequence[int] | None, d: int, names: list[str], what: str) -> tuple[np.ndarray | None, list[str]]:
    """Validate ``dims`` against dimension ``d``; return (index array or None, selected names)."""
    if dims is None:
        return None, list(names)
    idx = np.asarray(list(dims), dtype=np.int64)
    bad = [int(i) for i in idx if i < 0 or i >= d]
    if bad:
        raise SourceError(
            f"--dims selects {bad} but {what} has {d} dimension(s) (0..{d - 1})",
            hint=f"use indices in 0:{d}, e.g. --dims 0:{d}",
        )
    return idx, [names[i] for i in idx]


def _refuse_empty(path: Any, lengths: Sequence[int]) -> None:
    """SourceError for a source whose episodes hold zero steps in total."""
    if int(sum(int(n) for n in lengths)) == 0:
        n = len(lengths)
        raise SourceError(
            f"{path} holds no steps (empty dataset: {n} episode(s) of 0 steps)",
            hint="record or export some data first",
        )
