"""Option helpers shared by several commands."""

from __future__ import annotations

from pathlib import Path

from fasttok.errors import InputError


def parse_dims(text: str | None) -> list[int] | None:
    """``0:7,8`` → [0, 1, ..., 6, 8]; None stays None."""
    if text is None or not str(text).strip():
        return None
    dims: list[int] = []
    for part in str(text).split(","):
        part = part.strip()
        try:
            if ":" in part:
                lo, hi = part.split(":", 1)
                dims.extend(range(int(lo), int(hi)))
            else:
                dims.append(int(part))
        except ValueError:
            raise InputError(f"cannot parse --dims '{text}'", hint="use e.g. 0:7,8") from None
    if not dims:
        raise InputError(f"--dims '{text}' selects no dimension")
    return dims


def existing_path(path: str | Path, what: str = "file") -> Path:
    p = Path(path)
    if not p.exists():
        raise InputError(f"{what} not found: {p}")
    return p
