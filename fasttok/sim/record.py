"""Scripted-expert demonstrations recorded as a LeRobot v3.0 dataset (``observation.state``, ``action``, task).

Per task, episodes run on the layouts of seeds ``seed, seed + 1, ...``; an
episode ends at its first success (or the step limit). Only successful
episodes are kept (the seeds advance past failures) unless
``keep_failures``; ``episodes`` counts kept ones. With ``noise`` σ > 0 the
executed action is clip(expert + n_t, −1, 1) (DART-style: the states
visit the noisy neighbourhood) while the label is the clean, clipped expert
action at that state; the executed actions are stored too, as the feature
``action.executed`` (:data:`EXECUTED_KEY`; with noise 0 they equal the
labels), so a prefix-conditioned policy can be trained on prefixes that were
really executed (``finetune --prefix-noise executed``). n_t is Gaussian with std σ per step; with
``noise_corr`` τ > 1 (control steps) it is an Ornstein–Uhlenbeck process,
n_t = ρ·n_{t−1} + √(1−ρ²)·σ·ε_t with ρ = exp(−1/τ), so the marginal std is
still σ but the noise drifts the hand for about τ steps instead of
averaging out within a few (white noise, τ = 1). The task string is the task's natural-language
instruction; ``meta/info.json["fasttok"]["recording"]`` maps it back to the
Meta-World name. fps = 1/dt (80 Hz).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from fasttok.episodes import EXECUTED_KEY
from fasttok.errors import InputError
from fasttok.sim.env import ACTION_NAMES, MAX_STEPS, MT10, STATE_NAMES, resolve_tasks

MAX_ATTEMPTS_FACTOR = 5


@dataclass(frozen=True)
class RecordConfig:
    """``episodes`` kept per task; ``noise`` σ on the executed action (action units); steps are control steps."""

    out: str
    tasks: tuple[str, ...] = MT10
    episodes: int = 50
    seed: int = 0
    noise: float = 0.0
    keep_failures: bool = False
    max_steps: int = MAX_STEPS
    noise_corr: float = 1.0


@dataclass
class TaskCount:
    task: str
    instruction: str
    kept: int
    failed: int
    seeds: list[int] = field(default_factory=list)
    steps: int = 0


@dataclass
class RecordReport:
    path: str
    fps: float
    n_episodes: int
    n_steps: int
    noise: float
    per_task: list[TaskCount]

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class _Episode:
    actions: np.ndarray
    states: np.ndarray
    task: str
    extra: dict[str, np.ndarray]


class DartNoise:
    """Executed-action noise of std ``sigma`` (action units) per step, correlated over ``tau`` control steps.

    τ = 1: white Gaussian noise. τ > 1: an Ornstein–Uhlenbeck process started
    at its stationary law, n_t = ρ·n_{t−1} + √(1−ρ²)·σ·ε_t with ρ = exp(−1/τ),
    so every n_t has std σ and corr(n_t, n_{t+k}) = ρ^k.
    """

    def __init__(self, sigma: float, tau: float, dim: int, rng: np.random.Generator) -> None:
        self.sigma, self.dim, self.rng = float(sigma), int(dim), rng
        self.rho = 0.0 if tau <= 1.0 else float(np.exp(-1.0 / tau))
        self._keep = float(np.sqrt(1.0 - self.rho * self.rho))
        self._n: np.ndarray | None = None

    def sample(self) -> np.ndarray:
        """The next (dim,) noise vector."""
        eps = self.rng.normal(0.0, self.sigma, size=self.dim)
        self._n = eps if self._n is None else self.rho * self._n + self._keep * eps
        return self._n


def rollout(sim, expert, seed: int, noise: float, rng: np.random.Generator,
            noise_corr: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """(states (T, 39), clean actions (T, 4), executed actions (T, 4), success) of one expert episode on seed's layout.

    ``noise`` σ (action units) and ``noise_corr`` τ (control steps): see :class:`DartNoise`.
    """
    obs = sim.reset(seed)
    states, actions, executed_actions = [], [], []
    success = False
    dart: DartNoise | None = None
    while not sim.done_steps:
        a = expert.act(obs)
        states.append(obs)
        actions.append(a)
        if noise > 0 and dart is None:
            dart = DartNoise(noise, noise_corr, a.shape[0], rng)
        executed = a if dart is None else np.clip(a + dart.sample(), -1.0, 1.0)
        executed_actions.append(executed)
        obs, success = sim.step(executed)
        if success:
            break
    return np.asarray(states), np.asarray(actions), np.asarray(executed_actions), success


def record(config: RecordConfig, on_episode: Callable[[int, int], None] | None = None) -> RecordReport:
    """Record the demonstrations and write the dataset at ``config.out`` (atomically)."""
    from fasttok.artifacts import ensure_replaceable
    from fasttok.sim.env import SimTask
    from fasttok.sim.experts import Expert
    from fasttok.writers.lerobot import LEROBOT_DIR, write_lerobot_records

    if config.episodes < 1:
        raise InputError(f"--episodes must be ≥ 1, got {config.episodes}")
    if config.noise < 0:
        raise InputError(f"--noise must be ≥ 0, got {config.noise}")
    if not config.noise_corr >= 1.0:
        raise InputError(f"--noise-corr must be ≥ 1 control step, got {config.noise_corr}", hint="1 is white noise")
    tasks = resolve_tasks(list(config.tasks))
    ensure_replaceable(config.out, LEROBOT_DIR)
    episodes: list[_Episode] = []
    counts: list[TaskCount] = []
    total = len(tasks) * config.episodes
    fps = 80.0
    for task in tasks:
        sim = SimTask(task, max_steps=config.max_steps)
        fps = float(round(sim.fps)) if abs(sim.fps - round(sim.fps)) < 1e-9 else sim.fps
        expert = Expert(task)
        count = TaskCount(task, sim.instruction, 0, 0)
        seed = config.seed
        limit = config.seed + MAX_ATTEMPTS_FACTOR * config.episodes + 10
        while count.kept < config.episodes:
            if seed >= limit:
                raise InputError(
                    f"{task}: the expert failed {count.failed} of {seed - config.seed} episodes; "
                    f"only {count.kept} of {config.episodes} kept",
                    hint="lower --noise, or pass --keep-failures",
                )
            rng = np.random.default_rng([seed, 0xDA27])
            states, actions, executed, ok = rollout(sim, expert, seed, config.noise, rng, config.noise_corr)
            if ok or config.keep_failures:
                episodes.append(_Episode(actions, states, sim.instruction, {EXECUTED_KEY: executed}))
                count.kept += 1
                count.seeds.append(seed)
                count.steps += len(actions)
                if on_episode is not None:
                    on_episode(len(episodes), total)
            if not ok:
                count.failed += 1
            seed += 1
        sim.close()
        counts.append(count)
    recording = {
        "recording": {
            "kind": "metaworld-expert",
            "noise_sigma": config.noise,
            "noise_corr_steps": config.noise_corr,
            "keep_failures": config.keep_failures,
            "max_steps": config.max_steps,
            "tasks": {c.instruction: c.task for c in counts},
            "seeds": {c.task: c.seeds for c in counts},
        }
    }
    res = write_lerobot_records(
        lambda: episodes,
        Path(config.out),
        fps=int(fps) if fps.is_integer() else fps,  # LeRobot writes an integer fps
        action_names=list(ACTION_NAMES),
        state_names=list(STATE_NAMES),
        source="metaworld scripted experts",
        source_format="metaworld-v3",
        fps_source="1/env.dt",
        robot_type="sawyer",
        extra_info=recording,
        extra_names={EXECUTED_KEY: [f"executed_{n}" for n in ACTION_NAMES]},
    )
    return RecordReport(res.path, fps, res.n_episodes, res.n_steps, config.noise, counts)
