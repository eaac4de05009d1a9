"""``fasttok record``: Meta-World scripted experts recorded as a LeRobot v3.0 dataset."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from fasttok_cli import console

HELP = (
    "Record Meta-World scripted-expert demonstrations as a LeRobot v3.0 dataset.\n\n"
    "Each kept episode has observation.state (39-d), action (4-d, the clean clipped expert action) and the "
    "task's instruction as its task string, at fps = 1/env.dt (80 Hz); it reads back through every fasttok "
    "command and `fasttok finetune`. --episodes counts kept episodes per task: only successful ones are kept "
    "(seeds advance past failures) unless --keep-failures. --noise σ adds DART-style Gaussian noise to the "
    "executed action while the label stays clean; --noise-corr τ > 1 makes that noise an Ornstein-Uhlenbeck "
    "process with the same σ and a correlation time of τ control steps, so it drifts the hand off the expert's "
    "path for about τ steps (recovery data) instead of averaging out. Writes atomically."
)


def record_cmd(
    out: Path = typer.Option(..., "-o", "--out", "--output", help="Output dataset directory (LeRobot v3.0)."),
    tasks: str = typer.Option("mt10", "--tasks", help="mt10, mt50 or comma-separated v3 task names (reach-v3,push)."),
    episodes: int = typer.Option(50, "--episodes", help="Kept episodes per task."),
    noise: float = typer.Option(0.0, "--noise", help="σ of Gaussian noise on the executed action (action units)."),
    noise_corr: float = typer.Option(1.0, "--noise-corr", help="Correlation time τ of the noise in control steps "
                                     "(1: white; e.g. 8: OU noise drifting for ~8 steps)."),
    seed: int = typer.Option(0, "--seed", help="First layout seed (episodes use seed, seed+1, ...)."),
    keep_failures: bool = typer.Option(False, "--keep-failures", help="Keep failed episodes too."),
    max_steps: int = typer.Option(500, "--max-steps", help="Episode limit in control steps."),
    json_out: bool = typer.Option(False, "--json", help="Print the result as one JSON object on stdout."),
) -> None:
    from fasttok.sim.record import RecordConfig, record

    cfg = RecordConfig(str(out), tuple(tasks.split(",")), episodes, seed, noise, keep_failures, max_steps, noise_corr)
    with console.progress() as bar:
        job = bar.add_task("recording", total=None)
        report = record(cfg, on_episode=lambda done, total: bar.update(job, completed=done, total=total))
    if json_out:
        console.emit_json({"kind": "fasttok-record-report", **report.to_dict()})
        return
    table = Table(title=f"{report.path}: {report.n_episodes} episode(s), {report.n_steps} steps at {report.fps:g} Hz")
    for col in ("task", "kept", "failed (skipped)" if not keep_failures else "failed (kept)", "mean steps", "seeds"):
        table.add_column(col, justify="left" if col in ("task", "seeds") else "right")
    for c in report.per_task:
        seeds = f"{c.seeds[0]}..{c.seeds[-1]}" if c.seeds else "–"
        table.add_row(c.task, str(c.kept), str(c.failed), f"{c.steps / max(c.kept, 1):.1f}", seeds)
    console.out.print(table)


def register(app: typer.Typer) -> None:
    """Add ``record`` to the app."""
    app.command("record", help=HELP)(record_cmd)
