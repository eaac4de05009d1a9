"""``fasttok stats SOURCE… --horizon 400ms``: token lengths, B coverage and reconstruction error."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from fasttok.errors import InputError
from fasttok.horizon import parse_horizon_list
from fasttok.normalize import NormStats, compute_norm_stats
from fasttok.normstats import read_norm_stats_file
from fasttok.stats import token_stats
from fasttok_cli import console
from fasttok_cli.common import (
    DIMS_OPTION,
    FIELD_OPTION,
    FPS_HELP,
    GAP_FACTOR_OPTION,
    JOINTS_OPTION,
    KEY_OPTION,
    PUBLISHER_OPTION,
    SKIP_BAD_OPTION,
    STRICT_OPTION,
    TOKENIZER_HELP,
    TOPIC_OPTION,
    horizon_to_steps,
    load_tokenizer,
    stats_table,
)

NORM_HELP = (
    "Normalization: auto (the tokenizer's norm_stats.json if it has one, else exact quantiles of SOURCE), "
    "tokenizer, source (exact q01/q99 of SOURCE), dataset (a LeRobot meta/stats.json — per-episode-aggregated "
    "quantiles, which can differ a lot from the global ones), or a FILE: fasttok's or openpi's norm_stats.json "
    "or a LeRobot meta/stats.json (detected by content; the entry/feature of --key, openpi's 'actions' for the "
    "default), or a directory holding norm_stats.json or meta/stats.json."
)
NORM_KEYWORDS = ("auto", "tokenizer", "source", "dataset")


def load_norm_file(spec: str, key: str, dims: str | None) -> NormStats | None:
    """The validated stats of ``--norm-stats FILE`` (None for a keyword), read once before any source."""
    if spec in NORM_KEYWORDS:
        return None
    path = Path(spec)
    if path.is_dir():  # openpi's assets directory, or a LeRobot dataset
        path = next((f for f in (path / "norm_stats.json", path / "meta" / "stats.json") if f.is_file()), path)
    if not path.is_file():
        raise InputError(f"--norm-stats '{spec}' is neither {'/'.join(NORM_KEYWORDS)} nor a stats file",
                         hint="a directory must hold norm_stats.json or meta/stats.json")
    from fasttok_cli.source_options import read_options

    opts = read_options(key=key, dims=dims)
    return read_norm_stats_file(path, opts.keys, opts.dims)


def source_info(episodes) -> dict:
    """How a source was read, for --json: format, and for logs topic, field, message type and rates."""
    meta = episodes.metadata
    info = {"format": episodes.format, "fps_source": episodes.fps_source}
    for key in ("topic", "msgtype", "field", "timestamps", "splits_at_gaps", "rate", "codebase_version", "keys",
                "skipped_messages", "duplicates_dropped", "interleaved", "publishers", "publisher"):
        if key in meta:
            info[key] = meta[key]
    return info


def choose_norm(spec: str, tok, episodes, file_stats: NormStats | None = None) -> tuple[NormStats, str]:
    """The normalization for one source, and a sentence saying which it is.

    Stats from a file (the tokenizer's, the dataset's or ``file_stats``) must
    have the source's dimension count; otherwise one line names the file.
    """
    data = f"the actions of {episodes.source}"
    if file_stats is not None:
        file_stats.check_dim(episodes.action_dim, data)
        return file_stats, f"{file_stats.origin}"
    if spec == "auto":
        spec = "tokenizer" if tok.norm_stats is not None else "source"
    if spec == "tokenizer":
        if tok.norm_stats is None:
            raise InputError("the tokenizer has no norm_stats.json", hint="use --norm-stats source")
        tok.norm_stats.check_dim(episodes.action_dim, data)
        return tok.norm_stats, "the tokenizer's norm_stats.json"
    if spec == "source":
        return (
            compute_norm_stats(episodes, names=episodes.dim_names, source=episodes.source),
            "quantile q01/q99 computed exactly from the source",
        )
    if spec == "dataset":
        st = episodes.metadata.get("lerobot_stats")
        if not st:
            raise InputError("--norm-stats dataset needs a LeRobot dataset with meta/stats.json for this key")
        stats_file = str(episodes.metadata.get("lerobot_stats_source") or "meta/stats.json").split(" ")[0]
        norm = NormStats.from_lerobot_stats(st, episodes.dim_names, where=str(Path(episodes.source) / stats_file))
        norm.check_dim(episodes.action_dim, data)
        return norm, "the dataset's meta/stats.json q01/q99"
    raise InputError(f"--norm-stats '{spec}' is neither {'/'.join(NORM_KEYWORDS)} nor a file")  # pragma: no cover


def register(app: typer.Typer) -> None:
    @app.command("stats")
    def stats_cmd(
        sources: List[Path] = typer.Argument(..., help="One or more sources: LeRobot dir, MCAP, ROS bag, .npz/.npy/.parquet."),
        horizon: str = typer.Option("400ms", "--horizon", "-H", help="Chunk length(s), comma-separated: 200ms,400ms,1s or 6steps."),
        tokenizer: str = typer.Option("fast-plus", "--tokenizer", "-t", help=TOKENIZER_HELP),
        stride: int = typer.Option(1, "--stride", help="Steps between consecutive windows (1: every full window)."),
        norm_stats: str = typer.Option("auto", "--norm-stats", help=NORM_HELP),
        fps: Optional[float] = typer.Option(None, "--fps", help=FPS_HELP),
        key: str = KEY_OPTION,
        dims: Optional[str] = DIMS_OPTION,
        topic: Optional[str] = TOPIC_OPTION,
        field: Optional[str] = FIELD_OPTION,
        gap_factor: float = GAP_FACTOR_OPTION,
        strict: bool = STRICT_OPTION,
        skip_bad_messages: bool = SKIP_BAD_OPTION,
        publisher: Optional[str] = PUBLISHER_OPTION,
        joints: Optional[str] = JOINTS_OPTION,
        budget: Optional[int] = typer.Option(None, "--B", help="Mark this token budget on the plot and report its coverage."),
        robot_units: bool = typer.Option(False, "--robot-units", help="Also report MSE per dim in robot units."),
        plot: Optional[Path] = typer.Option(
            None, "--plot",
            help="Write a histogram of token lengths (p99 and B marked): .png, .svg or .pdf by the extension; "
            "replaces only a plot fasttok wrote.",
        ),
        json_out: bool = typer.Option(False, "--json", help="JSON on stdout: {\"format\": 1, \"results\": [...]}, one result per source and horizon (docs/json.md)."),
    ) -> None:
        """How many tokens a chunk takes, how much B must cover, and what the tokenizer loses.

        Every full window of H steps (at --stride) of every episode is a chunk;
        chunks never cross episodes; episodes shorter than H are counted and
        skipped. Reports token length mean/std/min/p50/p90/p95/p99/max, the B
        that covers 95 %, 99 % and 100 % of chunks (smallest B with at least that
        share of chunks ≤ B tokens), reconstruction MSE on normalized actions
        (overall, per dim) and max |error|, compression H·d/mean tokens, decode
        failures and clipped values. Progress and warnings go to stderr."""
        from fasttok_cli.source_options import check_sources, open_cli_source

        if stride < 1:
            raise InputError(f"--stride must be ≥ 1, got {stride}")
        if budget is not None and budget < 1:
            raise InputError(f"--B must be ≥ 1, got {budget}")
        if plot is not None:  # before any work: the plot's format and location
            from fasttok.outputs import check_output
            from fasttok.plots import PLOT_FILE, plot_format

            plot_format(plot)
            check_output(plot, "--plot", file=PLOT_FILE)
        horizons = parse_horizon_list(horizon)
        file_stats = load_norm_file(norm_stats, key, dims)
        check_sources(sources, key=key, dims=dims, topic=topic, field=field, fps=fps, gap_factor=gap_factor,
                      skip_bad_messages=skip_bad_messages, publisher=publisher, joints=joints)
        tok = load_tokenizer(tokenizer)
        if norm_stats == "tokenizer" and tok.norm_stats is None:
            raise InputError(f"--norm-stats tokenizer: {tokenizer} has no norm_stats.json", hint="use --norm-stats source")
        results, labels = [], []
        for src in sources:
            episodes = open_cli_source(src, key=key, dims=dims, topic=topic, field=field, fps=fps, strict=strict,
                                       gap_factor=gap_factor, skip_bad_messages=skip_bad_messages,
                                       publisher=publisher, joints=joints)
            steps_per_horizon = [horizon_to_steps(h, episodes.fps) for h in horizons]  # fail fast, before any work
            norm, norm_text = choose_norm(norm_stats, tok, episodes, file_stats)
            console.info(f"{src}: normalization from {norm_text}")
            for h, steps in zip(horizons, steps_per_horizon):
                with console.progress() as bar:
                    task = bar.add_task(f"{src.name} @ {h.text}", total=episodes.n_episodes)
                    res = token_stats(
                        tok, episodes, steps, norm=norm, normalization=norm_text, stride=stride,
                        source=str(src), horizon=h.text, fps=episodes.fps, fps_source=episodes.fps_source,
                        dim_names=episodes.dim_names, robot_units=robot_units,
                        on_episode=lambda _n: bar.advance(task),
                    )
                res.source_info = source_info(episodes)
                if res.clipped_share > 0.05:  # q01/q99 clip about 2 % by construction
                    console.warn(
                        f"{src} @ {h.text}: normalization clipped {res.clipped_share:.1%} of the action values "
                        f"to [-1, 1] ({res.clipped['normalization']} values; {norm_text})"
                    )
                if res.n_short_episodes:
                    console.warn(f"{src} @ {h.text}: {res.n_short_episodes} episode(s) shorter than {steps} steps were skipped")
                if res.n_chunks == 0:
                    console.warn(f"{src} @ {h.text}: no full chunk of {steps} steps (its result has n_chunks 0)")
                if res.nonfinite_chunks_dropped:
                    console.warn(f"{src}: dropped {res.nonfinite_chunks_dropped} chunk(s) holding NaN/inf")
                results.append(res)
                labels.append(f"{src.name} @ {h.text}")
        if not any(r.n_chunks for r in results):
            raise InputError(
                f"no source has a full chunk at {horizon}", hint="use a shorter --horizon"
            )
        if plot is not None:
            from fasttok.plots import token_length_histogram

            shown = [(r, l) for r, l in zip(results, labels) if r.n_chunks]
            token_length_histogram([r for r, _ in shown], plot, [l for _, l in shown], budget=budget,
                                   tokenizer=tokenizer)
            console.info(f"wrote {plot}")
        if json_out:
            dicts = []
            for r, label in zip(results, labels):
                d = {"label": label, **r.to_dict()}
                if budget is not None:
                    d["coverage_of_B"] = {"B": budget, "share": r.coverage(budget)}
                dicts.append(d)
            console.emit_results(dicts)
            return
        console.print_table(stats_table(results, labels, title=f"token statistics with {tokenizer}"))
        if budget is not None:
            console.out.print(", ".join(f"{l}: B={budget} covers {r.coverage(budget):.2%}" for l, r in zip(labels, results)))
