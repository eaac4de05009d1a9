"""``fasttok finetune``: train (or fine-tune) the bundled JAX policy on demonstrations; thin over fasttok.policy.train."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Optional

import typer

from fasttok_cli import console
from fasttok_cli.common import TOKENIZER_HELP
from fasttok_cli.source_params import SOURCE, SourceOptions, source_options

SKIP_BAD_HELP = (
    "A directory or glob of files: skip (and count) the files that cannot be read, differ in action dimension, "
    "format or rate, or lack the states or instructions the others have, each named on stderr; without it "
    "they stop the run before any output.")


def _shift_note(shift_m: float | None) -> str:
    """' (scene shift ±S m)' when the run was trained with one, else ''."""
    return f" (scene shift ±{shift_m:g} m)" if shift_m else ""


def _progress_renderer():
    """(callback, close): a rich bar with loss, tokens/s and ETA on an interactive stderr, else a line per ~10 %."""
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    bar = Progress(
        TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
        TextColumn("ETA"), TimeRemainingColumn(), TextColumn("{task.fields[stats]}"),
        console=console.err, transient=False, disable=console.verbosity() < 0 or not console.err.is_terminal,
    )
    task: dict[str, Any] = {"id": None, "next_line": 0.0}

    def on_progress(p) -> None:
        stats = f"loss {p.loss:.4f}  {p.tokens_per_s:,.0f} tok/s"
        if p.stage == "warning":
            console.warn(p.note)
            return
        if p.stage == "tables":
            bar.stop()
            console.info("training done; building the constraint tables and writing the bundle")
            return
        if not bar.disable:
            if task["id"] is None:
                bar.start()
                task["id"] = bar.add_task("training", total=p.total, stats=stats)
            bar.update(task["id"], completed=p.step, stats=stats)
        elif p.step >= task["next_line"] or p.step == p.total:
            task["next_line"] = p.step + max(1, p.total // 10)
            console.info(f"step {p.step}/{p.total}  {stats}  ETA {p.eta_s:.0f} s")

    return on_progress, bar.stop


def register(app: typer.Typer) -> None:
    @app.command("finetune")
    @source_options(help={"skip_bad": SKIP_BAD_HELP})
    def finetune_cmd(
        data: Path = typer.Argument(
            ..., help="Demonstrations: LeRobot v3.0/v2.1 dir or .npz (actions, states, episode_ends, tasks); or a "
                      "directory or quoted glob ('demos/*.npz') of such files or datasets, read as one source."),
        out: Path = typer.Option(..., "-o", "--out", "--output", help="RUN directory: the self-contained policy bundle."),
        tokenizer: str = typer.Option("fast-plus", "--tokenizer", "-t", help=TOKENIZER_HELP),
        template: str = typer.Option("realfast", "--template", help="realfast (prefix-conditioned, H = 2m) or fast."),
        horizon: str = typer.Option("8steps", "--horizon", "-H", help="m for realfast (window H = 2m), H for fast: 8steps, 0.1s."),
        config: str = typer.Option("small", "--config", help="Preset: tiny (tests), small (CPU), base, large (GPUs)."),
        steps: Optional[int] = typer.Option(None, "--steps", help="Training steps (default: the preset's)."),
        init: Optional[Path] = typer.Option(None, "--init", help="Fine-tune from this RUN (vocabulary grown for new words)."),
        tables: Optional[Path] = typer.Option(None, "--tables", help="build-dp tables for m and d (default: built at the end, B covering 99 % of the chunks)."),
        resume: bool = typer.Option(False, "--resume", help="Continue the interrupted run in -o from its last checkpoint."),
        batch_size: Optional[int] = typer.Option(None, "--batch-size", help="Global batch (split over the devices)."),
        lr: Optional[float] = typer.Option(None, "--lr", help="Peak learning rate (default: the preset's; lower with --init)."),
        seed: int = typer.Option(0, "--seed", help="Seed of initialization, batches and prefix noise."),
        state_format: str = typer.Option("slots", "--state-format", help="slots (learned projection, short prompts) or bins (π0-FAST's 256-bin tokens)."),
        state_hidden: Optional[int] = typer.Option(None, "--state-hidden", help="Width of a GELU layer in front of the state projection (slots only; 0: linear; default: the preset's)."),
        state_features: str = typer.Option("auto", "--state-features", help="What the policy sees of the state: raw (as recorded), metaworld-relative (Meta-World's 39-D observation plus object/goal offsets from the hand and the hand's last step, in metres), or auto: metaworld-relative for states named as `fasttok record` names them, else raw. Kept in the run; Policy.infer still takes the raw state."),
        state_key: Optional[str] = typer.Option(None, "--state-key", help="State feature/array (default observation.state / states)."),
        no_state: bool = typer.Option(False, "--no-state", help="Allow a source without states (a state-free policy)."),
        no_task: bool = typer.Option(False, "--no-task", help="Allow a source without task instructions."),
        prefix_noise: str = typer.Option("dct", "--prefix-noise", help="Training prefixes off the clean labels: dct (default: low-frequency noise), executed (the actions a DART recording really ran, feature action.executed, as `fasttok record` writes), auto (executed when the source has them, else dct) or none."),
        noise_std: Optional[float] = typer.Option(None, "--noise-std", help="Prefix noise per step, normalized units (default: the preset's)."),
        noise_prob: Optional[float] = typer.Option(None, "--noise-prob", help="Share of examples whose prefix is perturbed (default: the preset's)."),
        state_noise: Optional[float] = typer.Option(None, "--state-noise", help="Gaussian noise σ on the normalized training states (default: the preset's)."),
        state_shift: Optional[float] = typer.Option(None, "--state-shift", metavar="METRES", help="Scene shift: translate every world-frame position of a training state (hand, objects, goal) by one random δ in x and y, |δ| ≤ METRES per axis, drawn per example; relative offsets and the action labels are unchanged (0: off; default: the preset's). Acts only with a map that declares positions (metaworld-relative); raw states are never shifted."),
        chunk_loss: Optional[float] = typer.Option(None, "--chunk-loss", help="Weight of the auxiliary chunk regression: each chunk's normalized actions regressed from the hidden state at its header, added to the token loss so the state and prefix are read precisely (training only; 0: off; default: the preset's, 1)."),
        bf16: bool = typer.Option(False, "--bf16", help="bfloat16 compute (parameters stay float32)."),
        opts: SourceOptions = SOURCE,
        json_out: bool = typer.Option(False, "--json", help="Print the summary as JSON on stdout."),
    ) -> None:
        """Train the bundled JAX policy on demonstrations (states, actions, instructions) and write a RUN bundle.

        RUN holds policy.json, vocab.json, tokenizer/, norm_stats.json, params/ (EMA weights),
        constraints/, metrics.jsonl, loss.png and checkpoints/ (for --resume; Ctrl-C saves one).
        An earlier run in -o is replaced unless --resume continues it; any other directory is
        refused. Uses every local device (data-parallel); see the README for multi-host.
        A directory or quoted glob of files trains as one source (each file scanned first: a
        file that cannot be read, or that lacks the states or instructions the others have, is
        named in one line; --skip-bad skips them)."""
        from fasttok.artifacts import ensure_replaceable
        from fasttok.errors import InputError
        from fasttok.policy.config import train_config
        from fasttok_cli.source_options import check_data_sources, open_data

        if state_format not in ("slots", "bins"):
            raise InputError(f"--state-format must be slots or bins, got '{state_format}'")
        read = opts.read_options()
        fps = opts.fps
        overrides = dict(
            data=str(data), out=str(out), tokenizer=tokenizer, template=template, horizon=horizon, steps=steps,
            init=str(init) if init else None, tables=str(tables) if tables else None, resume=resume, lr=lr,
            seed=seed, state_format=state_format, state_key=state_key, allow_no_state=no_state,
            allow_no_task=no_task, noise_mode=prefix_noise, bf16=bf16, state_features=state_features,
            fps=fps, keys=read.keys, dims=read.dims,
        )
        for name, value in (("batch_size", batch_size), ("noise_std", noise_std), ("noise_prob", noise_prob),
                            ("state_noise", state_noise), ("state_shift", state_shift), ("state_hidden", state_hidden),
                            ("chunk_loss", chunk_loss)):
            if value is not None:  # else the preset's
                overrides[name] = value
        cfg = train_config(config, **overrides)
        from fasttok.policy.data import PrefixNoise

        PrefixNoise(cfg.noise_mode, cfg.noise_prob, cfg.noise_std, cfg.noise_freqs)  # type: ignore[arg-type]  # validate early
        from fasttok.policy.checkpoints import RUN_DIR

        ensure_replaceable(out, RUN_DIR)  # before any work (the run checks it again)
        listed = check_data_sources([data], opts)  # a file, dataset, directory or glob
        needs = frozenset(n for n, allowed in (("states", no_state), ("tasks", no_task)) if not allowed)
        from fasttok.policy.train import executed_features, main

        opened = open_data(data, opts, listed=listed, state_key=state_key, needs=needs,
                           extra_keys=executed_features(cfg))  # --prefix-noise executed|auto: action.executed

        on_progress, close = _progress_renderer()
        try:
            result = main(cfg, on_progress=on_progress, episodes=opened.episodes)
        except KeyboardInterrupt:
            close()
            ckpt = Path(out) / "checkpoints"
            if ckpt.is_dir() and any(p.name.isdigit() for p in ckpt.iterdir()):
                console.err.print(f"fasttok: interrupted; the last step is checkpointed in {ckpt}: "
                                  "rerun the same command with --resume")
            else:
                console.err.print("fasttok: interrupted before the first checkpoint; nothing to resume "
                                  "(rerun the same command without --resume)")
            raise typer.Exit(130) from None
        finally:
            close()
        summary = {
            "out": str(result.out),
            "steps": result.steps,
            "resumed_from": result.resumed_from,
            "final_loss": result.final_loss,
            "seconds": round(result.seconds, 2),
            "tokens_per_s": round(result.tokens_per_s, 1),
            "n_params": result.n_params,
            "n_windows": result.n_windows,
            "B": result.B,
            "tables": result.facts.get("tables_source"),
            "template": cfg.template,
            "horizon_steps": result.facts.get("horizon_steps"),
            "action_dim": result.facts.get("action_dim"),
            "fps": result.facts.get("fps"),
            "state_features": result.facts.get("state_features"),
            "state_shift_m": result.facts.get("state_shift_m"),
        }
        if json_out:
            console.emit_json(summary)
            return
        console.out.print(
            f"trained {cfg.name} ({result.n_params:,} parameters) for {result.steps} steps on {result.n_windows} windows "
            f"in {result.seconds:.1f} s: final loss {result.final_loss:.4f}, {result.tokens_per_s:,.0f} tokens/s"
        )
        console.out.print(
            f"{cfg.template}, m = {summary['horizon_steps']} steps, d = {summary['action_dim']}, B = {result.B} "
            f"({summary['tables']}), state features {summary['state_features']}{_shift_note(result.facts.get('state_shift_m'))}; bundle in {result.out} (metrics.jsonl, loss.png)"
        )
