"""The parquet reader (a file, or a directory of them that is not a LeRobot dataset), and parquet helpers.

The columns named by ``ReadOptions.keys`` (``list``, ``large_list``,
``fixed_size_list`` or scalar numeric columns) are concatenated into the action
vector; contiguous runs of one ``episode_index`` value are episodes; without an
``episode_index`` column each file is one episode. A rate only when the schema
metadata has ``fps``. Opening validates shapes and counts NaN/inf one row
group at a time. :func:`iter_parquet_runs` and :func:`parquet_errors` are
shared with the LeRobot reader.
"""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from fasttok.episodes import Episodes
from fasttok.errors import SourceError
from fasttok.readers import ReaderSpec, ReadOptions
from fasttok.readers.arraytools import (
    DEFAULT_KEYS,
    _refuse_empty,
    arrow_to_2d,
    natural_key,
    select_dims,
)
from fasttok.readers.finite import NonFinite


def _parquet_files(path: Path) -> list[Path]:
    if path.is_file():
        return [path]
    files = [p for p in path.rglob("*.parquet") if p.is_file() and not any(part.startswith(".") for part in p.relative_to(path).parts)]
    return sorted(files, key=lambda p: natural_key(str(p.relative_to(path))))


def _numeric_columns(schema: Any) -> list[str]:
    import pyarrow as pa

    out = []
    for f in schema:
        t = f.type
        while pa.types.is_list(t) or pa.types.is_large_list(t) or pa.types.is_fixed_size_list(t):
            t = t.value_type
        if pa.types.is_floating(t) or pa.types.is_integer(t):
            out.append(f.name)
    return out


@contextlib.contextmanager
def parquet_errors(path: Path) -> Iterator[None]:
    """Turn pyarrow's errors on a cut or damaged parquet file into a SourceError naming ``path``."""
    import pyarrow as pa

    try:
        yield
    except (pa.ArrowException, OSError) as exc:
        raise SourceError(f"cannot read {path} as parquet: {exc}",
                          hint="the file is cut or damaged; copy or download it again") from None


def iter_parquet_runs(
    files: Sequence[Path],
    keys: Sequence[str],
    *,
    split_column: str | None = "episode_index",
    file_is_episode: bool = True,
) -> Iterator[tuple[Any, np.ndarray]]:
    """Stream (episode label, (T, d) float64) from parquet files, one row group at a time.

    The ``keys`` columns are concatenated. Episodes are contiguous runs of
    one ``split_column`` value (they may span row groups and files); when a
    file lacks that column it is one episode (labelled by its position) if
    ``file_is_episode``. Memory: one row group plus the current episode.
    """
    import pyarrow.parquet as pq

    current_label: Any = None
    pieces: list[np.ndarray] = []
    for file_no, f in enumerate(files):
        with parquet_errors(f):
            pf = pq.ParquetFile(f)
        has_split = split_column is not None and split_column in pf.schema_arrow.names
        if not has_split and file_is_episode:
            if pieces:
                yield current_label, np.concatenate(pieces)
                pieces = []
            current_label = file_no
        columns = list(keys) + ([split_column] if has_split and split_column not in keys else [])
        for rg in range(pf.metadata.num_row_groups):
            with parquet_errors(f):
                table = pf.read_row_group(rg, columns=columns)
            if table.num_rows == 0:
                continue
            parts = [arrow_to_2d(table.column(k), k, where=str(f)) for k in keys]
            block = parts[0] if len(parts) == 1 else np.concatenate(parts, axis=1)
            if not has_split:
                pieces.append(block)
                continue
            labels = table.column(split_column).to_numpy(zero_copy_only=False)
            cut = np.flatnonzero(labels[1:] != labels[:-1]) + 1
            bounds = np.concatenate([[0], cut, [len(labels)]])
            for s, e in zip(bounds[:-1], bounds[1:]):
                label = labels[s].item()
                if pieces and label != current_label:
                    yield current_label, np.concatenate(pieces)
                    pieces = []
                current_label = label
                pieces.append(block[s:e])
        if not has_split and file_is_episode and pieces:
            yield current_label, np.concatenate(pieces)
            pieces = []
    if pieces:
        yield current_label, np.concatenate(pieces)


def _open_parquet(path: Path, options: ReadOptions) -> Episodes:
    import pyarrow as pa
    import pyarrow.parquet as pq

    files = _parquet_files(path)
    if not files:
        raise SourceError(f"{path}: no .parquet files found", hint="point at a .parquet file or a directory of them")
    try:
        schema = pq.read_schema(files[0])
    except (pa.ArrowInvalid, OSError) as exc:
        raise SourceError(f"cannot read {files[0]} as parquet: {exc}") from None
    available = _numeric_columns(schema)
    keys = tuple(options.keys) if options.keys else DEFAULT_KEYS
    if keys == DEFAULT_KEYS and "action" not in schema.names and "actions" in schema.names:
        keys = ("actions",)
    missing = [k for k in keys if k not in available]
    if missing:
        raise SourceError(
            f"{path}: no numeric column {', '.join(repr(k) for k in missing)}",
            hint=f"choose with --key among: {', '.join(available) or '(none)'}",
        )
    for f in files[1:]:
        f_columns = pq.read_schema(f).names
        lacking = [k for k in keys if k not in f_columns]
        if lacking:
            raise SourceError(f"{f} lacks column(s) {lacking} that {files[0].name} has", hint="all files must share the selected columns")

    fps = None
    meta = schema.metadata or {}
    if b"fps" in meta:
        try:
            fps = float(meta[b"fps"].decode())
        except ValueError:
            fps = None

    # validation pass: dimension, episodes, non-finite values
    widths: dict[str, int] = {}
    lengths: list[int] = []
    labels: list[Any] = []
    bad_per_dim: dict[Any, np.ndarray] = {}
    d = None
    for label, a in iter_parquet_runs(files, keys):
        if d is None:
            d = a.shape[1]
        elif a.shape[1] != d:
            raise SourceError(f"{path}: varying dimension ({d} then {a.shape[1]} at episode {label})", hint="all rows must have one length")
        lengths.append(a.shape[0])
        labels.append(label)
        if not np.isfinite(a).all():
            bad_per_dim[label] = bad_per_dim.get(label, 0) + np.count_nonzero(~np.isfinite(a), axis=0)
    if d is None or not lengths:
        raise SourceError(f"{path} holds no steps (empty dataset: no rows)", hint="the parquet file(s) hold no data")
    _refuse_empty(path, lengths)
    # per-key widths for names
    first = pq.ParquetFile(files[0])
    sample = first.read_row_group(0, columns=list(keys)) if first.metadata.num_row_groups else None
    names: list[str] = []
    for k in keys:
        w = arrow_to_2d(sample.column(k), k).shape[1] if sample is not None and sample.num_rows else 1
        widths[k] = w
        is_scalar = not (pa.types.is_list(schema.field(k).type) or pa.types.is_large_list(schema.field(k).type) or pa.types.is_fixed_size_list(schema.field(k).type))
        names.extend([k] if is_scalar else [f"{k}[{i}]" for i in range(w)])
    if len(names) != d:
        names = [f"a{i}" for i in range(d)]
    idx, names = select_dims(options.dims, d, names, str(path))
    nonfinite = NonFinite(str(path), options.strict)
    for label, bad in bad_per_dim.items():
        nonfinite.add(label, int(bad.sum() if idx is None else bad[idx].sum()))

    def factory() -> Iterator[np.ndarray]:
        for _, a in iter_parquet_runs(files, keys):
            yield a if idx is None else a[:, idx]

    ep = Episodes(
        source=str(path), fps=fps, dim_names=names, iter_factory=factory,
        fps_source="parquet metadata 'fps'" if fps is not None else "unknown",
        n_episodes=len(lengths), n_steps=int(sum(lengths)), format="parquet",
        metadata={"keys": list(keys), "files": len(files)}, episode_labels=tuple(labels),
        episode_lengths=tuple(int(n) for n in lengths),
    )
    return nonfinite.finish(ep)


def _sniff_parquet(p: Path) -> bool:
    """A ``.parquet`` file, or a directory holding one outside any LeRobot dataset (a directory of LeRobot
    datasets is a many-file source of datasets, :mod:`fasttok.multisource`, not one parquet table)."""
    if p.is_file():
        return p.suffix == ".parquet"
    if p.is_dir() and not (p / "meta" / "info.json").is_file():
        return any(not _in_dataset(f, p) for f in p.rglob("*.parquet"))
    return False


def _in_dataset(f: Path, root: Path) -> bool:
    """True when ``f`` lies inside a LeRobot dataset (a folder with meta/info.json) below ``root``."""
    return any((d / "meta" / "info.json").is_file() for d in f.parents if root in d.parents)


SPEC = ReaderSpec("parquet", _sniff_parquet, _open_parquet, ".parquet file/dir of array columns")
