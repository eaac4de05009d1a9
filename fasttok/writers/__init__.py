"""Writers: any :class:`fasttok.episodes.Episodes` → a file or dataset on disk.

``write_episodes(episodes, out, format=None)`` picks the writer from
``format`` (``"lerobot"`` or ``"npz"``) or, when None, from ``out``: a path
ending in ``.npz`` gets an ``.npz``, a name without a file suffix a LeRobot
v3.0 directory; another file suffix (``.parquet``, ``.txt``) is refused.
Every writer writes atomically (a temporary sibling renamed into place), so an
interrupted conversion leaves nothing behind.
"""

from __future__ import annotations

import re
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

from fasttok.episodes import Episodes
from fasttok.errors import InputError

FORMATS = ("lerobot", "npz")
ProgressCallback = Callable[[int], None]
"""Called with the number of episodes written so far, after each episode."""


@dataclass
class WriteResult:
    """What a writer wrote: ``n_steps`` control steps in ``n_episodes`` episodes of ``action_dim`` dims."""

    path: str
    format: str
    n_episodes: int
    n_steps: int
    action_dim: int
    fps: float | None
    dim_names: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


_FILE_SUFFIX = re.compile(r"\.[A-Za-z][A-Za-z0-9_]{0,9}")


def infer_format(out: str | Path) -> str:
    """``.npz`` → ``"npz"``; a name without a file suffix (or an existing directory) → ``"lerobot"``.

    Any other file suffix (``out.parquet``, ``out.txt``) is refused with an
    :class:`InputError`: a LeRobot dataset is a directory, and writing one
    under a file-like name is almost always a mistake (pass the format
    explicitly to mean it). Suffixes that are not file-like, such as the
    ``.0`` of ``pusht-v3.0``, do not count.
    """
    p = Path(out)
    if p.name.lower().endswith(".npz"):
        return "npz"
    suffix = p.suffix
    if suffix and _FILE_SUFFIX.fullmatch(suffix) and not p.is_dir():
        raise InputError(
            f"cannot tell the output format from '{p.name}': {suffix} is neither .npz nor a directory name",
            hint=f"use a .npz name for an array file, a name without {suffix} for a LeRobot directory, "
                 "or pass --format lerobot / --format npz",
        )
    return "lerobot"


def write_episodes(
    episodes: Episodes,
    out: str | Path,
    format: str | None = None,
    *,
    task: str | None = None,
    on_episode: ProgressCallback | None = None,
) -> WriteResult:
    """Write ``episodes`` to ``out`` as ``format`` (inferred from ``out`` when None)."""
    fmt = format or infer_format(out)
    if fmt == "npz":
        from fasttok.writers.npz import write_npz

        return write_npz(episodes, out, on_episode=on_episode)
    if fmt == "lerobot":
        from fasttok.writers.lerobot import write_lerobot

        return write_lerobot(episodes, out, task=task, on_episode=on_episode)
    raise InputError(f"unknown output format '{fmt}'", hint=f"use one of: {', '.join(FORMATS)}")
