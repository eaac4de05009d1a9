"""``fasttok eval RUN|expert``: Meta-World episodes under an execution protocol (sync, realfast, ...)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, List, Optional

import typer
from rich import box
from rich.table import Table

from fasttok.deployment import DEPLOY_SAMPLES, DEPLOY_TEMPERATURE
from fasttok.errors import InputError
from fasttok_cli import console
from fasttok_cli.common import ADDRESS_OPTION, ENGINE_OPTION, resolve_steps

HELP = (
    "Evaluate a trained RUN (or the scripted expert) on Meta-World under a real-time execution protocol.\n\n"
    "Protocols: sync (think-then-move: hold the no-op for the delay d, execute s open-loop), realfast (the "
    "method's server/client: prefix A_Q[0:m], queue truncated to it, A[m:2m] appended; never empty while d ≤ m), "
    "naive-async (a new chunk replaces the queue, its first d actions dropped), restricted (inference every s "
    "steps conditioned on the m-step prefix; equals realfast at delay s). The delay is fixed (--delay-steps d, "
    "simulated time) or measured: floor((latency + --external-latency) / --control-period) + 1, build-dp's rule (a chunk arriving exactly on a tick is late for it). 'expert' plans chunks "
    "by rolling the scripted expert forward in a copy of the simulator (after the prefix). Episode i of every "
    "task uses layout seed --seed + i. Steps are control steps (12.5 ms).\n\n"
    "--grid key=v1,v2 (repeatable; keys protocol, delay, horizon, execute, samples, temperature) evaluates "
    "the cross product on the same tasks × seeds in one run: one table row per point, --json "
    "{format, kind, grid, points}, -o DIR results.json and success_vs_delay.png (success against the delay, "
    "one line per protocol). --workers N / --engine ray run blocks of (point, task, seeds) in N processes or "
    "as Ray tasks, merged in a fixed order: with fixed delays the JSON equals --workers 1 except the "
    "planner's wall-time latency_ms keys (never the same twice). A measured delay depends on wall time, "
    "and workers share the cores, so there the episodes may differ too."
)

GRID_FLAGS = {"protocol": ("protocol", "--protocol"), "delay": ("delay_steps", "--delay-steps"),
              "horizon": ("horizon", "--horizon"), "execute": ("execute", "--execute"),
              "samples": ("samples", "--samples"), "temperature": ("temperature", "--temperature")}
"""grid key → (the eval_cmd parameter, the flag) it replaces."""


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


COLUMNS = ("n", "success [90% CI]", "progress", "steps", "pauses", "wait", "infer", "ms mean/p99", "fail")
CAPTION = ("per episode means (steps: to success, over successes); wait = initial wait; "
           "ms = planner latency; fail = decode failures")


def _cells(a: dict) -> list[str]:
    """A summary's table cells, in :data:`COLUMNS` order."""
    lat = a["latency_ms"]
    lat_txt = "–" if lat["mean"] is None else f"{lat['mean']:.1f}/{lat['p99']:.1f}"
    s2s = a["mean_steps_to_success"]
    return [
        str(a["episodes"]),
        f"{a['success_rate']:.0%} [{100 * a['success_ci90'][0]:.0f}-{100 * a['success_ci90'][1]:.0f}]",
        f"{a['progress_rate']:.3f}", "–" if s2s is None else f"{s2s:.1f}", f"{a['pauses']:.1f}",
        f"{a['initial_wait_steps']:.1f}", f"{a['inferences']:.1f}", lat_txt, str(a["decode_failures"]),
    ]


def _new_table(title: str, first: str) -> Table:
    table = Table(box=box.SIMPLE_HEAD, pad_edge=False, title=title)
    table.caption = CAPTION
    table.add_column(first, no_wrap=True)
    for c in COLUMNS:
        table.add_column(c, justify="right")
    return table


def _table(report) -> Table:
    s = report.settings
    table = _new_table(f"{s['planner']} · {s['protocol']} · m={s['horizon_steps']}"
                       + (f" · s={s['execute_steps']}" if s.get("execute_steps") else "")
                       + f" · delay {s['delay']['rule']}", "task")
    for task, a in report.per_task.items():
        table.add_row(task, *_cells(a))
    if len(report.per_task) > 1:
        table.add_row("overall", *_cells(report.overall), style="bold")
    return table


def _grid_table(grid) -> Table:
    from fasttok.sim.grid import point_label

    first = grid.reports[0].settings
    table = _new_table(f"{first['planner']} · grid of {len(grid.points)} points · {len(first['tasks'])} task(s) × "
                       f"{first['episodes_per_task']} seeds each", "point")
    for point, report in zip(grid.points, grid.reports):
        s = report.settings
        label = point_label(point) + ("" if "horizon" in point else f" (m={s['horizon_steps']})")
        table.add_row(label, *_cells(report.overall))
    return table


def _print(table: Table) -> None:
    target = console.out
    if not target.is_terminal:  # a file or a pipe: as wide as the table needs, not 80 columns
        from rich.console import Console
        from rich.measure import Measurement

        wide = target.options.update(width=400, max_width=400)
        width = max(target.width, Measurement.get(target, wide, table).maximum)
        target = Console(width=width, no_color=target.no_color, highlight=False, soft_wrap=True)
    target.print(table)


def _check_grid_flags(ctx: Any, keys: tuple[str, ...]) -> None:
    """A grid key replaces its flag: giving both is refused (which one would win is not obvious)."""
    for key in keys:
        param, flag = GRID_FLAGS[key]
        where = ctx.get_parameter_source(param) if ctx is not None else None
        if where is not None and where.name != "DEFAULT":
            raise InputError(f"{flag} and --grid {key}=... both set {key}", hint=f"drop {flag} or the grid key")


def eval_cmd(
    ctx: typer.Context,
    run: str = typer.Argument(..., help="A trained RUN directory, or 'expert' for the scripted expert."),
    protocol: str = typer.Option("realfast", "--protocol", help="sync, realfast, naive-async or restricted."),
    tasks: Optional[str] = typer.Option(
        None, "--tasks", help="mt10, mt50 or comma-separated v3 task names (default: a RUN's training tasks, "
                              "named by its instructions; mt10 for the expert)."),
    episodes: int = typer.Option(10, "--episodes", help="Episodes (layout seeds) per task."),
    seed: int = typer.Option(1000, "--seed", help="First layout seed (default 1000, clear of record's 0, 1, ...)."),
    horizon: Optional[str] = typer.Option(None, "--horizon", help="m for the expert (default 8steps); s for sync."),
    execute: Optional[str] = typer.Option(None, "--execute", help="s: sync's open-loop steps / restricted's period."),
    delay_steps: Optional[str] = typer.Option(None, "--delay-steps", help="Fixed delay d in steps, or 'measured' (planner wall time: results vary between runs and "
                                               "with --workers, which share the cores)."),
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
        None, "--samples", help=f"N trajectories decoded per inference (policy; default {DEPLOY_SAMPLES}, as Policy.load: "
                                "beam search at τ = 0, 1: greedy)."
    ),
    temperature: float = typer.Option(DEPLOY_TEMPERATURE, "--temperature",
                                      help="τ for sampling (0: greedy, or beam search for --samples > 1)."),
    task_text: str = typer.Option("instruction", "--task-text",
                                  help="What the policy is told: the instruction (as recorded) or the name."),
    video: Optional[Path] = typer.Option(None, "--video", help="Write one MP4 per task (first episode) here."),
    out: Optional[Path] = typer.Option(None, "-o", "--out", "--output", help="Write results.json and PNG plots here."),
    grid: Optional[List[str]] = typer.Option(
        None, "--grid", metavar="SPEC",
        help="A grid axis key=v1,v2 (repeat for a cross product): protocol=sync,realfast, "
             "delay=0,2,4,8 (or measured), horizon=, execute= (steps), samples=, temperature=. "
             "Each point runs the same tasks × seeds."),
    workers: int = typer.Option(
        1, "--workers", "-j",
        help="Processes (local engine) or Ray tasks at a time to run blocks of episodes in; with fixed delays "
             "the results equal --workers 1 (latency_ms aside: wall time). Refused with --video."),
    engine: str = ENGINE_OPTION,
    address: Optional[str] = ADDRESS_OPTION,
    json_out: bool = typer.Option(False, "--json", help="Print one JSON object (overall, per_task; with --grid "
                                  "one entry per point) on stdout."),
) -> None:
    from fasttok.constraints.latency import parse_duration
    from fasttok.parallel import Engine, check_engine
    from fasttok.sim.evaluate import EvalConfig, default_tasks, main

    for flag, path in (("-o", out), ("--video", video)):
        if path is not None and path.exists() and not path.is_dir():
            raise InputError(f"{flag} {path} exists and is not a directory", hint=f"give {flag} a directory")
    run_on = check_engine(engine, workers, address)
    if video is not None and run_on != Engine():
        raise InputError("--video renders in this process only, not on --workers or Ray",
                         hint="drop --video, or run with --workers 1 and --engine local")
    grid_spec = None
    if grid:
        from fasttok.sim.grid import parse_grid

        grid_spec = parse_grid(grid)
        _check_grid_flags(ctx, grid_spec.keys)
    if video is not None:  # before MuJoCo is imported: the renderer check may pick the GL backend
        from fasttok.sim.video import require_renderer

        console.debug(f"renderer: MUJOCO_GL={require_renderer()}")
    d, measured = _delay(delay_steps)
    cfg = EvalConfig(
        planner=run,
        protocol=protocol,
        tasks=default_tasks(run) if tasks is None else tuple(tasks.split(",")),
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
    extra = {} if run_on == Engine() else {"engine": run_on.describe()}
    if grid_spec is not None:
        _run_grid(cfg, grid_spec, run_on, extra, out, json_out)
        return
    with console.progress() as bar:
        job = bar.add_task("episodes", total=None)
        report = main(cfg, on_episode=lambda done, total: bar.update(job, completed=done, total=total), engine=run_on)
    if out is not None:
        from fasttok.artifacts import write_json_atomic
        from fasttok.sim.plots import write_plots

        write_json_atomic(Path(out) / "results.json", {**report.to_dict(with_rows=True), **extra})
        write_plots(report, out)
        console.info(f"wrote {Path(out) / 'results.json'} and plots")
    if json_out:
        doc = {**report.to_dict(), **extra}
        doc.pop("format")  # emit_json writes the --json version key itself
        console.emit_json(doc)
        return
    _print(_table(report))
    for v in report.videos:
        console.info(f"video: {v}")


def _run_grid(cfg: Any, grid_spec: Any, run_on: Any, extra: dict, out: Optional[Path], json_out: bool) -> None:
    from fasttok.sim.grid import grid_configs, run_grid

    grid_configs(cfg, grid_spec)  # every point checked before the progress bar starts
    with console.progress() as bar:
        job = bar.add_task("episodes", total=None)
        result = run_grid(cfg, grid_spec, run_on,
                          on_episode=lambda done, total: bar.update(job, completed=done, total=total))
    result.extra = extra
    if out is not None:
        from fasttok.artifacts import write_json_atomic
        from fasttok.sim.plots import write_grid_plot

        write_json_atomic(Path(out) / "results.json", result.to_dict(with_rows=True))
        write_grid_plot(result, out)
        console.info(f"wrote {Path(out) / 'results.json'} and {Path(out) / 'success_vs_delay.png'}")
    if json_out:
        doc = result.to_dict()
        doc.pop("format")
        console.emit_json(doc)
        return
    _print(_grid_table(result))
    for r in result.reports:
        for v in r.videos:
            console.info(f"video: {v}")


def register(app: typer.Typer) -> None:
    """Add ``eval`` to the app."""
    app.command("eval", help=HELP)(eval_cmd)
