"""Pieces several commands share: loading tokenizers, horizons, stats tables."""

from __future__ import annotations

from typing import Sequence

import typer
from rich.table import Table

from fasttok.errors import InputError
from fasttok.horizon import parse_horizon
from fasttok.stats import TokenStats
from fasttok.tokenizer import FastTokenizer

TOKENIZER_HELP = "Tokenizer: 'fast-plus' (bundled FAST+) or a directory with tokenizer.json + processor_config.json."
HORIZON_HELP = "Chunk length: 400ms, 0.4s, 6steps or a bare integer (steps). Seconds need the rate (--fps or the source's)."
FPS_HELP = "Control rate in Hz (overrides what the source records)."


# Source options shared by the commands that read episodes (one definition, one help text).
KEY_OPTION = typer.Option("action", "--key", help="Feature(s)/column(s) to read; comma-separated to concatenate.")
DIMS_OPTION = typer.Option(None, "--dims", help="Dimensions to keep after concatenation, e.g. 0:7,8.")
TOPIC_OPTION = typer.Option(None, "--topic", help="Log topic (MCAP/bags); default: auto-detected from a ranking.")
FIELD_OPTION = typer.Option(None, "--field", help="Message field path, e.g. points[0].velocities.")
GAP_FACTOR_OPTION = typer.Option(5.0, "--gap-factor", help="Logs: split episodes at time gaps above this × the median period.")
STRICT_OPTION = typer.Option(False, "--strict", help="Refuse NaN/inf actions instead of dropping the chunks that hold them.")
SKIP_BAD_OPTION = typer.Option(
    False, "--skip-bad-messages",
    help="Logs: drop and count messages that cannot be read like the first (other joint names, another length, "
         "a JointTrajectory without points) instead of refusing the log with the first one's index.")
JOINTS_OPTION = typer.Option(
    None, "--joints", metavar="A,B,C",
    help="Logs with named joints (JointState, joint_names): read these joints in this order, leaving others out "
         "(default: all, in the first message's order).")
PUBLISHER_OPTION = typer.Option(
    None, "--publisher", metavar="NAME",
    help="ROS1 bags: read only this publisher's messages on the topic (callerid; stderr lists them when several).")


def load_tokenizer(name: str) -> FastTokenizer:
    """``fast-plus`` or a directory; errors are one-line TokenizerErrors."""
    return FastTokenizer.load(name)


def resolve_steps(horizon: str, fps: float | None) -> int:
    """Horizon text → steps at ``fps`` (raises HorizonError with both neighbours)."""
    return parse_horizon(horizon).to_steps(fps)


def fmt_float(value: float, digits: int = 3) -> str:
    if value != value:  # NaN
        return "–"
    if value == 0:
        return "0"
    if abs(value) < 1e-3 or abs(value) >= 1e5:
        return f"{value:.{digits}e}"
    return f"{value:.{digits + 1}g}"


def stats_table(results: Sequence[TokenStats], labels: Sequence[str] | None = None, title: str | None = None) -> Table:
    """One column per result, one row per metric (side-by-side comparison)."""
    table = Table(title=title, show_lines=False)
    table.add_column("metric", style="bold")
    labels = list(labels) if labels else [f"{r.source} @ {r.horizon}" for r in results]
    for label in labels:
        table.add_column(label, justify="right")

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
    row("max |error|", [fmt_float(r.max_abs_error) for r in results])
    row("compression (H·d/tokens)", [fmt_float(r.compression_ratio) for r in results])
    row("decode failures", [str(r.decode_failures) for r in results])
    row("normalization", [r.normalization for r in results])
    row("values clipped by normalization", [f"{r.clipped['normalization']} ({r.clipped_share:.2%})" for r in results])
    row("coefficients clamped", [str(r.clipped["coefficients"]) for r in results])
    if any(r.nonfinite_chunks_dropped for r in results):
        row("NaN/inf chunks dropped", [str(r.nonfinite_chunks_dropped) for r in results])
    return table


def require_positive(name: str, value: float | int | None) -> None:
    if value is not None and value <= 0:
        raise InputError(f"{name} must be positive, got {value}")
