"""Side arrays of an ``.npz`` source (part of the npz reader in :mod:`fasttok.readers.arrays`): tasks and states.

``tasks``/``task``: one string per episode (or one for all) → {episode label: text}.
``states`` (or ``ReadOptions.state_key``): a (ΣT, s) array of per-step states aligned with the actions.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fasttok.errors import SourceError
from fasttok.readers import ReadOptions

NPZ_TASK_KEYS = ("tasks", "task")


def _arrays():
    from fasttok.readers import arrays  # the npz reader's helpers (imported late: arrays imports this module)

    return arrays


def npz_tasks(path: Path, headers: dict, labels: list) -> tuple[dict | None, list[str]]:
    """Task text per episode id from a string ``tasks``/``task`` array, and warnings."""
    arrays = _arrays()
    for key in NPZ_TASK_KEYS:
        if key not in headers or headers[key][1].kind not in "US":
            continue
        texts = [str(x) for x in arrays._load_npz_value(path, key).reshape(-1)]
        if len(texts) == len(labels):
            return dict(zip(labels, texts)), []
        if len(texts) == 1:
            return {label: texts[0] for label in labels}, []
        return None, [f"{path}: '{key}' holds {len(texts)} string(s) for {len(labels)} episode(s); not used as tasks"]
    return None, []


def npz_states(path: Path, headers: dict, options: ReadOptions, actions_key: str | None, total: int):
    """(state key, state dim names, cached loader) of the per-step states array, or (None, None, None)."""
    arrays = _arrays()
    key = options.state_key
    if key is not None and key not in headers:
        raise SourceError(f"{path}: --state-key {key} not found",
                          hint=f"arrays in the file: {', '.join(sorted(headers, key=arrays.natural_key))}")
    if key is None:
        key = "states" if "states" in headers and actions_key is not None else None
    if key is None:
        return None, None, None
    if actions_key is None:
        raise SourceError(f"{path}: states need the actions + episode_ends layout", hint="store actions, states and episode_ends")
    shape, dtype = headers[key]
    if len(shape) == 1:
        shape = (shape[0], 1)
    if len(shape) != 2 or shape[0] != total or not arrays._is_numeric(dtype):
        raise SourceError(f"{path}: '{key}' has shape {headers[key][0]}, expected ({total}, s) numbers (one row per action step)",
                          hint="store one state row per step, aligned with actions")
    load = arrays._cached_loader(path, key, shape)

    def loader() -> np.ndarray:
        return load().reshape(shape)

    return key, tuple(f"{key}[{i}]" for i in range(shape[1])), loader
