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
    "a control rate (--fps when the source has none). LeRobot data files are split at --data-file-size-mb "
    "(default 100, LeRobot's data_files_size_in_mb; whole episodes per file, 1000 files per chunk directory); "
    "--workers N writes them in N processes, with the same bytes as one. Writes atomically; an existing OUT is replaced only "
    "when fasttok wrote it. Options that do not apply to the source's format (--key on a log, --topic on "
    "an array file) are refused."
)


def convert(
    source: Path = typer.Argument(
        ..., help="Dataset directory, log or array file; or a directory or quoted glob ('logs/*.mcap') of files of "
                  "one format, written as one dataset."),
    out: Path = typer.Option(..., "-o", "--out", "--output", help="Output: a directory (LeRobot v3.0) or a .npz file."),
    format: Optional[str] = typer.Option(None, "--format", help="lerobot or npz (default: from OUT's suffix)."),
    opts: SourceOptions = SOURCE,
    task: Optional[str] = typer.Option(None, "--task", help="Task text for every episode (LeRobot; default: the source's)."),
    data_file_mb: float = typer.Option(
        100.0, "--data-file-size-mb", metavar="MB",
        help="LeRobot: start a new data file before an episode that would take the file's frames to this many MiB "
             "(uncompressed Arrow size; LeRobot's data_files_size_in_mb, default 100)."),
    workers: int = typer.Option(
        1, "--workers", "-j",
        help="LeRobot: processes writing the data files (each a run of whole files); the output is byte-identical "
             "for any number. Default 1; each worker reopens the source, so more pay off on large sources."),
    json_out: bool = typer.Option(False, "--json", help="Print the result as JSON on stdout (fields: docs/json.md)."),
) -> None:
    from fasttok.outputs import check_output
    from fasttok.writers import FORMATS, infer_format
    from fasttok_cli.source_options import check_data_sources, open_data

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
    from fasttok.parallel import Runner, check_engine
    from fasttok.writers.lerobot_files import Layout

    run_on = check_engine("local", workers)
    if fmt == "lerobot":
        Layout.of(1, None, data_file_mb)  # a bad size fails before any reading
    elif workers > 1:
        raise InputError("--workers applies to LeRobot output only (an .npz is written whole)",
                         hint="drop --workers, or write a LeRobot directory")
    listed = check_data_sources([source], opts)

    with Runner(run_on) as runner:
        opened = open_data(source, opts, runner, listed=listed)  # a file, dataset, directory or glob (its files scanned)
        episodes = opened.episodes
        result = _write(episodes, opened, out, fmt, task, data_file_mb, runner)

    if json_out:
        files = {"files": episodes.metadata["files"]} if opened.many else {}  # a directory or glob: used/skipped
        console.emit_json({"output": str(result.path), "source": {**episodes.summary(), **files},
                           "warnings": list(episodes.warnings), "result": result.to_dict()})
        return
    fps_txt = f"{result.fps:g} Hz" if result.fps is not None else "fps unknown"
    console.out.print(
        f"wrote {result.path} [{result.format}]: {result.n_episodes} episode(s), {result.n_steps} step(s), "
        f"d={result.action_dim}, {fps_txt}",
        markup=False,
    )


def _write(episodes, opened, out: Path, fmt: str, task: Optional[str], data_file_mb: float, runner):
    """Write ``episodes`` as ``fmt`` with a progress bar (LeRobot files by ``runner``'s workers)."""
    from fasttok.writers import write_episodes

    with console.progress() as bar:
        job = bar.add_task("converting", total=episodes.n_episodes)

        def advance(n: int) -> None:
            bar.update(job, completed=n)

        if fmt == "lerobot":
            from fasttok.parallel.tasks import SourceRef
            from fasttok.writers.lerobot import write_lerobot

            return write_lerobot(episodes, out, task=task, on_episode=advance, data_file_mb=data_file_mb,
                                 runner=runner, source_ref=SourceRef(str(opened.path), opened.options))
        return write_episodes(episodes, out, fmt, task=task, on_episode=advance)


def register(app: typer.Typer) -> None:
    """Add ``convert`` to the app."""
    app.command("convert", help=HELP)(
        source_options(help={"strict": "Refuse NaN/inf actions instead of keeping and counting them."})(convert)
    )
