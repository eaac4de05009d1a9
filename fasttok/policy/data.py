"""Episodes → training windows → normalized → tokenized prompts (numpy only).

Every step reuses the library: windows from :func:`fasttok.chunks.normalized_windows`
(never across episode boundaries or NaN rows), normalization with
:class:`fasttok.normalize.NormStats` (actions: the tokenizer's stats, else
exact quantiles of the training actions as for FAST+; states: exact
quantiles of the training states), tokens from
:meth:`fasttok.tokenizer.FastTokenizer.encode`, prompts from
:mod:`fasttok.policy.prompt`.

Windows are H = 2m steps (``realfast``: the tokenizer is applied to the two
m-step halves) or H steps (``fast``); the state is the observation at the
window's first step (the step whose action is A[0]).

Prefix perturbation (``realfast``, on by default): at deployment the prefix
is the policy's own earlier output, so a model trained only on clean
prefixes compounds its errors. With probability ``prob`` an example's
prefix chunk A[0:m] gets low-frequency noise before it is tokenized: random
values on the lowest ``n_freqs`` orthonormal DCT-II coefficients (per
dimension), scaled so that the noise has a per-step standard deviation of
``std`` in normalized units ([-1, 1]), transformed back, added, clipped to
[-1, 1]. The target chunk A[m:2m] stays clean, and the loss on a perturbed
prefix's action tokens is switched off (the model must not learn to emit
noise when it decodes the prefix chunk itself at an episode's start); its
``Action:`` header keeps its loss. Noise is drawn per step from
``(seed, step)``, so a resumed run sees the same batches.

Executed prefixes (``mode="executed"``; ``"auto"`` picks it
when the source carries the feature :data:`EXECUTED_KEY`, as ``fasttok
record`` writes, else ``"dct"``): a DART recording executes label + noise,
so the states, and the expert's later labels, follow the *executed*
actions. With probability ``prob`` an example's prefix is the executed
A_exec[0:m] instead of the labels A[0:m]: the target A[m:2m] is then the
expert's answer to a prefix that really ran, off its own plan — the
correction a deployed policy needs when its queued actions are its own
imperfect plan (clean prefixes with a clean target teach it to ignore the
prefix's errors instead). The loss on such a prefix's action tokens is
off, as for noise. Measured on one Meta-World triple (OU noise, τ = 8) it
matched ``dct`` (150 against 151 of 180 episodes), so ``dct`` stays the default.

State noise (``state_noise`` σ > 0, off by default): Gaussian noise of σ
(normalized units) on each varying state dimension, drawn per example from
the same generator, after the prefix noise.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Literal, Sequence

import numpy as np

from fasttok.chunks import normalized_windows
from fasttok.episodes import EXECUTED_KEY, Episodes
from fasttok.errors import InputError, SourceError
from fasttok.normalize import NormStats, compute_norm_stats
from fasttok.policy.augment import noisy_states, shifted_states
from fasttok.policy.prompt import PromptSpec, Sequences, training_batch
from fasttok.policy.vocab import WORD_RULE, Vocabulary
from fasttok.state_features import RAW, StateFeatures, state_features as feature_map

if TYPE_CHECKING:
    from fasttok.tokenizer import FastTokenizer


PREFIX_MODES = ("auto", "dct", "executed", "none")


@dataclass(frozen=True)
class PrefixNoise:
    """Prefix perturbation (see the module docstring): ``dct`` noise, ``executed`` prefixes, ``auto`` (executed
    when the source has them, else dct) or ``none``; ``std``/``n_freqs`` apply to ``dct``."""

    mode: Literal["auto", "dct", "executed", "none"] = "dct"
    prob: float = 0.5
    std: float = 0.1
    n_freqs: int = 2

    def __post_init__(self) -> None:
        if self.mode not in PREFIX_MODES:
            raise InputError(f"unknown prefix noise mode {self.mode!r}", hint="use " + ", ".join(PREFIX_MODES))
        if not (0.0 <= self.prob <= 1.0) or self.std < 0 or self.n_freqs < 1:
            raise InputError(f"bad prefix noise: prob={self.prob}, std={self.std}, n_freqs={self.n_freqs}")

    @property
    def active(self) -> bool:
        if self.mode == "executed":
            return self.prob > 0
        return self.mode != "none" and self.prob > 0 and self.std > 0

    def resolved(self, has_executed: bool) -> "PrefixNoise":
        """``auto`` made concrete for a source that does (not) carry executed actions."""
        if self.mode == "auto":
            return replace(self, mode="executed" if has_executed else "dct")
        if self.mode == "executed" and not has_executed:
            raise InputError(f"--prefix-noise executed needs the per-step feature '{EXECUTED_KEY}' in the source",
                             hint="record with `fasttok record` (it writes it), or use --prefix-noise dct")
        return self


@dataclass(frozen=True)
class Batch:
    """One training batch: the padded prompts plus ``states`` float32 (n, S) (None without states).

    With the chunk regression on (:attr:`TrainingData.chunk_regression`): ``chunk_headers`` int32 (n, P), the
    positions of the P header tokens (realfast: ``Action:`` and ``Next Action:``; fast: ``Action:``), and
    ``chunk_targets`` float32 (n, P, steps · d), the clean normalized actions of the chunk after each header.
    """

    seqs: Sequences
    states: np.ndarray | None
    n_perturbed: int = 0
    chunk_headers: np.ndarray | None = None
    chunk_targets: np.ndarray | None = None


@dataclass
class TrainingData:
    """Tokenized training windows held in memory.

    ``windows`` (N, H, d) normalized actions; ``states`` (N, S) float32
    normalized (or None); ``window_task`` (N,) indices into ``task_texts``;
    ``chunk_ids[i]`` the clean FAST ids of window i's chunk(s). ``chunk_regression``: batches carry the
    chunk-regression headers and targets (see :class:`Batch`).
    """

    vocab: Vocabulary
    spec: PromptSpec
    tokenizer: FastTokenizer
    windows: np.ndarray
    states: np.ndarray | None
    window_task: np.ndarray
    task_texts: tuple[str | None, ...]
    chunk_ids: list[tuple[list[int], ...]]
    action_stats: NormStats
    state_stats: NormStats | None
    horizon_steps: int
    noise: PrefixNoise = field(default_factory=PrefixNoise)
    fps: float | None = None
    n_episodes: int = 0
    action_norm_source: str = "tokenizer"
    report: dict = field(default_factory=dict)
    length_buckets: int = 3
    state_noise: float = 0.0
    state_shift: float = 0.0
    positions_present: np.ndarray | None = None
    chunk_regression: bool = False
    executed_ids: list[list[int] | None] | None = None
    state_features: str = "raw"
    _lengths: np.ndarray | None = field(default=None, init=False, repr=False)
    _buckets: list | None = field(default=None, init=False, repr=False)
    _varying: np.ndarray | None = field(default=None, init=False, repr=False)
    _shift_cols: tuple[np.ndarray, np.ndarray] | None = field(default=None, init=False, repr=False)

    @property
    def n_windows(self) -> int:
        return len(self.windows)

    @property
    def action_dim(self) -> int:
        return int(self.windows.shape[2])

    @property
    def state_dim(self) -> int:
        return 0 if self.states is None else int(self.states.shape[1])

    @property
    def chunk_width(self) -> int:
        """k = (steps of one chunk) · d: the width of the chunk-regression head (m · d for realfast, H · d for fast)."""
        return int(self.horizon_steps) * self.action_dim

    def first_target(self) -> int:
        """Index (in the shifted frame: logits[:, :-1] against tokens[:, 1:]) of the earliest possible loss target.

        Targets start at the ``Action:`` header, right after the bidirectional prefix; the shortest prefix of the
        training instructions, minus one, is the first logit position any batch needs (training skips the others).
        """
        return min(self.spec.task_prefix_len(self.vocab, t) for t in self.task_texts) - 1

    def chunk_token_lengths(self) -> np.ndarray:
        """(N · n_chunks,) token count of every clean chunk."""
        return np.array([len(c) for ids in self.chunk_ids for c in ids], dtype=np.int64)

    def seq_lengths(self) -> np.ndarray:
        """(N,) tokens of each window's clean training sequence (cached)."""
        if self._lengths is None:
            from fasttok.policy.prompt import training_sequence

            out = np.empty(self.n_windows, dtype=np.int64)
            for i in range(self.n_windows):
                t = self.task_texts[self.window_task[i]]
                out[i] = len(training_sequence(self.vocab, self.spec, t, None if self.states is None else self.states[i],
                                               self.chunk_ids[i])[0])
            self._lengths = out
        return self._lengths

    def buckets(self) -> list[tuple[int, np.ndarray]]:
        """[(padded length, window indices)]: windows grouped by sequence length (cuts at the 50th and 90th
        percentile, lengths rounded up to a multiple of 8; the last holds the longest sequence + 4 tokens
        for perturbed prefixes, at most the spec's max_len), empty groups dropped."""
        if self._buckets is None:
            lengths = self.seq_lengths()
            full = min(self.spec.max_len(self.vocab), int(-(-(lengths.max() + 4) // 8) * 8))
            if self.length_buckets <= 1:
                cuts = [full]
            else:
                qs = np.linspace(0.5, 0.9, self.length_buckets - 1)
                cuts = sorted({min(full, int(-(-np.quantile(lengths, q) // 8) * 8)) for q in qs} | {full})
            out, lo = [], 0
            for c in cuts:
                members = np.flatnonzero((lengths > lo) & (lengths <= c))
                if len(members):
                    out.append((int(c), members))
                lo = c
            self._buckets = out
        return self._buckets

    def batch(self, indices: Sequence[int] | np.ndarray, rng: np.random.Generator | None = None, length: int | None = None) -> Batch:
        """The prompts of windows ``indices`` padded to ``length`` (default: the spec's max_len); ``rng`` draws the
        prefix perturbation (None: clean). A perturbed prefix that would not fit (B or ``length``) stays clean."""
        idx = np.asarray(indices, dtype=np.int64)
        chunks = [list(self.chunk_ids[i]) for i in idx]
        perturbed = np.zeros(len(idx), dtype=bool)
        limit = length or self.spec.max_len(self.vocab)
        if rng is not None and self.noise.active and self.spec.template == "realfast":
            perturbed = rng.random(len(idx)) < self.noise.prob
            if perturbed.any():
                noisy = self._prefix_ids(idx[perturbed], rng)
                lengths = self.seq_lengths()
                for j, ids in zip(np.flatnonzero(perturbed), noisy):
                    if ids is None or lengths[idx[j]] - len(chunks[j][0]) + len(ids) > limit:
                        perturbed[j] = False
                    else:
                        chunks[j][0] = ids
        tasks = [self.task_texts[t] for t in self.window_task[idx]]
        states = None if self.states is None else self.states[idx]
        if rng is not None and states is not None:
            states = self._augmented_states(states, idx, rng)
        seqs = training_batch(self.vocab, self.spec, tasks, states, chunks, length=length)
        if perturbed.any():
            in_prefix = _prefix_chunk_positions(seqs, self.vocab)
            seqs.loss_mask[perturbed] &= ~in_prefix[perturbed]
        if not self.chunk_regression:
            return Batch(seqs, states, int(perturbed.sum()))
        headers, targets = self._chunk_regression(idx, seqs)
        return Batch(seqs, states, int(perturbed.sum()), headers, targets)

    def _chunk_regression(self, idx: np.ndarray, seqs: Sequences) -> tuple[np.ndarray, np.ndarray]:
        """(headers int32 (n, P), targets float32 (n, P, k)): each header's position and the clean chunk after it."""
        ids = [self.vocab.action_id] + ([self.vocab.next_action_id] if self.spec.template == "realfast" else [])
        headers = np.stack([np.argmax(seqs.tokens == h, axis=1) for h in ids], axis=1).astype(np.int32)
        w = self.windows[idx]  # (n, P·steps, d): realfast's window is the two chunks, fast's is one
        return headers, w.reshape(len(idx), len(ids), self.chunk_width).astype(np.float32)

    def sample(self, step: int, batch_size: int, seed: int = 0) -> Batch:
        """The batch of training step ``step``, deterministic in ``(seed, step)``.

        Length bucketing: a step draws one bucket of :meth:`buckets` (with probability ∝ its size), then its
        windows with replacement from that bucket, padded to the bucket's length; every window is drawn with the
        same probability overall, and padding shrinks from the longest sequence to the bucket's (a few compiled
        shapes instead of one).
        """
        rng = np.random.default_rng([int(seed), int(step)])
        groups = self.buckets()
        sizes = np.array([len(m) for _, m in groups], dtype=np.float64)
        b = int(rng.choice(len(groups), p=sizes / sizes.sum())) if len(groups) > 1 else 0
        length, members = groups[b]
        return self.batch(members[rng.integers(0, len(members), size=batch_size)], rng, length=length)

    def _augmented_states(self, states: np.ndarray, idx: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The states of windows ``idx`` with the state noise, then the scene shift, where they are on
        (:mod:`fasttok.policy.augment`; the noise spares constant dimensions, e.g. an absent object's)."""
        assert self.states is not None
        if self.state_noise > 0:
            if self._varying is None:  # once: the dimensions that vary over the training states
                self._varying = self.states.max(axis=0) > self.states.min(axis=0)
            states = noisy_states(states, self._varying, self.state_noise, rng)
        if self.state_shift > 0 and self.positions_present is not None:  # set only for a map with positions
            if self._shift_cols is None:  # once: the positions' x columns and normalized units per metre
                assert self.state_stats is not None
                self._shift_cols = (np.asarray(feature_map(self.state_features).positions), self.state_stats.slope())
            positions, slope = self._shift_cols
            states, _ = shifted_states(states, self.positions_present[idx], positions, slope, self.state_shift, rng)
        return states

    def _prefix_ids(self, idx: np.ndarray, rng: np.random.Generator) -> list[list[int] | None]:
        """The perturbed prefix ids of windows ``idx`` (None where one does not fit B): executed or dct-noised."""
        if self.noise.mode == "executed":
            if self.executed_ids is None:
                raise InputError("executed prefixes were asked for but the training data holds none")
            return [self.executed_ids[i] for i in idx.tolist()]
        return self._noisy_prefix_ids(idx, rng)

    def _noisy_prefix_ids(self, idx: np.ndarray, rng: np.random.Generator) -> list[list[int] | None]:
        import scipy.fft

        m, d = self.horizon_steps, self.action_dim
        k = min(self.noise.n_freqs, m)
        coef = np.zeros((len(idx), m, d))
        coef[:, :k, :] = rng.normal(0.0, self.noise.std * np.sqrt(m / k), size=(len(idx), k, d))
        noise = scipy.fft.idct(coef, axis=1, norm="ortho")
        prefix = np.clip(self.windows[idx, :m, :] + noise, -1.0, 1.0)
        ids = self.tokenizer.encode(prefix)
        return [s if len(s) <= self.spec.max_chunk_tokens else None for s in ids]


def _prefix_chunk_positions(seqs: Sequences, vocab: Vocabulary) -> np.ndarray:
    """(n, T) bool: the action tokens strictly between ``Action:`` and ``Next Action:``."""
    tok = seqs.tokens
    after_action = np.cumsum(tok == vocab.action_id, axis=1) > 0
    before_next = np.cumsum(tok == vocab.next_action_id, axis=1) == 0
    is_act = (tok >= vocab.action_base) & (tok < vocab.action_base + vocab.n_fast)
    return after_action & before_next & is_act


def _runs(finite: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) runs of True in a (T,) bool array."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], finite.astype(np.int8), [0]])))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist()))


def check_source(episodes: Episodes, *, allow_no_state: bool = False, allow_no_task: bool = False) -> None:
    """Refuse a source without per-step states or task instructions unless explicitly allowed."""
    if episodes.state_dim_names is None and not allow_no_state:
        raise SourceError(
            f"{episodes.source} has no per-step states (LeRobot observation.state, npz 'states')",
            hint="name the state feature with --state-key, or pass --no-state to train a state-free policy",
        )
    if (episodes.tasks is None or not any(episodes.tasks)) and not allow_no_task:
        raise SourceError(
            f"{episodes.source} has no task instructions (LeRobot task_index/meta tasks, npz 'tasks')",
            hint="add one task string per episode, or pass --no-task to train an instruction-free policy",
        )


def build_training_data(
    episodes: Episodes,
    tokenizer,
    template: str,
    horizon_steps: int,
    *,
    state_format: str = "slots",
    n_state_slots: int = 1,
    use_states: bool = True,
    use_tasks: bool = True,
    vocab: Vocabulary | None = None,
    action_stats: NormStats | None = None,
    state_stats: NormStats | None = None,
    noise: PrefixNoise | None = None,
    max_task_tokens: int | None = None,
    executed: Sequence[np.ndarray] | None = None,
    executed_key: str | None = None,
    executed_dims: Sequence[int] | None = None,
    state_features: StateFeatures | None = None,
    word_rule: str | None = None,
) -> TrainingData:
    """Read, window, normalize and tokenize ``episodes`` for ``template`` with m (or H) = ``horizon_steps``.

    ``max_task_tokens``: default the longest training instruction (≤ 16 words).
    ``vocab``/``action_stats``/``state_stats`` given (fine-tuning with
    ``--init``): the vocabulary is grown with unseen instruction words and
    the given statistics are reused; otherwise they are built from the data.
    ``executed``: per episode the (T, d) executed actions (:data:`EXECUTED_KEY`), for ``executed`` prefixes;
    steps where they are not finite are left out like any other. ``executed_key``: instead, read them
    from each record's ``extra`` (the source opened with ``ReadOptions.extra_keys``), the columns
    ``executed_dims`` (the actions' ``--dims``) kept. ``state_features``: the feature map applied to every
    state before its statistics are taken (:mod:`fasttok.state_features`; None: ``raw``). ``word_rule``: how a
    new vocabulary splits instructions (None: :data:`fasttok.policy.vocab.WORD_RULE`; a resumed run passes its own).
    """
    m = int(horizon_steps)
    if m < 1:
        raise InputError(f"the horizon must be at least 1 step, got {m}")
    window = 2 * m if template == "realfast" else m
    has_states = use_states and episodes.state_dim_names is not None
    records = list(episodes.iter_records())
    if not records:
        raise SourceError(f"{episodes.source} holds no episodes")
    features = state_features or RAW
    state_names = list(episodes.state_dim_names or ())
    if has_states and not features.is_raw:
        records = [r if r.states is None else replace(r, states=features.apply(r.states)) for r in records]
        state_names = features.names(state_names)
    if executed is None and executed_key is not None:  # the source's own feature, read with the records
        cols = None if executed_dims is None else list(executed_dims)
        executed = [np.asarray(r.extra[executed_key] if cols is None else r.extra[executed_key][:, cols],
                               dtype=np.float64) for r in records]
    if executed is not None:
        executed = list(executed)
        if len(executed) != len(records) or any(np.shape(x) != r.actions.shape for x, r in zip(executed, records)):
            raise SourceError(f"{episodes.source}: '{EXECUTED_KEY}' does not match the actions episode by episode")

    if action_stats is None:
        action_stats = getattr(tokenizer, "norm_stats", None)
        norm_source = "tokenizer" if action_stats is not None else "training actions (exact quantiles)"
        if action_stats is None:
            action_stats = compute_norm_stats([r.actions for r in records], names=list(episodes.dim_names), source=episodes.source)
    else:
        norm_source = "--init run"
    if action_stats.dim != records[0].actions.shape[1]:
        raise InputError(f"the action statistics have {action_stats.dim} dimension(s), the source {records[0].actions.shape[1]}",
                         hint="select matching dimensions with --dims")
    if has_states and state_stats is None:
        try:
            state_stats = compute_norm_stats([r.states for r in records if r.states is not None], names=state_names,
                                             source=episodes.source, what="states")
        except InputError as exc:
            raise InputError(f"{episodes.source}: the states: {exc.message}",
                             hint="check the state feature (--state-key): it holds no finite value") from None
    elif has_states and state_stats is not None and state_stats.dim != len(state_names):  # as the model reads them
        raise InputError(f"the --init run's states have {state_stats.dim} dimension(s), this source's "
                         f"{len(state_names)}",
                         hint="fine-tune on data with the --init run's state vector (--state-key selects it)")
    if not has_states:
        state_stats = None

    task_texts: list[str | None] = []
    task_index: dict[str | None, int] = {}
    wins, sts, wtask, exec_wins, present = [], [], [], [], []
    clipped = dropped_rows = 0
    for k, rec in enumerate(records):
        text = (rec.task or None) if use_tasks else None
        t_id = task_index.setdefault(text, len(task_index))
        if t_id == len(task_texts):
            task_texts.append(text)
        a = rec.actions
        finite = np.isfinite(a).all(axis=1)
        s_norm = None
        if has_states:
            assert rec.states is not None and state_stats is not None  # a state_dim_names source records states
            finite &= np.isfinite(rec.states).all(axis=1)
        ex = None if executed is None else np.asarray(executed[k], dtype=np.float64)
        if ex is not None:
            finite &= np.isfinite(ex).all(axis=1)
        dropped_rows += int((~finite).sum())
        for s0, e0 in _runs(finite):
            w, c, _ = normalized_windows(a[s0:e0], window, 1, action_stats.normalize)
            clipped += c
            if not len(w):
                continue
            wins.append(np.asarray(w, dtype=np.float64))
            wtask.append(np.full(len(w), t_id, dtype=np.int64))
            if ex is not None:
                we, _, _ = normalized_windows(ex[s0:e0], window, 1, action_stats.normalize)
                exec_wins.append(np.asarray(we, dtype=np.float64)[:, :m])
            if has_states:
                assert rec.states is not None and state_stats is not None
                s_norm, _ = state_stats.normalize(rec.states[s0:e0])
                sts.append(s_norm[: len(w)].astype(np.float32))
                present.append(features.positions_present(rec.states[s0:e0][: len(w)]))
    if not wins:
        raise SourceError(f"{episodes.source}: no episode has {window} finite steps (the training window)",
                          hint="use a shorter --horizon")
    windows = np.concatenate(wins)
    states = np.concatenate(sts) if has_states else None

    halves = [windows[:, :m], windows[:, m:]] if template == "realfast" else [windows]
    encoded, clamped = [], 0
    for h in halves:
        ids, report = tokenizer.encode_with_report(np.ascontiguousarray(h))
        encoded.append(ids)
        clamped += report.clamped
    chunk_ids = [tuple(parts) for parts in zip(*encoded)]
    max_chunk = max(len(c) for ids in chunk_ids for c in ids)
    # B of the prompt: at deployment the prefix is a window of queued actions that may straddle two decoded
    # chunks and re-encode longer than any training chunk, so the layout leaves headroom (1.5× + 2 tokens);
    # training sequences are padded only to their own length buckets (see TrainingData.buckets).
    budget = int(np.ceil(1.5 * max_chunk)) + 2
    executed_ids: list[list[int] | None] | None = None
    if exec_wins and template == "realfast":
        exec_all = tokenizer.encode(np.ascontiguousarray(np.concatenate(exec_wins)))
        executed_ids = [list(x) if len(x) <= budget else None for x in exec_all]  # longer ones stay clean

    tasks_for_vocab = [t for t in task_texts if t]
    if vocab is None:
        vocab = Vocabulary.build(tasks_for_vocab, n_fast=tokenizer.vocab_size, n_state_slots=n_state_slots,
                                 word_rule=word_rule or WORD_RULE)
    else:
        if vocab.n_fast != tokenizer.vocab_size:
            raise InputError(f"the vocabulary's action block has {vocab.n_fast} ids, the tokenizer {tokenizer.vocab_size}")
        vocab = vocab.grown(tasks_for_vocab)
    if max_task_tokens is None:  # the longest training instruction, at most 16 words (longer ones are cut)
        max_task_tokens = min(16, max([len(vocab.encode_task(t)) for t in tasks_for_vocab] or [1]))
    spec = PromptSpec(
        template=template,  # type: ignore[arg-type]
        state_format=state_format,  # type: ignore[arg-type]
        state_dim=0 if states is None else int(states.shape[1]),
        max_task_tokens=max_task_tokens,
        max_chunk_tokens=budget,
    )
    report = {
        "n_windows": int(len(windows)),
        "normalization_clipped": int(clipped),
        "clamped_coefficients": clamped,
        "nonfinite_rows_dropped": dropped_rows,
        "max_chunk_tokens_train": int(max_chunk),
        "max_chunk_tokens": budget,
    }
    return TrainingData(
        vocab=vocab, spec=spec, tokenizer=tokenizer, windows=windows, states=states,
        window_task=np.concatenate(wtask), task_texts=tuple(task_texts), chunk_ids=chunk_ids,
        action_stats=action_stats, state_stats=state_stats, horizon_steps=m,
        noise=noise or PrefixNoise(), fps=episodes.fps, n_episodes=len(records),
        action_norm_source=norm_source, report=report, executed_ids=executed_ids,
        state_features=features.name if has_states else "raw",
        positions_present=np.concatenate(present) if has_states and features.positions else None,
    )
