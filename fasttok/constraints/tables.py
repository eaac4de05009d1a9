"""Constraint tables for real-time decoding: save/load and a numpy decoding interface (built by :mod:`~fasttok.constraints.build`).

Two modes share one artifact:

* ``"exact"`` (default): capacity combined with the UTF-8 range automaton of
  :mod:`fasttok.constraints.automaton`. Every sequence it admits decodes to
  exactly C = m·d in-range coefficients within B tokens; every canonical
  encoding of ≤ B tokens is admitted.
* ``"capacity"``: the paper's rule (C_v and T_DP only), kept for comparison.
  It can reach capacity C with a sequence that does not detokenize.

Decoding state, per row (n rows = trajectories): ``step`` tokens emitted,
``used`` capacity (coefficients begun, Σ C_v) and ``auto`` automaton state.
A decoder asks :meth:`ConstraintTables.allowed` for the (n, V) mask of token
ids (EOS is not among them), samples, calls :meth:`ConstraintTables.advance`,
and emits EOS exactly when :meth:`ConstraintTables.is_complete` holds. In
exact mode nothing else is allowed then, so EOS is forced.

Artifact layout (``DIR/``): ``constraints.npz`` and ``manifest.json``
(``format`` 1, ``kind`` ``"fasttok-constraints"``), written atomically.
"""

from __future__ import annotations

import zipfile
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal, Sequence, cast

import numpy as np

from fasttok.artifacts import (
    DirectoryKind,
    atomic_directory,
    check_header,
    load_json_object,
    read_json_or_none,
    write_json_atomic,
)
from fasttok.constraints.capacity import min_tokens_capacity
from fasttok.errors import ArtifactError, InputError
from fasttok.typing import Logits, RowMask, TokenBatch, VocabMask

CONSTRAINTS_FORMAT = 1
CONSTRAINTS_KIND = "fasttok-constraints"
MANIFEST_NAME = "manifest.json"
TABLES_NAME = "constraints.npz"
CONSTRAINTS_DIR = DirectoryKind(
    what="constraint-table directory",
    entries=frozenset({MANIFEST_NAME, TABLES_NAME}),
    is_ours=lambda p: isinstance(m := read_json_or_none(p / MANIFEST_NAME), dict) and m.get("kind") == CONSTRAINTS_KIND,
)
"""A directory written by ``fasttok build-dp``."""
Mode = Literal["exact", "capacity"]
MODES: tuple[str, ...] = ("exact", "capacity")
_ARRAYS = ("C_v", "T_DP", "auto_next", "auto_finish", "auto_min_tokens", "auto_pending")


class InfeasibleBError(InputError):
    """No sequence of at most B tokens can fill the capacity C (in the chosen mode)."""

    def __init__(self, B: int, C: int, mode: str, smallest: int | None) -> None:
        if smallest is None:
            hint = "no B works: no sequence of this tokenizer's ids decodes to exactly C coefficients"
        else:
            hint = f"the smallest feasible B is {smallest}"
        super().__init__(f"B = {B} is infeasible: C = {C} coefficients cannot be filled in ≤ {B} tokens ({mode} mode)", hint=hint)
        self.B, self.C, self.mode, self.smallest = B, C, mode, smallest


@dataclass
class DecodeState:
    """Per-row decoding state; every field is (n,) int32.

    ``step``: tokens emitted so far. ``used``: capacity used (Σ C_v, in
    coefficients). ``auto``: automaton state (0 = idle, no character pending).
    """

    step: np.ndarray
    used: np.ndarray
    auto: np.ndarray

    def __len__(self) -> int:
        return int(self.step.shape[0])

    def copy(self) -> "DecodeState":
        return DecodeState(self.step.copy(), self.used.copy(), self.auto.copy())


@dataclass
class ConstraintTables:
    """Precomputed tables for one (tokenizer, m, d, B).

    ``C_v`` (V,) int32; ``T_DP`` (B+1, C+1) bool indexed by *remaining*
    capacity; ``next_state`` (V, S) int32 automaton state after each token
    from each state (S−1 = dead); ``finish`` (B+1, S, C+1) bool, ``finish[i,
    s, r]`` = from automaton state s with r coefficients remaining, some ≤ i
    tokens reach idle with 0 remaining; ``min_tokens`` (S, C+1) int32 the
    fewest such tokens (−1: never); ``pending`` (S,) continuation bytes
    pending per state (−1 dead). ``manifest``: the JSON header.
    """

    mode: str
    B: int
    C: int
    horizon_steps: int
    action_dim: int
    C_v: np.ndarray
    T_DP: np.ndarray
    next_state: np.ndarray
    finish: np.ndarray
    min_tokens: np.ndarray
    pending: np.ndarray
    manifest: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise InputError(f"unknown constraint mode '{self.mode}'", hint="use exact or capacity")
        self.C_v = np.asarray(self.C_v, dtype=np.int32)
        self.next_state = np.asarray(self.next_state, dtype=np.int32)
        self._next_t = np.ascontiguousarray(self.next_state.T)  # (S, V): one row gather per trajectory
        self.min_tokens = np.asarray(self.min_tokens, dtype=np.int32)
        if self.B >= np.iinfo(np.int16).max:
            raise InputError(f"B = {self.B} is too large (at most {np.iinfo(np.int16).max - 1})")
        self._need_e: np.ndarray | None = None
        self._need_c: np.ndarray | None = None

    # ------------------------------------------------------------------ facts
    @property
    def vocab_size(self) -> int:
        return int(self.C_v.shape[0])

    @property
    def n_states(self) -> int:
        return int(self.next_state.shape[1])

    @property
    def idle(self) -> int:
        return 0

    @property
    def dead(self) -> int:
        return self.n_states - 1

    @property
    def exact(self) -> bool:
        return self.mode == "exact"

    @property
    def tokenizer_sha256(self) -> str | None:
        return self.manifest.get("tokenizer_sha256")

    def min_B(self, mode: str | None = None) -> int | None:
        """Smallest feasible B in ``mode`` (default: this table's mode); None if none."""
        mode = mode or self.mode
        if mode == "exact":
            v = int(self.min_tokens[self.idle, self.C])
            return None if v < 0 else v
        return min_tokens_capacity(self.C_v, self.C)

    def feasible(self, mode: str | None = None) -> bool:
        mode = mode or self.mode
        if mode == "exact":
            return bool(self.finish[self.B, self.idle, self.C])
        return bool(self.T_DP[self.B, self.C])

    def with_mode(self, mode: str) -> "ConstraintTables":
        """The same tables decoding in another mode (shares the arrays and the lazily built masks)."""
        other = replace(self, mode=mode)
        other._need_e, other._need_c = self._need_e, self._need_c
        return other

    # ------------------------------------------------------------------ decoding
    def initial_state(self, n: int) -> DecodeState:
        """n fresh rows: no token emitted, nothing used, automaton idle."""
        z = np.zeros(int(n), dtype=np.int32)
        return DecodeState(z.copy(), z.copy(), z.copy())

    def allowed(self, state: DecodeState) -> VocabMask:
        """(n, V) bool: token ids each row may emit next (EOS excluded).

        Exact: the token's automaton transition is not dead, it fits the
        remaining capacity, and the finish table says the row can still end
        within the tokens left: ``finish[B − step − 1, next, C − used − C_v]``.
        Capacity: ``used + C_v ≤ C`` and ``T_DP[B − step − 1, C − used − C_v]``.
        All False for rows that used B tokens, and in exact mode for complete rows.
        A pure table lookup per (row, token): no loop over tokens.
        """
        step = np.asarray(state.step)
        used = np.clip(np.asarray(state.used), 0, self.C + 1)
        left = (self.B - 1 - step)[:, None]  # tokens still allowed after this one
        if self.exact:
            need = self._need_exact()[np.asarray(state.auto), used]  # (n, V): one row copy per trajectory
            ok = need <= left
            ok &= ~self.is_complete(state)[:, None]
        else:
            ok = self._need_capacity()[used] <= left
        return ok

    def _need_exact(self) -> np.ndarray:
        """(S, C+2, V) int16: fewest tokens still needed after emitting v from (state s, used c).

        ``min_tokens[next[v, s], C − c − C_v]``, with "impossible" (dead,
        over capacity, or more than B) stored as B+1; row c = C+1 stands for
        any over-full row. Built once, lazily; it turns the mask into a row
        gather and a compare, the same answer as ``finish[B−step−1, next, r]``.
        """
        if getattr(self, "_need_e", None) is None:
            never = self.B + 1
            used = np.arange(self.C + 2, dtype=np.int64)[:, None]
            rem = self.C - used - self.C_v[None, :].astype(np.int64)  # (C+2, V)
            fits = rem >= 0
            r = np.maximum(rem, 0)
            out = np.empty((self.n_states, self.C + 2, self.vocab_size), dtype=np.int16)
            for s in range(self.n_states):  # a handful of automaton states
                need = self.min_tokens[self._next_t[s][None, :], r].astype(np.int64)
                need = np.where(fits & (need >= 0) & (need <= self.B), need, never)
                out[s] = need
            self._need_e = out
        return cast(np.ndarray, self._need_e)

    def _need_capacity(self) -> np.ndarray:
        """(C+2, V) int16: fewest tokens still needed after emitting v with c used, read off T_DP (B+1: impossible)."""
        if getattr(self, "_need_c", None) is None:
            never = self.B + 1
            first = np.where(self.T_DP.any(axis=0), self.T_DP.argmax(axis=0), never)  # (C+1,)
            used = np.arange(self.C + 2, dtype=np.int64)[:, None]
            rem = self.C - used - self.C_v[None, :].astype(np.int64)
            need = np.where(rem >= 0, first[np.maximum(rem, 0)], never)
            self._need_c = need.astype(np.int16)
        return cast(np.ndarray, self._need_c)

    def allowed_tokens(self, state: DecodeState, token_ids: TokenBatch) -> RowMask:
        """(n,) bool: whether each row's given token is allowed (the mask at one column per row)."""
        ids = self._check_ids(token_ids, len(state))
        step, used = np.asarray(state.step), np.asarray(state.used)
        rem_after = self.C - used - self.C_v[ids]
        r = np.clip(rem_after, 0, self.C)
        left = np.clip(self.B - step - 1, 0, self.B)
        live = step < self.B
        if self.exact:
            nxt = self.next_state[ids, np.asarray(state.auto)]
            ok = self.finish[left, nxt, r] & ~self.is_complete(state)
        else:
            ok = self.T_DP[left, r]
        return ok & (rem_after >= 0) & live

    def advance(
        self,
        state: DecodeState,
        token_ids: TokenBatch,
        *,
        active: RowMask | None = None,
        check: bool = True,
    ) -> DecodeState:
        """State after each row emits one token id (``token_ids`` (n,) int in [0, V)).

        ``active`` (n,) bool: rows to advance; the others (finished rows in a
        batch) keep their state and their ``token_ids`` are ignored, whatever
        they hold (EOS, −1 padding): only active rows' ids must lie in [0, V).
        With ``check`` (the default) a token the mask forbids raises
        :class:`InputError`; ``check=False`` skips that O(n) test, and such a
        row may end in the dead automaton state, which never completes.
        """
        rows = np.ones(len(state), dtype=bool) if active is None else np.asarray(active, dtype=bool)
        if rows.shape != (len(state),):
            raise InputError(f"active must be a ({len(state)},) bool array, got shape {rows.shape}")
        ids = self._check_ids(token_ids, len(state), rows)
        if check:
            bad = np.flatnonzero(rows & ~self.allowed_tokens(state, ids))
            if bad.size:
                raise InputError(
                    f"{bad.size} row(s) emitted a token the {self.mode} constraint forbids "
                    f"(first: row {int(bad[0])}, token {int(ids[bad[0]])})",
                    hint="mask the logits with allowed(state), and pass active= to skip finished rows",
                )
        step = np.asarray(state.step)
        used = np.asarray(state.used)
        auto = np.asarray(state.auto)
        return DecodeState(
            step=np.where(rows, step + 1, step).astype(np.int32),
            used=np.where(rows, used + self.C_v[ids], used).astype(np.int32),
            auto=np.where(rows, self.next_state[ids, auto], auto).astype(np.int32),
        )

    def masked_logits(self, state: DecodeState, logits: Logits) -> Logits:
        """(n, V) logits with −inf where :meth:`allowed` is False (a copy, float)."""
        logits = np.asarray(logits)
        if logits.shape != (len(state), self.vocab_size):
            raise InputError(f"logits must be ({len(state)}, {self.vocab_size}), got {logits.shape}")
        return np.where(self.allowed(state), logits, -np.inf)

    def is_complete(self, state: DecodeState) -> RowMask:
        """(n,) bool: capacity exactly C and, in exact mode, no continuation byte pending."""
        full = np.asarray(state.used) == self.C
        if self.exact:
            return full & (np.asarray(state.auto) == self.idle)
        return full

    def decodable(self, state: DecodeState) -> np.ndarray:
        """(n,) bool: what ``FastTokenizer.decode`` will say about each row's tokens so far (either mode).

        True iff the bytes are well-formed UTF-8 of exactly C allowed
        coefficients: the automaton is idle and the capacity is exactly C.
        """
        return (np.asarray(state.used) == self.C) & (np.asarray(state.auto) == self.idle)

    def run(self, sequences: Sequence[Sequence[int]]) -> tuple[DecodeState, np.ndarray]:
        """Replay token sequences: (final state, (N,) bool every token was allowed).

        Vectorized over sequences, one step per position. A sequence longer
        than B is never admitted.
        """
        n = len(sequences)
        lengths = np.array([len(s) for s in sequences], dtype=np.int64)
        width = int(lengths.max()) if n else 0
        mat = np.zeros((n, width), dtype=np.int64)
        for i, s in enumerate(sequences):  # building the matrix; the replay itself is vectorized
            mat[i, : len(s)] = s
        state = self.initial_state(n)
        ok = np.ones(n, dtype=bool)
        for j in range(width):
            rows = lengths > j
            sub = DecodeState(state.step[rows], state.used[rows], state.auto[rows])
            ok[rows] &= self.allowed_tokens(sub, mat[rows, j])
            nxt = self.advance(sub, mat[rows, j], check=False)  # forbidden tokens are what run() reports
            state.step[rows], state.used[rows], state.auto[rows] = nxt.step, nxt.used, nxt.auto
        return state, ok

    def admits(self, sequences: Sequence[Sequence[int]]) -> np.ndarray:
        """(N,) bool: the mask allows every token and the sequence ends complete (EOS allowed)."""
        state, ok = self.run(sequences)
        return ok & self.is_complete(state)

    def _check_ids(self, token_ids: np.ndarray, n: int, rows: np.ndarray | None = None) -> np.ndarray:
        """(n,) int64 ids, refused unless the ``rows`` (default: all) lie in [0, V); other rows' ids become 0."""
        ids = np.asarray(token_ids, dtype=np.int64).reshape(-1)
        if ids.shape[0] != n:
            raise InputError(f"advance needs one token per row: {n} rows, {ids.shape[0]} tokens")
        if rows is not None and not rows.all():
            ids = np.where(rows, ids, 0)  # an inactive row's id (EOS, -1) is never looked up
        if ids.size and (ids.min() < 0 or ids.max() >= self.vocab_size):
            bad = np.flatnonzero((ids < 0) | (ids >= self.vocab_size))
            raise InputError(
                f"token ids must lie in [0, {self.vocab_size}), got {int(ids[bad[0]])} in row {int(bad[0])} "
                f"({bad.size} row(s) out of range)",
                hint="pass active= to skip finished rows (their EOS or padding ids are then ignored)",
            )
        return ids

    # ------------------------------------------------------------------ artifacts
    def check_tokenizer(self, tok) -> None:
        """Refuse (ArtifactError) a tokenizer these tables were not built for.

        Compares the sha256 of tokenizer.json and the config values the tables
        depend on: ``scale``, ``min_token``, the vocab size and the coefficient
        range at this horizon (a changed ``max_token`` alone changes which
        sequences decode).
        """
        manifest = self.manifest or {"format": CONSTRAINTS_FORMAT}
        check_header(
            {"kind": CONSTRAINTS_KIND, **manifest},
            kind=CONSTRAINTS_KIND,
            format_version=CONSTRAINTS_FORMAT,
            tokenizer_sha256=tok.sha256,
            where="constraint tables",
        )
        check_tokenizer_config(manifest, tok, where="constraint tables")

    def save(self, directory: str | Path) -> Path:
        """Write ``constraints.npz`` + ``manifest.json`` atomically (the directory appears complete or not at all)."""
        directory = Path(directory)
        manifest = dict(self.manifest)
        manifest["mode"] = self.mode
        with atomic_directory(directory, CONSTRAINTS_DIR) as tmp:
            with open(tmp / TABLES_NAME, "wb") as fh:
                np.savez_compressed(
                    fh,
                    C_v=self.C_v,
                    T_DP=self.T_DP,
                    auto_next=self.next_state,
                    auto_finish=self.finish,
                    auto_min_tokens=self.min_tokens,
                    auto_pending=self.pending,
                )
            write_json_atomic(tmp / MANIFEST_NAME, manifest)
        self.manifest = manifest
        return directory

    @classmethod
    def load(cls, directory: str | Path, mode: str | None = None, tokenizer=None) -> "ConstraintTables":
        """Load an artifact directory; ``mode`` defaults to the manifest's.

        Checks the format and kind, the arrays' shapes against the manifest,
        and, when ``tokenizer`` is given, its sha256. Raises ArtifactError.
        """
        given = directory = Path(directory)
        if directory.is_file():  # a file of the artifact (constraints.npz, manifest.json) stands for its folder
            directory = directory.parent
        mpath, tpath = directory / MANIFEST_NAME, directory / TABLES_NAME
        for p in (mpath, tpath):
            if not p.is_file():
                where = f"{given} is a file, and its folder {directory}" if given != directory else str(directory)
                raise ArtifactError(f"{where} has no {p.name}", hint="build it with `fasttok build-dp -o DIR`")
        manifest = load_json_object(mpath)
        check_header(
            manifest,
            kind=CONSTRAINTS_KIND,
            format_version=CONSTRAINTS_FORMAT,
            tokenizer_sha256=None if tokenizer is None else tokenizer.sha256,
            where=str(directory),
        )
        if manifest.get("kind") != CONSTRAINTS_KIND:
            raise ArtifactError(f"{directory} is not a constraint-tables artifact (kind {manifest.get('kind')!r})")
        if tokenizer is not None:
            check_tokenizer_config(manifest, tokenizer, where=str(directory))
        try:
            with np.load(tpath, allow_pickle=False) as z:
                arrays = {k: z[k] for k in _ARRAYS if k in z.files}
        except (OSError, ValueError, zipfile.BadZipFile) as exc:
            raise ArtifactError(f"{tpath} cannot be read: {exc}") from None
        missing = [k for k in _ARRAYS if k not in arrays]
        if missing:
            raise ArtifactError(f"{tpath} lacks {', '.join(missing)}", hint="rebuild it with this fasttok version")
        try:
            B, C = int(manifest["B"]), int(manifest["C"])
            h, d = int(manifest["horizon_steps"]), int(manifest["action_dim"])
            v = int(manifest["vocab_size"])
        except (KeyError, TypeError, ValueError) as exc:
            raise ArtifactError(f"{mpath} lacks or mangles {exc}") from None
        s = arrays["auto_next"].shape[1] if arrays["auto_next"].ndim == 2 else -1
        expect = {
            "C_v": (v,),
            "T_DP": (B + 1, C + 1),
            "auto_next": (v, s),
            "auto_finish": (B + 1, s, C + 1),
            "auto_min_tokens": (s, C + 1),
            "auto_pending": (s,),
        }
        for k, shape in expect.items():
            if arrays[k].shape != shape:
                raise ArtifactError(f"{tpath}: {k} has shape {arrays[k].shape}, the manifest implies {shape}")
        chosen = mode if mode is not None else manifest.get("mode", "exact")
        if chosen not in MODES:
            raise InputError(f"unknown constraint mode '{chosen}'", hint="use exact or capacity")
        tables = cls(
            mode=chosen,
            B=B,
            C=C,
            horizon_steps=h,
            action_dim=d,
            C_v=arrays["C_v"],
            T_DP=arrays["T_DP"].astype(bool),
            next_state=arrays["auto_next"],
            finish=arrays["auto_finish"].astype(bool),
            min_tokens=arrays["auto_min_tokens"],
            pending=arrays["auto_pending"],
            manifest=manifest,
        )
        if not tables.feasible():
            raise InfeasibleBError(B, C, chosen, tables.min_B())
        return tables


def check_tokenizer_config(manifest: dict, tok, where: str) -> None:
    """Refuse a tokenizer whose scale, min_token, vocab size or coefficient range differ from the manifest's."""
    m = manifest.get("horizon_steps")
    have = {
        "scale": float(tok.scale),
        "min_token": int(tok.min_token),
        "vocab_size": int(tok.vocab_size),
        "coef_range": [int(x) for x in tok.coef_range(m)] if m else None,
    }
    for key, value in have.items():
        want = manifest.get(key)
        if want is None or value is None:
            continue
        if key == "scale":
            want = float(want)
        if want != value:
            raise ArtifactError(
                f"{where} were built for {key} = {want}, but the tokenizer has {key} = {value}",
                hint="rebuild them with `fasttok build-dp` for this tokenizer",
            )
    # re-horizoned copies share tokenizer.json (and its sha256): the configured shape must be the one built with
    built = manifest.get("tokenizer_config")
    if isinstance(built, dict):
        for key in ("time_horizon", "action_dim"):
            value, want = getattr(tok, key, None), built.get(key)
            if value != want:
                raise ArtifactError(
                    f"{where} were built with a tokenizer configured for {key} = {want}, "
                    f"this one has {key} = {value} (same tokenizer.json, another config)",
                    hint="rebuild them with `fasttok build-dp --tokenizer` for this tokenizer, or use the matching one",
                )
