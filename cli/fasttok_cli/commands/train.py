"""``fasttok train``: fit normalization stats and a FAST tokenizer on episodes."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional, cast

import typer

from fasttok.errors import InputError
from fasttok.fitting import train_tokenizer
from fasttok.horizon import parse_horizon
from fasttok.outputs import check_output
from fasttok.tokenizer import TOKENIZER_DIR
from fasttok_cli import console
from fasttok_cli.common import ADDRESS_OPTION, ENGINE_OPTION, HORIZON_HELP, WORKERS_OPTION, resolve_steps, stats_table
from fasttok_cli.source_params import SOURCE, SourceOptions, source_options


def register(app: typer.Typer) -> None:
    @app.command("train")
    @source_options()
    def train_cmd(
        source: Path = typer.Argument(
            ..., help="Episodes: LeRobot dir, MCAP, ROS bag, .npz/.npy/.parquet; or a directory or quoted glob "
                      "('logs/*.mcap') of files of one format, read as one source."),
        horizon: str = typer.Option("1s", "--horizon", "-H", help=HORIZON_HELP),
        out: Path = typer.Option(..., "-o", "--out", "--output", help="Output tokenizer directory (written atomically)."),
        vocab_size: int = typer.Option(1024, "--vocab-size", help="Target vocab size (256 byte symbols + merges)."),
        scale: float = typer.Option(10.0, "--scale", help="Quantization scale: q = round(scale·DCT coefficient)."),
        val_episodes: float = typer.Option(0.1, "--val-episodes", help="Share of episodes held out for evaluation (by episode)."),
        seed: int = typer.Option(0, "--seed", help="Seed of the episode split and of chunk subsampling."),
        norm: str = typer.Option("quantile", "--norm", help="Normalization: quantile (q01/q99, exact) or zscore."),
        stride: int = typer.Option(1, "--stride", help="Steps between consecutive training windows."),
        alphabet: str = typer.Option(
            "bytelevel", "--alphabet",
            help="bytelevel: 256 byte symbols + merges, like FAST+; reference: also chr(0..max-min) as the reference recipe does (adds dead ids); both keep all 256 byte symbols.",
        ),
        code_start: str = typer.Option(
            "letters", "--code-start",
            help="letters: characters start in a block of letters (U+0100 / U+4E00) so a chunk stays one "
            "pre-tokenizer word, as with FAST+ (≈25 % fewer tokens on Meta-World); data: the reference "
            "recipe (min_token = the data's minimum, codes from chr(0)).",
        ),
        min_frequency: int = typer.Option(2, "--min-frequency", help="BPE merges need at least this many occurrences."),
        max_train_chunks: int = typer.Option(200_000, "--max-train-chunks", help="Subsample (seeded) to at most this many chunks."),
        opts: SourceOptions = SOURCE,
        export_norm_stats: Optional[str] = typer.Option(
            None, "--export-norm-stats", metavar="FORMAT",
            help="openpi: DIR/norm_stats.json also carries openpi's block {\"norm_stats\": {\"actions\": "
            "{mean, std, q01, q99}}}, so openpi's normalize.load(DIR) reads the same file (it ignores fasttok's keys).",
        ),
        workers: int = WORKERS_OPTION,
        engine: str = ENGINE_OPTION,
        address: Optional[str] = ADDRESS_OPTION,
        json_out: bool = typer.Option(
            False, "--json",
            help="JSON on stdout: the summary, with results [train, held_out] (docs/json.md).",
        ),
    ) -> None:
        """Fit normalization stats and a FAST tokenizer on episodes.

        Fits normalization stats (exact quantiles by default) and a byte-level BPE
        on the training episodes' chunks, then reports alphabet size, dead ids, token
        lengths, reconstruction MSE (on normalized actions) and compression on the
        training AND the held-out episodes. DIR holds tokenizer.json,
        processor_config.json (with the fasttok version, command line and seed) and
        norm_stats.json (which openpi reads too with --export-norm-stats openpi)."""
        from fasttok_cli.source_options import check_data_sources, open_data

        if norm not in ("quantile", "zscore"):
            raise InputError(f"--norm must be quantile or zscore, got '{norm}'")
        if alphabet not in ("bytelevel", "reference"):
            raise InputError(f"--alphabet must be bytelevel or reference, got '{alphabet}'")
        if code_start not in ("letters", "data"):
            raise InputError(f"--code-start must be letters or data, got '{code_start}'")
        if vocab_size <= 256:
            raise InputError(f"--vocab-size must exceed the 256 byte-level symbols, got {vocab_size}")
        if not scale > 0:
            raise InputError(f"--scale must be positive, got {scale}")
        if stride < 1 or max_train_chunks < 1 or min_frequency < 1:
            raise InputError("--stride, --max-train-chunks and --min-frequency must be ≥ 1")
        if not 0.0 <= val_episodes < 1.0:
            raise InputError(f"--val-episodes must be in [0, 1), got {val_episodes}")
        if export_norm_stats not in (None, "openpi"):
            raise InputError(f"--export-norm-stats must be openpi, got '{export_norm_stats}'")
        check_output(out, "-o", directory=TOKENIZER_DIR)  # before any work
        from fasttok.parallel import Engine, Runner, check_engine

        run_on = check_engine(engine, workers, address)
        parse_horizon(horizon)  # its syntax; the steps need the source's rate
        listed = check_data_sources([source], opts)
        with Runner(run_on) as runner:
            opened = open_data(source, opts, runner, listed=listed)  # a file, dataset, directory or glob
            episodes = opened.episodes
            steps = resolve_steps(horizon, episodes.fps)
            evaluate = None
            if run_on != Engine():
                from fasttok.parallel.tasks import stats_evaluator

                evaluate = stats_evaluator(source, opened.options, runner, run_on.workers)
            result = train_tokenizer(
                episodes, steps, vocab_size=vocab_size, scale=scale, val_fraction=val_episodes,
                seed=seed, stride=stride, min_frequency=min_frequency,
                max_train_chunks=max_train_chunks, horizon_text=horizon, on_stage=console.info,
                on_warning=console.warn,
                # the library checks these strings and names the option in its error
                norm_mode=cast(Any, norm), alphabet=cast(Any, alphabet), code_start=cast(Any, code_start),
                show_progress=console.verbosity() >= 0 and console.err.is_terminal, evaluate=evaluate,
                **({} if run_on == Engine() else
                   {"runner": runner, "source_path": source, "read_options": opened.options}),
            )
        tok = result.tokenizer
        tok.norm_stats.export_openpi = export_norm_stats == "openpi"
        tok.save(out, seed=seed, source=str(source), horizon=horizon, horizon_steps=steps, fps=episodes.fps,
                 normalization=norm, training=result.info)
        if result.info["stopped_early"]:
            console.warn(
                f"training stopped at {tok.vocab_size} ids (< --vocab-size {vocab_size}): no pair occurs "
                f"--min-frequency {min_frequency} times any more"
            )
        if result.info["n_dead_ids"]:
            console.warn(f"{result.info['n_dead_ids']} dead id(s): vocab entries the encoder can never emit")
        summary = {
            "output": str(out),
            "tokenizer_sha256": tok.sha256,
            "horizon": horizon,
            "horizon_steps": steps,
            **result.info,
            "min_token": tok.min_token,
            "min_coefficient": tok.min_coefficient,
            "max_token": tok.max_token,
        }
        if opened.many:  # a directory or glob: the files used and skipped
            summary["files"] = episodes.metadata["files"]
        results = [result.train] + ([result.val] if result.val else [])
        labels = ["train episodes"] + (["held-out episodes"] if result.val else [])
        if json_out:
            splits = ["train", "held_out"]
            engine_key = {} if run_on == Engine() else {"engine": run_on.describe()}
            console.emit_results([{"split": s, "label": lab, **r.to_dict()} for s, lab, r in zip(splits, labels, results)],
                                 **summary, **engine_key)
            return
        console.print_table(stats_table(results, labels, title=f"tokenizer {out} at {horizon}"))
        console.out.print(
            f"alphabet: {summary['alphabet_size']} coefficient values ({tok.min_coefficient}..{tok.max_token}) "
            f"as characters from U+{summary['first_code_point']:04X} (min_token {tok.min_token}), "
            f"vocab {tok.vocab_size} ids, {summary['n_dead_ids']} dead, sha256 {tok.sha256[:12]}…"
        )
