"""The policy's one vocabulary and the FAST-id ↔ model-id maps.

Layout (model ids, in this order; every block's base is an attribute)::

    0 PAD, 1 BOS, 2 EOS, 3 UNK, 4 "Task:", 5 "State:", 6 "Action:", 7 "Next Action:", 8 ",", 9 ";"
    word_base ...            instruction words (from the dataset's task strings, sorted)
    state_bin_base ...       256 state-bin tokens (``--state-format bins``, π0-FAST style)
    state_slot_base ...      n_state_slots slot tokens (compact default: the model replaces their
                             embeddings with a learned projection of the normalized state)
    action_base ...          the tokenizer's n_fast action ids, as one block (model id = action_base + FAST id)

Instruction text is lowercased, ``_`` becomes a space, and it is split into
runs of letters/digits (``"pick-place-v3"`` → ``pick place v3``); a word not
in the vocabulary maps to UNK, never an error.

The id map is an object of its own (:class:`BlockIdMap` for our models,
:class:`PaliGemmaIdMap` for openpi's π0-FAST layout) so that the constraint
masks of :mod:`fasttok.constraints` (indexed by FAST id) can drive either
decoder. This module imports numpy only; the maps also accept ``jax.numpy``
arrays (they use the array's own arithmetic).
"""

from __future__ import annotations

import re
import unicodedata
from dataclasses import dataclass, field
from typing import Any, Iterable, Protocol, runtime_checkable

import numpy as np

from fasttok.errors import ArtifactError, InputError

VOCAB_FORMAT = 2
"""2: the file records its ``word_rule``; 1 (read, never written): the ``ascii`` split, before the rule was recorded."""
SPECIALS = ("<pad>", "<bos>", "<eos>", "<unk>", "Task:", "State:", "Action:", "Next Action:", ",", ";")
N_STATE_BINS = 256
_ASCII_WORD = re.compile(r"[a-z0-9]+")
WORD_RULES = ("unicode", "ascii")
WORD_RULE = "unicode"
"""How new vocabularies split instructions; a loaded one keeps the rule it was built with (``word_rule``)."""


def instruction_words(text: str, rule: str = WORD_RULE) -> list[str]:
    """The words of one instruction, lowercased, ``_`` read as a space.

    ``rule`` "unicode": NFC-normalized, runs of letters, digits and combining marks of any script
    (``Öffne die Tür`` → öffne, die, tür; ``नमस्ते`` stays one word; text without spaces, such as
    ``拿起杯子``, is one word). "ascii": runs of ``[a-z0-9]`` only, the split of vocabularies saved
    before the rule was recorded (it dropped every other letter). On ASCII text both give the same words.
    """
    if rule == "ascii":
        return _ASCII_WORD.findall(str(text).lower().replace("_", " "))
    t = unicodedata.normalize("NFC", unicodedata.normalize("NFC", str(text)).lower().replace("_", " "))
    words, cur = [], []
    for ch in t:
        if unicodedata.category(ch)[0] in "LNM":
            cur.append(ch)
        elif cur:
            words.append("".join(cur))
            cur = []
    if cur:
        words.append("".join(cur))
    return words


@runtime_checkable
class ActionIdMap(Protocol):
    """FAST token id ↔ model token id, plus the id that ends an action chunk."""

    eos_id: int
    n_fast: int
    model_vocab_size: int

    def to_model(self, fast_ids: Any) -> Any: ...

    def to_fast(self, model_ids: Any) -> Any: ...


@dataclass(frozen=True)
class BlockIdMap:
    """model id = ``base`` + FAST id (the layout our models use); ``eos_id`` ends a chunk."""

    base: int
    n_fast: int
    eos_id: int
    model_vocab_size: int

    def __post_init__(self) -> None:
        if self.base < 0 or self.base + self.n_fast > self.model_vocab_size:
            raise InputError(f"action block [{self.base}, {self.base + self.n_fast}) exceeds the vocabulary of {self.model_vocab_size}")

    def to_model(self, fast_ids: Any) -> Any:
        """FAST ids (any int array, numpy or jnp) → model ids."""
        return fast_ids + self.base

    def to_fast(self, model_ids: Any) -> Any:
        """Model ids in the action block → FAST ids (other ids give values outside [0, n_fast))."""
        return model_ids - self.base

    def is_action(self, model_ids: Any) -> Any:
        """Boolean array: which model ids lie in the action block."""
        return (model_ids >= self.base) & (model_ids < self.base + self.n_fast)

    def scatter_mask(self, fast_mask: Any, xp: Any = np) -> Any:
        """A (..., n_fast) mask over FAST ids → (..., model_vocab_size) over model ids (False outside the block)."""
        lead = fast_mask.shape[:-1]
        before = xp.zeros((*lead, self.base), dtype=bool)
        after = xp.zeros((*lead, self.model_vocab_size - self.base - self.n_fast), dtype=bool)
        return xp.concatenate([before, fast_mask.astype(bool), after], axis=-1)


@dataclass(frozen=True)
class PaliGemmaIdMap:
    """openpi's π0-FAST layout: model id = ``vocab_size − 1 − skip − FAST id`` (the last ids, skipping 128).

    openpi ends an action chunk with ``|`` and then PaliGemma's EOS (id 1);
    ``bar_id`` is the id of ``|`` in the PaliGemma SentencePiece model you
    decode with (not bundled here), ``stop_ids`` the sequence to force when a
    chunk is complete. The map is its own inverse in form:
    FAST id = ``vocab_size − 1 − skip − model id``.
    """

    vocab_size: int = 257152
    skip: int = 128
    n_fast: int = 2048
    eos_id: int = 1
    bar_id: int | None = None

    @property
    def model_vocab_size(self) -> int:
        return self.vocab_size

    @property
    def stop_ids(self) -> tuple[int, ...]:
        return (self.eos_id,) if self.bar_id is None else (self.bar_id, self.eos_id)

    def to_model(self, fast_ids: Any) -> Any:
        return self.vocab_size - 1 - self.skip - fast_ids

    def to_fast(self, model_ids: Any) -> Any:
        return self.vocab_size - 1 - self.skip - model_ids

    def is_action(self, model_ids: Any) -> Any:
        f = self.to_fast(model_ids)
        return (f >= 0) & (f < self.n_fast)


@dataclass(frozen=True)
class Vocabulary:
    """The model's vocabulary (see the module docstring for the layout). Saved as ``vocab.json`` in a run."""

    words: tuple[str, ...]
    n_fast: int
    n_state_slots: int = 1
    n_state_bins: int = N_STATE_BINS
    word_rule: str = WORD_RULE
    index: dict[str, int] = field(default=None, init=False, repr=False, compare=False)  # type: ignore[arg-type]  # set in __post_init__

    def __post_init__(self) -> None:
        if self.word_rule not in WORD_RULES:
            raise ArtifactError(f"unknown instruction word rule {self.word_rule!r} ({', '.join(WORD_RULES)} are known)",
                                hint="load the run with the fasttok version that wrote it")
        if len(set(self.words)) != len(self.words):
            raise InputError("vocabulary words must be unique")
        if self.n_fast <= 0 or self.n_state_slots < 0:
            raise InputError(f"bad vocabulary sizes: n_fast={self.n_fast}, n_state_slots={self.n_state_slots}")
        object.__setattr__(self, "index", {w: self.word_base + i for i, w in enumerate(self.words)})

    @classmethod
    def build(cls, tasks: Iterable[str | None], n_fast: int, n_state_slots: int = 1,
              word_rule: str = WORD_RULE) -> "Vocabulary":
        """A vocabulary holding every word of ``tasks`` (sorted, split by ``word_rule``), for ``n_fast`` FAST ids."""
        words: set[str] = set()
        for t in tasks:
            if t:
                words.update(instruction_words(t, word_rule))
        return cls(tuple(sorted(words)), int(n_fast), int(n_state_slots), word_rule=word_rule)

    def grown(self, tasks: Iterable[str | None]) -> "Vocabulary":
        """This vocabulary plus the words of ``tasks`` it lacks (appended after the old words)."""
        new: list[str] = []
        for t in tasks:
            for w in instruction_words(t or "", self.word_rule):
                if w not in self.index and w not in new:
                    new.append(w)
        return Vocabulary(self.words + tuple(new), self.n_fast, self.n_state_slots, self.n_state_bins, self.word_rule)

    # ------------------------------------------------------------------ layout
    pad_id: int = field(default=0, init=False, repr=False)
    bos_id: int = field(default=1, init=False, repr=False)
    eos_id: int = field(default=2, init=False, repr=False)
    unk_id: int = field(default=3, init=False, repr=False)
    task_id: int = field(default=4, init=False, repr=False)
    state_id: int = field(default=5, init=False, repr=False)
    action_id: int = field(default=6, init=False, repr=False)
    next_action_id: int = field(default=7, init=False, repr=False)
    comma_id: int = field(default=8, init=False, repr=False)
    semicolon_id: int = field(default=9, init=False, repr=False)

    @property
    def word_base(self) -> int:
        return len(SPECIALS)

    @property
    def state_bin_base(self) -> int:
        return self.word_base + len(self.words)

    @property
    def state_slot_base(self) -> int:
        return self.state_bin_base + self.n_state_bins

    @property
    def action_base(self) -> int:
        return self.state_slot_base + self.n_state_slots

    @property
    def size(self) -> int:
        return self.action_base + self.n_fast

    @property
    def id_map(self) -> BlockIdMap:
        return BlockIdMap(self.action_base, self.n_fast, self.eos_id, self.size)

    # ------------------------------------------------------------------ text
    def encode_task(self, text: str | None) -> list[int]:
        """Instruction → word ids (UNK for unseen words; [] for None/empty)."""
        return [self.index.get(w, self.unk_id) for w in instruction_words(text or "", self.word_rule)]

    def state_bins(self, normalized_state: np.ndarray) -> np.ndarray:
        """(S,) normalized state in [-1, 1] → (S,) int bin token ids, π0-FAST's 256 bins over [-1, 1]."""
        x = np.clip(np.asarray(normalized_state, dtype=np.float64), -1.0, 1.0)
        edges = np.linspace(-1.0, 1.0, self.n_state_bins + 1)[:-1]
        b = np.digitize(x, edges) - 1
        return (self.state_bin_base + np.clip(b, 0, self.n_state_bins - 1)).astype(np.int32)

    def token_name(self, model_id: int) -> str:
        """Readable name of one model id (for debugging and tests)."""
        i = int(model_id)
        if i < self.word_base:
            return SPECIALS[i]
        if i < self.state_bin_base:
            return self.words[i - self.word_base]
        if i < self.state_slot_base:
            return f"<bin{i - self.state_bin_base}>"
        if i < self.action_base:
            return f"<state{i - self.state_slot_base}>"
        if i < self.size:
            return f"<fast{i - self.action_base}>"
        raise InputError(f"id {i} outside the vocabulary of {self.size}")

    def remap_from(self, old: "Vocabulary") -> np.ndarray:
        """(size,) int: for each id of this vocabulary the same token's id in ``old``, or −1 if new.

        Used to carry embedding rows over when ``--init`` fine-tunes a run on
        data with new instruction words (vocabulary growth). Refuses a
        different action block (another tokenizer) or state layout.
        """
        if (old.n_fast, old.n_state_bins, old.n_state_slots) != (self.n_fast, self.n_state_bins, self.n_state_slots):
            raise ArtifactError(
                f"the --init run's vocabulary has {old.n_fast} action ids and {old.n_state_slots} state slot(s), "
                f"this one {self.n_fast} and {self.n_state_slots}",
                hint="fine-tune with the tokenizer and --state-format of the --init run",
            )
        out = np.full(self.size, -1, dtype=np.int64)
        out[: self.word_base] = np.arange(self.word_base)
        for w, i in self.index.items():
            out[i] = old.index.get(w, -1)
        n_tail = self.n_state_bins + self.n_state_slots + self.n_fast
        out[self.state_bin_base :] = old.state_bin_base + np.arange(n_tail)
        return out

    # ------------------------------------------------------------------ io
    def to_json(self) -> dict[str, Any]:
        return {
            "format": VOCAB_FORMAT,
            "kind": "fasttok-policy-vocab",
            "specials": list(SPECIALS),
            "words": list(self.words),
            "word_rule": self.word_rule,
            "n_state_bins": self.n_state_bins,
            "n_state_slots": self.n_state_slots,
            "n_fast": self.n_fast,
            "size": self.size,
            "id_map": {"kind": "block", "base": self.action_base, "n_fast": self.n_fast, "eos_id": self.eos_id},
        }

    @classmethod
    def from_json(cls, obj: dict[str, Any], where: str = "vocab.json") -> "Vocabulary":
        fmt = obj.get("format")
        if fmt not in (1, VOCAB_FORMAT) or list(obj.get("specials", [])) != list(SPECIALS) or (
                fmt == VOCAB_FORMAT and "word_rule" not in obj):
            raise ArtifactError(f"{where}: not a fasttok policy vocabulary of format 1 or {VOCAB_FORMAT}",
                                hint="retrain the run with this fasttok version")
        v = cls(tuple(obj["words"]), int(obj["n_fast"]), int(obj["n_state_slots"]), int(obj["n_state_bins"]),
                str(obj["word_rule"]) if fmt == VOCAB_FORMAT else "ascii")
        if int(obj.get("size", v.size)) != v.size:
            raise ArtifactError(f"{where}: size {obj.get('size')} disagrees with its layout ({v.size})")
        return v

