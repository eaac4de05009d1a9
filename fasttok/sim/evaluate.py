"""``main(EvalConfig) -> EvalReport``: tasks × seeded episodes under one protocol, no argument parsing.

Episode i runs on the layout of seed ``seed + i`` (the same seeds for every
task and protocol, so protocols are compared on identical layouts); the loop
over tasks and seeds, in this process or on workers, is
:mod:`fasttok.sim.runs`. The planner is ``expert`` (the scripted
expert, chunks planned in simulator copies) or a trained RUN directory
(``fasttok.policy.Policy``, loaded lazily). Steps are control steps (1/fps s).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

from fasttok.deployment import DEPLOY_SAMPLES, DEPLOY_TEMPERATURE
from fasttok.errors import InputError
from fasttok.sim.env import MAX_STEPS, MT10, SIM_FPS, resolve_tasks, tasks_for_instructions
from fasttok.sim.metrics import EpisodeRow
from fasttok.sim.protocols import DelayModel, ProtocolConfig

REPORT_FORMAT = 1
REPORT_KIND = "fasttok-eval-report"
DEFAULT_EXPERT_HORIZON = 8
DEFAULT_POLICY_SAMPLES = DEPLOY_SAMPLES
"""N of a policy's decode when none is given: the deployment default of :mod:`fasttok.deployment` (beam search
with 4 beams at τ = 0), the same as ``Policy.load``'s."""


@dataclass(frozen=True)
class EvalConfig:
    """What to evaluate. Steps are control steps; times in seconds.

    ``planner``: ``"expert"`` or a RUN directory. ``horizon_steps``: m for the
    expert (default 8); for a policy it may only restate (or, for sync,
    shorten) the run's m. ``execute_steps``: s (sync: open-loop steps, default
    m; restricted: inference period, default the fixed delay).
    ``delay_steps``: a fixed delay d; else (or with ``measure_delay``) the
    measured latency through build-dp's delay rule (⌊(δ + ε)/Δt⌋ + 1) with ``control_period_s`` (default
    1/fps) and ``external_latency_s`` — the default for a policy; the expert
    defaults to d = 0 unless a period or external latency is given. ``constraints``: a tables directory, ``"none"`` or None (the
    run's own).
    """

    planner: str = "expert"
    protocol: str = "sync"
    tasks: tuple[str, ...] = MT10
    episodes: int = 10
    seed: int = 1000
    horizon_steps: int | None = None
    execute_steps: int | None = None
    delay_steps: int | None = None
    measure_delay: bool = False
    control_period_s: float | None = None
    external_latency_s: float = 0.0
    max_steps: int = MAX_STEPS
    perturb: str | None = None
    constraints: str | None = None
    constraint_mode: str = "exact"
    n_samples: int | None = None
    """N trajectories per inference (policy only); None: :data:`DEFAULT_POLICY_SAMPLES` (beam search at τ = 0)."""
    temperature: float = DEPLOY_TEMPERATURE
    video_dir: str | None = None
    video_size: int = 320
    task_text: str = "instruction"
    """what the planner is told: the task's ``instruction`` (what ``fasttok record`` writes) or its ``name``."""


@dataclass
class EvalReport:
    """Results: ``overall`` and ``per_task`` summaries (see :func:`fasttok.sim.metrics.aggregate`), episode rows."""

    settings: dict[str, Any]
    overall: dict[str, Any]
    per_task: dict[str, dict[str, Any]]
    rows: list[EpisodeRow] = field(default_factory=list)
    queue_trace: dict[str, Any] | None = None
    videos: list[str] = field(default_factory=list)

    def to_dict(self, with_rows: bool = False) -> dict[str, Any]:
        out: dict[str, Any] = {
            "format": REPORT_FORMAT,
            "kind": REPORT_KIND,
            **self.settings,
            "overall": self.overall,
            "per_task": self.per_task,
        }
        if self.videos:
            out["videos"] = list(self.videos)
        if with_rows:
            out["episodes_rows"] = [r.to_dict(with_lists=True) for r in self.rows]
            out["queue_trace"] = self.queue_trace
        return out


@dataclass
class _Setup:
    protocol: ProtocolConfig
    m: int
    s: int | None
    make_planner: Callable[[str], Any]
    settings: dict[str, Any]


def _check_config(c: EvalConfig) -> None:
    if c.episodes < 1:
        raise InputError(f"--episodes must be ≥ 1, got {c.episodes}")
    if c.max_steps < 1:
        raise InputError(f"--max-steps must be ≥ 1, got {c.max_steps}")
    for name, v in (("--horizon", c.horizon_steps), ("--execute", c.execute_steps)):
        if v is not None and v < 1:
            raise InputError(f"{name} must be ≥ 1 step, got {v}")
    if c.measure_delay and c.delay_steps is not None:
        raise InputError("--delay-steps d fixes the delay; it cannot also be measured", hint="pass one of them")
    if c.planner == "expert" and (c.constraints is not None or c.n_samples not in (None, 1) or c.temperature != 0.0):
        raise InputError("--constraints, --samples and --temperature apply to a policy run, not to 'expert'")
    if (c.n_samples is not None and c.n_samples < 1) or c.temperature < 0:
        raise InputError(f"--samples must be ≥ 1 and --temperature ≥ 0, got {c.n_samples} and {c.temperature}")
    if c.task_text not in ("instruction", "name"):
        raise InputError(f"unknown --task-text '{c.task_text}'", hint="use instruction or name (e.g. pick-place-v3)")
    if c.constraint_mode not in ("exact", "capacity"):
        raise InputError(f"unknown --constraint-mode '{c.constraint_mode}'", hint="use exact or capacity")


def _run_meta(run: Path) -> dict[str, Any]:
    """RUN/policy.json (policy contract §5), read without the policy package; one-line errors."""
    from fasttok.artifacts import load_json_object

    if not run.is_dir():
        raise InputError(f"'{run}' is neither 'expert' nor a run directory",
                         hint="pass a RUN written by `fasttok finetune`, or 'expert'")
    if not (run / "policy.json").is_file():
        raise InputError(f"{run} is not a policy run (no policy.json)", hint="pass a RUN written by `fasttok finetune`")
    return load_json_object(run / "policy.json")


def default_tasks(planner: str) -> tuple[str, ...]:
    """The tasks to evaluate when none are given: a RUN's training tasks (the Meta-World tasks its recorded
    instructions name, in policy.json), else MT10 (the expert, or a run written before runs kept their
    instructions). A run trained on instructions that name no Meta-World task is refused in one line."""
    if planner == "expert":
        return MT10
    meta = _run_meta(Path(planner))
    _check_fits_metaworld(meta.get("fps"), meta.get("action_dim"))  # what no --tasks could fix comes first
    texts = meta.get("instructions")
    if not texts:
        return MT10
    names = tasks_for_instructions(texts)
    if not names:
        raise InputError(f"{planner} was trained on instructions that name no Meta-World task ({texts[0]!r}, ...)",
                         hint="pass --tasks with the Meta-World tasks to evaluate it on")
    return tuple(names)


def _check_fits_metaworld(fps: Any, action_dim: Any) -> None:
    """Refuse a run trained at another rate or for another action dimension than Meta-World's (from its JSON)."""
    if isinstance(fps, (int, float)) and fps and abs(float(fps) - SIM_FPS) > 1e-6:
        raise InputError(f"the policy was trained at {float(fps):g} Hz, Meta-World runs at {SIM_FPS:g} Hz",
                         hint="train on demonstrations recorded by `fasttok record`")
    if isinstance(action_dim, int) and action_dim != 4:
        raise InputError(f"the policy gives {action_dim}-d actions; Meta-World needs 4",
                         hint="train on demonstrations recorded by `fasttok record`")


def _check_horizon(c: EvalConfig, m: int, plan_steps: int) -> None:
    """--horizon against a policy: the prefix protocols need exactly its m; sync's s may use a whole plan."""
    h = c.horizon_steps
    if h is None:
        return
    if c.protocol == "sync":
        if h > plan_steps:
            raise InputError(f"--horizon {h} is larger than the policy's horizon: a plan holds {plan_steps} steps "
                             f"(m = {m})", hint=f"use --horizon ≤ {plan_steps}steps with sync")
    elif h > m:
        raise InputError(f"--horizon {h} is larger than the policy's horizon m = {m} steps",
                         hint="a policy decodes its own m; drop --horizon")
    elif h < m:
        raise InputError(f"--horizon {h} differs from the policy's m = {m}: "
                         f"{c.protocol} conditions on the trained m-step prefix", hint="drop --horizon")


_POLICIES: dict[tuple[str, str | None, str], tuple[Any, dict[str, Any]]] = {}
"""Policies loaded in this process, by (run, constraints, constraint mode): one load per worker process.
A grid over samples or temperature reuses the loaded policy (:func:`_policy_setup` sets N and τ)."""


def _load_policy(c: EvalConfig, run: Path) -> tuple[Any, dict[str, Any]]:
    """The run's policy (a PolicyPlanner) with the chosen tables, and what the report says about them."""
    info: dict[str, Any] = {"run": str(run)}
    tables = None
    mode = c.constraint_mode
    if c.constraints == "none":
        mode = "none"
    else:
        tables_dir = Path(c.constraints) if c.constraints else run / "constraints"
        if c.constraints or tables_dir.is_dir():
            from fasttok.constraints import ConstraintTables
            from fasttok.tokenizer import FastTokenizer

            tok = FastTokenizer.load(str(run / "tokenizer"))
            tables = ConstraintTables.load(tables_dir, mode, tokenizer=tok)
            info.update(constraints=str(tables_dir), tokenizer_sha256=tok.sha256, B=int(tables.B))
        else:
            mode = "none"
    info["constraint_mode"] = mode
    from fasttok.sim.planners import load_policy_planner

    planner = load_policy_planner(str(run), n_samples=c.n_samples or DEFAULT_POLICY_SAMPLES, temperature=c.temperature,
                                  constraint_mode=mode, tables=tables)
    return planner, info


def _policy_setup(c: EvalConfig, fps: float) -> tuple[Any, dict[str, Any]]:
    """Load the run's policy with the chosen tables (once per process, see :data:`_POLICIES`).

    Cheap checks come first, from the run's JSON files and the tables'
    manifest (the horizon, the tables' tokenizer), so a bad flag costs no
    model load.
    """
    run = Path(c.planner)
    meta = _run_meta(run)
    _check_fits_metaworld(meta.get("fps"), meta.get("action_dim"))  # before the model loads and compiles
    m_meta = meta.get("horizon_steps", meta.get("m"))
    if isinstance(m_meta, int):
        _check_horizon(c, m_meta, m_meta if meta.get("template") == "fast" else 2 * m_meta)
    key = (str(run.resolve()), c.constraints, c.constraint_mode)
    if key not in _POLICIES:
        _POLICIES[key] = _load_policy(c, run)
        _POLICIES[key][0].warmed = set()
    planner, info = _POLICIES[key]
    info = dict(info)
    pol = planner.policy
    n_samples = int(c.n_samples or DEFAULT_POLICY_SAMPLES)
    info.update(samples=n_samples, temperature=c.temperature)
    if hasattr(pol, "n_samples"):  # the loaded policy, set to this evaluation's N and τ
        pol.n_samples, pol.temperature = n_samples, float(c.temperature)
    _check_horizon(c, planner.horizon_steps, planner.first_steps)
    if hasattr(pol, "warmup") and (n_samples, c.temperature) not in planner.warmed:
        pol.warmup()  # compile every decode path now, so no measured latency holds a compilation
        planner.warmed.add((n_samples, c.temperature))
    if getattr(pol, "fps", None) and abs(float(pol.fps) - fps) > 1e-6:
        raise InputError(f"the policy was trained at {float(pol.fps):g} Hz, Meta-World runs at {fps:g} Hz",
                         hint="train on demonstrations recorded by `fasttok record`")
    if getattr(pol, "state_dim", 39) not in (None, 39) or getattr(pol, "action_dim", 4) != 4:
        raise InputError(f"the policy takes {pol.state_dim}-d states and gives {pol.action_dim}-d actions; "
                         "Meta-World needs 39 and 4")
    info.setdefault("tokenizer_sha256", meta.get("tokenizer_sha256"))
    return planner, info


def _expert_fixed_delay(c: EvalConfig) -> int | None:
    """The expert's fixed delay: --delay-steps, else 0 unless a measured delay was asked for."""
    measured = c.measure_delay or c.control_period_s is not None or c.external_latency_s > 0
    return c.delay_steps if c.delay_steps is not None else None if measured else 0


def _execute_steps(c: EvalConfig, fixed: int | None, m: int, chunk: int | None) -> int | None:
    """s for the protocol (sync: open-loop steps ≤ ``chunk``, a plan's steps; restricted: the period)."""
    s = c.execute_steps
    if c.protocol == "sync":
        s = s or c.horizon_steps or m
        chunk = s if chunk is None else chunk
        if s > chunk:
            raise InputError(f"--execute {s} is larger than the policy's horizon ({chunk} steps per plan)",
                             hint=f"use --execute ≤ {chunk}")
    elif c.protocol == "restricted":
        if s is None:
            if not fixed:
                raise InputError("restricted needs its inference period s ≥ 1 step",
                                 hint="pass --execute s (the delay's upper bound) or --delay-steps d ≥ 1")
            s = fixed
    elif s is not None:
        raise InputError(f"--execute does not apply to {c.protocol} (it re-plans as soon as a chunk lands)")
    ProtocolConfig(c.protocol, s)  # an unknown protocol name
    return s


def check_config(c: EvalConfig) -> None:
    """Every check that needs neither a simulator nor a model (one-line InputError), e.g. for each grid point
    before any episode runs. A policy's horizon comes from RUN/policy.json."""
    _check_config(c)
    resolve_tasks(list(c.tasks))
    if c.perturb:
        from fasttok.sim.perturb import PerturbSpec

        PerturbSpec.parse(c.perturb)
    if c.planner == "expert":
        m, chunk, fixed = c.horizon_steps or DEFAULT_EXPERT_HORIZON, None, _expert_fixed_delay(c)
    else:
        meta = _run_meta(Path(c.planner))
        m_meta = meta.get("horizon_steps", meta.get("m"))
        if not isinstance(m_meta, int):
            return  # an older run: the model load checks it
        chunk = m_meta if meta.get("template") == "fast" else 2 * m_meta
        _check_horizon(c, m_meta, chunk)
        m, fixed = m_meta, None if c.measure_delay else c.delay_steps
    _execute_steps(c, fixed, m, chunk)


def _setup(c: EvalConfig, fps: float) -> _Setup:
    from fasttok.sim.experts import Expert
    from fasttok.sim.planners import ExpertPlanner

    _check_config(c)
    period = c.control_period_s if c.control_period_s is not None else 1.0 / fps
    if c.planner == "expert":
        m = c.horizon_steps or DEFAULT_EXPERT_HORIZON
        shared = None
        info: dict[str, Any] = {"planner": "expert"}
        fixed = _expert_fixed_delay(c)
    else:
        shared, info = _policy_setup(c, fps)
        info["planner"] = "policy"
        m = shared.horizon_steps
        fixed = None if c.measure_delay else c.delay_steps
    delay = DelayModel(fixed_steps=fixed, period_s=period, external_latency_s=c.external_latency_s)
    s = _execute_steps(c, fixed, m, None if shared is None else shared.first_steps)
    first = 2 * m if c.protocol != "sync" else s

    def make_planner(task: str) -> Any:
        if shared is not None:
            return shared
        return ExpertPlanner(Expert(task), m, first)

    proto = ProtocolConfig(c.protocol, s, delay)
    settings = {
        **info,
        "protocol": c.protocol,
        "horizon_steps": m,
        "execute_steps": s,
        "delay": {"fixed_steps": delay.fixed_steps, "period_s": period, "external_latency_s": c.external_latency_s,
                  "rule": delay.describe()},
        "fps": fps,
        "max_steps": c.max_steps,
        "seeds": [c.seed, c.seed + c.episodes - 1],
        "task_text": c.task_text,
        "units": "steps are control steps of 1/fps s; *_s simulated seconds; latency_ms planner wall time",
    }
    return _Setup(proto, m, s, make_planner, settings)


def main(config: EvalConfig, on_episode: Callable[[int, int], None] | None = None,
         engine: Any = None) -> EvalReport:
    """Run the evaluation; ``on_episode(done, total)`` after each episode (or block of episodes, with workers).

    ``engine``: a :class:`fasttok.parallel.Engine` (default: this process); the report is the same for any.
    """
    from fasttok.sim.runs import evaluate_configs

    return evaluate_configs([config], engine, on_episode)[0]
