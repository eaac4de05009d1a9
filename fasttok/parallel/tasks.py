"""The per-shard tasks: picklable references to a source and a tokenizer, reopened in the worker.

What crosses a process boundary: :class:`SourceRef` (path + ReadOptions +
episode positions), :class:`TokenizerRef` (the tokenizer's JSON and config,
loaded once per process), the :class:`~fasttok.normalize.NormStats` and plain
numbers; what comes back: a :class:`~fasttok.stats.StatsPartial` (or a
coverage partial), merged in the caller. A shard is opened with
:func:`fasttok.readers.open_subset`: readers that can seek (npz, npy) read and
check only the shard's rows, the others open everything and filter.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fasttok.parallel.engine import Engine, Runner, Task, shard_positions

_TOKENIZERS: dict[str, Any] = {}


@dataclass(frozen=True)
class TokenizerRef:
    """A tokenizer by value (its tokenizer.json text, processor config and the BPE engine asked for), rebuilt
    once per worker process (so a worker encodes with the engine the caller's tokenizer resolved to)."""

    tokenizer_json: str
    config: dict
    sha256: str
    engine: str = "auto"

    @classmethod
    def of(cls, tok) -> TokenizerRef:
        return cls(tok.tokenizer_json, dict(tok.config), tok.sha256, str(getattr(tok, "engine_request", "auto")))

    def load(self):
        key = self.sha256 + repr(sorted(self.config.items())) + self.engine
        tok = _TOKENIZERS.get(key)
        if tok is None:
            from fasttok.tokenizer import FastTokenizer

            tok = FastTokenizer(self.tokenizer_json, self.config, sha256=self.sha256,
                                engine=self.engine)  # type: ignore[arg-type]
            _TOKENIZERS[key] = tok
        return tok


@dataclass(frozen=True)
class SourceRef:
    """A source to reopen in a worker: ``path``, its ReadOptions, and the episode positions of this shard
    (None: all of them)."""

    path: str
    options: Any
    positions: tuple[int, ...] | None = None

    def open(self):
        """The shard's episodes; a reader that can seek (npz, npy) reads and checks only their rows."""
        from fasttok.readers import open_source, open_subset

        if self.positions is None:
            return open_source(Path(self.path), self.options)
        return open_subset(Path(self.path), self.options, self.positions)


def shard_refs(path: str | Path, options: Any, n_episodes: int, engine: Engine) -> list[SourceRef]:
    """The shards of a source: its natural pieces where the reader has them and there are at least as many as
    workers (LeRobot v3.0: one per data file), else one per worker (contiguous episode positions); the
    whole source for one worker."""
    if engine.name == "local" and engine.workers <= 1:
        return [SourceRef(str(path), options)]
    from fasttok.readers import find_reader

    spec = find_reader(Path(path))
    natural = spec.natural_shards(Path(path), options, n_episodes) if spec.natural_shards is not None else None
    if natural is not None and len(natural) >= engine.workers:
        return [SourceRef(str(path), options, tuple(p)) for p in natural]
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
    for part in (runner or Runner()).imap(tasks, on_done):
        total.merge(part)
    return total


def coverage_task(ref: SourceRef, tok: TokenizerRef, horizon_steps: int, action_dim: int, norm: Any,
                  stride: int, distinct_sample: int):
    """Token lengths of one shard (a :class:`~fasttok.constraints.coverage.CoverageReport` with its distinct sample)."""
    from fasttok.constraints.coverage import token_lengths

    return token_lengths(tok.load(), ref.open(), horizon_steps, action_dim=action_dim, norm_stats=norm,
                         stride=stride, distinct_sample=distinct_sample)


def parallel_coverage(tok, refs: Sequence[SourceRef], horizon_steps: int, action_dim: int, *, norm: Any,
                      norm_source: str, stride: int = 1, runner: Runner | None = None,
                      distinct_sample: int = 200_000):
    """:func:`~fasttok.constraints.coverage.token_lengths` over the shards, merged.

    Histograms and counts add; the distinct samples merge into the sample one
    pass keeps (smallest hashes), so the report equals the one-process report.
    """
    from fasttok.constraints.coverage import CoverageReport, DistinctSample
    from fasttok.lengths import LengthHistogram, LengthPass

    tref = TokenizerRef.of(tok)
    tasks: list[Task] = [(coverage_task, (ref, tref, int(horizon_steps), int(action_dim), norm, int(stride),
                                          int(distinct_sample))) for ref in refs]
    parts = (runner or Runner()).run(tasks)
    hist = LengthPass()
    distinct = DistinctSample(int(distinct_sample))
    for p in parts:
        hist.merge(LengthPass(histogram=LengthHistogram(p.histogram.counts)))
        if p.distinct is not None:
            distinct.merge(p.distinct)
    return CoverageReport(
        n_chunks=sum(p.n_chunks for p in parts), horizon_steps=int(horizon_steps), action_dim=int(action_dim),
        histogram=hist.histogram,
        clamped_coefficients=sum(p.clamped_coefficients for p in parts),
        normalization_clipped=sum(p.normalization_clipped for p in parts),
        capacity_mismatches=sum(p.capacity_mismatches for p in parts),
        nonfinite_chunks_dropped=sum(p.nonfinite_chunks_dropped for p in parts),
        norm_source=norm_source,
        distinct=distinct,
    )


def subset_refs(path: str | Path, options: Any, positions: Sequence[int], n_shards: int) -> list[SourceRef]:
    """``positions`` (episode positions in the source at ``path``) cut into at most ``n_shards`` contiguous shards."""
    chosen = sorted(int(p) for p in positions)
    return [SourceRef(str(path), options, tuple(chosen[i] for i in shard))
            for shard in shard_positions(len(chosen), n_shards)]


def sample_task(ref: SourceRef, horizon_steps: int, norm: Any, stride: int, max_chunks: int, seed: int):
    """Train's chunk-sample candidates of one shard (a :class:`~fasttok.sampling.SamplePart`)."""
    from fasttok.sampling import sample_part

    episodes = ref.open()
    positions = ref.positions if ref.positions is not None else range(episodes.count())
    return sample_part(episodes, positions, horizon_steps, norm, stride=stride, max_chunks=max_chunks, seed=seed)


def parallel_sample(refs: Sequence[SourceRef], horizon_steps: int, *, norm: Any, stride: int = 1,
                    max_chunks: int = 200_000, seed: int = 0, runner: Runner | None = None):
    """:func:`~fasttok.sampling.sample_part` over the shards, merged: the same sample as one pass."""
    from fasttok.sampling import SamplePart

    tasks: list[Task] = [(sample_task, (ref, int(horizon_steps), norm, int(stride), int(max_chunks), int(seed)))
                         for ref in refs]
    total = SamplePart(int(max_chunks))
    for part in (runner or Runner()).imap(tasks):
        total.merge(part)
    return total


def quantile_pass_task(ref: SourceRef, gather: list, refine: list, bins: int):
    """One streamed-quantile pass over one shard (see :func:`fasttok.normalize.quantile_pass`)."""
    from fasttok.normalize import quantile_pass

    return quantile_pass(ref.open(), gather, refine, bins)


def pass_runner(refs: Sequence[SourceRef], runner: Runner) -> Callable:
    """A ``run_pass`` for :func:`fasttok.normalize.streamed_quantiles`: each pass mapped over ``refs``, merged exactly."""
    from fasttok.normalize import merge_pass_results

    def run_pass(gather: list, refine: list, bins: int):
        return merge_pass_results(runner.imap([(quantile_pass_task, (ref, gather, refine, bins)) for ref in refs]))

    return run_pass


def moments_task(ref: SourceRef, block_rows: int):
    """The moments pass over one shard (:func:`fasttok.moments.moment_blocks`)."""
    from fasttok.moments import moment_blocks

    return moment_blocks(ref.open(), block_rows)


def moments_runner(refs: Sequence[SourceRef], runner: Runner) -> Callable:
    """A ``run_moments`` for :func:`fasttok.normalize.compute_norm_stats`: the moments pass mapped over
    ``refs`` (in order; :class:`~fasttok.moments.MomentBlocks` per shard, merged by the caller in that order)."""

    def run_moments(block_rows: int):
        return runner.imap([(moments_task, (ref, int(block_rows))) for ref in refs])

    return run_moments


def stats_evaluator(path: str | Path, options: Any, runner: Runner, n_shards: int) -> Callable:
    """A drop-in for :func:`~fasttok.stats.token_stats` over episodes of the source at ``path`` (or a subset of
    them, such as train's split): the episodes' positions are cut into ``n_shards`` shards measured by
    ``runner`` and merged exactly, so the result equals ``token_stats``'s."""
    from fasttok.stats import finish_stats

    def evaluate(tok, episodes, horizon_steps: int, *, norm, stride: int = 1, robot_units: bool = False,
                 **meta: Any):
        meta.pop("on_episode", None)
        chosen = episodes.selected if episodes.selected is not None else range(episodes.count())
        chosen = [int(p) for p in chosen]
        refs = [SourceRef(str(path), options, tuple(chosen[i] for i in shard))
                for shard in shard_positions(len(chosen), n_shards)]
        part = parallel_stats(tok, refs, horizon_steps, norm=norm, stride=stride, robot_units=robot_units,
                              runner=runner)
        return finish_stats(tok, part, horizon_steps, stride=stride, robot_units=robot_units, **meta)

    return evaluate
