"""Rows of a 2-D array stored in a ``.npy`` file or an ``.npz`` member, read without loading the array.

:class:`StoredArray` describes one array (shape, dtype, where its bytes are)
and yields the rows of given ranges (steps, i.e. rows) as float64, a window
at a time:

* a ``.npy`` file or a *stored* (uncompressed) ``.npz`` member is
  memory-mapped (``np.memmap``) through its data offset (the zip local
  header, then the ``.npy`` header), one window of at most
  :data:`WINDOW_BYTES` per group of ranges, released when its rows are no
  longer referenced; only the rows asked for are touched, so a worker's
  shard reads only its own episodes, and resident memory stays about one
  window plus what the caller keeps;
* a *deflated* member is streamed through :meth:`zipfile.ZipFile.open`:
  rows before a range are decompressed and dropped, rows in it are read a
  window at a time (it cannot seek: a shard late in the array decompresses
  everything before it);
* a Fortran-ordered array is mapped whole per window (copied out row by
  row), a deflated Fortran-ordered one is loaded whole (its rows are not
  contiguous).

Float64 rows of a mapped array are read-only views of the mapping (no copy);
other dtypes are converted. :func:`npy_array` and :func:`npz_arrays` open
the headers (a cut file is a one-line :class:`~fasttok.errors.SourceError`).
"""

from __future__ import annotations

import struct
import zipfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO, Iterator, Sequence

import numpy as np

from fasttok.errors import SourceError

WINDOW_BYTES = 32 << 20
"""Bytes of stored rows mapped (or decompressed) at once; a range larger than this is one window of its own."""

CHECK_BLOCK_ROWS = 1 << 16
"""Rows per block when a reader checks a source for NaN/inf on opening (a long episode is checked in blocks)."""

_LOCAL_HEADER = struct.Struct("<4s22xHH")  # signature, (version … sizes), file name length, extra field length
_LOCAL_MAGIC = b"PK\x03\x04"

Range = tuple[int, int]


def _read_npy_header(fh: BinaryIO) -> tuple[tuple[int, ...], bool, np.dtype]:
    """(shape, fortran_order, dtype) of the ``.npy`` header at ``fh``'s position (left at the data)."""
    version = np.lib.format.read_magic(fh)
    if version == (1, 0):
        shape, fortran, dtype = np.lib.format.read_array_header_1_0(fh)
    else:
        shape, fortran, dtype = np.lib.format.read_array_header_2_0(fh)
    return tuple(int(n) for n in shape), bool(fortran), np.dtype(dtype)


@dataclass(frozen=True)
class StoredArray:
    """One array in a file: ``shape``/``dtype``/``fortran`` from its ``.npy`` header; ``offset``: byte offset of
    its data in ``path`` when it can be mapped (a ``.npy`` file, a stored member), else None; ``member``: the
    ``.npz`` member name (None for a ``.npy`` file)."""

    path: Path
    member: str | None
    shape: tuple[int, ...]
    dtype: np.dtype
    fortran: bool
    offset: int | None

    @property
    def mapped(self) -> bool:
        """True when the data is read through a memory map (not decompressed)."""
        return self.offset is not None

    @property
    def where(self) -> str:
        return str(self.path) if self.member is None else f"{self.path} ('{self.member[:-4]}')"

    def load(self) -> np.ndarray:
        """The whole array as stored (for small arrays: fps, episode_ends, names, tasks)."""
        try:
            if self.member is None:
                return np.load(self.path, allow_pickle=False)
            with zipfile.ZipFile(self.path) as zf, zf.open(self.member) as fh:
                return np.lib.format.read_array(fh, allow_pickle=False)
        except (ValueError, EOFError, OSError, zipfile.BadZipFile, zlib.error) as exc:
            raise SourceError(f"{self.where}: cannot load: {exc or 'cut short'}",
                              hint="store plain numeric/string arrays (no objects), written whole") from None

    def iter_ranges(self, ranges: Sequence[Range], cols: np.ndarray | None = None) -> Iterator[np.ndarray]:
        """Rows ``[s, e)`` of the (N, d) array for each range (ascending, not overlapping) as (e−s, k) float64.

        ``cols``: column indices to keep (None: all ``d``). Rows are read a
        window (:data:`WINDOW_BYTES`) at a time; nothing outside the ranges
        is mapped into memory, and a deflated member is decompressed only
        up to the last range.
        """
        if len(self.shape) != 2:
            raise SourceError(f"{self.where}: shape {self.shape}, expected (steps, d)")
        n, d = self.shape
        row_bytes = max(1, d * self.dtype.itemsize)
        prev = 0
        for s, e in ranges:
            if not prev <= s <= e <= n:
                raise ValueError(f"ranges must be ascending, disjoint and inside 0..{n}: ({s}, {e})")
            prev = e
        if self.offset is None and self.fortran:
            whole = self.load()
            for s, e in ranges:
                yield _f64(whole[s:e], cols)
            return
        stream = None if self.offset is not None else _MemberStream(self)
        try:
            i = 0
            while i < len(ranges):
                s0, j = ranges[i][0], i
                while j + 1 < len(ranges) and (ranges[j + 1][1] - s0) * row_bytes <= WINDOW_BYTES:
                    j += 1
                e0 = ranges[j][1]
                window = self._map(s0, e0) if stream is None else stream.rows(s0, e0)
                for s, e in ranges[i : j + 1]:
                    yield _f64(window[s - s0 : e - s0], cols)
                del window
                i = j + 1
        finally:
            if stream is not None:
                stream.close()

    def _map(self, s0: int, e0: int) -> np.ndarray:
        """Rows [s0, e0) mapped read-only (a Fortran-ordered array: copied out of a whole-array map)."""
        n, d = self.shape
        assert self.offset is not None
        if e0 <= s0 or d == 0:
            return np.zeros((max(0, e0 - s0), d), dtype=self.dtype)
        try:
            if self.fortran:
                whole = np.memmap(self.path, self.dtype, "r", offset=self.offset, shape=(n, d), order="F")
                return np.ascontiguousarray(whole[s0:e0])
            row_bytes = d * self.dtype.itemsize
            return np.memmap(self.path, self.dtype, "r", offset=self.offset + s0 * row_bytes, shape=(e0 - s0, d))
        except (ValueError, OSError) as exc:
            raise SourceError(f"cannot read {self.where}: {exc}", hint="the file may be cut short; write it again") from None


def _f64(a: np.ndarray, cols: np.ndarray | None) -> np.ndarray:
    if cols is not None:
        a = a[:, cols]
    return a.astype(np.float64, copy=False)


class _MemberStream:
    """A deflated member read forward row by row (rows before a window are decompressed and dropped)."""

    def __init__(self, arr: StoredArray) -> None:
        self.arr = arr
        self.row_bytes = arr.shape[1] * arr.dtype.itemsize
        self.pos = 0
        try:
            self.zf = zipfile.ZipFile(arr.path)
            assert arr.member is not None
            self.fh: BinaryIO = self.zf.open(arr.member)  # type: ignore[assignment]
            _read_npy_header(self.fh)
        except (ValueError, EOFError, OSError, zipfile.BadZipFile, zlib.error) as exc:
            self.close()
            raise SourceError(f"cannot read {arr.where}: {exc}", hint="write it again with numpy.savez") from None

    def _read(self, nbytes: int) -> bytes:
        try:
            data = self.fh.read(nbytes)
        except (EOFError, OSError, zipfile.BadZipFile, zlib.error) as exc:
            raise SourceError(f"cannot read {self.arr.where}: {exc}", hint="write it again with numpy.savez") from None
        if len(data) != nbytes:
            raise SourceError(f"cannot read {self.arr.where}: the member is cut short",
                              hint="write it again with numpy.savez")
        return data

    def rows(self, s0: int, e0: int) -> np.ndarray:
        while self.pos < s0:  # skip, a window at a time
            take = min(s0 - self.pos, max(1, WINDOW_BYTES // max(1, self.row_bytes)))
            self._read(take * self.row_bytes)
            self.pos += take
        data = self._read((e0 - s0) * self.row_bytes)
        self.pos = e0
        return np.frombuffer(data, dtype=self.arr.dtype).reshape(e0 - s0, self.arr.shape[1])

    def close(self) -> None:
        for name in ("fh", "zf"):
            obj = getattr(self, name, None)
            if obj is not None:
                obj.close()


def npy_array(path: Path) -> StoredArray:
    """The array of a ``.npy`` file, from its header (SourceError when it is not one, or is cut short)."""
    try:
        with open(path, "rb") as fh:
            shape, fortran, dtype = _read_npy_header(fh)
            offset = fh.tell()
            size = fh.seek(0, 2)
    except (ValueError, EOFError, OSError) as exc:  # EOFError: an empty or cut file
        why = str(exc) or "the file is empty or cut short"
        raise SourceError(f"cannot read {path} as .npy: {why}", hint="write it with numpy.save") from None
    if dtype.hasobject:
        raise SourceError(f"cannot read {path} as .npy: it holds Python objects", hint="save plain numbers")
    need = offset + int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
    if size < need:
        raise SourceError(f"cannot read {path} as .npy: the file is cut short ({size} of {need} bytes)",
                          hint="write it again with numpy.save")
    return StoredArray(Path(path), None, shape, dtype, fortran, offset)


def _stored_offset(raw: BinaryIO, info: zipfile.ZipInfo) -> int:
    """Byte offset of a stored member's data: its local header, then the name and extra field."""
    raw.seek(info.header_offset)
    head = raw.read(_LOCAL_HEADER.size)
    if len(head) != _LOCAL_HEADER.size:
        raise EOFError("a local header is cut short")
    magic, name_len, extra_len = _LOCAL_HEADER.unpack(head)
    if magic != _LOCAL_MAGIC:
        raise zipfile.BadZipFile(f"bad local header for {info.filename}")
    return info.header_offset + _LOCAL_HEADER.size + name_len + extra_len


def npz_arrays(path: Path) -> dict[str, StoredArray]:
    """Every ``.npy`` member of an ``.npz`` by array name (headers only; no data read).

    A stored member gets its data offset (memory-mapped reading, checked to
    lie inside the file); a deflated one is streamed. SourceError (one line)
    for a file that is not a zip, is cut short, or holds a bad header.
    """
    out: dict[str, StoredArray] = {}
    try:
        size = Path(path).stat().st_size
        with zipfile.ZipFile(path) as zf, open(path, "rb") as raw:
            for info in zf.infolist():
                if not info.filename.endswith(".npy"):
                    continue
                name = info.filename[: -len(".npy")]
                if info.compress_type == zipfile.ZIP_STORED and not info.flag_bits & 0x1:
                    start = _stored_offset(raw, info)
                    raw.seek(start)
                    shape, fortran, dtype = _read_npy_header(raw)
                    offset: int | None = raw.tell()
                    end = start + info.file_size
                    assert offset is not None
                    need = offset + int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
                    if end > size or need > end:
                        raise EOFError(f"member '{name}' is cut short ({min(end, size) - offset} of "
                                       f"{need - offset} data bytes)")
                else:
                    with zf.open(info) as fh:
                        shape, fortran, dtype = _read_npy_header(fh)  # type: ignore[arg-type]
                    offset = None
                out[name] = StoredArray(Path(path), info.filename, shape, dtype, fortran, offset)
    except (zipfile.BadZipFile, ValueError, EOFError, OSError, zlib.error) as exc:
        raise SourceError(f"cannot read {path} as .npz: {exc or 'cut short'}", hint="write it with numpy.savez") from None
    return out


def iter_blocks(read, ranges: Sequence[Range], max_rows: int,
                cols: np.ndarray | None = None) -> Iterator[tuple[int, np.ndarray]]:
    """(k, rows) blocks of at most ``max_rows`` rows of each range k, in order (for ``Episodes.block_factory``).

    ``read(ranges, cols)``: a row reader such as :meth:`StoredArray.iter_ranges`;
    an empty range gives one empty block.
    """
    sub: list[Range] = []
    owner: list[int] = []
    for k, (s, e) in enumerate(ranges):
        for b in range(s, max(e, s + 1), max(1, max_rows)):
            sub.append((b, min(e, b + max_rows)))
            owner.append(k)
    for k, rows in zip(owner, read(sub, cols)):
        yield k, rows
