"""Growing column buffers that spill to a temporary file, so big logs stay in bounded memory.

A :class:`Spool` collects fixed-size blocks of rows. Up to ``spill_rows`` rows
it keeps them in memory; past that it writes every block to an anonymous
temporary file and finally returns a read-only ``np.memmap`` of it (the file
is unlinked at once, the mapping keeps it alive until the array is dropped).
Memory-mapped pages are file-backed, so the OS can evict them: reading a
DROID-sized log (≈ 27M steps × 8 dims, 1.7 GB of float64) does not need 1.7 GB
of RAM.
"""

from __future__ import annotations

import os
import tempfile
from typing import BinaryIO

import numpy as np

DEFAULT_SPILL_BYTES = 256 << 20  # keep up to 256 MiB per column in memory


class Spool:
    """Rows of shape ``row_shape`` and ``dtype``, appended block by block."""

    def __init__(self, row_shape: tuple[int, ...], dtype, spill_bytes: int = DEFAULT_SPILL_BYTES) -> None:
        self.row_shape = tuple(row_shape)
        self.dtype = np.dtype(dtype)
        row_bytes = max(1, int(np.prod(self.row_shape, dtype=np.int64)) * self.dtype.itemsize)
        self.spill_rows = max(1, spill_bytes // row_bytes)
        self.n_rows = 0
        self._blocks: list[np.ndarray] = []
        self._file: BinaryIO | None = None
        self._path: str | None = None

    @property
    def spilled(self) -> bool:
        return self._file is not None

    def append(self, block: np.ndarray) -> None:
        """Add rows (n, *row_shape); the block is copied or written, so it may be reused."""
        if len(block) == 0:
            return
        if self._file is None and self.n_rows + len(block) > self.spill_rows:
            fd, self._path = tempfile.mkstemp(prefix="fasttok-spool-", suffix=".bin")
            self._file = os.fdopen(fd, "wb")
            for b in self._blocks:
                b.tofile(self._file)
            self._blocks = []
        if self._file is not None:
            np.ascontiguousarray(block, dtype=self.dtype).tofile(self._file)
        else:
            self._blocks.append(np.array(block, dtype=self.dtype))
        self.n_rows += len(block)

    def finish(self) -> np.ndarray:
        """All rows as one array (in memory, or a read-only memmap once spilled)."""
        shape = (self.n_rows, *self.row_shape)
        if self._file is None:
            if not self._blocks:
                return np.empty(shape, dtype=self.dtype)
            return np.concatenate(self._blocks) if len(self._blocks) > 1 else self._blocks[0]
        self._file.close()
        assert self._path is not None
        try:
            if self.n_rows == 0:
                return np.empty(shape, dtype=self.dtype)
            return np.memmap(self._path, dtype=self.dtype, mode="r", shape=shape)
        finally:
            os.unlink(self._path)  # the mapping keeps the data until the array is released
            self._file = None


def take_rows(values: np.ndarray, index: np.ndarray, *, block_rows: int = 1 << 16,
              spill_bytes: int | None = None) -> np.ndarray:
    """``values[index]`` (rows gathered in ``index`` order) in bounded memory.

    ``values``: (n, *row) array, possibly a ``np.memmap``; ``index``: (m,)
    integer row numbers. A small in-memory ``values`` is fancy-indexed at once.
    A memmap, or a result larger than ``spill_bytes`` (default
    :data:`DEFAULT_SPILL_BYTES`, read at call time), is gathered ``block_rows``
    rows at a time into a :class:`Spool`, so at most one block of rows (plus
    the spool's in-memory limit) is held in RAM; the result is then itself a
    memmap once it spills. Returns an (m, *row) array of ``values.dtype``.
    """
    limit = DEFAULT_SPILL_BYTES if spill_bytes is None else spill_bytes
    index = np.asarray(index)
    row_bytes = max(1, int(np.prod(values.shape[1:], dtype=np.int64)) * values.dtype.itemsize)
    if not isinstance(values, np.memmap) and len(index) * row_bytes <= limit:
        return values[index]
    out = Spool(values.shape[1:], values.dtype, limit)
    for a in range(0, len(index), block_rows):
        out.append(values[index[a : a + block_rows]])
    return out.finish()
