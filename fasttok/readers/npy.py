"""The ``.npy`` reader: a single (T, d) episode (no rate: ``--fps`` gives one).

A file of at most :data:`SMALL_FILE_BYTES` (an episode of a directory of
many, e.g. DROID's ~350 steps) is read whole with one ``read()``: its header
is parsed by one precompiled pattern (numpy's own parser only for an unusual
header), and its rows are a read-only ``np.frombuffer`` view of the bytes, so
opening costs one ``open`` + ``read`` and no memory map. A larger file is
memory-mapped through its header offset (:func:`fasttok.readers.rowfile.npy_array`)
and never loaded whole. Either way a file cut short is refused when opened
(one line).
"""

from __future__ import annotations

import io
import re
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
from fasttok.readers.rowfile import CHECK_BLOCK_ROWS, StoredArray, iter_blocks, npy_array

SMALL_FILE_BYTES = 4 << 20
"""Files up to this size (bytes) are read whole (one ``read()``); larger ones are memory-mapped a window at a time."""

_MAGIC = b"\x93NUMPY"
_HEADER = re.compile(
    r"\{'descr': '([^']+)', 'fortran_order': (True|False), 'shape': \(([0-9, ]*)\), \}\s*\Z")
"""The header ``numpy.save`` writes for a plain dtype (anything else goes to numpy's parser)."""
_DTYPES: dict[str, np.dtype] = {}


def _parse_header(text: str) -> tuple[tuple[int, ...], bool, np.dtype] | None:
    """(shape, fortran_order, dtype) of a standard header text, None for any other form."""
    m = _HEADER.match(text)
    if m is None:
        return None
    descr, fortran, dims = m.groups()
    dtype = _DTYPES.get(descr)
    if dtype is None:
        try:
            dtype = _DTYPES.setdefault(descr, np.dtype(descr))
        except TypeError:
            return None
    shape = tuple(int(n) for n in dims.replace(" ", "").split(",") if n)
    return shape, fortran == "True", dtype


def _cut(path: Path, why: str) -> SourceError:
    return SourceError(f"cannot read {path} as .npy: {why}", hint="write it again with numpy.save")


def read_small_npy(path: Path, data: bytes) -> np.ndarray:
    """The array of a whole ``.npy`` file's bytes ``data`` (a read-only view; SourceError when cut or not one)."""
    if len(data) < 10 or not data.startswith(_MAGIC):
        raise _cut(path, "the file is empty or cut short" if len(data) < 10 else "it is not a .npy file")
    major = data[6]
    start = 10 if major == 1 else 12
    if len(data) < start:
        raise _cut(path, "the file is empty or cut short")
    size = int.from_bytes(data[8:start], "little")
    end = start + size
    if len(data) < end:
        raise _cut(path, "the header is cut short")
    parsed = None
    if major in (1, 2, 3):
        parsed = _parse_header(data[start:end].decode("utf8" if major == 3 else "latin1", errors="replace"))
    if parsed is None:  # an unusual header (structured dtype, other spacing): numpy's parser
        try:
            fh = io.BytesIO(data)
            version = np.lib.format.read_magic(fh)
            reader = (np.lib.format.read_array_header_1_0 if version == (1, 0)
                      else np.lib.format.read_array_header_2_0)
            shape, fortran, dtype = reader(fh)
            parsed = tuple(int(n) for n in shape), bool(fortran), np.dtype(dtype)
            end = fh.tell()
        except (ValueError, EOFError, SyntaxError) as exc:
            raise _cut(path, str(exc) or "the file is empty or cut short") from None
    shape, fortran, dtype = parsed
    if dtype.hasobject:
        raise SourceError(f"cannot read {path} as .npy: it holds Python objects", hint="save plain numbers")
    count = int(np.prod(shape, dtype=np.int64))
    need = end + count * dtype.itemsize
    if len(data) < need:
        raise _cut(path, f"the file is cut short ({len(data)} of {need} bytes)")
    flat = np.frombuffer(data, dtype=dtype, count=count, offset=end)
    return flat.reshape(shape, order="F" if fortran else "C")



def _load(path: Path) -> tuple[np.ndarray | None, StoredArray | None]:
    """(the array, None) for a small file read whole, else (None, its memory-mapped StoredArray)."""
    try:
        with open(path, "rb") as fh:
            data = fh.read(SMALL_FILE_BYTES + 1)
    except OSError as exc:
        raise _cut(path, str(exc)) from None
    if len(data) <= SMALL_FILE_BYTES:
        return read_small_npy(path, data), None
    return None, npy_array(path)


def _open_npy(path: Path, options: ReadOptions, positions: Sequence[int] | None = None,
              steps: tuple[int, int] | None = None) -> Episodes:
    """The one episode of a ``.npy`` (``positions``: a shard, which can only be ``[0]``; ``steps``: only
    rows [start, end) of it, cut at its end, read and checked)."""
    whole, stored = _load(Path(path))
    held: np.ndarray | StoredArray = whole if whole is not None else stored  # type: ignore[assignment]
    shape, dtype = held.shape, held.dtype
    if len(shape) != 2:
        raise SourceError(
            f"{path}: shape {shape}, expected one (T, d) episode",
            hint="save a 2-D array (a[:, None] for one dimension), or several episodes as .npz",
        )
    if not (np.issubdtype(dtype, np.number) or dtype == np.bool_):
        raise SourceError(f"{path}: holds {dtype}, not numbers")
    t, d = shape
    _refuse_empty(path, [t])
    if positions is not None and list(positions) != [0]:
        raise SourceError(f"{path}: holds one episode (position 0), not positions {list(positions)[:5]}")
    idx, names = select_dims(options.dims, d, [f"a{i}" for i in range(d)], str(path))
    lo, hi = 0, t
    if steps is not None:
        lo, hi = max(0, int(steps[0])), min(t, int(steps[1]))
        if lo >= hi:
            raise SourceError(f"{path}: step range [{steps[0]}, {steps[1]}) outside its {t} steps")
    n = hi - lo
    if whole is not None:
        rows = whole[lo:hi] if idx is None else whole[lo:hi, idx]
        rows = np.ascontiguousarray(rows, dtype=np.float64)  # a no-op view for C-ordered float64

        def factory() -> Iterator[np.ndarray]:
            return iter((rows,))

        def blocks(max_rows: int) -> Iterator[tuple[int, np.ndarray]]:
            step = max(1, max_rows)
            return ((0, rows[s : s + step]) for s in range(0, max(n, 1), step))
    else:
        assert stored is not None
        read = stored.iter_ranges

        def factory() -> Iterator[np.ndarray]:
            return read([(lo, hi)], idx)

        def blocks(max_rows: int) -> Iterator[tuple[int, np.ndarray]]:
            return iter_blocks(read, [(lo, hi)], max_rows, idx)

    nonfinite = NonFinite(str(path), options.strict)
    for _, a in blocks(CHECK_BLOCK_ROWS):  # a window at a time: a long episode is never in memory whole
        nonfinite.check(a, 0)
    ep = Episodes(
        source=str(path), fps=None, dim_names=names, iter_factory=factory, block_factory=blocks,
        n_episodes=1, n_steps=int(n), format="npy", episode_labels=(0,),
        metadata=({} if positions is None else {"subset": "shard"}) if steps is None
        else {"subset": "steps", "steps": (lo, hi)},
    )
    return nonfinite.finish(ep)


def _open_npy_steps(path: Path, options: ReadOptions, position: int, start: int, end: int) -> Episodes:
    """Rows [start, end) of the one episode (``position`` 0), reading and checking only those rows."""
    return _open_npy(path, options, [position], (start, end))


SPEC = ReaderSpec("npy", lambda p: p.is_file() and p.suffix == ".npy", _open_npy, ".npy (one (T, d) episode)",
                  open_subset=_open_npy, open_steps=_open_npy_steps)
