"""Consoles and verbosity: results go to stdout, progress and warnings to stderr.

``NO_COLOR`` (any value) turns colour off, as https://no-color.org asks.
"""

from __future__ import annotations

import json
import os
import sys
from typing import Any

from rich.console import Console

_state = {"verbosity": 0}


def _color() -> bool:
    return "NO_COLOR" not in os.environ


# file=None: rich resolves sys.stdout / sys.stderr at write time (so redirection and capture work).
out = Console(no_color=not _color(), highlight=False, soft_wrap=True)
err = Console(no_color=not _color(), highlight=False, stderr=True, soft_wrap=True)


def set_verbosity(level: int) -> None:
    """-1 quiet, 0 normal, 1+ verbose."""
    _state["verbosity"] = level


def verbosity() -> int:
    return _state["verbosity"]


def info(message: str) -> None:
    """A progress or status line on stderr (hidden by -q)."""
    if _state["verbosity"] >= 0:
        err.print(message)


def debug(message: str) -> None:
    """A detail line on stderr (shown with -v)."""
    if _state["verbosity"] >= 1:
        err.print(f"[dim]{message}[/dim]")


def warn(message: str) -> None:
    """A warning on stderr (always shown, even with -q)."""
    err.print(f"[yellow]warning:[/yellow] {message}")


JSON_FORMAT = 1
"""Version of every ``--json`` document (fields in docs/json.md); bumped when a field changes or goes."""


def emit_json(obj: dict[str, Any]) -> None:
    """Print one JSON object on stdout, nothing else; ``format`` (:data:`JSON_FORMAT`) comes first."""
    if "format" in obj:
        raise ValueError("'format' is the --json version key; name the field otherwise")
    doc = {"format": JSON_FORMAT, **obj}
    sys.stdout.write(json.dumps(doc, indent=2, default=_json_default) + "\n")
    sys.stdout.flush()


def emit_results(results: list[dict[str, Any]], **context: Any) -> None:
    """A command that can report several results: ``{"format", **context, "results": [...]}``, even for one."""
    emit_json({**context, "results": results})


def _json_default(value: Any) -> Any:
    import numpy as np

    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.floating):
        return float(value)
    if isinstance(value, np.ndarray):
        return value.tolist()
    if hasattr(value, "to_dict"):
        return value.to_dict()
    raise TypeError(f"not JSON serializable: {type(value).__name__}")


def print_table(table: Any) -> None:
    """Print a rich table on stdout without ever truncating a cell.

    On a terminal the table fits the window and long cells wrap (the
    commands' columns fold instead of ending in "…"). Anywhere else (a pipe,
    a file) it is rendered at its natural width, whatever COLUMNS says, so
    every number survives intact for the next program.
    """
    if out.is_terminal:
        out.print(table)
        return
    from rich.measure import Measurement

    wide = Console(no_color=True, highlight=False, width=1_000_000)
    width = Measurement.get(wide, wide.options, table).maximum
    Console(no_color=True, highlight=False, width=max(width, 1)).print(table)


def progress(transient: bool = True):
    """A rich progress bar on stderr, disabled with -q or when stderr is not a TTY."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
    )

    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=err,
        transient=transient,
        disable=_state["verbosity"] < 0 or not err.is_terminal,
    )
