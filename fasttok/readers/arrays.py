"""Readers for plain array files: ``.npz``, ``.npy`` and non-LeRobot ``.parquet``.

All three yield (T_i, d) float64 action arrays (steps × dimensions, in the
file's units). None of them records a control rate unless the file does
(``fps`` key of an ``.npz``, ``fps`` schema metadata of a parquet file):
``Episodes.fps`` is then None and the CLI's ``--fps`` fills it.

Layouts
-------
``.npz``
    either ``actions`` (ΣT, d) plus ``episode_ends`` (n,) cumulative end
    indices (exclusive, the last equal to ΣT), or one (T_i, d) array per
    episode, taken in natural key order (``episode_2`` before ``episode_10``).
    ``actions`` without ``episode_ends`` is one episode; ``--key NAME`` picks
    another array in place of ``actions``. Optional: a scalar ``fps`` (Hz)
    and ``dim_names`` (d strings). Other non-numeric arrays and 0-d scalars
    are metadata, not episodes: a string ``tasks`` (or ``task``) array with
    one entry per episode (or a single one for all) becomes
    ``metadata["tasks"]`` (episode id -> text); the names of all such arrays
    are listed in ``metadata["npz_extra_arrays"]``. States: with the
    ``actions`` layouts, ``ReadOptions.state_key`` (default ``states``, when
    present) names a (ΣT, s) array of per-step states, yielded by
    :meth:`Episodes.iter_records` with the actions.

    The ``actions`` array is decompressed once and cached in the episodes'
    factory when it takes at most :data:`NPZ_CACHE_BYTES` (256 MiB) as
    float64, so validation, the quantile passes and windowing do not
    decompress it again; a larger one is re-read on every pass (bounded
    memory rather than speed).
``.npy``
    a single (T, d) episode.
``.parquet`` (a file, or a directory of them that is not a LeRobot dataset)
    the columns named by ``ReadOptions.keys`` (``list``, ``large_list``,
    ``fixed_size_list`` or scalar numeric columns) are concatenated into the
    action vector; contiguous runs of one ``episode_index`` value are
    episodes; without an ``episode_index`` column each file is one episode.

Opening validates shapes and counts NaN/inf in one pass that holds one
episode (npz/npy) or one parquet row group at a time. With
``ReadOptions.strict`` a non-finite value is refused; otherwise it is kept
(the statistics pipeline drops the affected rows) and counted in
``metadata["nonfinite_values"]`` with a warning.

The arrow helpers here (:func:`arrow_to_2d`, :func:`natural_key`,
:func:`select_dims`) are shared with the LeRobot reader.
"""

from __future__ import annotations

import contextlib
import re
import zipfile
from pathlib import Path
from typing import Any, Iterator, Sequence

import numpy as np

from fasttok.episodes import EpisodeRecord, Episodes
from fasttok.errors import SourceError
from fasttok.readers import ReaderSpec, ReadOptions, register
from fasttok.readers.npz_extras import npz_states, npz_tasks

NPZ_RESERVED = {"fps", "dim_names", "episode_ends", "actions", "action"}
DEFAULT_KEYS = ("action",)
NPZ_CACHE_BYTES = 256 << 20  # cache a decompressed .npz actions array up to this size (float64 bytes)


# ---------------------------------------------------------------- helpers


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


def _nonfinite_warning(total: int, per_episode: dict[Any, int]) -> str:
    worst = sorted(per_episode.items(), key=lambda kv: -kv[1])[:3]
    listed = ", ".join(f"episode {k}: {v}" for k, v in worst)
    return (
        f"{total} NaN/inf value(s) in {len(per_episode)} episode(s) ({listed}); kept as-is, "
        "stats/train drop the chunks that contain them (--strict refuses them)"
    )


def _check_finite(a: np.ndarray, label: Any, strict: bool, where: str, counts: dict[Any, int]) -> None:
    if np.isfinite(a).all():
        return
    bad = int(a.size - np.count_nonzero(np.isfinite(a)))
    if strict:
        raise SourceError(
            f"episode {label} of {where} has {bad} NaN/inf value(s)",
            hint="clean the data, or drop --strict to keep them (stats/train then drop the chunks that contain them)",
        )
    counts[label] = counts.get(label, 0) + bad


def _finish(ep: Episodes, counts: dict[Any, int]) -> Episodes:
    total = int(sum(counts.values()))
    ep.metadata["nonfinite_values"] = total
    if total:
        ep.warnings.append(_nonfinite_warning(total, counts))
    return ep


def _refuse_empty(path: Any, lengths: Sequence[int]) -> None:
    """SourceError for a source whose episodes hold zero steps in total."""
    if int(sum(int(n) for n in lengths)) == 0:
        n = len(lengths)
        raise SourceError(
            f"{path} holds no steps (empty dataset: {n} episode(s) of 0 steps)",
            hint="record or export some data first",
        )


# ---------------------------------------------------------------- npz / npy


def _npz_headers(path: Path) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """Shapes and dtypes of the arrays in an .npz, from their headers only (no data read)."""
    out: dict[str, tuple[tuple[int, ...], np.dtype]] = {}
    try:
        with zipfile.ZipFile(path) as zf:
            for member in zf.namelist():
                if not member.endswith(".npy"):
                    continue
                with zf.open(member) as fh:
                    version = np.lib.format.read_magic(fh)
                    if version == (1, 0):
                        shape, _, dtype = np.lib.format.read_array_header_1_0(fh)
                    else:
                        shape, _, dtype = np.lib.format.read_array_header_2_0(fh)
                out[member[: -len(".npy")]] = (tuple(shape), dtype)
    except (zipfile.BadZipFile, ValueError, OSError) as exc:
        raise SourceError(f"cannot read {path} as .npz: {exc}", hint="write it with numpy.savez") from None
    return out


def _load_npz_value(path: Path, key: str) -> np.ndarray:
    try:
        with np.load(path, allow_pickle=False) as z:
            return z[key]
    except ValueError as exc:
        raise SourceError(f"{path}: cannot load '{key}': {exc}", hint="store plain numeric/string arrays (no objects)") from None


def _npz_fps(path: Path, headers: dict) -> float | None:
    if "fps" not in headers:
        return None
    shape, _ = headers["fps"]
    if int(np.prod(shape)) != 1:
        raise SourceError(f"{path}: 'fps' must be a scalar (Hz), got shape {shape}", hint="save fps=np.float64(hz)")
    value = float(_load_npz_value(path, "fps").reshape(-1)[0])
    if not np.isfinite(value):
        return None
    if value <= 0:
        raise SourceError(f"{path}: 'fps' must be positive, got {value}")
    return value


def _npz_names(path: Path, headers: dict, d: int) -> list[str] | None:
    if "dim_names" not in headers:
        return None
    names = [str(x) for x in _load_npz_value(path, "dim_names").reshape(-1)]
    if len(names) != d:
        raise SourceError(
            f"{path}: 'dim_names' has {len(names)} name(s) but the actions have {d} dimension(s)",
            hint="save one name per action dimension",
        )
    return names


def _is_numeric(dtype: np.dtype) -> bool:
    return bool(np.issubdtype(dtype, np.number) or dtype == np.bool_)


def _cached_loader(path: Path, key: str, shape: tuple[int, ...]):
    """A zero-argument loader of ``key`` as float64 that keeps the array when it is at most NPZ_CACHE_BYTES.

    The cached array is read-only (it is shared by every pass); a larger one
    is decompressed again on each call.
    """
    cache: list[np.ndarray] = []
    small = int(np.prod(shape, dtype=np.int64)) * 8 <= NPZ_CACHE_BYTES

    def load() -> np.ndarray:
        if cache:
            return cache[0]
        a = _load_npz_value(path, key).astype(np.float64, copy=False)
        if small:
            a.setflags(write=False)
            cache.append(a)
        return a

    return load


def _open_npz(path: Path, options: ReadOptions) -> Episodes:
    headers = _npz_headers(path)
    keys = tuple(options.keys) if options.keys else DEFAULT_KEYS
    actions_key = None
    if keys != DEFAULT_KEYS:
        missing = [k for k in keys if k not in headers]
        if missing or len(keys) > 1:
            raise SourceError(
                f"{path}: --key {','.join(keys)} not found" if missing else f"{path}: .npz takes a single --key",
                hint=f"arrays in the file: {', '.join(sorted(headers, key=natural_key))}",
            )
        actions_key = keys[0]
    elif "actions" in headers:
        actions_key = "actions"
    elif "action" in headers:
        actions_key = "action"

    if actions_key is not None and "episode_ends" in headers:
        shape, _ = headers[actions_key]
        if len(shape) != 2:
            raise SourceError(
                f"{path}: '{actions_key}' has shape {shape}, expected (total_steps, d)",
                hint="reshape to 2-D, e.g. a[:, None] for one dimension",
            )
        total, d = shape
        ends = _load_npz_value(path, "episode_ends").reshape(-1).astype(np.int64)
        if ends.size == 0 or np.any(np.diff(ends) <= 0) or ends[0] <= 0 or ends[-1] != total:
            raise SourceError(
                f"{path}: 'episode_ends' must be strictly increasing cumulative end indices ending at {total}, "
                f"got {ends[:5].tolist()}{'...' if ends.size > 5 else ''} (last {ends[-1] if ends.size else None})",
                hint="episode_ends = np.cumsum(lengths)",
            )
        starts = np.concatenate([[0], ends[:-1]])
        load = _cached_loader(path, actions_key, shape)

        def factory() -> Iterator[np.ndarray]:
            data = load()
            for s, e in zip(starts, ends):
                a = data[s:e]
                yield a if idx is None else a[:, idx]

        lengths = (ends - starts).tolist()
        labels = list(range(len(lengths)))
    elif actions_key is not None:
        # actions (or an explicitly chosen key) without episode_ends: one episode
        shape, _ = headers[actions_key]
        if len(shape) != 2:
            raise SourceError(
                f"{path}: '{actions_key}' has shape {shape}, expected (T, d)",
                hint="store (T, d) arrays (a[:, None] for one dimension)",
            )
        d = shape[1]
        lengths, labels = [shape[0]], [actions_key]
        load = _cached_loader(path, actions_key, shape)

        def factory() -> Iterator[np.ndarray]:
            a = load()
            yield a if idx is None else a[:, idx]
    else:
        extra = [k for k in headers if k not in NPZ_RESERVED and (not _is_numeric(headers[k][1]) or headers[k][0] == ())]
        ep_keys = sorted((k for k in headers if k not in NPZ_RESERVED and k not in extra), key=natural_key)
        if not ep_keys:
            raise SourceError(f"{path}: no episode arrays found", hint="store actions + episode_ends, or one (T, d) array per episode")
        dims_seen: dict[int, str] = {}
        for k in ep_keys:
            shape, dtype = headers[k]
            if len(shape) != 2:
                raise SourceError(
                    f"{path}: '{k}' has shape {shape}, expected (T, d) per episode",
                    hint="store each episode as a 2-D array (a[:, None] for one dimension)",
                )
            dims_seen.setdefault(shape[1], k)
        if len(dims_seen) > 1:
            detail = ", ".join(f"{k}: d={d}" for d, k in dims_seen.items())
            raise SourceError(f"{path}: episodes have varying dimension ({detail})", hint="store episodes of one action dimension")
        d = next(iter(dims_seen))
        lengths = [headers[k][0][0] for k in ep_keys]
        labels = ep_keys

        def factory() -> Iterator[np.ndarray]:
            with np.load(path, allow_pickle=False) as z:
                for k in ep_keys:
                    a = z[k].astype(np.float64, copy=False)
                    yield a if idx is None else a[:, idx]

    _refuse_empty(path, lengths)
    state_key, state_names, state_loader = npz_states(path, headers, options, actions_key, int(sum(lengths)))
    fps = _npz_fps(path, headers)
    names = _npz_names(path, headers, d) or [f"a{i}" for i in range(d)]
    idx, names = select_dims(options.dims, d, names, str(path))
    counts: dict[Any, int] = {}
    for label, a in zip(labels, factory()):
        _check_finite(a, label, options.strict, str(path), counts)
    metadata: dict[str, Any] = {"episode_ids": list(labels)}
    extra_arrays = sorted(k for k in headers if k not in NPZ_RESERVED and k not in labels and k != actions_key)
    if extra_arrays:
        metadata["npz_extra_arrays"] = extra_arrays
    tasks, task_warnings = npz_tasks(path, headers, list(labels))
    if tasks is not None:
        metadata["tasks"] = tasks
    task_tuple = None if tasks is None else tuple(tasks[label] for label in labels)
    bounds = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)

    def records() -> Iterator[EpisodeRecord]:
        st = state_loader() if state_loader is not None else None
        for n, a in enumerate(factory()):
            yield EpisodeRecord(
                actions=a,
                states=None if st is None else st[bounds[n] : bounds[n + 1]],
                task=None if task_tuple is None else task_tuple[n],
                episode_id=labels[n] if isinstance(labels[n], int) else n,
            )

    if state_key is not None:
        metadata["state_key"] = state_key
    ep = Episodes(
        source=str(path),
        fps=fps,
        dim_names=names,
        iter_factory=factory,
        fps_source="npz 'fps'" if fps is not None else "unknown",
        n_episodes=len(lengths),
        n_steps=int(sum(lengths)),
        format="npz",
        metadata=metadata,
        tasks=task_tuple,
        state_dim_names=state_names,
        episode_ids=tuple(labels[n] if isinstance(labels[n], int) else n for n in range(len(labels))),
        record_factory=records,
    )
    ep.warnings.extend(task_warnings)
    return _finish(ep, counts)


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

    counts: dict[Any, int] = {}
    for a in factory():
        _check_finite(a, 0, options.strict, str(path), counts)
    ep = Episodes(
        source=str(path), fps=None, dim_names=names, iter_factory=factory,
        n_episodes=1, n_steps=int(t), format="npy", metadata={"episode_ids": [0]},
    )
    return _finish(ep, counts)


# ---------------------------------------------------------------- parquet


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
        names = pq.read_schema(f).names
        lacking = [k for k in keys if k not in names]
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
    counts: dict[Any, int] = {}
    for label, bad in bad_per_dim.items():
        n_bad = int(bad.sum() if idx is None else bad[idx].sum())
        if n_bad and options.strict:
            raise SourceError(
                f"episode {label} of {path} has {n_bad} NaN/inf value(s)",
                hint="clean the data, or drop --strict to keep them (stats/train then drop the chunks that contain them)",
            )
        if n_bad:
            counts[label] = n_bad

    def factory() -> Iterator[np.ndarray]:
        for _, a in iter_parquet_runs(files, keys):
            yield a if idx is None else a[:, idx]

    ep = Episodes(
        source=str(path), fps=fps, dim_names=names, iter_factory=factory,
        fps_source="parquet metadata 'fps'" if fps is not None else "unknown",
        n_episodes=len(lengths), n_steps=int(sum(lengths)), format="parquet",
        metadata={"episode_ids": labels, "keys": list(keys), "files": len(files)},
    )
    return _finish(ep, counts)


def _sniff_parquet(p: Path) -> bool:
    if p.is_file():
        return p.suffix == ".parquet"
    if p.is_dir() and not (p / "meta" / "info.json").is_file():
        return any(p.rglob("*.parquet"))
    return False


register(ReaderSpec("npz", lambda p: p.is_file() and p.suffix == ".npz", _open_npz, ".npz (episode arrays or actions + episode_ends)"))
register(ReaderSpec("npy", lambda p: p.is_file() and p.suffix == ".npy", _open_npy, ".npy (one (T, d) episode)"))
register(ReaderSpec("parquet", _sniff_parquet, _open_parquet, ".parquet file/dir of array columns"))
