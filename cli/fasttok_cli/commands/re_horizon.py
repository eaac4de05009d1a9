"""``fasttok re-horizon``: a tokenizer trained on 1 s chunks, used on m-step chunks."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from fasttok.errors import InputError
from fasttok.fitting import sample_chunks
from fasttok.horizon import parse_horizon
from fasttok.normalize import compute_norm_stats
from fasttok.rehorizon import compare_horizons, old_horizon_steps, rehorizon
from fasttok.outputs import check_output
from fasttok.tokenizer import TOKENIZER_DIR, FastTokenizer
from fasttok_cli import console
from fasttok_cli.common import (
    DIMS_OPTION,
    FIELD_OPTION,
    FPS_HELP,
    GAP_FACTOR_OPTION,
    HORIZON_HELP,
    JOINTS_OPTION,
    KEY_OPTION,
    PUBLISHER_OPTION,
    SKIP_BAD_OPTION,
    STRICT_OPTION,
    TOKENIZER_HELP,
    TOPIC_OPTION,
    check_fps,
    load_tokenizer,
    resolve_steps,
    stats_table,
)


def check_action_dim(d: int | None, flag: int | None, tok: FastTokenizer, episodes, on: Path | None) -> None:
    """Refuse an action dimension that disagrees with the data or with the tokenizer's norm stats.

    ``d``: the dimension the output would record (``flag``: ``--action-dim`` as
    given, or None). The output's config and norm_stats.json must agree.
    """
    if flag is not None and flag < 1:
        raise InputError(f"--action-dim must be ≥ 1, got {flag}")
    if flag is not None and episodes is not None and flag != episodes.action_dim:
        raise InputError(
            f"--action-dim {flag} disagrees with {on}, whose actions have {episodes.action_dim} dimension(s)",
            hint="drop --action-dim (the data's dimension is used), or select dims with --dims",
        )
    if tok.norm_stats is not None and d is not None and d != tok.norm_stats.dim:
        what = f"--action-dim {flag}" if flag is not None else f"{on}'s {d} dimension(s)"
        raise InputError(
            f"{what} disagrees with the tokenizer's norm stats ({tok.norm_stats.origin}: "
            f"{tok.norm_stats.dim} dimension(s)); the output's config and norm_stats.json would differ",
            hint=f"use --action-dim {tok.norm_stats.dim} and data of that dimension, or a tokenizer without norm stats",
        )


def register(app: typer.Typer) -> None:
    @app.command("re-horizon")
    def re_horizon_cmd(
        tokenizer: str = typer.Argument("fast-plus", help=TOKENIZER_HELP),
        horizon: str = typer.Option(..., "--horizon", "-H", help="New chunk length m. " + HORIZON_HELP),
        out: Path = typer.Option(..., "-o", "--out", "--output", help="Output tokenizer directory (written atomically)."),
        fps: Optional[float] = typer.Option(None, "--fps", help=FPS_HELP + " Needed for seconds without --on."),
        action_dim: Optional[int] = typer.Option(None, "--action-dim", help="Action dimension d to record (default: the data's); must agree with --on and the tokenizer's norm stats."),
        on: Optional[Path] = typer.Option(None, "--on", help="Episodes to measure token lengths and MSE on, at the old and the new horizon."),
        retrain: bool = typer.Option(False, "--retrain", help="Refit the merges on the new horizon's chunks (needs --on); DIR gets the retrained tokenizer."),
        vocab_size: Optional[int] = typer.Option(None, "--vocab-size", help="Vocab size for --retrain (default: the old tokenizer's)."),
        stride: int = typer.Option(1, "--stride", help="Steps between consecutive measured windows."),
        val_episodes: float = typer.Option(
            0.1, "--val-episodes",
            help="With --retrain: share of --on's episodes held out (by episode); every column is then measured "
            "on the held-out episodes, so the retrained tokenizer is not judged on its own training data.",
        ),
        code_start: str = typer.Option("letters", "--code-start", help="With --retrain: letters or data (see `fasttok train --help`)."),
        seed: int = typer.Option(0, "--seed", help="Seed of --retrain's episode split and chunk subsampling."),
        key: str = KEY_OPTION,
        dims: Optional[str] = DIMS_OPTION,
        topic: Optional[str] = TOPIC_OPTION,
        field: Optional[str] = FIELD_OPTION,
        gap_factor: float = GAP_FACTOR_OPTION,
        strict: bool = STRICT_OPTION,
        skip_bad_messages: bool = SKIP_BAD_OPTION,
        publisher: Optional[str] = PUBLISHER_OPTION,
        joints: Optional[str] = JOINTS_OPTION,
        json_out: bool = typer.Option(
            False, "--json", help="JSON on stdout: the written tokenizer and results, one per column (docs/json.md)."
        ),
    ) -> None:
        """Use a tokenizer trained on long chunks (FAST+: 1 s) on m-step chunks.

        The paper's step 1: tokenize m-step chunks (e.g. 400 ms: 6 steps at 15 Hz)
        with a tokenizer trained on longer ones (FAST+: 1 s). Writes a tokenizer
        directory whose config has the new time_horizon/action_dim (the BPE file is
        unchanged). With --on, reports token lengths and reconstruction MSE at the
        old horizon (the config's time_horizon, or 1 s when it is null) and the new
        one side by side; with --retrain also the tokenizer refit at the new horizon
        (trained on all but --val-episodes of the episodes, all columns measured on
        the held-out ones).

        When the tokenizer has no norm_stats.json (FAST+ has none), the exact
        quantile stats of --on are used and saved as DIR/norm_stats.json, so the
        output tokenizer normalizes the way it was measured. The control rate is
        recorded in the config's fasttok block, so build-dp can warn about a
        source at another rate."""
        check_output(out, "-o", directory=TOKENIZER_DIR)  # before any work
        check_fps(fps)
        parse_horizon(horizon)  # its syntax; the steps may need the source's rate
        if on is not None:
            from fasttok_cli.source_options import check_sources

            check_sources([on], key=key, dims=dims, topic=topic, field=field, fps=fps, gap_factor=gap_factor,
                          skip_bad_messages=skip_bad_messages, publisher=publisher, joints=joints)
        if retrain and on is None:
            raise InputError("--retrain needs data", hint="pass --on SOURCE")
        if not 0.0 <= val_episodes < 1.0:
            raise InputError(f"--val-episodes must be in [0, 1), got {val_episodes}")
        if code_start not in ("letters", "data"):
            raise InputError(f"--code-start must be letters or data, got '{code_start}'")
        if stride < 1:
            raise InputError(f"--stride must be ≥ 1, got {stride}")
        tok = load_tokenizer(tokenizer)
        episodes = None
        if on is not None:
            from fasttok_cli.source_options import open_cli_source

            episodes = open_cli_source(on, key=key, dims=dims, topic=topic, field=field, fps=fps, strict=strict,
                                       gap_factor=gap_factor, skip_bad_messages=skip_bad_messages,
                                       publisher=publisher, joints=joints)
        rate = episodes.fps if episodes is not None else fps
        new_steps = resolve_steps(horizon, rate)
        d = action_dim if action_dim is not None else (episodes.action_dim if episodes is not None else tok.action_dim)
        check_action_dim(d, action_dim, tok, episodes, on)  # before any measuring or writing
        new_tok = rehorizon(tok, new_steps, d)
        report: dict = {"output": str(out), "source_tokenizer": tokenizer, "source_tokenizer_sha256": tok.sha256,
                        "horizon": horizon, "horizon_steps": new_steps, "action_dim": d}
        results: list[dict] = []
        if episodes is not None:
            train_eps = eval_eps = episodes
            if retrain and val_episodes > 0:
                if episodes.count() >= 2:
                    train_eps, eval_eps = episodes.split(val_episodes, seed=seed)
                    report["n_held_out_episodes"] = eval_eps.count()
                    console.info(f"retraining on {train_eps.count()} episodes; every column is measured on the "
                                 f"{eval_eps.count()} held-out episodes")
                else:
                    console.warn(f"{on} has {episodes.count()} episode(s): nothing to hold out; measuring in-sample")
            norm = tok.norm_stats
            normalization = "the tokenizer's norm_stats.json"
            if norm is None:
                norm = compute_norm_stats(train_eps, names=episodes.dim_names, source=episodes.source)
                normalization = f"quantile stats computed exactly from {on}" + (" (training episodes)" if train_eps is not episodes else "")
                new_tok.norm_stats = norm
                console.info(f"normalization: {normalization}; saved with the output as norm_stats.json")
            else:
                console.info(f"normalization: {normalization}")
            old_steps, old_text = old_horizon_steps(tok, episodes.fps)
            columns = []
            if old_steps is not None:
                columns.append((f"old: {old_steps} steps", tok, old_steps, f"{old_steps}steps"))
            else:
                console.warn(old_text)
            columns.append((f"new: {new_steps} steps", new_tok, new_steps, horizon))
            if retrain:
                sample = sample_chunks(train_eps, new_steps, norm, stride=stride, seed=seed)
                console.info(f"retraining the merges on {len(sample.chunks)} chunks of {new_steps} steps")
                retrained = FastTokenizer.fit(
                    sample.chunks, vocab_size=vocab_size or tok.vocab_size, scale=tok.scale, norm_stats=norm,
                    action_dim=d, code_start=code_start,
                )
                columns.append((f"retrained: {new_steps} steps", retrained, new_steps, horizon))
                new_tok = retrained
            with console.progress() as bar:
                total = eval_eps.count() * len(columns)
                job = bar.add_task("measuring", total=total)
                comparison = compare_horizons(columns, eval_eps, norm, normalization, stride=stride,
                                              on_episode=lambda _n: bar.advance(job))
            for w in comparison.warnings:
                console.warn(w)
            report["old_horizon"] = old_text
            report["normalization"] = normalization
            split = "held_out" if eval_eps is not episodes else "all"
            results = [{"label": l, "split": split, **r.to_dict()} for l, r in zip(comparison.labels, comparison.results)]
        new_tok.save(out, source_tokenizer=tokenizer, source_tokenizer_sha256=tok.sha256, horizon=horizon,
                     horizon_steps=new_steps, fps=rate, retrained=retrain)
        report["tokenizer_sha256"] = new_tok.sha256
        if json_out:
            console.emit_results(results, **report)
            return
        if episodes is not None:
            console.print_table(stats_table(comparison.results, comparison.labels,
                                          title=f"{tokenizer} re-horizoned to {horizon} on {on}"))
        console.out.print(f"wrote {out} (time_horizon={new_steps}, action_dim={d}, sha256 {new_tok.sha256[:12]}…)")
