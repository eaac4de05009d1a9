"""Output locations, checked before any work: one helper every command uses.

:func:`check_output` refuses, with one :class:`~fasttok.errors.ArtifactError`
line, an output path that could only fail (or do harm) after minutes of
reading and training:

* a path under ``/proc``, ``/sys`` or ``/dev`` (not places for files);
* a missing parent folder (fasttok does not create folders you did not ask
  for: a typo in ``-o`` should not grow a tree) or a parent that is a file;
* a parent folder fasttok cannot write in (permissions, a read-only file
  system): probed by creating and removing a temporary file there, which is
  what the atomic write will do;
* an existing file or directory that fasttok did not write: a directory is
  judged by its :class:`~fasttok.artifacts.DirectoryKind`, a file by its
  :class:`FileKind` (fasttok's ``.npz`` files carry a ``fasttok`` member, its
  plots a ``fasttok-plot`` marker in their metadata). fasttok never replaces
  a file or directory it cannot recognize as its own.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

from fasttok.artifacts import DirectoryKind, ensure_replaceable
from fasttok.errors import ArtifactError

SYSTEM_TREES = ("/proc", "/sys", "/dev")
"""Pseudo file systems: never an output location."""


@dataclass(frozen=True)
class FileKind:
    """A kind of file artifact and how to tell that fasttok wrote one (``is_ours(path)``)."""

    what: str
    is_ours: Callable[[Path], bool]


def _under(path: Path, tree: str) -> bool:
    return path == Path(tree) or Path(tree) in path.parents


def check_output(
    path: str | os.PathLike,
    option: str = "-o",
    *,
    directory: DirectoryKind | None = None,
    file: FileKind | None = None,
) -> Path:
    """Refuse (ArtifactError, one line naming ``option``) an output location that cannot or must not be written.

    Give ``directory`` for a directory artifact, ``file`` for a file artifact
    (exactly one). Returns the absolute path. Cheap: no source is read.
    """
    if (directory is None) == (file is None):
        raise TypeError("give exactly one of directory= or file=")
    path = Path(os.path.abspath(path))
    real = Path(os.path.realpath(path))
    for tree in SYSTEM_TREES:
        if _under(path, tree) or _under(real, tree):
            raise ArtifactError(f"{option} {path} is under {tree}, which holds no files of yours",
                                hint=f"choose another {option}")
    parent = path.parent
    if not parent.exists():
        raise ArtifactError(f"{option} {path}: the folder {parent} does not exist",
                            hint=f"create it first: mkdir -p {parent}; or choose another {option}")
    if not parent.is_dir():
        raise ArtifactError(f"{option} {path}: {parent} is not a folder", hint=f"choose another {option}")
    try:
        fd, probe = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".probe", dir=parent)
    except OSError as exc:
        raise ArtifactError(f"{option} {path}: cannot write in {parent} ({exc.strerror or exc})",
                            hint=f"choose a writable {option}") from None
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(probe)
    if directory is not None:
        if path.exists() and not path.is_dir():
            raise ArtifactError(f"{option} {path} exists and is not a directory",
                                hint=f"choose another {option} or remove that file yourself")
        return ensure_replaceable(path, directory)
    assert file is not None
    if path.is_dir():
        raise ArtifactError(f"{option} {path} is a directory", hint="give a file name")
    if path.exists() and not file.is_ours(path):
        raise ArtifactError(
            f"{option} {path} exists and is not a {file.what} (fasttok did not write it); refusing to replace it",
            hint=f"choose another {option} or remove that file yourself",
        )
    return path


def file_holds(path: Path, marker: bytes, limit: int = 64 << 20) -> bool:
    """True when the file at ``path`` (at most ``limit`` bytes) contains ``marker``."""
    try:
        if path.stat().st_size > limit:
            return False
        return marker in path.read_bytes()
    except OSError:
        return False
