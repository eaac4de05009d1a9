"""Readers: any supported source → one :class:`fasttok.episodes.Episodes`.

One module per format, one registry. A reader module registers a
:class:`ReaderSpec` with ``register``; :func:`open_source` picks the first
spec whose ``sniff(path)`` accepts the path. Options every reader takes are
in :class:`ReadOptions`; a reader ignores options that do not apply to it
(the CLI refuses such options before reading: ``fasttok_cli.source_options``).
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from fasttok.episodes import Episodes
from fasttok.errors import SourceError


@dataclass(frozen=True)
class ReadOptions:
    """Options shared by all readers.

    ``keys``: feature/column names to concatenate (LeRobot, parquet, npz);
    default ``("action",)``. ``dims``: dimension indices to keep after
    concatenation. ``topic``/``field``: message topic and field path
    (``points[0].velocities``) for logs. ``fps``: override of the control rate
    (Hz). ``strict``: refuse NaN/inf instead of counting and dropping.
    ``gap_factor``: split episodes at time gaps above this × the median period.
    ``skip_bad_messages``: logs: drop and count messages that cannot be read
    like the first (other joint names, another length, a JointTrajectory
    without points) instead of refusing the log at the first one.
    ``publisher``: ROS1 bags: read only this publisher's messages (``callerid``).
    ``joints``: logs whose messages name their values (JointState): read these
    joints in this order (the others are left out) instead of the first message's.
    ``state_key``: the per-step state feature/array (LeRobot default
    ``observation.state`` when the dataset has it, npz default ``states``);
    read by :meth:`Episodes.iter_records`, never part of the actions.
    """

    keys: tuple[str, ...] = ("action",)
    dims: tuple[int, ...] | None = None
    topic: str | None = None
    field: str | None = None
    fps: float | None = None
    strict: bool = False
    gap_factor: float = 5.0
    skip_bad_messages: bool = False
    publisher: str | None = None
    joints: tuple[str, ...] | None = None
    state_key: str | None = None


@dataclass(frozen=True)
class ReaderSpec:
    name: str
    sniff: Callable[[Path], bool]
    open: Callable[[Path, ReadOptions], Episodes]
    description: str = ""


_REGISTRY: list[ReaderSpec] = []
_READER_MODULES = ["arrays", "lerobot", "mcap_reader", "rosbag"]
_loaded = False


def register(spec: ReaderSpec) -> ReaderSpec:
    """Add a reader to the registry (called by reader modules at import)."""
    _REGISTRY.append(spec)
    return spec


def _load_all() -> None:
    global _loaded
    if _loaded:
        return
    _loaded = True
    for name in _READER_MODULES:
        try:
            importlib.import_module(f"fasttok.readers.{name}")
        except ModuleNotFoundError as exc:
            if exc.name != f"fasttok.readers.{name}":
                raise


def readers() -> list[ReaderSpec]:
    """All registered readers, in sniffing order."""
    _load_all()
    return list(_REGISTRY)


def open_source(path: str | Path, options: ReadOptions | None = None, **kwargs) -> Episodes:
    """Open any supported source as :class:`Episodes`.

    ``kwargs`` are :class:`ReadOptions` fields, for convenience.
    """
    options = options or ReadOptions(**kwargs)
    p = Path(path)
    episodes = find_reader(p).open(p, options)
    if options.fps is not None:
        episodes = episodes.with_fps(options.fps)
    return episodes


def find_reader(path: str | Path) -> ReaderSpec:
    """The reader that accepts ``path`` (cheap: sniffing reads no data); SourceError when none does."""
    p = Path(path)
    if not p.exists():
        raise SourceError(f"source not found: {p}")
    for spec in readers():
        if spec.sniff(p):
            return spec
    kinds = ", ".join(s.description or s.name for s in readers())
    raise SourceError(f"{p} is not a recognized source", hint=f"supported: {kinds}")
