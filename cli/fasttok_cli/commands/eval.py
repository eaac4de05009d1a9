"""``fasttok eval RUN|expert``: Meta-World episodes under an execution protocol (sync, realfast, ...)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich import box
from rich.table import Table

from fasttok.errors import InputError
from fasttok_cli import console
from fasttok_cli.common import resolve_steps

HELP = (
    "Evaluate a trained RUN (or the scripted expert) on Meta-World under a real-time execution protocol.\n\n"
    "Protocols: sync (think-then-move: hold the no-op for the delay d, execute s open-loop), realfast (the "
    "method's server/client: prefix A_Q[0:m], queue truncated to it, A[m:2m] appended; never empty while d ≤ m), "
    "naive-async (a new chunk replaces the queue, its first d actions dropped), restricted (inference every s "
    "steps conditioned on the m-step prefix; equals realfast at delay s). The delay is fixed (--delay-steps d, "
    "simulated time) or measured: floor((latency + --external-latency) / --control-period) + 1, build-dp's rule (a chunk arriving exactly on a tick is late for it). 'expert' plans chunks "
    "by rolling the scripted expert forward in a copy of the simulator (after the prefix). Episode i of every "
    "task uses layout seed --seed + i. Steps are control steps (12.5 ms)."
)


def _steps(text: Optional[str], what: str, fps: float = 80.0) -> Optional[int]:
    if text is None:
        return None
    try:
        return resolve_steps(text, fps)
    except InputError as exc:
        raise InputError(f"{what}: {exc.message}", hint=exc.hint) from None


def _delay(text: Optional[str]) -> tuple[Optional[int], bool]:
    if text is None:
        return None, False
    if text.strip().lower() == "measured":
        return None, True
    try:
        d = int(text)
    except ValueError:
        raise InputError(f"--delay-steps must be an integer number of steps or 'measured', got '{text}'") from None
    return d, False


def _table(report) -> Table:
    s = report.settings
    table = Table(box=box.SIMPLE_HEAD, pad_edge=False, title=f"{s['planner']} · {s['protocol']} · m={s['horizon_steps']}"
                        + (f" · s={s['execute_steps']}" if s.get("execute_steps") else "")
                        + f" · delay {s['delay']['rule']}")
    cols = ("task", "n", "success [90% CI]", "progress", "steps", "pauses", "wait", "infer", "ms mean/p99", "fail")
    table.caption = ("per episode means (steps: to success, over successes); wait = initial wait; "
                     "ms = planner latency; fail = decode failures")
    for c in cols:
        if c == "task":
            table.add_column(c, no_wrap=True)
        else:
            table.add_column(c, justify="right")

    def row(name: str, a: dict, style: str | None = None) -> None:
        lat = a["latency_ms"]
        lat_txt = "–" if lat["mean"] is None else f"{lat['mean']:.1f}/{lat['p99']:.1f}"
        s2s = a["mean_steps_to_success"]
        table.add_row(
            name, str(a["episodes"]),
            f"{a['success_rate']:.0%} [{100 * a['success_ci90'][0]:.0f}-{100 * a['success_ci90'][1]:.0f}]",
            f"{a['progress_rate']:.3f}", "–" if s2s is None else f"{s2s:.1f}", f"{a['pauses']:.1f}",
            f"{a['initial_wait_steps']:.1f}", f"{a['inferences']:.1f}", lat_txt, str(a["decode_failures"]),
            style=style,
        )

    for task, a in report.per_task.items():
        row(task, a)
    if len(report.per_task) > 1:
        row("overall", report.overall, style="bold")
    return table


def eval_cmd(
    run: str = typer.Argument(..., help="A trained RUN directory, or 'expert' for the scripted expert."),
    protocol: str = typer.Option("realfast", "--protocol", help="sync, realfast, naive-async or restricted."),
    tasks: str = typer.Option("mt10", "--tasks", help="mt10, mt50 or comma-separated v3 task names."),
    episodes: int = typer.Option(10, "--episodes", help="Episodes (layout seeds) per task."),
    seed: int = typer.Option(1000, "--seed", help="First layout seed (default 1000, clear of record's 0, 1, ...)."),
    horizon: Optional[str] = typer.Option(None, "--horizon", help="m for the expert (default 8steps); s for sync."),
    execute: Optional[str] = typer.Option(None, "--execute", help="s: sync's open-loop steps / restricted's period."),
    delay_steps: Optional[str] = typer.Option(None, "--delay-steps", help="Fixed delay d in steps, or 'measured'."),
    control_period: Optional[str] = typer.Option(None, "--control-period", help="Δt for a measured delay (default 12.5ms)."),
    external_latency: Optional[str] = typer.Option(
        None, "--external-latency", help="ε added to each measured latency, e.g. 5ms."
    ),
    max_steps: int = typer.Option(500, "--max-steps", help="Episode limit in control steps."),
    perturb: Optional[str] = typer.Option(
        None, "--perturb", help="Move the goal once on an event: lifted, progress[:X], path[:X] (of the expert's path)."
    ),
    constraints: Optional[str] = typer.Option(None, "--constraints", help="Tables DIR or 'none' (default: the run's)."),
    constraint_mode: str = typer.Option("exact", "--constraint-mode", help="exact or capacity."),
    samples: Optional[int] = typer.Option(
        None, "--samples", help="N trajectories decoded per inference (policy; default 4: beam search at τ = 0, 1: greedy)."
    ),
    temperature: float = typer.Option(0.0, "--temperature", help="τ for sampling (0: greedy)."),
    task_text: str = typer.Option("instruction", "--task-text",
                                  help="What the policy is told: the instruction (as recorded) or the name."),
    video: Optional[Path] = typer.Option(None, "--video", help="Write one MP4 per task (first episode) here."),
    out: Optional[Path] = typer.Option(None, "-o", "--out", "--output", help="Write results.json and PNG plots here."),
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object (overall, per_task) on stdout."),
) -> None:
    from fasttok.constraints.latency import parse_duration
    from fasttok.sim.evaluate import EvalConfig, main

    for flag, path in (("-o", out), ("--video", video)):
        if path is not None and path.exists() and not path.is_dir():
            raise InputError(f"{flag} {path} exists and is not a directory", hint=f"give {flag} a directory")
    if video is not None:  # before MuJoCo is imported: the renderer check may pick the GL backend
        from fasttok.sim.video import require_renderer

        console.debug(f"renderer: MUJOCO_GL={require_renderer()}")
    d, measured = _delay(delay_steps)
    cfg = EvalConfig(
        planner=run,
        protocol=protocol,
        tasks=tuple(tasks.split(",")),
        episodes=episodes,
        seed=seed,
        horizon_steps=_steps(horizon, "--horizon"),
        execute_steps=_steps(execute, "--execute"),
        delay_steps=d,
        measure_delay=measured,
        control_period_s=None if control_period is None else parse_duration(control_period, "--control-period"),
        external_latency_s=0.0 if external_latency is None else parse_duration(external_latency, "--external-latency"),
        max_steps=max_steps,
        perturb=perturb,
        constraints=constraints,
        constraint_mode=constraint_mode,
        n_samples=samples,
        temperature=temperature,
        video_dir=None if video is None else str(video),
        task_text=task_text,
    )
    with console.progress() as bar:
        job = bar.add_task("episodes", total=None)
        report = main(cfg, on_episode=lambda done, total: bar.update(job, completed=done, total=total))
    if out is not None:
        from fasttok.artifacts import write_json_atomic
        from fasttok.sim.plots import write_plots

        write_json_atomic(Path(out) / "results.json", report.to_dict(with_rows=True))
        write_plots(report, out)
        console.info(f"wrote {Path(out) / 'results.json'} and plots")
    if json_out:
        doc = report.to_dict()
        doc.pop("format")  # emit_json writes the --json version key itself
        console.emit_json(doc)
        return
    table = _table(report)
    target = console.out
    if not target.is_terminal:  # a file or a pipe: as wide as the table needs, not 80 columns
        from rich.console import Console
        from rich.measure import Measurement

        wide = target.options.update(width=400, max_width=400)
        width = max(target.width, Measurement.get(target, wide, table).maximum)
        target = Console(width=width, no_color=target.no_color, highlight=False, soft_wrap=True)
    target.print(table)
    for v in report.videos:
        console.info(f"video: {v}")


def register(app: typer.Typer) -> None:
    """Add ``eval`` to the app."""
    app.command("eval", help=HELP)(eval_cmd)
