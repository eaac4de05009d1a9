"""Prompt templates: token sequences, attention-block masks and loss masks (numpy only).

Templates (``<…>`` are token runs; ``[X]`` one special token)::

    fast:      [BOS] Task: <words> , State: <state> ; Action: <T_H(A)> [EOS]
    realfast:  [BOS] Task: <words> , State: <state> ; Action: <T_m(A[0:m])> Next Action: <T_m(A[m:2m])> [EOS]

``<state>`` is ``n_state_slots`` slot tokens (``state_format="slots"``, the
compact default: the model replaces their embeddings with a learned
projection of the normalized state) or one 256-bin token per state dimension
(``"bins"``, π0-FAST style). ``<words>`` are at most ``max_task_tokens``
instruction words (longer instructions are cut).

Masks, per position t of a sequence (openpi's conventions):

* ``ar_mask[t]`` 0 on the bidirectional prefix (BOS … ``;``: task and state),
  1 on the causal rest; position i attends to j iff ``valid[j]`` and
  ``cumsum(ar_mask)[j] <= cumsum(ar_mask)[i]``.
* ``loss_mask[t]`` True where token t is a training target (predicted from
  position t − 1): every action header, action token and the EOS; nothing of
  the task or state. In ``realfast`` that is both ``Action: <T_m(A[0:m])>``
  and ``Next Action: <T_m(A[m:2m])> EOS`` (the prefix part trains decoding at
  an episode's start, when there is no prefix).
* ``valid[t]`` False on padding.

At deployment :func:`deployment_prefix` builds the tokens up to the first one
to decode: after ``Next Action:`` when a prefix chunk is given, after
``Action:`` otherwise.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, Sequence

import numpy as np

from fasttok.errors import InputError
from fasttok.policy.vocab import Vocabulary

TEMPLATES = ("fast", "realfast")
STATE_FORMATS = ("slots", "bins")
Template = Literal["fast", "realfast"]
StateFormat = Literal["slots", "bins"]


@dataclass(frozen=True)
class PromptSpec:
    """What fixes a template's layout: template, state encoding, lengths (in tokens)."""

    template: Template = "realfast"
    state_format: StateFormat = "slots"
    state_dim: int = 0
    max_task_tokens: int = 12
    max_chunk_tokens: int = 32
    """B: the most action tokens one chunk may take (longer chunks are refused by the data pipeline)."""

    def __post_init__(self) -> None:
        if self.template not in TEMPLATES:
            raise InputError(f"unknown template {self.template!r}", hint=f"use one of {', '.join(TEMPLATES)}")
        if self.state_format not in STATE_FORMATS:
            raise InputError(f"unknown state format {self.state_format!r}", hint=f"use one of {', '.join(STATE_FORMATS)}")

    @property
    def n_chunks(self) -> int:
        """Action chunks per training sequence: 1 (fast) or 2 (realfast)."""
        return 2 if self.template == "realfast" else 1

    def n_state_tokens(self, vocab: Vocabulary) -> int:
        if self.state_dim == 0:
            return 0
        return vocab.n_state_slots if self.state_format == "slots" else self.state_dim

    def prefix_len(self, vocab: Vocabulary) -> int:
        """Longest bidirectional prefix: BOS Task: words , State: state ;"""
        return 1 + 1 + self.max_task_tokens + 1 + 1 + self.n_state_tokens(vocab) + 1

    def task_prefix_len(self, vocab: Vocabulary, task: str | None) -> int:
        """Length of the bidirectional prefix of one instruction (``task``'s words, cut at ``max_task_tokens``)."""
        words = min(len(vocab.encode_task(task)), self.max_task_tokens)
        return 1 + 1 + words + 1 + 1 + self.n_state_tokens(vocab) + 1

    def max_len(self, vocab: Vocabulary) -> int:
        """Longest full training sequence (the model's max_len must be at least this)."""
        return self.prefix_len(vocab) + self.n_chunks * (1 + self.max_chunk_tokens) + 1


@dataclass(frozen=True)
class Sequences:
    """A batch of prompts, each (N, T): ``tokens`` int32, ``ar_mask`` int32, ``loss_mask`` bool, ``valid`` bool."""

    tokens: np.ndarray
    ar_mask: np.ndarray
    loss_mask: np.ndarray
    valid: np.ndarray

    def __len__(self) -> int:
        return len(self.tokens)


def _prefix(vocab: Vocabulary, spec: PromptSpec, task: str | None, state: np.ndarray | None) -> list[int]:
    """BOS Task: <words> , State: <state> ; (the bidirectional part)."""
    words = vocab.encode_task(task)[: spec.max_task_tokens]
    ids = [vocab.bos_id, vocab.task_id, *words, vocab.comma_id, vocab.state_id]
    if spec.state_dim:
        if spec.state_format == "slots":
            ids += [vocab.state_slot_base + i for i in range(vocab.n_state_slots)]
        else:
            if state is None:
                raise InputError("the bins state format needs a state vector")
            s = np.asarray(state, dtype=np.float64).reshape(-1)
            if s.shape[0] != spec.state_dim:
                raise InputError(f"state has {s.shape[0]} dimension(s), the policy expects {spec.state_dim}")
            ids += vocab.state_bins(s).tolist()
    ids.append(vocab.semicolon_id)
    return ids


def _chunk(vocab: Vocabulary, spec: PromptSpec, fast_ids: Sequence[int]) -> list[int]:
    ids = [int(i) for i in fast_ids]
    if len(ids) > spec.max_chunk_tokens:
        raise InputError(f"an action chunk of {len(ids)} tokens exceeds B = {spec.max_chunk_tokens}")
    if ids and (min(ids) < 0 or max(ids) >= vocab.n_fast):
        raise InputError(f"FAST ids must lie in [0, {vocab.n_fast})")
    return [vocab.action_base + i for i in ids]


def training_sequence(
    vocab: Vocabulary,
    spec: PromptSpec,
    task: str | None,
    state: np.ndarray | None,
    chunks: Sequence[Sequence[int]],
) -> tuple[list[int], list[int], list[bool]]:
    """One training sequence: (tokens, ar_mask, loss_mask) as lists, unpadded.

    ``chunks``: the FAST ids of the one chunk T_H(A) (``fast``) or of the two
    chunks T_m(A[0:m]), T_m(A[m:2m]) (``realfast``). ``state``: the
    normalized (S,) state (used by ``bins``; ``slots`` takes it as the
    model's state input).
    """
    if len(chunks) != spec.n_chunks:
        raise InputError(f"template {spec.template} takes {spec.n_chunks} chunk(s), got {len(chunks)}")
    prefix = _prefix(vocab, spec, task, state)
    tokens = list(prefix)
    loss = [False] * len(prefix)
    headers = [vocab.action_id, vocab.next_action_id]
    for header, ids in zip(headers, chunks):
        part = [header, *_chunk(vocab, spec, ids)]
        tokens += part
        loss += [True] * len(part)
    tokens.append(vocab.eos_id)
    loss.append(True)
    ar = [0] * len(prefix) + [1] * (len(tokens) - len(prefix))
    return tokens, ar, loss


def training_batch(
    vocab: Vocabulary,
    spec: PromptSpec,
    tasks: Sequence[str | None],
    states: np.ndarray | None,
    chunks: Sequence[Sequence[Sequence[int]]],
    length: int | None = None,
) -> Sequences:
    """Training sequences for N examples, right-padded with PAD to ``length`` (default ``spec.max_len``).

    ``states``: (N, S) normalized or None; ``chunks[i]``: the chunk id lists of example i.
    """
    n = len(chunks)
    length = length or spec.max_len(vocab)
    tok = np.full((n, length), vocab.pad_id, dtype=np.int32)
    ar = np.ones((n, length), dtype=np.int32)
    loss = np.zeros((n, length), dtype=bool)
    valid = np.zeros((n, length), dtype=bool)
    for i in range(n):
        s = None if states is None else states[i]
        t, a, lm = training_sequence(vocab, spec, tasks[i], s, chunks[i])
        if len(t) > length:
            raise InputError(f"a sequence of {len(t)} tokens exceeds max_len {length}", hint="raise the model's max_len")
        k = len(t)
        tok[i, :k], ar[i, :k], loss[i, :k], valid[i, :k] = t, a, lm, True
    return Sequences(tok, ar, loss, valid)


def deployment_prefix(
    vocab: Vocabulary,
    spec: PromptSpec,
    task: str | None,
    state: np.ndarray | None,
    prefix_fast_ids: Sequence[int] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """(tokens int32[L], ar_mask int32[L]) ending right before the first token to decode.

    ``realfast`` with ``prefix_fast_ids`` (the FAST ids of the queued chunk):
    ``… ; Action: <prefix> Next Action:`` and decoding yields the next chunk
    then EOS. Without a prefix (an episode's start, and always for ``fast``):
    ``… ; Action:`` and decoding yields a chunk, then for ``realfast``
    ``Next Action:``, the next chunk and EOS.
    """
    if prefix_fast_ids is not None and spec.template != "realfast":
        raise InputError("only the realfast template takes a prefix")
    tokens = _prefix(vocab, spec, task, state)
    n_bidir = len(tokens)
    tokens.append(vocab.action_id)
    if prefix_fast_ids is not None:
        tokens += _chunk(vocab, spec, prefix_fast_ids)
        tokens.append(vocab.next_action_id)
    ar = [0] * n_bidir + [1] * (len(tokens) - n_bidir)
    return np.asarray(tokens, dtype=np.int32), np.asarray(ar, dtype=np.int32)


def split_generated(vocab: Vocabulary, generated: Sequence[int]) -> tuple[list[list[int]], bool]:
    """Decoded model ids (after the deployment prefix) → (FAST id lists per chunk, ended with EOS).

    Chunks are separated by ``Next Action:``; decoding stops at the first EOS.
    Ids outside the action block (other than the separator) are dropped.
    """
    chunks: list[list[int]] = [[]]
    ended = False
    lo, hi = vocab.action_base, vocab.action_base + vocab.n_fast
    for t in generated:
        t = int(t)
        if t == vocab.eos_id:
            ended = True
            break
        if t == vocab.next_action_id:
            chunks.append([])
        elif lo <= t < hi:
            chunks[-1].append(t - lo)
    return chunks, ended
