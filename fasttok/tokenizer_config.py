"""Checks on a tokenizer directory's files before they are used: one line naming the file and the field.

``processor_config.json`` fields are typed: ``scale`` a finite positive
number; ``min_token``, ``max_token``, ``min_coefficient`` integers;
``time_horizon``, ``action_dim``, ``vocab_size`` positive integers (each
but ``scale`` and ``min_token`` may be null). A ``fasttok`` block, when
present, must be an object whose ``format`` this fasttok reads.
``tokenizer.json`` must be UTF-8 text (a file cut mid-character is not).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

from fasttok.errors import TokenizerError

_INTEGERS = ("min_token", "max_token", "min_coefficient")
_POSITIVE_INTEGERS = ("time_horizon", "action_dim", "vocab_size")


def _is_int(value: Any) -> bool:
    if isinstance(value, bool):
        return False
    if isinstance(value, int):
        return True
    return isinstance(value, float) and math.isfinite(value) and value.is_integer()


def check_config(config: dict[str, Any], where: str, format_version: int) -> None:
    """Raise TokenizerError when a field of ``config`` (read from ``where``) has the wrong type or value."""
    scale = config.get("scale")
    if scale is not None and (isinstance(scale, bool) or not isinstance(scale, (int, float))
                              or not math.isfinite(scale) or scale <= 0):
        raise TokenizerError(f"{where}: 'scale' must be a positive number, got {scale!r}",
                             hint="e.g. \"scale\": 10")
    for key in _INTEGERS + _POSITIVE_INTEGERS:
        value = config.get(key)
        if value is None:
            continue
        if not _is_int(value) or (key in _POSITIVE_INTEGERS and value <= 0):
            kind = "a positive integer" if key in _POSITIVE_INTEGERS else "an integer"
            raise TokenizerError(f"{where}: '{key}' must be {kind} or null, got {value!r}")
    block = config.get("fasttok")
    if block is None:
        return
    if not isinstance(block, dict):
        raise TokenizerError(f"{where}: 'fasttok' must be an object, got {type(block).__name__}")
    if "format" in block and block["format"] != format_version:
        raise TokenizerError(
            f"{where}: fasttok.format is {block['format']!r}, this fasttok reads format {format_version}",
            hint="write it again with this fasttok: train or re-horizon",
        )


def read_tokenizer_json(path: Path) -> str:
    """The text of ``tokenizer.json``; TokenizerError naming the file when it cannot be read as UTF-8."""
    try:
        return Path(path).read_bytes().decode("utf-8")
    except OSError as exc:
        raise TokenizerError(f"cannot read {path}: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise TokenizerError(
            f"{path} is not UTF-8 text (byte {exc.start}: {exc.reason}); the file is cut or damaged",
            hint="copy the tokenizer directory again",
        ) from None
