"""The FAST action tokenizer: DCT-II → quantize → characters → byte-level BPE.

Encoding is bit-identical to the FAST reference processor:
``scipy.fft.dct(chunk, axis=time, norm="ortho")``, ``np.around(coef * scale)``,
``chr(max(q - min_token, 0))`` over the row-major flattened (H, d) matrix
(frequency by frequency: all d dims of frequency 0 first), then the BPE in
``tokenizer.json``. Shapes: a chunk is (H, d) — H time steps, d action dims —
of normalized actions in [-1, 1]; a batch is (N, H, d).

Out-of-range coefficients (see :meth:`FastTokenizer.coef_range`) are clamped
into the range and counted in :attr:`FastTokenizer.last_encode_report`; pass
``out_of_range="error"`` to refuse them instead. The reference silently clips
values below ``min_token`` and lets values above the trained range through.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass, field
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any, Iterable, Literal, Sequence

import numpy as np
import scipy.fft

from fasttok.artifacts import (
    DirectoryKind,
    atomic_directory,
    load_json_object,
    provenance,
    read_json_or_none,
    sha256_file,
    write_json_atomic,
)
from fasttok.bytelevel import bytes_to_unicode, capacity_from_bytes, entry_bytes
from fasttok.errors import InputError, TokenizerError
from fasttok.tokenizer_config import check_config, read_tokenizer_json

BUNDLED_NAMES = ("fast-plus", "fast+")
TOKENIZER_DIR = DirectoryKind(
    what="tokenizer directory",
    entries=frozenset({"tokenizer.json", "processor_config.json", "tokenizer_config.json",
                       "special_tokens_map.json", "norm_stats.json", "processing_fasttok.py", "NOTICE"}),
    is_ours=lambda p: isinstance(cfg := read_json_or_none(p / "processor_config.json"), dict) and "fasttok" in cfg,
)
"""A tokenizer directory fasttok wrote (its processor_config.json has a ``fasttok`` block)."""
TOKENIZER_FORMAT = 1
SURROGATE_LO, SURROGATE_HI = 0xD800, 0xDFFF
REPLACEMENT_CHAR = 0xFFFD


def bundled_path(name: str = "fast-plus") -> Path:
    """Directory of a tokenizer shipped inside the package (only ``fast-plus`` now)."""
    if name.lower() not in BUNDLED_NAMES:
        raise TokenizerError(f"unknown bundled tokenizer '{name}'", hint="use fast-plus or a directory")
    return Path(str(resources.files("fasttok") / "resources" / "fast-plus"))


@dataclass
class EncodeReport:
    """What one :meth:`FastTokenizer.encode` call clamped or found out of range."""

    n_chunks: int = 0
    n_coefficients: int = 0
    below_min: int = 0
    """coefficients below the range's low end (the reference clips these to min_token silently)."""
    above_max: int = 0
    """coefficients above the range's high end (the reference encodes them unseen)."""
    surrogates: int = 0
    """coefficients whose character falls in U+D800–U+DFFF (the reference raises TypeError)."""
    clamped_chunks: int = 0

    @property
    def clamped(self) -> int:
        return self.below_min + self.above_max + self.surrogates

    def to_dict(self) -> dict[str, int]:
        return {**asdict(self), "clamped": self.clamped}


@dataclass
class DecodeResult:
    """Decoded chunks.

    ``actions`` (N, H, d) normalized actions; rows whose ``valid`` is False are
    zeros (the documented fallback) and ``reasons`` says why each failed.
    ``coefficients`` (N, H, d) holds the quantized integer coefficients.
    """

    actions: np.ndarray
    valid: np.ndarray
    reasons: list[str | None] = field(default_factory=list)
    coefficients: np.ndarray | None = None

    @property
    def n_invalid(self) -> int:
        return int((~self.valid).sum())


class FastTokenizer:
    """A FAST tokenizer: the BPE in ``tokenizer.json`` plus ``processor_config.json``.

    Attributes: ``scale`` (quantization scale), ``min_token`` (lowest
    coefficient; its character is chr(0)), ``max_token`` (highest trained
    coefficient, or None for FAST+), ``vocab_size``, ``time_horizon`` and
    ``action_dim`` (defaults for decoding; None when unset), ``norm_stats``
    (a :class:`fasttok.normalize.NormStats` or None), ``sha256`` of tokenizer.json.
    """

    def __init__(
        self,
        tokenizer_json: str,
        config: dict[str, Any],
        *,
        path: Path | None = None,
        sha256: str | None = None,
        norm_stats: Any = None,
        extra_files: dict[str, Any] | None = None,
        notice: str | None = None,
    ) -> None:
        from tokenizers import Tokenizer

        for key in ("scale", "min_token"):
            if key not in config or config[key] is None:
                raise TokenizerError(f"processor_config.json lacks '{key}'", hint="is this a FAST tokenizer?")
        try:
            self._bpe = Tokenizer.from_str(tokenizer_json)
        except Exception as exc:  # tokenizers raises its own Exception subclass
            where = path / "tokenizer.json" if path is not None else "tokenizer.json"
            raise TokenizerError(f"{where} cannot be parsed: {exc}") from None
        self._tokenizer_json = tokenizer_json
        self.config = dict(config)
        self.path = path
        self.scale = config["scale"]
        self.min_token = int(config["min_token"])
        self.max_token = None if config.get("max_token") is None else int(config["max_token"])
        mc = config.get("min_coefficient")
        self.min_coefficient = self.min_token if mc is None else int(mc)
        self.time_horizon = None if config.get("time_horizon") is None else int(config["time_horizon"])
        self.action_dim = None if config.get("action_dim") is None else int(config["action_dim"])
        self.vocab_size = int(self._bpe.get_vocab_size())
        self.sha256 = sha256 or _sha256_text(tokenizer_json)
        self.norm_stats = norm_stats
        self.extra_files = extra_files or {}
        self.notice = notice
        """the NOTICE text of the directory it was loaded from (kept on save), or None."""
        self.last_encode_report = EncodeReport()
        self._id_bytes: list[bytes] | None = None
        self._dead: np.ndarray | None = None
        self._bpe_whole = None

    # ------------------------------------------------------------------ loading
    @classmethod
    def load(cls, path_or_name: str | os.PathLike = "fast-plus") -> "FastTokenizer":
        """Load a tokenizer directory (HF layout) or the bundled ``"fast-plus"``.

        A path that exists takes precedence over the name. Code files in the
        directory (``processing_action_tokenizer.py``) are never executed.
        """
        p = Path(path_or_name)
        if not p.exists():
            if str(path_or_name).lower() in BUNDLED_NAMES:
                p = bundled_path()
            else:
                raise TokenizerError(
                    f"tokenizer not found: {path_or_name}",
                    hint="give a directory with tokenizer.json and processor_config.json, or 'fast-plus'",
                )
        if p.is_file():
            p = p.parent
        tj, pc = p / "tokenizer.json", p / "processor_config.json"
        for f in (tj, pc):
            if not f.is_file():
                raise TokenizerError(f"{p} has no {f.name}", hint="a FAST tokenizer directory holds tokenizer.json and processor_config.json")
        config = load_json_object(pc, TokenizerError)
        check_config(config, str(pc), TOKENIZER_FORMAT)
        text = read_tokenizer_json(tj)
        norm = None
        ns = p / "norm_stats.json"
        if ns.is_file():
            from fasttok.normalize import NormStats

            norm = NormStats.load(ns)
            ad = config.get("action_dim")
            if isinstance(ad, int) and not isinstance(ad, bool) and ad != norm.dim:
                raise TokenizerError(
                    f"{ns} has {norm.dim} dimension(s) but {pc.name} says action_dim {ad}",
                    hint="the directory's files disagree; rewrite it with fasttok train or re-horizon",
                )
        notice = (p / "NOTICE").read_text(encoding="utf-8") if (p / "NOTICE").is_file() else None
        return cls(text, config, path=p, sha256=sha256_file(tj), norm_stats=norm, notice=notice)

    def save(self, directory: str | os.PathLike, **fasttok_meta: Any) -> Path:
        """Write the HF-layout directory atomically; returns its path.

        It loads with ``transformers.AutoProcessor.from_pretrained(dir,
        trust_remote_code=True)`` too (see :mod:`fasttok.hf_export`).
        """
        from fasttok import hf_export

        directory = Path(directory)
        config = dict(self.config)
        config.update(
            scale=self.scale,
            vocab_size=self.vocab_size,
            min_token=self.min_token,
            time_horizon=self.time_horizon,
            action_dim=self.action_dim,
        )
        if self.max_token is not None:
            config["max_token"] = self.max_token
        config["auto_map"] = dict(hf_export.AUTO_MAP)  # fasttok's own processor module (fasttok never runs it)
        config["processor_class"] = hf_export.PROCESSOR_CLASS
        notice = hf_export.notice_for(self.sha256, self.notice)
        meta = dict(config.get("fasttok", {}))
        meta.update({"format": TOKENIZER_FORMAT, **provenance(), **fasttok_meta})
        config["fasttok"] = meta
        with atomic_directory(directory, TOKENIZER_DIR) as tmp:
            (tmp / "tokenizer.json").write_text(self._tokenizer_json, encoding="utf-8")
            write_json_atomic(tmp / "processor_config.json", config)
            write_json_atomic(
                tmp / "tokenizer_config.json",
                {
                    "tokenizer_class": "PreTrainedTokenizerFast",
                    "clean_up_tokenization_spaces": False,
                    "model_max_length": 1000000,
                },
            )
            write_json_atomic(tmp / "special_tokens_map.json", {})
            (tmp / hf_export.PROCESSOR_MODULE).write_text(hf_export.processor_source(), encoding="utf-8")
            if notice is not None:
                (tmp / hf_export.NOTICE).write_text(notice, encoding="utf-8")
            if self.norm_stats is not None:
                self.norm_stats.save(tmp / "norm_stats.json")
            for name, content in self.extra_files.items():
                (tmp / name).write_text(content if isinstance(content, str) else json.dumps(content, indent=2))
        self.path = directory
        self.config = config
        return directory

    def with_config(self, **changes: Any) -> "FastTokenizer":
        """A copy with processor_config keys changed (e.g. time_horizon, action_dim)."""
        config = {**self.config, **changes}
        return FastTokenizer(
            self._tokenizer_json, config, path=None, sha256=self.sha256, norm_stats=self.norm_stats,
            notice=self.notice,
        )

    @property
    def tokenizer_json(self) -> str:
        """The BPE's JSON text (what ``sha256`` hashes when loaded from disk)."""
        return self._tokenizer_json

    @property
    def bpe(self):
        """The underlying ``tokenizers.Tokenizer``."""
        return self._bpe

    # ------------------------------------------------------------------ ranges
    def coef_range(self, horizon: int | None = None) -> tuple[int, int]:
        """The inclusive range [lo, hi] of quantized coefficients this tokenizer accepts.

        ``[min_token, max_token]`` when the config has ``max_token`` (the low end
        raised to ``min_coefficient`` when fasttok's fit recorded it); otherwise
        the tightest range a normalized chunk in [-1, 1] of ``horizon`` steps can
        produce: |coef| ≤ √(2H), so |q| ≤ round(scale·√(2H)), intersected with
        q ≥ min_token. Used for encode clamping, decode validity and the exact
        decoding constraint alike.
        """
        if self.max_token is not None:
            return max(self.min_token, self.min_coefficient), self.max_token
        h = horizon if horizon is not None else self.time_horizon
        if h is None:
            raise InputError(
                "this tokenizer has no max_token and no time_horizon, so its coefficient range needs a horizon"
            )
        bound = int(round(float(self.scale) * math.sqrt(2.0 * int(h))))
        return max(self.min_token, -bound), max(self.min_token, bound)

    # ------------------------------------------------------------------ encode
    def quantize(self, chunks: np.ndarray) -> np.ndarray:
        """(N, H, d) or (H, d) normalized actions → (N, H, d) int64 quantized DCT coefficients.

        Computed in the input's dtype, exactly as the reference does.
        """
        x = self._as_batch(chunks)
        coef = scipy.fft.dct(x, axis=1, norm="ortho")
        return np.around(coef * self.scale).astype(np.int64)

    def encode(
        self,
        chunks: np.ndarray,
        *,
        out_of_range: Literal["clamp", "error"] = "clamp",
        cache: bool = True,
    ) -> list[list[int]]:
        """Normalized chunks (N, H, d) or (H, d) → one list of token ids per chunk.

        ``cache`` encodes each distinct chunk once per call (identical results).
        The counts of clamped coefficients are in :attr:`last_encode_report`.
        """
        q = self.quantize(chunks)
        return self.encode_quantized(q, out_of_range=out_of_range, cache=cache)

    def encode_quantized(
        self,
        q: np.ndarray,
        *,
        out_of_range: Literal["clamp", "error"] = "clamp",
        cache: bool = True,
    ) -> list[list[int]]:
        """Quantized coefficients (N, H, d) int → token ids (see :meth:`encode`)."""
        n, h, d = q.shape
        report = EncodeReport(n_chunks=n, n_coefficients=q.size)
        if n == 0:
            self.last_encode_report = report
            return []
        lo, hi = self.coef_range(h)
        flat = q.reshape(n, h * d)
        below = flat < lo
        above = flat > hi
        report.below_min = int(below.sum())
        report.above_max = int(above.sum())
        codes = flat - self.min_token
        if report.below_min or report.above_max:
            if out_of_range == "error":
                raise InputError(
                    f"{report.below_min + report.above_max} coefficient(s) fall outside the tokenizer's range "
                    f"[{lo}, {hi}] (below: {report.below_min}, above: {report.above_max})",
                    hint="check the normalization (actions must lie in [-1, 1]), or encode with out_of_range='clamp' (counted)",
                )
            bad_rows = (below | above).any(axis=1)
            report.clamped_chunks = int(bad_rows.sum())
            codes = np.clip(flat, lo, hi) - self.min_token
        codes = np.maximum(codes, 0)
        surrogate = (codes >= SURROGATE_LO) & (codes <= SURROGATE_HI)
        if surrogate.any():
            report.surrogates = int(surrogate.sum())
            self.last_encode_report = report
            raise InputError(
                f"{report.surrogates} coefficient(s) map to UTF-16 surrogate characters (U+D800–U+DFFF), "
                "which no tokenizer can encode",
                hint="use a smaller --scale",
            )
        self.last_encode_report = report
        strings = codes_to_strings(codes)
        return self.encode_strings(strings, cache=cache, single_word=self._single_word_rows(codes))

    def encode_strings(
        self, strings: list[str], *, cache: bool = True, single_word: np.ndarray | None = None
    ) -> list[list[int]]:
        """Coefficient strings → token ids through the BPE (batched Rust calls).

        ``single_word`` (N,) marks strings made only of letters (\\p{L}): the
        byte-level pre-tokenizer's GPT-2 regex keeps such a string whole, so
        they take a pipeline without the regex split (same ids, less work).
        With ``cache`` each distinct string is encoded once.
        """
        if cache:
            index: dict[str, int] = {}
            inverse = [index.setdefault(s, len(index)) for s in strings]
            if len(index) < len(strings):
                unique = list(index)
                flags = None
                if single_word is not None:
                    flags = np.zeros(len(unique), dtype=bool)
                    flags[np.asarray(inverse)] = single_word
                ids = self._run_bpe(unique, flags)
                return [list(ids[i]) for i in inverse]
        return self._run_bpe(strings, single_word)

    def _run_bpe(self, strings: list[str], single_word: np.ndarray | None) -> list[list[int]]:
        if single_word is None or not single_word.any():
            return [e.ids for e in self._bpe.encode_batch_fast(strings, add_special_tokens=False)]
        whole = self._whole_word_bpe()
        if single_word.all():
            return [e.ids for e in whole.encode_batch_fast(strings, add_special_tokens=False)]
        out: list[list[int]] = [[]] * len(strings)
        idx_w = np.flatnonzero(single_word).tolist()
        idx_r = np.flatnonzero(~single_word).tolist()
        for idx, bpe in ((idx_w, whole), (idx_r, self._bpe)):
            encoded = bpe.encode_batch_fast([strings[i] for i in idx], add_special_tokens=False)
            for i, e in zip(idx, encoded):
                out[i] = e.ids
        return out

    def _whole_word_bpe(self):
        """The same BPE with the byte-level pre-tokenizer's regex split off (for one-word strings)."""
        if self._bpe_whole is None:
            from tokenizers import Tokenizer

            spec = json.loads(self._tokenizer_json)
            pre = spec.get("pre_tokenizer") or {}
            if pre.get("type") == "ByteLevel" and not pre.get("add_prefix_space", False):
                spec["pre_tokenizer"] = {**pre, "use_regex": False}
                spec["post_processor"] = None
                self._bpe_whole = Tokenizer.from_str(json.dumps(spec))
            else:  # an unusual pipeline: no shortcut
                self._bpe_whole = self._bpe
        return self._bpe_whole

    def _single_word_rows(self, codes: np.ndarray) -> np.ndarray:
        """(N, L) code points → (N,) True where every character is a letter below U+A000."""
        table = _letter_table()
        inside = codes < table.size
        safe = np.where(inside, codes, 0)
        return (inside & table[safe]).all(axis=1)

    # ------------------------------------------------------------------ decode
    def decode(
        self,
        ids: Sequence[Sequence[int]] | Sequence[int] | np.ndarray,
        horizon: int | None = None,
        action_dim: int | None = None,
    ) -> DecodeResult:
        """Token id sequences → :class:`DecodeResult` with (N, H, d) actions.

        A sequence is valid only if it decodes to exactly H·d characters, none
        of them U+FFFD, every coefficient inside :meth:`coef_range`. Invalid
        rows are zeros and flagged; nothing is printed.
        """
        h = horizon if horizon is not None else self.time_horizon
        d = action_dim if action_dim is not None else self.action_dim
        if h is None or d is None:
            raise InputError(
                "decoding needs the horizon and the action dimension",
                hint="pass horizon= and action_dim=, or use a tokenizer whose config sets time_horizon/action_dim",
            )
        h, d = int(h), int(d)
        seqs = _as_sequences(ids)
        n = len(seqs)
        lo, hi = self.coef_range(h)
        length = h * d
        texts, reasons = self._decode_texts(seqs)
        coefs = np.zeros((n, length), dtype=np.int64)
        valid = np.zeros(n, dtype=bool)
        lengths = np.fromiter((len(t) for t in texts), dtype=np.int64, count=n)
        good_idx = np.flatnonzero(lengths == length)
        for i in np.flatnonzero(lengths != length):
            if reasons[i] is None:
                reasons[i] = f"decodes to {lengths[i]} coefficients, expected {length}"
        if good_idx.size:
            chosen = texts if good_idx.size == n else [texts[i] for i in good_idx.tolist()]
            arr = np.array(chosen, dtype=f"<U{length}")
            arr = arr.view(np.uint32).reshape(good_idx.size, length)
            q = arr.astype(np.int64) + self.min_token
            bad_char = (arr == REPLACEMENT_CHAR).any(axis=1)
            out = ((q < lo) | (q > hi)).any(axis=1)
            ok = ~(bad_char | out)
            for row in np.flatnonzero(~ok):
                i = good_idx[row]
                reasons[i] = (
                    "contains U+FFFD (an incomplete or invalid UTF-8 byte sequence)"
                    if bad_char[row]
                    else f"coefficient outside the tokenizer's range [{lo}, {hi}]"
                )
            q[~ok] = 0
            if good_idx.size == n:
                coefs = q
            else:
                coefs[good_idx] = q
            valid[good_idx[ok]] = True
        coefs = coefs.reshape(n, h, d)
        actions = np.zeros((n, h, d), dtype=np.float64)
        if valid.any():
            actions[valid] = scipy.fft.idct(coefs[valid] / float(self.scale), axis=1, norm="ortho")
        return DecodeResult(actions=actions, valid=valid, reasons=reasons, coefficients=coefs)

    def _decode_texts(self, seqs: list[Sequence[int]]) -> tuple[list[str], list[str | None]]:
        """Id sequences → decoded text (byte-level bytes → UTF-8 with U+FFFD replacement).

        Same text as the BPE's ByteLevel decoder; identical sequences are decoded once.
        Unknown ids make the row invalid (reason set, text empty).
        """
        table = self.id_bytes()
        vocab = len(table)
        cache: dict[tuple, str] = {}
        texts: list[str] = []
        reasons: list[str | None] = [None] * len(seqs)
        for i, seq in enumerate(seqs):
            key = tuple(seq)
            text = cache.get(key)
            if text is None:
                if key and (min(key) < 0 or max(key) >= vocab):
                    reasons[i] = f"token id outside the vocab [0, {vocab})"
                    texts.append("")
                    continue
                text = b"".join(map(table.__getitem__, key)).decode("utf-8", "replace")
                cache[key] = text
            texts.append(text)
        return texts, reasons

    # ------------------------------------------------------------------ vocab
    def id_bytes(self) -> list[bytes]:
        """Raw bytes of every token id (index = id), through the byte-level alphabet."""
        if self._id_bytes is None:
            self._compute_vocab_bytes()
        assert self._id_bytes is not None
        return self._id_bytes

    def dead_ids(self) -> np.ndarray:
        """Ids the encoder can never emit (entries with characters outside the byte-level alphabet)."""
        if self._dead is None:
            self._compute_vocab_bytes()
        assert self._dead is not None
        return np.flatnonzero(self._dead)

    def _compute_vocab_bytes(self) -> None:
        vocab = self._bpe.get_vocab(with_added_tokens=True)
        size = max(self.vocab_size, (max(vocab.values()) + 1) if vocab else 0)
        out: list[bytes] = [b""] * size
        dead = np.zeros(size, dtype=bool)
        for entry, idx in vocab.items():
            raw, live = entry_bytes(entry)
            out[idx] = raw
            dead[idx] = not live
        self._id_bytes = out
        self._dead = dead

    def token_coefficients(self, token_id: int) -> tuple[int, ...]:
        """The coefficients a token carries completely (its complete UTF-8 characters)."""
        raw = self.id_bytes()[token_id]
        text = raw.decode("utf-8", errors="ignore")
        return tuple(ord(c) + self.min_token for c in text)

    def capacity_per_id(self) -> np.ndarray:
        """C_v (V,) int32: bytes of each token that are not UTF-8 continuation bytes."""
        return capacity_from_bytes(self.id_bytes())

    # ------------------------------------------------------------------ fit
    @classmethod
    def fit(
        cls,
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
        norm_stats: Any = None,
    ) -> "FastTokenizer":
        """Train a byte-level BPE on normalized chunks, the way FAST+ was trained.

        ``chunks``: one (N, H, d) array, or an iterable of (N_i, H_i, d_i) /
        (H_i, d_i) arrays of several shapes (FAST+ is universal). ``alphabet``
        ``"bytelevel"`` (default) seeds the BPE with the 256 byte-level symbols,
        so ids = 256 + merges and no id is dead; ``"reference"`` seeds it with
        ``chr(0..max−min)`` as the reference recipe does, which adds dead ids.
        ``time_horizon``/``action_dim`` default to the chunks' shape when all
        chunks share one. Deterministic for fixed inputs.

        ``code_start`` places the coefficient characters. ``"letters"`` (the
        default with the bytelevel alphabet) chooses ``min_token`` so that the
        data's lowest coefficient maps to the first code point of a block made
        only of letters (U+0100 when the range fits in Latin Extended-A/B and
        IPA, else the CJK block at U+4E00): the GPT-2 regex of the byte-level
        pre-tokenizer then keeps a whole chunk as one word, so merges can span
        it — as they do for FAST+, whose characters are letters too. ``"data"``
        is the reference recipe (``min_token`` = the data's minimum, codes from
        chr(0), which mixes digits, punctuation and spaces and splits chunks
        into many words). Either way the encoding is the FAST algorithm with
        the config's ``min_token``; ``min_coefficient`` records the data's
        minimum, the low end of :meth:`coef_range`.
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
            _check_finite(arr)
            coef = scipy.fft.dct(arr, axis=1, norm="ortho")
            qs.append(np.around(coef * scale).astype(np.int64))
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
            initial = [chr(first_code + i) for i in range(n_codes)]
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
        return cls(bpe.to_str(), config, norm_stats=norm_stats)

    # ------------------------------------------------------------------ helpers
    @staticmethod
    def _as_batch(chunks: np.ndarray) -> np.ndarray:
        x = np.asarray(chunks)
        if x.ndim == 2:
            x = x[None]
        if x.ndim != 3:
            raise InputError(f"chunks must be (N, H, d) or (H, d), got shape {x.shape}")
        if not np.issubdtype(x.dtype, np.floating):
            x = x.astype(np.float64)
        _check_finite(x)
        return x

    def describe(self) -> dict[str, Any]:
        """A JSON-ready summary of the tokenizer (used by ``fasttok info``)."""
        return {
            "path": str(self.path) if self.path else None,
            "sha256": self.sha256,
            "scale": self.scale,
            "min_token": self.min_token,
            "max_token": self.max_token,
            "vocab_size": self.vocab_size,
            "time_horizon": self.time_horizon,
            "action_dim": self.action_dim,
            "n_dead_ids": int(self.dead_ids().size),
            "has_norm_stats": self.norm_stats is not None,
        }


def codes_to_strings(codes: np.ndarray) -> list[str]:
    """(N, L) non-negative int code points → N Python strings (vectorized).

    numpy's unicode dtype drops trailing NULs, so rows ending in code 0
    (q == min_token) are rebuilt exactly.
    """
    codes = np.ascontiguousarray(codes, dtype=np.uint32)
    n, length = codes.shape
    if length == 0:
        return [""] * n
    strings = codes.view(f"<U{length}").reshape(n).tolist()
    tail_nul = np.flatnonzero(codes[:, -1] == 0)
    for i in tail_nul:
        strings[i] = "".join(map(chr, codes[i].tolist()))
    return strings


LETTER_BLOCKS = ((0x0100, 0x02C1), (0x4E00, 0x9FEF))
"""Contiguous runs of letters (inclusive): Latin Extended-A/B + IPA (2-byte UTF-8), CJK (3-byte)."""


def letter_block_start(n_codes: int) -> int:
    """First code point of a run of ``n_codes`` letters (see :meth:`FastTokenizer.fit`)."""
    for lo, hi in LETTER_BLOCKS:
        if n_codes <= hi - lo + 1:
            return lo
    raise InputError(
        f"{n_codes} distinct coefficient codes do not fit in a block of letters",
        hint="use a smaller --scale or --code-start data",
    )


@lru_cache(maxsize=1)
def _letter_table() -> np.ndarray:
    """is_letter[c] for code points c < U+A000 (Unicode category L*).

    Covers both blocks ``fit`` places characters in (U+0100…, U+4E00…). A code
    point Python's Unicode tables leave unassigned counts as not a letter, so a
    newer Unicode in the Rust regex can only send rows down the regex path,
    never change ids.
    """
    import unicodedata

    return np.array([unicodedata.category(chr(c)).startswith("L") for c in range(0xA000)], dtype=bool)


def _check_finite(x: np.ndarray) -> None:
    if not np.isfinite(x).all():
        bad = int((~np.isfinite(x)).sum())
        raise InputError(f"{bad} NaN/inf value(s) in the action chunks", hint="clean or drop them first")


def _as_sequences(ids: Any) -> list[Sequence[int]]:
    if isinstance(ids, np.ndarray):
        if ids.ndim == 1:
            return [ids.tolist()]
        return [row.tolist() for row in ids]
    ids = list(ids)
    if not ids:
        return []
    if isinstance(ids[0], (int, np.integer)):
        return [ids]
    return [s if isinstance(s, list) else list(s) for s in ids]


def _sha256_text(text: str) -> str:
    import hashlib

    return hashlib.sha256(text.encode("utf-8")).hexdigest()
