"""``fasttok convert SOURCE -o OUT``: any supported source → a LeRobot v3.0 dataset or an ``.npz``."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from fasttok.errors import InputError
from fasttok_cli import console
from fasttok_cli.source_params import SOURCE, SourceOptions, source_options

HELP = (
    "Convert any source to a LeRobot v3.0 dataset or an .npz, so a slow log is parsed once.\n\n"
    "Converts a source (LeRobot v3.0/v2.1 dataset, .npz, .npy, .parquet, MCAP, ROS bag) to a LeRobot v3.0 "
    "dataset directory or an .npz (actions + episode_ends + fps + dim_names). The format follows OUT's "
    "suffix (.npz → npz, no suffix → LeRobot; another file suffix such as .parquet is refused) unless "
    "--format says. LeRobot stores float32 actions and needs "
    "a control rate (--fps when the source has none). Writes atomically; an existing OUT is replaced only "
    "when fasttok wrote it. Options that do not apply to the source's format (--key on a log, --topic on "
    "an array file) are refused."
)


def convert(
    source: Path = typer.Argument(..., help="Dataset directory, log or array file."),
    out: Path = typer.Option(..., "-o", "--out", "--output", help="Output: a directory (LeRobot v3.0) or a .npz file."),
    format: Optional[str] = typer.Option(None, "--format", help="lerobot or npz (default: from OUT's suffix)."),
    opts: SourceOptions = SOURCE,
    task: Optional[str] = typer.Option(None, "--task", help="Task text for every episode (LeRobot; default: the source's)."),
    json_out: bool = typer.Option(False, "--json", help="Print the result as JSON on stdout (fields: docs/json.md)."),
) -> None:
    from fasttok.outputs import check_output
    from fasttok.writers import FORMATS, infer_format, write_episodes
    from fasttok_cli.source_options import check_sources, open_cli_source

    fmt = (format or infer_format(out)).lower()
    if fmt not in FORMATS:
        raise InputError(f"unknown --format '{format}'", hint=f"use one of: {', '.join(FORMATS)}")
    if Path(out).resolve() == Path(source).resolve() or Path(source).resolve() in Path(out).resolve().parents:
        raise InputError(f"-o {out} would overwrite the source", hint="choose another output path")
    # before reading anything: the output location, then the source and its options
    if fmt == "lerobot":
        from fasttok.writers.lerobot import LEROBOT_DIR

        check_output(out, "-o", directory=LEROBOT_DIR)
    else:
        from fasttok.writers.npz import NPZ_FILE

        check_output(out, "-o", file=NPZ_FILE)
    check_sources([source], opts)

    episodes = open_cli_source(source, opts)
    total = episodes.n_episodes
    with console.progress() as bar:
        job = bar.add_task("converting", total=total)
        result = write_episodes(episodes, out, fmt, task=task, on_episode=lambda n: bar.update(job, completed=n))

    if json_out:
        console.emit_json({"output": str(result.path), "source": episodes.summary(), "warnings": list(episodes.warnings),
                           "result": result.to_dict()})
        return
    fps_txt = f"{result.fps:g} Hz" if result.fps is not None else "fps unknown"
    console.out.print(
        f"wrote {result.path} [{result.format}]: {result.n_episodes} episode(s), {result.n_steps} step(s), "
        f"d={result.action_dim}, {fps_txt}",
        markup=False,
    )


def register(app: typer.Typer) -> None:
    """Add ``convert`` to the app."""
    app.command("convert", help=HELP)(
        source_options(help={"strict": "Refuse NaN/inf actions instead of keeping and counting them."})(convert)
    )
