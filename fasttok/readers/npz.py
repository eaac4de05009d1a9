"""The ``.npz`` reader: one (T_i, d) array per episode, or ``actions`` (ΣT, d) plus ``episode_ends``.

``actions`` (ΣT, d) plus ``episode_ends`` (n,) cumulative end indices
(exclusive, the last equal to ΣT), or one (T_i, d) array per episode, taken in
natural key order (``episode_2`` before ``episode_10``). ``actions`` without
``episode_ends`` is one episode; ``--key NAME`` picks another array in place of
``actions``. Optional: a scalar ``fps`` (Hz) and ``dim_names`` (d strings).
Other non-numeric arrays and 0-d scalars are metadata, not episodes: a string
``tasks`` (or ``task``) array with one entry per episode (or a single one for
all) becomes ``Episodes.tasks``; the names of all such arrays are listed in
``metadata["npz_extra_arrays"]``. States: with the ``actions`` layouts,
``ReadOptions.state_key`` (default ``states``, when present) names a (ΣT, s)
array of per-step states, yielded by :meth:`Episodes.iter_records` with the
actions. Episode labels (array names or positions) are ``Episodes.episode_labels``.

The ``actions`` array is decompressed once and cached in the episodes' factory
when it takes at most :data:`NPZ_CACHE_BYTES` (256 MiB) as float64, so
validation, the quantile passes and windowing do not decompress it again; a
larger one is re-read on every pass (bounded memory rather than speed).
Opening validates shapes and counts NaN/inf (:mod:`fasttok.readers.finite`)
in one pass that holds one episode at a time.
"""

from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from fasttok.episodes import EpisodeRecord, Episodes
from fasttok.errors import SourceError
from fasttok.readers import ReaderSpec, ReadOptions
from fasttok.readers.arraytools import (
    DEFAULT_KEYS,
    _refuse_empty,
    natural_key,
    select_dims,
)
from fasttok.readers.finite import NonFinite

NPZ_RESERVED = {"fps", "dim_names", "episode_ends", "actions", "action"}
NPZ_CACHE_BYTES = 256 << 20  # cache a decompressed .npz actions array up to this size (float64 bytes)
NPZ_TASK_KEYS = ("tasks", "task")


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


def _npz_tasks(path: Path, headers: dict, labels: list) -> tuple[dict | None, list[str]]:
    """Task text per episode id from a string ``tasks``/``task`` array, and warnings."""
    for key in NPZ_TASK_KEYS:
        if key not in headers or headers[key][1].kind not in "US":
            continue
        texts = [str(x) for x in _load_npz_value(path, key).reshape(-1)]
        if len(texts) == len(labels):
            return dict(zip(labels, texts)), []
        if len(texts) == 1:
            return {label: texts[0] for label in labels}, []
        return None, [f"{path}: '{key}' holds {len(texts)} string(s) for {len(labels)} episode(s); not used as tasks"]
    return None, []


def _npz_states(path: Path, headers: dict, options: ReadOptions, actions_key: str | None, total: int):
    """(state key, state dim names, cached loader) of the per-step states array, or (None, None, None)."""
    key = options.state_key
    if key is not None and key not in headers:
        raise SourceError(f"{path}: --state-key {key} not found",
                          hint=f"arrays in the file: {', '.join(sorted(headers, key=natural_key))}")
    if key is None:
        key = "states" if "states" in headers and actions_key is not None else None
    if key is None:
        return None, None, None
    if actions_key is None:
        raise SourceError(f"{path}: states need the actions + episode_ends layout", hint="store actions, states and episode_ends")
    shape, dtype = headers[key]
    if len(shape) == 1:
        shape = (shape[0], 1)
    if len(shape) != 2 or shape[0] != total or not _is_numeric(dtype):
        raise SourceError(f"{path}: '{key}' has shape {headers[key][0]}, expected ({total}, s) numbers (one row per action step)",
                          hint="store one state row per step, aligned with actions")
    load = _cached_loader(path, key, shape)

    def loader() -> np.ndarray:
        return load().reshape(shape)

    return key, tuple(f"{key}[{i}]" for i in range(shape[1])), loader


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
        labels: list[int | str] = list(range(len(lengths)))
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
        labels = list(ep_keys)

        def factory() -> Iterator[np.ndarray]:
            with np.load(path, allow_pickle=False) as z:
                for k in ep_keys:
                    a = z[k].astype(np.float64, copy=False)
                    yield a if idx is None else a[:, idx]

    _refuse_empty(path, lengths)
    state_key, state_names, state_loader = _npz_states(path, headers, options, actions_key, int(sum(lengths)))
    fps = _npz_fps(path, headers)
    names = _npz_names(path, headers, d) or [f"a{i}" for i in range(d)]
    idx, names = select_dims(options.dims, d, names, str(path))
    nonfinite = NonFinite(str(path), options.strict)
    for label, a in zip(labels, factory()):
        nonfinite.check(a, label)
    metadata: dict[str, Any] = {}
    extra_arrays = sorted(k for k in headers if k not in NPZ_RESERVED and k not in labels and k != actions_key)
    if extra_arrays:
        metadata["npz_extra_arrays"] = extra_arrays
    tasks, task_warnings = _npz_tasks(path, headers, list(labels))
    task_tuple = None if tasks is None else tuple(tasks[label] for label in labels)
    bounds = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
    # integer labels (positions) are the ids; array names are not, so their position is
    episode_ids = tuple(lab if isinstance(lab, int) else n for n, lab in enumerate(labels))

    def records() -> Iterator[EpisodeRecord]:
        st = state_loader() if state_loader is not None else None
        for n, a in enumerate(factory()):
            yield EpisodeRecord(
                actions=a,
                states=None if st is None else st[bounds[n] : bounds[n + 1]],
                task=None if task_tuple is None else task_tuple[n],
                episode_id=episode_ids[n],
            )

    if state_key is not None:
        metadata["state_key"] = state_key
    ep = Episodes(
        source=str(path),
        warnings=task_warnings,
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
        episode_ids=episode_ids,
        episode_labels=tuple(labels),
        record_factory=records,
    )
    return nonfinite.finish(ep)


SPEC = ReaderSpec("npz", lambda p: p.is_file() and p.suffix == ".npz", _open_npz,
                  ".npz (episode arrays or actions + episode_ends)")
