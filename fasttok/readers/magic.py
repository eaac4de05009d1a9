"""What a single-file source starts with (its magic bytes): an empty, cut or foreign file is refused at once.

Checked before any source is read (``fasttok_cli.source_options.check_sources``)
and, for the files of a directory or glob, inside each file's scan (in the
workers, not once per file in the main process).
"""

from __future__ import annotations

from pathlib import Path

from fasttok.errors import SourceError

MAGIC = {
    ".npy": (b"\x93NUMPY",),
    ".npz": (b"PK\x03\x04", b"PK\x05\x06"),  # a zip; PK\x05\x06 is an empty one
    ".mcap": (b"\x89MCAP",),
    ".parquet": (b"PAR1",),
    ".bag": (b"#ROSBAG",),
}


def check_magic(path: Path) -> None:
    """Refuse (SourceError naming the file) a single-file source that is empty or lacks its format's magic bytes."""
    path = Path(path)
    magics = MAGIC.get(path.suffix.lower())
    if magics is None or not path.is_file():
        return
    with open(path, "rb") as f:
        head = f.read(max(len(m) for m in magics))
    if not any(head.startswith(m) for m in magics):
        what = "is empty (0 bytes)" if not head else f"does not start like a {path.suffix} file"
        raise SourceError(f"{path} {what}", hint="the file is cut or not what its name says; copy or write it again")
