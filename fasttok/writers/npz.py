"""Write :class:`Episodes` as one ``.npz``: ``actions`` (ΣT, d) float64, ``episode_ends`` (n,) int64
(cumulative exclusive end indices), ``fps`` (scalar Hz, only when known), ``dim_names`` (d strings)
and ``fasttok`` (its provenance as JSON text: the mark that lets a later ``convert -o`` replace the
file, see :mod:`fasttok.outputs`).

The file reads back exactly through :mod:`fasttok.readers.arrays`. Memory:
the whole action matrix is held once (ΣT × d float64) plus the compressed-free
archive bytes, because ``.npz`` members are written whole.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

import json
import zipfile

from fasttok.artifacts import provenance, write_bytes_atomic
from fasttok.episodes import Episodes
from fasttok.errors import InputError
from fasttok.outputs import FileKind
from fasttok.writers import ProgressCallback, WriteResult

NPZ_MARKER = "fasttok"
"""The member that marks an ``.npz`` fasttok wrote: a 0-d string, the JSON provenance (version, command line)."""


def is_fasttok_npz(path: Path) -> bool:
    """True when ``path`` is an ``.npz`` with fasttok's ``fasttok`` member (read from the zip index only)."""
    try:
        with zipfile.ZipFile(path) as zf:
            return f"{NPZ_MARKER}.npy" in zf.namelist()
    except (OSError, zipfile.BadZipFile):
        return False


NPZ_FILE = FileKind(what="fasttok .npz", is_ours=is_fasttok_npz)


def write_npz(episodes: Episodes, out: str | Path, *, on_episode: ProgressCallback | None = None) -> WriteResult:
    """Write ``episodes`` to ``out`` (a ``.npz`` path), atomically."""
    out = Path(out)
    d = episodes.action_dim
    parts: list[np.ndarray] = []
    ends: list[int] = []
    total = 0
    for i, ep in enumerate(episodes):
        a = np.asarray(ep, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] != d:
            raise InputError(f"episode {i} has shape {a.shape}, expected (T, {d})")
        if a.shape[0] == 0:
            continue
        parts.append(a)
        total += a.shape[0]
        ends.append(total)
        if on_episode is not None:
            on_episode(i + 1)
    if not parts:
        raise InputError(f"{episodes.source}: no non-empty episodes to write")
    arrays: dict[str, np.ndarray] = {
        "actions": np.concatenate(parts),
        "episode_ends": np.asarray(ends, dtype=np.int64),
        "dim_names": np.asarray(list(episodes.dim_names), dtype=np.str_),
    }
    if episodes.fps is not None:
        arrays["fps"] = np.float64(episodes.fps)
    arrays[NPZ_MARKER] = np.asarray(json.dumps(provenance(format=1)), dtype=np.str_)
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    write_bytes_atomic(out, buf.getvalue())
    return WriteResult(
        path=str(out), format="npz", n_episodes=len(ends), n_steps=total, action_dim=d,
        fps=episodes.fps, dim_names=list(episodes.dim_names),
    )
