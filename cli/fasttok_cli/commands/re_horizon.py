"""``fasttok re-horizon``: a tokenizer trained on 1 s chunks, used on m-step chunks."""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Optional

import typer

from fasttok.horizon import parse_horizon
from fasttok.outputs import check_output
from fasttok.rehorizon import check_rehorizon_options, rehorizon_on
from fasttok.tokenizer import TOKENIZER_DIR
from fasttok_cli import console
from fasttok_cli.common import (
    FPS_HELP,
    HORIZON_HELP,
    TOKENIZER_HELP,
    check_fps,
    load_tokenizer,
    resolve_steps,
    stats_table,
)
from fasttok_cli.source_params import SOURCE, SourceOptions, source_options


def register(app: typer.Typer) -> None:
    @app.command("re-horizon")
    @source_options(help={"fps": FPS_HELP + " Needed for seconds without --on."})
    def re_horizon_cmd(
        tokenizer: str = typer.Argument("fast-plus", help=TOKENIZER_HELP),
        horizon: str = typer.Option(..., "--horizon", "-H", help="New chunk length m. " + HORIZON_HELP),
        out: Path = typer.Option(..., "-o", "--out", "--output", help="Output tokenizer directory (written atomically)."),
        action_dim: Optional[int] = typer.Option(None, "--action-dim", help="Action dimension d to record (default: the data's); must agree with --on and the tokenizer's norm stats."),
        on: Optional[Path] = typer.Option(None, "--on", help="Episodes to measure token lengths and MSE on, at the old and the new horizon (a file, dataset, directory or quoted glob)."),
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
        opts: SourceOptions = SOURCE,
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
        check_fps(opts.fps)
        parse_horizon(horizon)  # its syntax; the steps may need the source's rate
        from fasttok_cli.source_options import check_data_sources, open_data

        listed = check_data_sources([on] if on is not None else [], opts)  # a file, dataset, directory or glob
        check_rehorizon_options(retrain=retrain, has_data=on is not None, val_fraction=val_episodes,
                                code_start=code_start, stride=stride)
        tok = load_tokenizer(tokenizer)
        episodes = None
        if on is not None:
            episodes = open_data(on, opts, listed=listed).episodes
        rate = episodes.fps if episodes is not None else opts.fps
        new_steps = resolve_steps(horizon, rate)
        with console.progress() as bar:

            def progress(total: int) -> Callable[[int], None]:
                job = bar.add_task("measuring", total=total)  # one bar task per measured horizon
                return lambda _n: bar.advance(job)

            done = rehorizon_on(
                tok, new_steps, episodes, horizon_text=horizon, action_dim=action_dim, retrain=retrain,
                vocab_size=vocab_size, val_fraction=val_episodes, seed=seed, stride=stride,
                code_start=code_start,  # type: ignore[arg-type]  # checked by check_rehorizon_options
                source_name=str(on) if on is not None else None, on_info=console.info, on_warning=console.warn,
                progress=progress,
            )
        new_tok, d, comparison = done.tokenizer, done.action_dim, done.comparison
        report: dict = {"output": str(out), "source_tokenizer": tokenizer, "source_tokenizer_sha256": tok.sha256,
                        "horizon": horizon, "horizon_steps": new_steps, "action_dim": d, **done.report}
        results = ([{"label": lab, "split": done.split, **r.to_dict()} for lab, r in zip(comparison.labels, comparison.results)]
                   if comparison is not None else [])
        new_tok.save(out, source_tokenizer=tokenizer, source_tokenizer_sha256=tok.sha256, horizon=horizon,
                     horizon_steps=new_steps, fps=rate, retrained=retrain)
        report["tokenizer_sha256"] = new_tok.sha256
        if json_out:
            console.emit_results(results, **report)
            return
        if comparison is not None:
            console.print_table(stats_table(comparison.results, comparison.labels,
                                          title=f"{tokenizer} re-horizoned to {horizon} on {on}"))
        console.out.print(f"wrote {out} (time_horizon={new_steps}, action_dim={d}, sha256 {new_tok.sha256[:12]}…)")
