"""Many files as one source: a directory or a glob of logs of one format, aggregated into one :class:`Episodes`.

``fasttok stats logs/ --horizon 400ms`` and ``fasttok stats 'logs/*.mcap'``
(quoted: an unquoted glob is expanded by the shell into separate sources,
one result each). A directory that a reader accepts as a whole (a LeRobot
dataset) stays one dataset; any other directory means its files (recursive,
hidden files left out) that a reader accepts.

Every file is scanned first (opened and read through once, in parallel with
``--workers``): a file that cannot be read (truncated, corrupt), a file whose
action dimension differs from the others', and a file whose rate differs
(a mix of rates) are each named in one line. Without ``skip_bad`` the run
stops there, before any output is written; with it they are skipped and
counted (``source_info.files`` in ``--json``). The episodes of the remaining
files follow each other in sorted path order.
"""

from __future__ import annotations

import glob
import math
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from itertools import chain
from pathlib import Path
from typing import Any

import numpy as np

from fasttok.episodes import Episodes
from fasttok.errors import SourceError

GLOB_CHARS = "*?["


@dataclass(frozen=True)
class FileScan:
    """One file of a many-file source after its scan: counts, dims, rate, or the ``error`` that made it unreadable."""

    path: str
    format: str | None = None
    n_episodes: int = 0
    n_steps: int = 0
    action_dim: int | None = None
    dim_names: tuple[str, ...] = ()
    fps: float | None = None
    fps_source: str = "unknown"
    error: str | None = None


@dataclass
class ManyFiles:
    """The scanned files: ``used`` (in order) and ``skipped`` ((path, reason) pairs)."""

    text: str
    used: list[FileScan]
    skipped: list[tuple[str, str]] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        """For --json (``source_info.files``)."""
        return {"n_files": len(self.used) + len(self.skipped), "n_used": len(self.used),
                "n_skipped": len(self.skipped),
                "skipped": [{"path": p, "reason": r} for p, r in self.skipped]}


def is_many(path: str | Path) -> bool:
    """True for a glob pattern, or a directory that no reader accepts as a whole (e.g. a folder of MCAP logs)."""
    text = str(path)
    if any(c in text for c in GLOB_CHARS) and not Path(text).exists():
        return True
    p = Path(text)
    if not p.is_dir():
        return False
    from fasttok.readers import readers

    return not any(spec.sniff(p) for spec in readers())


def expand(path: str | Path) -> list[Path]:
    """The files a directory or glob names (sorted; only files some reader accepts); SourceError when none."""
    from fasttok.readers import readers

    text = str(path)
    if Path(text).is_dir():
        found = [p for p in sorted(Path(text).rglob("*"))
                 if not any(part.startswith(".") for part in p.relative_to(text).parts)]
    else:
        found = [Path(p) for p in sorted(glob.glob(text, recursive=True))]
    specs = readers()
    files = [p for p in found if (p.is_file() or p.is_dir()) and any(s.sniff(p) for s in specs)]
    # a LeRobot dataset inside a directory is one source; its own files are not
    datasets = [p for p in files if p.is_dir()]
    files = [p for p in files if not any(d in p.parents for d in datasets)]
    if not files:
        raise SourceError(f"{text} names no readable source file",
                          hint="give a directory or a quoted glob of logs of one format, e.g. 'logs/*.mcap'")
    return files


def scan_file(path: str, options: Any) -> FileScan:
    """Open and read one file through (a worker task): its counts, or the one-line reason it cannot be used."""
    from fasttok.readers import find_reader, open_source
    from fasttok.readers.magic import check_magic

    fmt = None
    try:
        check_magic(Path(path))
        fmt = find_reader(Path(path)).name
        eps = open_source(Path(path), options)
        n_eps = n_steps = 0
        d = eps.action_dim
        for a in eps:
            n_eps += 1
            n_steps += len(a)
            if a.ndim != 2 or a.shape[1] != d:
                raise SourceError(f"an episode has shape {a.shape}, expected (T, {d})")
        return FileScan(path, fmt, n_eps, n_steps, d, tuple(eps.dim_names), eps.fps, eps.fps_source)
    except Exception as exc:  # noqa: BLE001 - a corrupt file can fail in any reader library; it is named, not hidden
        text = str(exc).splitlines()[0] if str(exc) else ""
        return FileScan(path, fmt, error=f"{type(exc).__name__}: {text}" if not hasattr(exc, "hint") else str(exc))


def _same_rate(a: float | None, b: float | None) -> bool:
    if a is None or b is None:
        return a is b
    return math.isclose(a, b, rel_tol=1e-6)


def check_files(text: str, scans: list[FileScan]) -> tuple[ManyFiles, list[str]]:
    """The files to use and one line per file left out (unreadable, another format, action dim or rate).

    The reference format, action dimension and rate are the most common among
    the readable files (ties: the first file's). The caller prints the lines,
    then :func:`refuse` stops the run unless the bad files may be skipped.
    """
    good = [s for s in scans if s.error is None]
    problems: list[tuple[str, str]] = [(s.path, f"cannot be read: {s.error}") for s in scans if s.error is not None]
    if good:
        fmt = Counter(s.format for s in good).most_common(1)[0][0]
        d = Counter(s.action_dim for s in good).most_common(1)[0][0]
        rates = Counter(s.fps for s in good)
        fps = rates.most_common(1)[0][0]
        for s in good:
            if s.format != fmt:
                problems.append((s.path, f"is {s.format}, the others are {fmt}"))
            elif s.action_dim != d:
                problems.append((s.path, f"has action dimension {s.action_dim}, the others {d}"))
            elif not _same_rate(s.fps, fps):
                problems.append((s.path, f"has rate {s.fps} Hz ({s.fps_source}), the others {fps} Hz"))
    bad = {p for p, _ in problems}
    used = [s for s in scans if s.path not in bad]
    order = {s.path: i for i, s in enumerate(scans)}
    problems.sort(key=lambda pr: order[pr[0]])
    return ManyFiles(text, used, problems), [f"{p} {why}" for p, why in problems]


def refuse(many: ManyFiles, *, skip_bad: bool) -> None:
    """SourceError when a file is bad and ``skip_bad`` is off, or when no file is left."""
    n = len(many.used) + len(many.skipped)
    if many.skipped and not skip_bad:
        raise SourceError(f"{len(many.skipped)} of {n} file(s) of {many.text} cannot be used (each named above)",
                          hint="fix or remove them, or pass --skip-bad to skip and count them")
    if not many.used:
        raise SourceError(f"no file of {many.text} can be used (each named above)")


def _reader_named(name: str | None):
    """The reader spec called ``name`` (files of a many-file source share one format: no sniffing per file)."""
    from fasttok.readers import readers

    for spec in readers():
        if spec.name == name:
            return spec
    raise SourceError(f"no reader named {name!r}")


def files_episodes(scans: tuple[FileScan, ...] | list[FileScan], options: Any, text: str,
                   metadata: dict[str, Any] | None = None) -> Episodes:
    """One :class:`Episodes` over the scanned files ``scans`` (one format), in order.

    Each pass reopens each file with its format's reader (found once, by
    name) and drops it after its episodes: one file's data is in memory at a
    time (blocks of a long episode, for readers that read in blocks).
    """
    first = scans[0]
    spec = _reader_named(first.format)
    paths = [Path(s.path) for s in scans]

    def iterate() -> Iterator:
        return chain.from_iterable(spec.open(p, options) for p in paths)

    def blocks(max_rows: int) -> Iterator:
        base = 0
        for p in paths:
            last = -1
            for n, block in spec.open(p, options).iter_blocks(max_rows):
                last = n
                yield base + n, block
            base += last + 1

    return Episodes(
        source=text, fps=first.fps, dim_names=list(first.dim_names), iter_factory=iterate,
        fps_source=first.fps_source, n_episodes=sum(s.n_episodes for s in scans),
        n_steps=sum(s.n_steps for s in scans), format=first.format or "unknown",
        metadata=metadata or {}, block_factory=blocks,
    )


def combined_episodes(many: ManyFiles, options: Any) -> Episodes:
    """One :class:`Episodes` over the used files, in order (each file reopened per pass)."""
    return files_episodes(many.used, options, many.text, {"files": many.summary()})


@dataclass(frozen=True)
class FilesRef:
    """A group of scanned files to reopen in a worker as one source (a task's share of a many-file source)."""

    scans: tuple[FileScan, ...]
    options: Any
    positions: None = None

    def open(self) -> Episodes:
        return files_episodes(self.scans, self.options, f"{len(self.scans)} file(s)")


GROUP_STEPS = 1_000_000
"""Steps per task of a many-file source (at least 4 tasks per worker): one task per file would cost a
dispatch, a pickled partial result and a merge per file."""

SCAN_GROUP_FILES = 1000
"""Files per scanning task (at least 4 tasks per worker)."""


def contiguous_groups(weights: list[int], n_groups: int) -> list[tuple[int, int]]:
    """[start, end) index ranges cutting ``weights`` into at most ``n_groups`` contiguous, non-empty groups of
    about equal total weight (in order)."""
    n = len(weights)
    n_groups = max(1, min(int(n_groups), n))
    if n == 0:
        return []
    cum = np.cumsum(np.maximum(np.asarray(weights, dtype=np.float64), 1.0))
    cuts = np.searchsorted(cum, cum[-1] * np.arange(1, n_groups) / n_groups, side="left") + 1
    bounds = sorted({0, n, *(int(c) for c in cuts if 0 < c < n)})
    return [(bounds[i], bounds[i + 1]) for i in range(len(bounds) - 1)]


def file_refs(many: ManyFiles, options: Any, workers: int) -> list[FilesRef]:
    """The used files in contiguous groups of about :data:`GROUP_STEPS` steps (at least 4 per worker)."""
    steps = [s.n_steps for s in many.used]
    n_groups = max(4 * max(1, workers), math.ceil(sum(steps) / GROUP_STEPS))
    return [FilesRef(tuple(many.used[a:b]), options) for a, b in contiguous_groups(steps, n_groups)]


def scan_files(paths: tuple[str, ...] | list[str], options: Any) -> list[FileScan]:
    """:func:`scan_file` for each of ``paths`` (one task scans a group of files)."""
    return [scan_file(p, options) for p in paths]


def scan_all(paths: list[str], options: Any, runner: Any, on_done: Any = None) -> list[FileScan]:
    """Every file scanned by ``runner`` in groups of :data:`SCAN_GROUP_FILES` (at least 4 per worker), in order;
    ``on_done(n_files)`` after each group (progress)."""
    workers = getattr(getattr(runner, "engine", None), "workers", 1)
    n_groups = max(4 * max(1, workers), math.ceil(len(paths) / SCAN_GROUP_FILES))
    groups = contiguous_groups([1] * len(paths), n_groups)
    tasks = [(scan_files, (tuple(paths[a:b]), options)) for a, b in groups]
    out: list[FileScan] = []
    for part in runner.imap(tasks, None if on_done is None else (lambda _i, r: on_done(len(r)))):
        out.extend(part)
    return out
