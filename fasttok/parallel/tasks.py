"""The per-shard tasks: picklable references to a source and a tokenizer, reopened in the worker.

What crosses a process boundary: :class:`SourceRef` (path + ReadOptions +
episode positions), :class:`TokenizerRef` (the tokenizer's JSON and config,
loaded once per process), the :class:`~fasttok.normalize.NormStats` and plain
numbers; what comes back: a :class:`~fasttok.stats.StatsPartial` (or a
coverage partial), merged in the caller.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

from fasttok.parallel.engine import Engine, Runner, Task, shard_positions

_TOKENIZERS: dict[str, Any] = {}


@dataclass(frozen=True)
class TokenizerRef:
    """A tokenizer by value (its tokenizer.json text and processor config), rebuilt once per worker process."""

    tokenizer_json: str
    config: dict
    sha256: str

    @classmethod
    def of(cls, tok) -> "TokenizerRef":
        return cls(tok.tokenizer_json, dict(tok.config), tok.sha256)

    def load(self):
        tok = _TOKENIZERS.get(self.sha256 + repr(sorted(self.config.items())))
        if tok is None:
            from fasttok.tokenizer import FastTokenizer

            tok = FastTokenizer(self.tokenizer_json, self.config, sha256=self.sha256)
            _TOKENIZERS[self.sha256 + repr(sorted(self.config.items()))] = tok
        return tok


@dataclass(frozen=True)
class SourceRef:
    """A source to reopen in a worker: ``path``, its ReadOptions, and the episode positions of this shard
    (None: all of them)."""

    path: str
    options: Any
    positions: tuple[int, ...] | None = None

    def open(self):
        from fasttok.readers import open_source

        episodes = open_source(Path(self.path), self.options)
        if self.positions is not None:
            episodes = episodes.subset(list(self.positions), "shard")
        return episodes


def shard_refs(path: str | Path, options: Any, n_episodes: int, engine: Engine) -> list[SourceRef]:
    """One :class:`SourceRef` per worker (contiguous episode positions), or the whole source for one worker."""
    if engine.name == "local" and engine.workers <= 1:
        return [SourceRef(str(path), options)]
    return [SourceRef(str(path), options, tuple(p)) for p in shard_positions(n_episodes, engine.workers)]


def stats_task(ref: SourceRef, tok: TokenizerRef, horizon_steps: int, norm: Any, stride: int,
               robot_units: bool):
    """Measure one shard (a :class:`~fasttok.stats.StatsPartial`)."""
    from fasttok.stats import measure_stats

    return measure_stats(tok.load(), ref.open(), horizon_steps, norm=norm, stride=stride, robot_units=robot_units)


def parallel_stats(tok, refs: Sequence[SourceRef], horizon_steps: int, *, norm: Any, stride: int = 1,
                   robot_units: bool = False, runner: Runner | None = None,
                   on_done: Callable[[int, Any], None] | None = None):
    """:func:`~fasttok.stats.measure_stats` over the shards ``refs``, run by ``runner``, merged in shard order."""
    tref = TokenizerRef.of(tok)
    tasks: list[Task] = [(stats_task, (ref, tref, int(horizon_steps), norm, int(stride), bool(robot_units)))
                         for ref in refs]
    from fasttok.lengths import LengthPass
    from fasttok.stats import StatsPartial

    total = StatsPartial(LengthPass())
    for part in (runner or Runner()).run(tasks, on_done):
        total.merge(part)
    return total
