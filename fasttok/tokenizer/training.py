"""Training: a byte-level BPE fitted on normalized chunks, the way FAST+ was trained.

:func:`fit_bpe` returns the ``tokenizer.json`` text and the processor config;
:meth:`fasttok.tokenizer.FastTokenizer.fit` wraps it. Sampling chunks from
episodes lives in :mod:`fasttok.fitting`.
"""

from __future__ import annotations

import math
from typing import Any, Iterable, Literal, TypedDict

import numpy as np

from fasttok.errors import InputError
from fasttok.tokenizer.codec import SURROGATE_LO, check_finite, codes_to_strings, letter_block_start, quantize
from fasttok.tokenizer.vocab import bytes_to_unicode


class FitOptions(TypedDict, total=False):
    """Keyword options of :func:`fit_bpe` and :meth:`FastTokenizer.fit` (defaults in :func:`fit_bpe`)."""

    min_frequency: int
    alphabet: Literal["bytelevel", "reference"]
    code_start: Literal["letters", "data"] | None
    show_progress: bool
    time_horizon: int | None
    action_dim: int | None


def fit_bpe(
    chunks: np.ndarray | Iterable[np.ndarray],
    vocab_size: int = 1024,
    scale: float = 10.0,
    *,
    min_frequency: int = 2,
    alphabet: Literal["bytelevel", "reference"] = "bytelevel",
    code_start: Literal["letters", "data"] | None = None,
    show_progress: bool = False,
    time_horizon: int | None = None,
    action_dim: int | None = None,
) -> tuple[str, dict[str, Any]]:
    """Train the BPE; returns ``(tokenizer_json, processor_config)`` (see :meth:`FastTokenizer.fit`).

    ``chunks``: one (N, H, d) array, or an iterable of (N_i, H_i, d_i) /
    (H_i, d_i) arrays of normalized actions. Deterministic for fixed inputs.
    """
    if not scale or scale <= 0 or not math.isfinite(scale):
        raise InputError(f"--scale must be a positive number, got {scale}")
    from tokenizers import Tokenizer, decoders, models, pre_tokenizers, processors, trainers

    if vocab_size < 256 + 1:
        raise InputError(f"--vocab-size must exceed the 256 byte-level symbols, got {vocab_size}")
    batches = [chunks] if isinstance(chunks, np.ndarray) else list(chunks)
    qs = []
    shapes = set()
    for b in batches:
        arr = np.asarray(b)
        if arr.ndim == 2:
            arr = arr[None]
        if arr.size == 0:
            continue
        check_finite(arr)
        qs.append(quantize(arr, scale))
        shapes.add(arr.shape[1:])
    if not qs:
        raise InputError("no chunks to train on", hint="check the horizon against the episode lengths")
    data_min = int(min(q.min() for q in qs))
    max_token = int(max(q.max() for q in qs))
    n_codes = max_token - data_min + 1
    if code_start is None:
        code_start = "data" if alphabet == "reference" else "letters"
    if code_start not in ("letters", "data"):
        raise InputError(f"unknown code start '{code_start}'", hint="use letters or data")
    first_code = letter_block_start(n_codes) if code_start == "letters" else 0
    if first_code + n_codes > SURROGATE_LO:
        raise InputError(
            f"scale {scale} gives {n_codes} distinct coefficient codes, which reach "
            "the UTF-16 surrogate range",
            hint="use a smaller --scale",
        )
    min_token = data_min - first_code
    strings: list[str] = []
    for q in qs:
        strings.extend(codes_to_strings(q.reshape(q.shape[0], -1) - min_token))

    bpe = Tokenizer(models.BPE())
    bpe.pre_tokenizer = pre_tokenizers.ByteLevel(add_prefix_space=False, use_regex=True)
    bpe.decoder = decoders.ByteLevel()
    bpe.post_processor = processors.ByteLevel(trim_offsets=False)
    if alphabet == "bytelevel":
        initial = sorted(bytes_to_unicode().values())
    elif alphabet == "reference":
        initial = sorted(set(bytes_to_unicode().values()) | {chr(first_code + i) for i in range(n_codes)})
    else:
        raise InputError(f"unknown alphabet '{alphabet}'", hint="use bytelevel or reference")
    trainer = trainers.BpeTrainer(
        vocab_size=int(vocab_size),
        min_frequency=int(min_frequency),
        initial_alphabet=initial,
        special_tokens=[],
        max_token_length=10000,
        show_progress=bool(show_progress),
    )
    bpe.train_from_iterator(strings, trainer=trainer, length=len(strings))
    if len(shapes) == 1:
        (h0, d0), = shapes
        time_horizon = time_horizon if time_horizon is not None else h0
        action_dim = action_dim if action_dim is not None else d0
    config = {
        "scale": scale,
        "vocab_size": bpe.get_vocab_size(),
        "min_token": min_token,
        "max_token": max_token,
        "min_coefficient": data_min,
        "time_horizon": time_horizon,
        "action_dim": action_dim,
        "fasttok": {
            "requested_vocab_size": int(vocab_size),
            "min_frequency": int(min_frequency),
            "alphabet": alphabet,
            "code_start": code_start,
            "first_code_point": first_code,
            "n_training_chunks": len(strings),
            "training_shapes": sorted([list(s) for s in shapes]),
        },
    }
    return bpe.to_str(), config
