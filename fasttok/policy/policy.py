"""The deployable policy: ``Policy.load(RUN)`` then ``policy.infer(obs, task, prefix)`` (the ``policy`` extra).

::

    from fasttok.policy import Policy

    policy = Policy.load("runs/pick")               # the deployment default: beam search over 4 beams, exact constraints
    out = policy.infer(state, "pick up the puck")                      # episode start: no prefix
    queue = list(out.actions) + list(out.next_actions)                 # A[0:m], A[m:2m]
    out = policy.infer(state, "pick up the puck", prefix=queued_actions)   # (m, d) robot units
    out.actions, out.valid, out.latency_ms                                # the next (m, d) chunk

Units: states and actions in robot units in and out (the bundle's
normalization statistics convert them); ``latency_ms`` is the end-to-end
wall time of one ``infer`` call in milliseconds (prompt building, prefill,
decode, detokenization and denormalization included) — the quantity the
latency profile of ``fasttok policy-bench`` records.

Shapes are fixed per decode path (the prompt is right-padded to the longest
prompt the bundle allows), so after :meth:`Policy.warmup` no call compiles.
"""

from __future__ import annotations

import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np

from fasttok.errors import InputError, MissingExtraError

try:
    import jax
    import jax.numpy as jnp
except ImportError as exc:  # pragma: no cover - depends on the environment
    raise MissingExtraError("policy", "jax") from exc

from fasttok.deployment import DEPLOY_SAMPLES, DEPLOY_TEMPERATURE, deploy_facts
from fasttok.policy.decode import DecodeSpec, compiled_step_head, decode, head_in_blocks
from fasttok.policy.masks import check_mode, device_tables, support_ids
from fasttok.policy.model import unstack_layers
from fasttok.policy.output import PolicyOutput, state_vector
from fasttok.policy.prompt import deployment_prefix


class Policy:
    """A loaded run bundle ready to decode; see the module docstring."""

    def __init__(self, bundle: Any, *, n_samples: int = DEPLOY_SAMPLES, temperature: float = DEPLOY_TEMPERATURE,
                 constraint_mode: str = "exact",
                 tables: Any = None, seed: int = 0) -> None:
        self.bundle = bundle
        self.constraint_mode = check_mode(constraint_mode)
        if int(n_samples) < 1:
            raise InputError(f"n_samples must be ≥ 1, got {n_samples}")
        self.n_samples, self.temperature = int(n_samples), float(temperature)
        self.tables = bundle.tables if tables is None else tables
        self.cfg = bundle.model_config
        self._features = bundle.state_features  # robot state → the model's state features (raw: unchanged)
        self.vocab, self.spec, self.tokenizer = bundle.vocab, bundle.spec, bundle.tokenizer
        self.params = jax.device_put(unstack_layers(bundle.params))  # per-layer arrays: no slice copies per step
        self.id_map = self.vocab.id_map
        self._support = jnp.asarray(support_ids(self.id_map, self.tables.vocab_size))
        self._devs = {self.constraint_mode: device_tables(self.tables, self.constraint_mode)}  # device tables per mode
        self._heads: dict[tuple[tuple[int, ...], bool], Any] = {}  # decode steps' output heads per (terminators, in blocks)
        self.B = int(self.tables.B)
        self._key = jax.random.key(seed)
        self._last: tuple[np.ndarray, tuple[int, ...]] | None = None  # (actions, FAST ids) of the last chunk handed out
        # fixed prompt lengths per path (tokens): without a prefix, and with a prefix chunk of up to B' tokens
        self._prefix_spec = replace(self.spec, max_chunk_tokens=max(self.spec.max_chunk_tokens, self.B))
        self._prefix_budget = self._prefix_spec.max_chunk_tokens  # the prompt takes prefixes of up to this many tokens
        base = self.spec.prefix_len(self.vocab) + 1
        self._prompt_len = {False: base, True: base + self._prefix_budget + 1}
        for with_prefix in ((False, True) if self.template == "realfast" else (False,)):
            need = self._prompt_len[with_prefix] + self.spec_for(with_prefix).max_new
            if need > self.cfg.max_len:  # refused here, not at the first infer on the robot
                raise InputError(f"with tables of B = {self.B} a decode {'after a prefix ' if with_prefix else ''}"
                                 f"needs {need} positions, more than the model's max_len {self.cfg.max_len}",
                                 hint="use build-dp tables with a smaller B for this run")

    # ------------------------------------------------------------------ construction
    @classmethod
    def load(cls, run: str | Path, *, n_samples: int = DEPLOY_SAMPLES, temperature: float = DEPLOY_TEMPERATURE,
             constraint_mode: str = "exact", tables: Any = None, seed: int = 0) -> "Policy":
        """Load a ``fasttok finetune`` run. ``tables``: another build-dp directory (or loaded tables) for this
        tokenizer, m and d (default: the run's own); ``constraint_mode`` exact | capacity | none;
        ``n_samples`` N trajectories (best-of-N at τ > 0, beam search at τ = 0, greedy for N = 1 at τ = 0).
        The default N and τ are :mod:`fasttok.deployment`' (beam search over 4 beams), the decoding
        ``fasttok eval`` measures and ``fasttok policy-bench`` profiles by default."""
        from fasttok.constraints import ConstraintTables
        from fasttok.policy.checkpoints import load_bundle
        from fasttok.policy.finish import load_given_tables

        bundle = load_bundle(run)
        if tables is not None:
            if isinstance(tables, ConstraintTables):
                tables.check_tokenizer(bundle.tokenizer)
                if (tables.horizon_steps, tables.action_dim) != (bundle.horizon_steps, bundle.action_dim):
                    raise InputError(f"the tables are for m = {tables.horizon_steps}, d = {tables.action_dim}; the policy "
                                     f"needs m = {bundle.horizon_steps}, d = {bundle.action_dim}")
            else:
                tables = load_given_tables(tables, bundle.tokenizer, bundle.horizon_steps, bundle.action_dim)
        return cls(bundle, n_samples=n_samples, temperature=temperature, constraint_mode=constraint_mode,
                   tables=tables, seed=seed)

    # ------------------------------------------------------------------ facts
    @property
    def template(self) -> str:
        return self.bundle.template

    @property
    def horizon_steps(self) -> int:
        """m (realfast) or H (fast): steps per decoded chunk."""
        return self.bundle.horizon_steps

    @property
    def action_dim(self) -> int:
        return self.bundle.action_dim

    @property
    def state_dim(self) -> int:
        """Dimension of the state vector ``infer`` takes (robot units; the run's feature map extends it inside)."""
        return self.bundle.input_state_dim

    def neutral_state(self) -> np.ndarray | None:
        """A mid-range state vector (robot units, (state_dim,)): the middle of every training state's range."""
        if not self.state_dim:
            return None
        mid = self.bundle.state_stats.denormalize(np.zeros(self.bundle.state_dim))
        return mid[: self.state_dim]  # every feature map keeps the raw state first

    @property
    def fps(self) -> float | None:
        return self.bundle.fps

    @property
    def decoding(self) -> dict[str, Any]:
        """This policy's decoding as recorded in reports: ``{"samples", "temperature", "decoding"}``."""
        return deploy_facts(self.n_samples, self.temperature)

    def spec_for(self, with_prefix: bool, n: int | None = None, temperature: float | None = None,
                 mode: str | None = None) -> DecodeSpec:
        """The decode spec of one path: 1 chunk after a prefix, else the template's chunk count."""
        return DecodeSpec(n=self.n_samples if n is None else n, B=self.B,
                          n_chunks=1 if with_prefix else self.spec.n_chunks, mode=mode or self.constraint_mode,
                          temperature=self.temperature if temperature is None else temperature)

    # ------------------------------------------------------------------ inference
    def infer(self, obs: Any, task: str | None, prefix: np.ndarray | None = None) -> PolicyOutput:
        """Decode the next chunk; see the module docstring. ``obs``: the state vector (robot units) or a dict
        holding it under ``"state"``; ``prefix``: the (m, d) actions still queued (robot units), realfast only."""
        t0 = time.perf_counter()
        tokens, ar, valid, state, prefix_arr = self.prompt(obs, task, prefix)
        spec = self.spec_for(prefix_arr is not None)
        out = self.run_decode(spec, tokens, ar, valid, state)
        return self.finish(out, spec, prefix_arr, t0)

    def prompt(self, obs: Any, task: str | None, prefix: np.ndarray | None = None):
        """(tokens (1, P), ar_mask (1, P), valid (1, P), state (1, S) | None, prefix (m, d) | None) for one call."""
        state_norm = self._state(obs)
        prefix_ids = None
        prefix_arr = None
        if prefix is not None:
            if self.template != "realfast":
                raise InputError("the fast template decodes whole chunks: call infer without a prefix")
            prefix_arr = np.asarray(prefix, dtype=np.float64)
            m, d = self.horizon_steps, self.action_dim
            if prefix_arr.shape != (m, d):
                raise InputError(f"prefix must be the ({m}, {d}) queued actions, got shape {prefix_arr.shape}")
            prefix_ids = self._encode_prefix(prefix_arr)
        toks, ar = deployment_prefix(self.vocab, self._prefix_spec, task, state_norm, prefix_ids)
        P = self._prompt_len[prefix_ids is not None]
        if len(toks) > P:
            raise InputError(f"the prompt takes {len(toks)} tokens, more than the {P} this policy was built for")
        tokens = np.full((1, P), self.vocab.pad_id, np.int32)
        ar_mask = np.ones((1, P), np.int32)
        valid = np.zeros((1, P), bool)
        tokens[0, : len(toks)], ar_mask[0, : len(toks)], valid[0, : len(toks)] = toks, ar, True
        state = None
        if self.cfg.uses_state_projection:
            state = np.asarray(state_norm, np.float32).reshape(1, -1)
        return tokens, ar_mask, valid, state, prefix_arr

    def run_decode(self, spec: DecodeSpec, tokens, ar, valid, state, *, min_steps: int = 0, max_steps: int | None = None):
        """The device decode for prepared inputs (numpy results)."""
        self._key, key = jax.random.split(self._key)
        terms = [self.vocab.eos_id] if spec.n_chunks == 1 else [self.vocab.next_action_id, self.vocab.eos_id]
        if spec.mode not in self._devs:
            self._devs[spec.mode] = device_tables(self.tables, spec.mode)
        hkey = (tuple(terms), head_in_blocks(spec.n))
        if hkey not in self._heads:  # the output head's columns a step can emit: gathered once, not on every call
            self._heads[hkey] = compiled_step_head(self.cfg, hkey[1])(self.params, self._support, np.asarray(terms, np.int32))
        out = decode(self.params, self.cfg, spec, tables=self._devs[spec.mode], support=self._support, terminators=terms, tokens=tokens,
                     ar_mask=ar, valid=valid, state=state, key=key, min_steps=min_steps, max_steps=max_steps,
                     head=self._heads[hkey])
        return jax.device_get(out)

    def finish(self, out, spec: DecodeSpec, prefix_arr: np.ndarray | None, t0: float) -> PolicyOutput:
        """Detokenize and denormalize the best trajectory of a decode; ``t0`` the call's start (perf_counter)."""
        m, d = self.horizon_steps, self.action_dim
        ok_dev = np.asarray(np.asarray(out.valid[0]).all(-1))  # (n,) bool per trajectory
        j = int(out.best[0])
        ids = tuple(tuple(int(v) for v in out.fast_ids[0, j, k, : out.chunk_len[0, j, k]]) for k in range(spec.n_chunks))
        res = self.tokenizer.decode([list(c) for c in ids], horizon=m, action_dim=d)
        valid = bool(ok_dev[j] and res.valid.all())
        chunks = self.bundle.action_stats.denormalize(res.actions)  # (K, m, d) robot units
        if not valid:
            hold = prefix_arr[-1] if prefix_arr is not None else self.bundle.action_stats.denormalize(np.zeros(d))
            chunks = np.broadcast_to(hold, (spec.n_chunks, m, d)).copy()
        actions = chunks[0]
        nxt = chunks[1] if spec.n_chunks > 1 else None
        if valid:
            last = (nxt, ids[1]) if nxt is not None else (actions, ids[0])
            self._last = (np.array(last[0]), last[1])
        latency = (time.perf_counter() - t0) * 1000.0
        return PolicyOutput(actions=np.asarray(actions, np.float64), valid=valid, n_tokens=int(out.n_tokens[0, j]),
                            loglik=float(out.loglik[0, j]), latency_ms=latency, next_actions=nxt, fast_ids=ids,
                            n_valid=int(ok_dev.sum()), logliks=np.asarray(out.loglik[0]))

    def reseed(self, seed: int) -> None:
        """Restart the sampling key from ``seed`` (``fasttok eval`` does so per episode, from its layout seed)."""
        self._key = jax.random.key(int(seed))

    def warmup(self) -> None:
        """Compile both decode paths (with and without a prefix) now, not at the first call."""
        zeros = np.zeros(self.state_dim) if self.state_dim else None
        first = self.infer(zeros, "")
        if self.template == "realfast":
            self.infer(zeros, "", prefix=first.actions if first.valid else np.zeros((self.horizon_steps, self.action_dim)))
        self._last = None

    # ------------------------------------------------------------------ helpers
    def _state(self, obs: Any) -> np.ndarray | None:
        if self.state_dim == 0:
            return None
        s = state_vector(obs, self.state_dim)
        norm, _ = self.bundle.state_stats.normalize(self._features.apply(s))
        return norm

    def _encode_prefix(self, prefix: np.ndarray) -> list[int]:
        """FAST ids of the queued actions: those the policy produced for them when they match, else re-encoded."""
        if self._last is not None and self._last[0].shape == prefix.shape and np.array_equal(self._last[0], prefix):
            return list(self._last[1])
        norm, _ = self.bundle.action_stats.normalize(prefix)
        q = self.tokenizer.quantize(norm[None])  # (1, m, d) DCT coefficients
        ids = self.tokenizer.encode_quantized(q)[0]
        k = q.shape[1]
        while len(ids) > self._prefix_budget and k > 1:
            # longer than any chunk the policy saw (e.g. a queue mixing two chunks, or noisy executed actions):
            # drop the highest DCT frequencies until it fits, the prefix's low-frequency content stays
            k -= 1
            q[:, k:, :] = 0
            ids = self.tokenizer.encode_quantized(q)[0]
        if len(ids) > self._prefix_budget:
            raise InputError(f"the queued actions encode to {len(ids)} tokens even at their lowest frequency, more "
                             f"than this policy's budget of {self._prefix_budget}")
        return list(ids)
