"""Atomic writes and artifact headers (format version, tokenizer sha256).

Every artifact fasttok writes (tokenizer directories, constraint tables,
reports, checkpoints) is first written to a temporary sibling and then renamed
into place, so a crash never leaves a half-written artifact behind.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path
from dataclasses import dataclass
from typing import Any, Callable, Iterator

from fasttok.errors import ArtifactError


def sha256_file(path: str | os.PathLike) -> str:
    """Hex sha256 of a file's bytes."""
    digest = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _umask()
FILE_MODE = 0o666 & ~_UMASK
DIR_MODE = 0o777 & ~_UMASK


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file and a rename (mode as the umask says)."""
    path = Path(os.path.abspath(path))
    if path.is_dir():
        raise ArtifactError(f"{path} is a directory", hint="give a file name")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.chmod(tmp, FILE_MODE)  # mkstemp makes 0600; artifacts are ordinary files
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_json_atomic(path: str | os.PathLike, obj: Any) -> None:
    """Write ``obj`` as indented JSON, atomically."""
    write_bytes_atomic(path, (json.dumps(obj, indent=2, sort_keys=False) + "\n").encode())


@dataclass(frozen=True)
class DirectoryKind:
    """What a kind of artifact directory may hold, and how to tell that fasttok wrote one.

    ``entries``: the names such a directory may contain; ``is_ours(path)``:
    True when the directory carries fasttok's own provenance (e.g. a
    manifest ``kind``). fasttok replaces an existing directory only when it is
    empty, or is ours and holds nothing but ``entries``.
    """

    what: str
    entries: frozenset[str]
    is_ours: Callable[[Path], bool]


def load_json_object(path: str | os.PathLike, error: type[Exception] = ArtifactError) -> dict[str, Any]:
    """The JSON object in ``path``; ``error`` (a FasttokError subclass) says what is wrong otherwise."""
    path = Path(path)
    try:
        obj = json.loads(path.read_text())
    except OSError as exc:
        raise error(f"cannot read {path}: {exc.strerror or exc}") from None
    except json.JSONDecodeError as exc:
        raise error(f"{path} is not valid JSON: {exc.msg} (line {exc.lineno})") from None
    except UnicodeDecodeError as exc:
        raise error(f"{path} is not UTF-8 text (byte {exc.start}: {exc.reason}); the file is cut or damaged") from None
    if not isinstance(obj, dict):
        raise error(f"{path} must hold a JSON object")
    return obj


def read_json_or_none(path: Path) -> Any:
    """The JSON in ``path``, or None when it is missing or unreadable."""
    try:
        return json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None


def ensure_replaceable(path: str | os.PathLike, kind: DirectoryKind | None) -> Path:
    """Refuse (ArtifactError) to write over ``path`` unless it is absent, empty, or an artifact of ``kind``.

    Commands call this before any work, so a refused ``-o`` costs nothing.
    Returns the absolute path.
    """
    path = Path(os.path.abspath(path))
    if not path.exists():
        return path
    if not path.is_dir():
        raise ArtifactError(f"{path} exists and is not a directory", hint="choose another -o")
    entries = sorted(p.name for p in path.iterdir())
    if not entries:
        return path
    foreign = [e for e in entries if kind is None or e not in kind.entries]
    what = kind.what if kind is not None else "artifact"
    if kind is None or not kind.is_ours(path) or foreign:
        shown = ", ".join((foreign or entries)[:3]) + (", …" if len(foreign or entries) > 3 else "")
        reason = f"it holds {shown}" if foreign else "it carries no fasttok provenance"
        raise ArtifactError(
            f"{path} exists and is not a fasttok {what} ({reason}); refusing to replace it",
            hint="choose another -o or remove that directory yourself",
        )
    return path


@contextlib.contextmanager
def atomic_directory(path: str | os.PathLike, kind: DirectoryKind | None = None) -> Iterator[Path]:
    """Yield a temporary directory that replaces ``path`` when the block succeeds.

    An existing directory at ``path`` is replaced only after the new one is
    complete, and only if :func:`ensure_replaceable` allows it: fasttok never
    deletes a directory it did not write. On error nothing at ``path`` changes.
    """
    path = ensure_replaceable(path, kind)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    os.chmod(tmp, DIR_MODE)  # mkdtemp makes 0700; artifacts are ordinary directories
    try:
        yield tmp
        if path.exists():
            old = path.with_name(f".{path.name}.old.{os.getpid()}")
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


_COMMAND_LINE: list[str] | None = None


def set_command_line(argv: list[str]) -> None:
    """Record the command line a CLI invocation was given (the CLI calls this)."""
    global _COMMAND_LINE
    _COMMAND_LINE = list(argv)


def command_line() -> str:
    """The command line of this invocation (as recorded by the CLI, else sys.argv), for provenance."""
    import shlex

    argv = _COMMAND_LINE if _COMMAND_LINE is not None else [Path(sys.argv[0]).name, *sys.argv[1:]]
    return shlex.join(argv)


def provenance(**extra: Any) -> dict[str, Any]:
    """The common provenance block: fasttok version and command line."""
    from fasttok import __version__

    return {"fasttok_version": __version__, "command_line": command_line(), **extra}


def check_header(
    manifest: dict[str, Any],
    *,
    kind: str,
    format_version: int,
    tokenizer_sha256: str | None = None,
    where: str = "",
) -> None:
    """Refuse an artifact whose format or tokenizer hash does not match."""
    got_kind = manifest.get("kind")
    if got_kind is not None and got_kind != kind:
        raise ArtifactError(f"{where or 'artifact'} is a '{got_kind}' artifact, expected '{kind}'")
    got = manifest.get("format")
    if got != format_version:
        raise ArtifactError(
            f"{where or 'artifact'} has format {got!r}, this fasttok reads format {format_version}",
            hint="rebuild it with this fasttok version",
        )
    if tokenizer_sha256 is not None:
        have = manifest.get("tokenizer_sha256")
        if have != tokenizer_sha256:
            raise ArtifactError(
                f"{where or 'artifact'} was built for tokenizer sha256 {str(have)[:12]}…, "
                f"not for this tokenizer ({tokenizer_sha256[:12]}…)",
                hint="rebuild it with the tokenizer you use",
            )
