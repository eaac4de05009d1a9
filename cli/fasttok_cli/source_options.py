"""Open a data source from the common CLI options (shared by convert, stats, train, build-dp).

Use in a command::

    from fasttok_cli.source_options import open_cli_source

    episodes = open_cli_source(
        source, key=key, dims=dims, topic=topic, field=field, fps=fps, strict=strict, gap_factor=gap_factor
    )

Signatures::

    read_options(*, key: str = "action", dims: str | None = None, topic: str | None = None,
                 field: str | None = None, fps: float | None = None, strict: bool = False,
                 gap_factor: float = 5.0) -> ReadOptions
    open_cli_source(source: Path, *, key: str = "action", dims: str | None = None,
                    topic: str | None = None, field: str | None = None, fps: float | None = None,
                    strict: bool = False, gap_factor: float = 5.0, announce: bool = True) -> Episodes

``key`` is comma-separated (``--key action,observation.state`` concatenates);
``dims`` is ``fasttok_cli.options.parse_dims`` syntax (``0:7,8``). With
``announce`` the source summary goes to stderr (hidden by -q); the source's
warnings and its ``metadata["topic_ranking"]`` are always printed on stderr.
Errors are :class:`fasttok.errors.FasttokError` (the app prints one line, exit 2).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rich.markup import escape

from fasttok.episodes import Episodes
from fasttok.errors import InputError
from fasttok.readers import ReadOptions, open_source
from fasttok_cli import console
from fasttok_cli.options import parse_dims


def read_options(
    *,
    key: str = "action",
    dims: str | None = None,
    topic: str | None = None,
    field: str | None = None,
    fps: float | None = None,
    strict: bool = False,
    gap_factor: float = 5.0,
) -> ReadOptions:
    """:class:`ReadOptions` from the CLI's option strings."""
    keys = tuple(k.strip() for k in str(key or "action").split(",") if k.strip())
    if not keys:
        raise InputError(f"--key '{key}' names no feature", hint="e.g. --key action or --key action,observation.state")
    if fps is not None and fps <= 0:
        raise InputError(f"--fps must be positive, got {fps}")
    if gap_factor <= 1.0:
        raise InputError(f"--gap-factor must be > 1, got {gap_factor}")
    parsed = parse_dims(dims)
    return ReadOptions(
        keys=keys,
        dims=tuple(parsed) if parsed is not None else None,
        topic=topic,
        field=field,
        fps=fps,
        strict=strict,
        gap_factor=gap_factor,
    )


def describe(episodes: Episodes) -> str:
    """One line: where, what format, how many episodes/steps, dimension, rate."""
    fps = f"{episodes.fps:g} Hz ({episodes.fps_source})" if episodes.fps is not None else "fps unknown (pass --fps)"
    n_eps = episodes.n_episodes if episodes.n_episodes is not None else "?"
    n_steps = episodes.n_steps if episodes.n_steps is not None else "?"
    return (
        f"source: {episodes.source} [{episodes.format}]: {n_eps} episode(s), {n_steps} step(s), "
        f"d={episodes.action_dim} ({', '.join(episodes.dim_names)}), {fps}"
    )


def _ranking_lines(ranking: Any) -> list[str]:
    if isinstance(ranking, dict):
        ranking = [{"topic": k, **(v if isinstance(v, dict) else {"score": v})} for k, v in ranking.items()]
    lines = []
    for item in ranking or []:
        if isinstance(item, dict):
            lines.append("  " + ", ".join(f"{k}={v}" for k, v in item.items()))
        else:
            lines.append(f"  {item}")
    return lines


def report_source(episodes: Episodes, announce: bool = True) -> None:
    """Print the summary (if ``announce``), the topic ranking and the warnings on stderr."""
    if announce:
        console.info(escape(describe(episodes)))
    ranking = episodes.metadata.get("topic_ranking")
    if ranking:
        console.info("topic ranking:")
        for line in _ranking_lines(ranking):
            console.err.print(line, markup=False, highlight=False)
    for line in episodes.warnings:
        console.warn(escape(line))


def open_cli_source(
    source: Path,
    *,
    key: str = "action",
    dims: str | None = None,
    topic: str | None = None,
    field: str | None = None,
    fps: float | None = None,
    strict: bool = False,
    gap_factor: float = 5.0,
    announce: bool = True,
) -> Episodes:
    """Open ``source`` with the common CLI options and report it on stderr; see the module docstring."""
    options = read_options(key=key, dims=dims, topic=topic, field=field, fps=fps, strict=strict, gap_factor=gap_factor)
    episodes = open_source(Path(source), options)
    report_source(episodes, announce=announce)
    return episodes
