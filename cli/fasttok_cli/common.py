"""Pieces several commands share: loading tokenizers, horizons, stats tables."""

from __future__ import annotations

import math
from typing import Sequence

import typer
from rich.markup import escape
from rich.table import Table

from fasttok.deployment import DEPLOY_SAMPLES, DEPLOY_TEMPERATURE
from fasttok.errors import InputError
from fasttok.horizon import Horizon, parse_horizon
from fasttok.stats import TokenStats
from fasttok.tokenizer import FastTokenizer
from fasttok_cli import console

TOKENIZER_HELP = "Tokenizer: 'fast-plus' (bundled FAST+) or a directory with tokenizer.json + processor_config.json."
HORIZON_HELP = "Chunk length: 400ms, 0.4s, 6steps or a bare integer (steps; over 2 s of steps warns). Seconds need the rate (--fps or the source's)."
FPS_HELP = "Control rate in Hz (overrides what the source records)."


# Source options shared by the commands that read episodes (one definition, one help text). Commands take
# them all at once with fasttok_cli.source_params.source_options (a SourceOptions); the constants stay for
# commands that declare one alone. An option given for a format it does not apply to is refused (see
# fasttok_cli.source_options.APPLIES_TO).
KEY_OPTION = typer.Option(
    "action", "--key",
    help="Feature(s)/column(s) to read; comma-separated to concatenate (LeRobot, .parquet). LeRobot, .npz (one key), "
         ".parquet only (refused for others).",
)
DIMS_OPTION = typer.Option(None, "--dims", help="Dimensions to keep after concatenation, e.g. 0:7,8.")
TOPIC_OPTION = typer.Option(
    None, "--topic", help="Log topic, MCAP/bags only (refused for others); default: auto-detected from a ranking."
)
FIELD_OPTION = typer.Option(
    None, "--field", help="Message field path, e.g. points[0].velocities. MCAP/bags only (refused for others)."
)
GAP_FACTOR_OPTION = typer.Option(
    5.0, "--gap-factor",
    help="MCAP/bags only (refused for others): split episodes at time gaps above this × the median period.",
)
STRICT_OPTION = typer.Option(False, "--strict", help="Refuse NaN/inf actions instead of dropping the chunks that hold them.")
SKIP_BAD_OPTION = typer.Option(
    False, "--skip-bad-messages",
    help="Logs: drop and count messages that cannot be read like the first (other joint names, another length, "
         "a JointTrajectory without points) instead of refusing the log with the first one's index.")
JOINTS_OPTION = typer.Option(
    None, "--joints", metavar="NAMES",
    help="Logs with named joints (JointState, joint_names): read these joints in this order, leaving others out "
         "(default: all, in the first message's order).")
PUBLISHER_OPTION = typer.Option(
    None, "--publisher", metavar="NAME",
    help="ROS1 bags: read only this publisher's messages on the topic (callerid; stderr lists them when several).")

SKIP_BAD_FILES_OPTION = typer.Option(
    False, "--skip-bad",
    help="A directory or glob of files: skip (and count) the files that cannot be read or differ in action "
         "dimension, format or rate, each named on stderr; without it they stop the run before any output.")

WORKERS_OPTION = typer.Option(
    1, "--workers", "-j",
    help="Processes (local engine) or shards (ray) to measure the episodes in; results are identical for any "
         "number. Default 1: extra workers pay off on sources of more than ~100k chunks.")
ENGINE_OPTION = typer.Option(
    "local", "--engine",
    help="local (this machine, --workers processes) or ray (Ray tasks; needs the fasttok[ray] extra).")
ADDRESS_OPTION = typer.Option(
    None, "--address", metavar="ADDR",
    help="--engine ray: the Ray cluster to join (e.g. ray://head:10001 or auto); default: a local Ray instance.")

# A loaded policy's decoding, as Policy.load takes it (policy-bench, serve).
SAMPLES_OPTION = typer.Option(
    DEPLOY_SAMPLES, "--samples",
    help=f"Trajectories per decode (default {DEPLOY_SAMPLES}, as Policy.load and eval; best-of-N at τ > 0, beam at τ = 0).")
TEMPERATURE_OPTION = typer.Option(DEPLOY_TEMPERATURE, "--temperature",
                                  help="τ of the decoding (0: greedy, or beam search for N > 1).")
MODE_OPTION = typer.Option("exact", "--mode", help="Constraint mode: exact, capacity or none.")
TABLES_OPTION = typer.Option(None, "--tables", help="Other build-dp tables for this tokenizer, m and d.")


def load_tokenizer(name: str) -> FastTokenizer:
    """``fast-plus`` or a directory; errors are one-line TokenizerErrors."""
    return FastTokenizer.load(name)


def resolve_steps(horizon: str, fps: float | None) -> int:
    """Horizon text → steps at ``fps`` (raises HorizonError with both neighbours)."""
    return horizon_to_steps(parse_horizon(horizon), fps)


def horizon_to_steps(horizon: Horizon, fps: float | None) -> int:
    """Steps at ``fps``; warns (stderr) when a bare integer is longer than 2 s there (ms meant?)."""
    steps = horizon.to_steps(fps)
    note = horizon.bare_steps_warning(fps)
    if note:
        console.warn(note)
    return steps


def fmt_float(value: float, digits: int = 3) -> str:
    if value != value:  # NaN
        return "–"
    if value == 0:
        return "0"
    if abs(value) < 1e-3 or abs(value) >= 1e5:
        return f"{value:.{digits}e}"
    return f"{value:.{digits + 1}g}"


def stats_table(results: Sequence[TokenStats], labels: Sequence[str] | None = None, title: str | None = None) -> Table:
    """One column per result, one row per metric (side-by-side comparison).

    Cells fold rather than truncate; print it with :func:`console.print_table`
    (full width off a terminal). Per-dimension MSE rows follow the overall
    MSE, in robot units too when the results carry them (``--robot-units``).
    """
    table = Table(title=title, show_lines=False)
    table.add_column("metric", style="bold", overflow="fold")
    labels = list(labels) if labels else [f"{r.source} @ {r.horizon}" for r in results]
    for label in labels:
        table.add_column(label, justify="right", overflow="fold")

    def row(name: str, values: list[str]) -> None:
        table.add_row(name, *values)

    row("fps", [f"{r.fps:g} ({r.fps_source})" if r.fps else "–" for r in results])
    row("horizon", [f"{r.horizon_steps} steps" + (f" = {r.horizon_steps / r.fps * 1000:g} ms" if r.fps else "") for r in results])
    row("action dim", [str(r.action_dim) for r in results])
    row("episodes (short, skipped)", [f"{r.n_episodes} ({r.n_short_episodes})" for r in results])
    row("chunks", [str(r.n_chunks) for r in results])
    for key in ("mean", "std", "min", "p50", "p90", "p95", "p99", "max"):
        row(f"tokens {key}", [fmt_float(float(r.token_length[key])) for r in results])
    for cov in ("0.95", "0.99", "1.0"):
        row(f"B for {float(cov):.0%}", ["–" if r.suggested_B[cov] is None else str(r.suggested_B[cov]) for r in results])
    row("MSE (normalized)", [fmt_float(r.mse) for r in results])
    names = _dim_labels(results)
    for i, name in enumerate(names):
        row(f"  MSE {name}", [fmt_float(r.mse_per_dim[i]) if i < len(r.mse_per_dim) else "–" for r in results])
    if any(r.mse_robot_units is not None for r in results):
        for i, name in enumerate(names):
            row(f"  MSE {name} (robot units)", [
                fmt_float(r.mse_robot_units[i]) if r.mse_robot_units is not None and i < len(r.mse_robot_units) else "–"
                for r in results
            ])
    row("max |error|", [fmt_float(r.max_abs_error) for r in results])
    row("compression (H·d/tokens)", [fmt_float(r.compression_ratio) for r in results])
    row("decode failures", [str(r.decode_failures) for r in results])
    row("normalization", [r.normalization for r in results])
    row("values clipped by normalization", [f"{r.clipped['normalization']} ({r.clipped_share:.2%})" for r in results])
    row("coefficients clamped", [str(r.clipped["coefficients"]) for r in results])
    if any(r.nonfinite_chunks_dropped for r in results):
        row("NaN/inf chunks dropped", [str(r.nonfinite_chunks_dropped) for r in results])
    return table


def _dim_labels(results: Sequence[TokenStats]) -> list[str]:
    """Row names for the per-dimension rows: the dims' names when all results agree, else ``dim i``."""
    d = max((len(r.mse_per_dim) for r in results), default=0)
    named = [r.dim_names for r in results if r.dim_names]
    if named and all(n == named[0] for n in named) and len(named[0]) == d:
        return [f"{i} {escape(str(n))}" for i, n in enumerate(named[0])]
    return [f"dim {i}" for i in range(d)]


def require_positive(name: str, value: float | int | None, hint: str | None = None) -> None:
    """InputError unless ``value`` is None or a finite number > 0 (NaN and inf are refused)."""
    if value is not None and not (math.isfinite(value) and value > 0):
        raise InputError(f"{name} must be a positive finite number, got {value}", hint=hint)


def check_fps(fps: float | None) -> None:
    """--fps: None, or a finite rate > 0 in Hz."""
    require_positive("--fps", fps, hint="the control rate in Hz, e.g. --fps 50")
