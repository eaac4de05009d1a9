"""Readers for plain array files, by format; this module re-exports them under their old names.

:mod:`fasttok.readers.npz`, :mod:`fasttok.readers.npy`, :mod:`fasttok.readers.parquet`;
shared helpers in :mod:`fasttok.readers.arraytools`, the NaN/inf check in
:mod:`fasttok.readers.finite`. None of them records a control rate unless the
file does (``fps`` key of an ``.npz``, ``fps`` schema metadata of a parquet
file): ``Episodes.fps`` is then None and the CLI's ``--fps`` fills it.
"""

from __future__ import annotations

from fasttok.readers.arraytools import (
           DEFAULT_KEYS,
           arrow_to_2d,
           natural_key,
           select_dims,
)
from fasttok.readers.npz import NPZ_CACHE_BYTES, NPZ_RESERVED, NPZ_TASK_KEYS
from fasttok.readers.parquet import iter_parquet_runs, parquet_errors

__all__ = ["DEFAULT_KEYS", "NPZ_CACHE_BYTES", "NPZ_RESERVED", "NPZ_TASK_KEYS", "arrow_to_2d", "iter_parquet_runs",
           "natural_key", "parquet_errors", "select_dims"]
