"""Constrained multi-trajectory decoding of action chunks: one prefill, one jitted loop (the ``policy`` extra).

::

    spec = DecodeSpec(n=4, B=tables.B, n_chunks=1, mode="exact", temperature=0.7)
    out = decode(params, cfg, spec, tables=device_tables(tables, "exact"), support=support_ids(id_map),
                 terminators=[eos_id], tokens=..., ar_mask=..., valid=..., state=..., key=jax.random.key(0))
    out.fast_ids[b, out.best[b], 0, : out.chunk_len[b, best, 0]]   # the chosen chunk's FAST ids

What happens, all on the device in one jitted call (compiled once per
(config, spec, table shapes, prompt length)):

* the prompt runs once (:func:`fasttok.policy.model.prefill`); its KV cache
  is shared by the N trajectories by broadcasting, never copied;
* a ``lax.while_loop`` emits one token per trajectory per iteration and
  exits as soon as every trajectory is done (no Python per token);
* each token is chosen over the *support*: the action ids of the id map plus
  the current chunk's terminator (EOS, or ``Next Action:`` between the two
  chunks of a ``realfast`` decode from ``Action:``). In ``exact``/``capacity``
  mode the ``build-dp`` mask applies and the terminator is forced exactly
  when the chunk is complete; ``none`` applies no table. A chunk never
  exceeds B action tokens (hard stop: the terminator is forced);
* τ > 0: temperature sampling (one uniform per trajectory and step, a
  two-level inverse CDF: :mod:`fasttok.policy.sampling`), N independent
  samples, best-of-N by summed
  log-likelihood on the constrained support (the masked, renormalized
  distribution at τ = 1); τ = 0 and N = 1: greedy; τ = 0 and N > 1: beam
  search of width N on the same scores.

Times: nothing here measures time; :mod:`fasttok.policy.policy` reports the
end-to-end latency (ms).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache, partial
from typing import Any, NamedTuple

import numpy as np

from fasttok.errors import InputError, MissingExtraError
from fasttok.policy.config import ModelConfig
from fasttok.policy.masks import check_mode, step_mask, support_logits, to_model_ids
from fasttok.policy.sampling import sample_log_weights
from fasttok.typing import JaxMask, JaxState, JaxTokens

try:
    import jax
    import jax.numpy as jnp
except ImportError as exc:  # pragma: no cover - depends on the environment
    raise MissingExtraError("policy", "jax") from exc

from fasttok.policy import constraints_jax as cj
from fasttok.policy.model import decode_step, init_decode_cache, output_head, prefill, shared_prefix, unstack_layers


@dataclass(frozen=True)
class DecodeSpec:
    """Static decoding choices (part of the compilation key).

    ``n``: trajectories per prompt; ``B``: most action tokens per chunk;
    ``n_chunks``: chunks to decode (1 after ``Next Action:``; 2 from
    ``Action:``); ``mode``: exact | capacity | none; ``temperature`` τ ≥ 0.
    """

    n: int = 1
    B: int = 32
    n_chunks: int = 1
    mode: str = "exact"
    temperature: float = 0.0

    def __post_init__(self) -> None:
        check_mode(self.mode)
        if self.n < 1 or self.B < 1 or self.n_chunks < 1:
            raise InputError(f"decode needs n, B and n_chunks ≥ 1, got n={self.n}, B={self.B}, n_chunks={self.n_chunks}")
        if not (self.temperature >= 0.0):
            raise InputError(f"the temperature must be ≥ 0, got {self.temperature}")

    @property
    def beam(self) -> bool:
        """Beam search (τ = 0 with several trajectories)."""
        return self.temperature == 0.0 and self.n > 1

    @property
    def max_new(self) -> int:
        """Most tokens one trajectory can emit: B action tokens + a terminator per chunk."""
        return self.n_chunks * (self.B + 1)


class DecodeOutput(NamedTuple):
    """Device arrays; b prompts, N trajectories, K chunks.

    ``fast_ids`` (b, N, K, B) int32 FAST ids, −1 after each chunk's end;
    ``chunk_len`` (b, N, K) action tokens per chunk; ``valid`` (b, N, K) the
    chunk ended and, in a constrained mode, its tokens decode to exactly
    m·d coefficients (``none``: only that it ended within B — detokenize to
    know more); ``n_tokens`` (b, N) tokens emitted, terminators included;
    ``loglik`` (b, N) summed log-likelihood on the constrained support;
    ``best`` (b,) the trajectory to use (highest loglik among the fully
    valid ones); ``steps`` () loop iterations run.
    """

    fast_ids: Any
    chunk_len: Any
    valid: Any
    n_tokens: Any
    loglik: Any
    best: Any
    steps: Any


def _flat(x):
    return x.reshape((-1,) + x.shape[2:])


HEAD_BLOCK = 512  # output-head columns per matmul in the decode loop at N > 1


def head_blocks(head, width: int = HEAD_BLOCK) -> tuple:
    """(D, V') → a tuple of (D, width) column blocks and a last narrower one, in order (one copy: ``Policy`` keeps it).

    The decode step multiplies the hidden state by each block and
    concatenates the logits (:func:`fasttok.policy.model._logits`). On the
    CPU, with N > 1 rows, that is cheaper than one (D, 2049) matmul
    (which XLA sends through YNNPACK): the decoder alone, ``small``,
    N = 4, interleaved, p10 of 80 calls (load ≈ 4): 367 µs per step with
    512-column blocks (256 and 384 alike, 128 and 1024 worse) against
    423 µs with one matrix. At N = 1 (a matrix-vector product) blocks
    gained nothing (189 against 187 µs), so the decoder keeps one matrix
    there.
    """
    V = head.shape[1]
    return tuple(head[:, a : min(a + width, V)] for a in range(0, V, width))


def head_in_blocks(n: int) -> bool:
    """Whether a decode of ``n`` trajectories multiplies by the head in column blocks (at N = 1 one matrix-vector
    product is cheaper); the one rule :func:`step_head`'s callers key their kept heads by."""
    return n > 1


def step_head(params, support, terminators, *, cfg: ModelConfig, blocks: bool):
    """The output head a decode step multiplies by: the columns of the ids a step can emit (the action ids, then the
    terminators), (D, n_fast + K); in column blocks (:func:`head_blocks`) if ``blocks`` (:func:`head_in_blocks`)."""
    head = output_head(params, cfg, jnp.concatenate([jnp.asarray(support, jnp.int32), jnp.asarray(terminators, jnp.int32)]))
    return head_blocks(head, HEAD_BLOCK) if blocks else head


@lru_cache(maxsize=16)
def compiled_step_head(cfg: ModelConfig, blocks: bool):
    """:func:`step_head` jitted, for a caller that keeps the head between decodes."""
    return jax.jit(partial(step_head, cfg=cfg, blocks=blocks))


def _decode(params, tables, support, terminators, tokens, ar_mask, valid, state, key, min_steps, max_steps, head=None, *,
            cfg: ModelConfig, spec: DecodeSpec) -> DecodeOutput:
    b, N, K, B = tokens.shape[0], spec.n, spec.n_chunks, spec.B
    n_fast = support.shape[0]
    S = n_fast + 1
    terminators = terminators.astype(jnp.int32)
    params = unstack_layers(params)  # per-layer weights sliced once per call, not on every step (no-op if done)
    last, prompt_cache = prefill(params, cfg, tokens, ar_mask, valid, state)
    prefix = shared_prefix(prompt_cache)  # head-major, once per call: the loop reads it, never copies it per trajectory
    if head is None:  # only the ids a step can emit (a caller that decodes often passes it, computed once)
        head = step_head(params, support, terminators, cfg=cfg, blocks=head_in_blocks(N))
    chunk = jnp.zeros((b, N), jnp.int32)
    sup0 = support_logits(jnp.broadcast_to(last[:, None, :], (b, N, last.shape[-1])), support, terminators[chunk])
    cache = init_decode_cache(cfg, batch=b, n=N, max_new=spec.max_new)
    if tables is not None and tables.row_need is None:
        raise InputError("the device tables lack their row-state form", hint="build them with DeviceTables.from_tables")
    # per trajectory: action tokens of the current chunk (b, N), and with tables its row state (b, N)
    # (automaton state and capacity used packed into one int32, cj.row_of): the mask is one row gather
    dec = {"step": jnp.zeros((b, N), jnp.int32)}
    if tables is not None:
        dec["row"] = jnp.zeros((b, N), jnp.int32)
    score = jnp.zeros((b, N), jnp.float32)
    if spec.beam:  # all beams start equal: only the first may expand at the first step
        score = jnp.where(jnp.arange(N)[None, :] == 0, 0.0, -jnp.inf) * jnp.ones((b, 1), jnp.float32)
    uniforms = 1.0 - jax.random.uniform(key, (spec.max_new, b, N))  # (0, 1], drawn once for the whole loop
    k_grid = jnp.arange(K)[None, None, :]
    j_grid = jnp.arange(B)[None, None, None, :]
    carry = dict(
        t=jnp.int32(0), sup=sup0, tok=jnp.zeros((b, N), jnp.int32), cache=cache, dec=dec, chunk=chunk,
        done=jnp.zeros((b, N), bool), valid=jnp.zeros((b, N, K), bool), clen=jnp.zeros((b, N, K), jnp.int32),
        fast=jnp.full((b, N, K, B), -1, jnp.int32), score=score, ntok=jnp.zeros((b, N), jnp.int32),
    )

    def cond(c):
        return (c["t"] < max_steps) & ((c["t"] < min_steps) | ~jnp.all(c["done"]))

    def choose(c):
        """Emit token t of every trajectory from the support logits ``c["sup"]`` (t → t + 1)."""
        dec, done, chunk = c["dec"], c["done"], c["chunk"]
        mask = step_mask(tables, dec.get("row"), dec["step"], n_fast, B)  # (b, N, S)
        masked = jnp.where(mask, c["sup"], -jnp.inf)
        shifted = masked - jnp.max(masked, axis=-1, keepdims=True)
        if not spec.beam and spec.temperature == 1.0:  # the sampler's block sums also give the partition function
            choice, z = sample_log_weights(shifted, uniforms[c["t"]])
        else:
            z = jnp.sum(jnp.exp(shifted), axis=-1)  # (b, N): partition function of the shifted support logits
        log_z = jnp.log(z)
        if spec.beam:
            logp = shifted - log_z[..., None]
            stay = jnp.where(jnp.arange(S) == n_fast, 0.0, -jnp.inf)
            cand = jnp.where(done[..., None], stay, logp)
            total = (c["score"][..., None] + cand).reshape(b, N * S)
            score, idx = jax.lax.top_k(total, N)
            parent, choice = idx // S, (idx % S).astype(jnp.int32)
            take = lambda x: jnp.take_along_axis(x, parent.reshape(parent.shape + (1,) * (x.ndim - 2)), axis=1)  # noqa: E731
            dec = {k: take(a) for k, a in dec.items()}
            done, chunk = take(done), take(chunk)
            valid_k, clen, fast, ntok = take(c["valid"]), take(c["clen"]), take(c["fast"]), take(c["ntok"])
            cache = jax.tree_util.tree_map(lambda a: jnp.take_along_axis(  # (b·N·H, max_new, Dh) per layer
                a.reshape(b, N, -1), parent[:, :, None], axis=1).reshape(a.shape), c["cache"])
        else:
            if spec.temperature == 0.0:
                choice = jnp.argmax(masked, axis=-1).astype(jnp.int32)
            elif spec.temperature != 1.0:  # inverse-CDF sampling, one uniform per row (Gumbel-max would draw
                # b·N·S numbers per step), from the unnormalized weights of the tempered masked softmax
                choice, _ = sample_log_weights(shifted / spec.temperature, uniforms[c["t"]])
            step_lp = jnp.take_along_axis(shifted, choice[..., None], axis=-1)[..., 0] - log_z
            score = c["score"] + jnp.where(done, 0.0, step_lp)
            valid_k, clen, fast, ntok, cache = c["valid"], c["clen"], c["fast"], c["ntok"], c["cache"]
        active = ~done
        is_term = choice == n_fast
        here = k_grid == chunk[..., None]  # (b, N, K): the current chunk
        step = dec["step"]
        put = (active & ~is_term)[..., None, None] & here[..., None] & (j_grid == step[..., None, None])
        fast = jnp.where(put, choice[..., None, None], fast)
        ending = active & is_term
        ok = jnp.ones((b, N), bool) if tables is None else cj.row_decodable(tables, dec["row"])
        valid_k = jnp.where(ending[..., None] & here, ok[..., None], valid_k)
        clen = jnp.where(ending[..., None] & here, step[..., None], clen)
        adv = active & ~is_term
        dec = dict(dec, step=dec["step"] + adv.astype(jnp.int32))
        if tables is not None:
            dec["row"] = cj.row_advance(tables, dec["row"], choice, adv)
        tok = to_model_ids(choice, support, terminators[chunk])  # the terminator of the chunk that ends
        last_chunk = chunk == K - 1
        done = done | (ending & last_chunk)
        nxt = ending & ~last_chunk
        chunk = chunk + nxt.astype(jnp.int32)
        dec = {k: jnp.where(nxt, 0, a) for k, a in dec.items()}  # a new chunk: row state 0 = idle, nothing used
        ntok = ntok + active.astype(jnp.int32)
        return dict(t=c["t"] + 1, sup=c["sup"], tok=tok, cache=cache, dec=dec, chunk=chunk, done=done,
                    valid=valid_k, clen=clen, fast=fast, score=score, ntok=ntok)

    def feed(c):
        """Run the model on the tokens just emitted (decode index t − 1): the next support logits."""
        lg, cache = decode_step(params, cfg, prefix, c["cache"], c["tok"], c["t"] - 1, head)  # (b, N, n_fast + K)
        if K == 1:  # the head's columns are already the support: the action ids, then the one terminator
            return dict(c, cache=cache, sup=lg)
        term = jnp.take_along_axis(lg[..., n_fast:], c["chunk"][..., None], axis=-1)
        return dict(c, cache=cache, sup=jnp.concatenate([lg[..., :n_fast], term], axis=-1))

    # the first token comes from the prefill's logits; every later iteration feeds the last token, then chooses,
    # so no model step runs for a token nobody reads (and the loop body holds no conditional)
    carry = jax.lax.cond(max_steps > 0, choose, lambda c: c, carry)
    c = jax.lax.while_loop(cond, lambda c: choose(feed(c)), carry)
    all_valid = jnp.all(c["valid"], axis=-1)
    best = jnp.argmax(jnp.where(all_valid, c["score"], -jnp.inf), axis=-1)
    best = jnp.where(all_valid.any(axis=-1), best, jnp.argmax(c["score"], axis=-1)).astype(jnp.int32)
    return DecodeOutput(c["fast"], c["clen"], c["valid"], c["ntok"], c["score"], best, c["t"])


CPU_COMPILER_OPTIONS: dict[str, Any] = {"xla_disable_hlo_passes": "cpu-parallel-task-assigner"}


def compiler_options() -> dict[str, Any] | None:
    """XLA options for the decoder on the default backend (None: XLA's defaults).

    On a CPU, XLA's parallel task assignment splits some small loop
    fusions of the step across threads when N > 1 (the gathers of the
    next token's embedding and of the constraint table's row: (1, N) and
    (N, D) outputs), because its cost model counts the whole table they
    read. Each split waits for a second thread on every step, which costs
    far more than the few elements it computes, most of all on a loaded
    machine: profiled per step at N = 4 (load ≈ 8), the two took a median
    of 48 and 29 µs where the same ops unsplit take 1–2 µs. Matmuls keep
    their own threading.
    """
    return dict(CPU_COMPILER_OPTIONS) if jax.default_backend() == "cpu" else None


@lru_cache(maxsize=64)
def compiled_decoder(cfg: ModelConfig, spec: DecodeSpec):
    """The jitted decoder for (cfg, spec), built once per process (jax also caches per input shapes)."""
    return jax.jit(partial(_decode, cfg=cfg, spec=spec), compiler_options=compiler_options())


@lru_cache(maxsize=16)
def compiled_prefill(cfg: ModelConfig):
    """The jitted prefill alone (for timing it)."""
    return jax.jit(partial(prefill, cfg=cfg))


def decode(params, cfg: ModelConfig, spec: DecodeSpec, *, tables, support, terminators, tokens: JaxTokens,
           ar_mask: JaxMask, valid: JaxMask, state: JaxState | None = None, key=None, min_steps: int = 0,
           max_steps: int | None = None, head: Any = None) -> DecodeOutput:
    """Decode ``spec.n_chunks`` chunks per trajectory from a batch of prompts (b, P); see the module docstring.

    ``tables``: a ``DeviceTables`` (``masks.device_tables``) or None for
    mode ``none``; ``support`` (n_fast,) model ids of the FAST ids;
    ``terminators`` (n_chunks,) model ids ending each chunk. ``min_steps``
    runs at least that many loop iterations even when every trajectory is
    done (latency profiling); ``max_steps`` caps them (default: the most
    tokens a decode can take). ``head``: :func:`step_head` of the same
    parameters, support, terminators and ``head_in_blocks(spec.n)`` (what the call would gather
    itself, kept by a caller that decodes often; None: gathered here).
    """
    if (tables is None) != (spec.mode == "none"):
        raise InputError(f"decode mode '{spec.mode}' " + ("needs tables" if tables is None else "takes no tables"))
    if tables is not None:
        if tables.B != spec.B:
            raise InputError(f"the tables allow B = {tables.B} tokens but the decode spec says B = {spec.B}")
        if tables.vocab_size != int(np.shape(support)[0]):
            raise InputError(f"the tables cover {tables.vocab_size} FAST ids, the id map {np.shape(support)[0]}")
        if tables.exact != (spec.mode == "exact"):
            raise InputError(f"the device tables are not in '{spec.mode}' mode")
    terminators = np.asarray(terminators, np.int32).reshape(-1)
    if terminators.shape[0] != spec.n_chunks:
        raise InputError(f"{spec.n_chunks} chunk(s) need as many terminators, got {terminators.shape[0]}")
    if tokens.shape[1] + spec.max_new > cfg.max_len:
        raise InputError(
            f"a prompt of {tokens.shape[1]} tokens plus {spec.max_new} decoded ones exceeds the model's max_len {cfg.max_len}"
        )
    key = jax.random.key(0) if key is None else key
    max_steps = spec.max_new if max_steps is None else min(int(max_steps), spec.max_new)
    fn = compiled_decoder(cfg, spec)
    return fn(params, tables, _arg(support, np.int32), terminators, _arg(tokens, np.int32), _arg(ar_mask, np.int32),
              _arg(valid, np.bool_), None if state is None else _arg(state, np.float32), key,
              np.int32(min_steps), np.int32(max_steps), head)


def _arg(x, dtype):
    """``x`` as an argument of the jitted decoder: a jax array of ``dtype`` as it is, anything else as a numpy array
    of ``dtype``, which the jitted call moves to the device itself (``jnp.asarray`` per input would add a
    dispatched op each, about 0.1 ms apiece on a CPU, to every call)."""
    if isinstance(x, jax.Array) and x.dtype == dtype:
        return x
    return np.asarray(x, dtype)
