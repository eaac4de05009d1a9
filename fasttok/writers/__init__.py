"""Writers: any :class:`fasttok.episodes.Episodes` → a file or dataset on disk.

``write_episodes(episodes, out, format=None)`` picks the writer from
``format`` (``"lerobot"`` or ``"npz"``) or, when None, from ``out``: a path
ending in ``.npz`` gets an ``.npz``, anything else a LeRobot v3.0 directory.
Every writer writes atomically (a temporary sibling renamed into place), so an
interrupted conversion leaves nothing behind.
"""

from __future__ import annotations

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


def infer_format(out: str | Path) -> str:
    """``.npz`` → ``"npz"``; anything else → ``"lerobot"`` (a v3.0 directory)."""
    return "npz" if str(out).lower().endswith(".npz") else "lerobot"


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
