"""Decoder-only transformer over an explicit parameter tree, with a KV cache (the ``policy`` extra).

Pure functions, jit-able with the config static (``ModelConfig`` is frozen and
hashable)::

    params = init_params(cfg, jax.random.key(0))
    logits = forward(params, cfg, tokens, ar_mask, valid, state)        # training, (B, T, V)
    params = unstack_layers(params)                                      # for decoding (same values)
    last, prefix = prefill(params, cfg, tokens, ar_mask, valid, state)   # once per prompt
    prefix = shared_prefix(prefix)                                       # head-major, once (optional)
    cache = init_decode_cache(cfg, batch=B, n=N, max_new=B_tokens)
    logits, cache = decode_step(params, cfg, prefix, cache, tok, step)   # tok (B, N): one token per trajectory

Attention follows openpi's convention: position i attends to j iff
``valid[j]`` and ``cumsum(ar_mask)[j] <= cumsum(ar_mask)[i]`` (ar_mask 0 on
the bidirectional prefix, 1 on the causal rest). Positions are
``cumsum(valid) − 1`` (padding may sit on either side).

Sharing: the prompt's cache (:class:`PrefixCache`, one copy per prompt) is
read by all N trajectories of :func:`decode_step`: per layer and head, the N
queries are the rows of one matmul against the single copy of the prompt's
keys (and values), so the prompt is read once per step whatever N; only the
decoded tokens' keys and values live per trajectory (:class:`DecodeCache`,
head-major so that no step transposes it). Nothing of the prefix is copied
per trajectory.

Compact state: tokens ``state_slot_base … + n_state_slots − 1`` get the
learned projection of the normalized state vector added to their embedding
(``cfg.uses_state_projection``); with ``--state-format bins`` the state is
written as ordinary tokens and ``state`` is None.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

from fasttok.errors import InputError, MissingExtraError
from fasttok.policy.config import ModelConfig
from fasttok.typing import JaxLogits, JaxMask, JaxState, JaxTokens

try:
    import jax
    import jax.numpy as jnp
except ImportError as exc:  # pragma: no cover - depends on the environment
    raise MissingExtraError("policy", "jax") from exc

Params = dict[str, Any]
_LAYER_KEYS = ("ln1", "wqkv", "bqkv", "wo", "bo", "ln2", "w1", "b1", "w2", "b2")


class PrefixCache(NamedTuple):
    """Keys/values of a prompt, shared by every trajectory decoded from it.

    ``k``, ``v``: (n_layers, B, P, H, Dh); ``valid``: (B, P) bool;
    ``length``: (B,) int32 valid prompt tokens (the first decoded token's position).
    """

    k: Any
    v: Any
    valid: Any
    length: Any


class SharedPrefix(NamedTuple):
    """A :class:`PrefixCache` laid out for decoding: ``k`` n_layers arrays (B, H, P, Dh), ``v`` n_layers (B, H, Dh, P).

    One array per layer, in the layout the step's matmuls read (keys
    head-major, values transposed), so that a decode step reads them in
    place: a slice of a stacked (n_layers, …) array, or a transpose, inside
    the decode loop is a copy on every step.
    """

    k: Any
    v: Any
    valid: Any
    length: Any


class DecodeCache(NamedTuple):
    """Keys/values of the decoded tokens, per trajectory: ``k``, ``v`` tuples of n_layers arrays (B·N·H, max_new, Dh).

    One array per layer, rows ordered (prompt, trajectory, head): a step
    writes its token's slot in place and its attention matmul reads the
    same array (no per-step slice copy, as a stacked array costs; no
    reshape between the write and the read, which made XLA duplicate the
    write and copy the cache).
    """

    k: Any
    v: Any


def _compute_dtype(cfg: ModelConfig):
    return jnp.bfloat16 if cfg.dtype == "bfloat16" else jnp.float32


def init_params(cfg: ModelConfig, rng) -> Params:
    """A fresh parameter tree (float32): normal(0, init_std) weights, output projections scaled by 1/√(2L)."""
    cfg.require_vocab()
    D, F, L, V, H = cfg.d_model, cfg.d_ff, cfg.n_layers, cfg.vocab_size, cfg.n_heads
    keys = iter(jax.random.split(rng, 16))
    std = cfg.init_std
    out_std = std / math.sqrt(2 * L)

    def normal(shape, s):
        return (s * jax.random.normal(next(keys), shape)).astype(jnp.float32)

    zeros = lambda *s: jnp.zeros(s, jnp.float32)  # noqa: E731
    ones = lambda *s: jnp.ones(s, jnp.float32)  # noqa: E731
    params: Params = {
        "embed": normal((V, D), std),
        "pos": normal((cfg.max_len, D), std),
        "layers": {
            "ln1": ones(L, D),
            "wqkv": normal((L, D, 3 * D), std),
            "bqkv": zeros(L, 3 * D),
            "wo": normal((L, D, D), out_std),
            "bo": zeros(L, D),
            "ln2": ones(L, D),
            "w1": normal((L, D, F), std),
            "b1": zeros(L, F),
            "w2": normal((L, F, D), out_std),
            "b2": zeros(L, D),
        },
        "ln_f": ones(D),
    }
    del H
    if not cfg.tie_embeddings:
        params["head"] = normal((D, V), std)
    if cfg.uses_state_projection:
        width = cfg.state_hidden or cfg.state_dim
        if cfg.state_hidden:
            params["state_w1"] = normal((cfg.state_dim, cfg.state_hidden), 1.0 / math.sqrt(cfg.state_dim))
            params["state_b1"] = zeros(cfg.state_hidden)
        params["state_w"] = normal((width, cfg.n_state_slots, D), 1.0 / math.sqrt(width))
        params["state_b"] = zeros(cfg.n_state_slots, D)
    if cfg.chunk_head:  # drawn last: the other parameters are those of a model without the head
        params["chunk_w"] = normal((D, cfg.chunk_head), std)
        params["chunk_b"] = zeros(cfg.chunk_head)
    return params


# ---------------------------------------------------------------------- pieces
def _rms(x, scale, eps: float = 1e-6):
    x32 = x.astype(jnp.float32)
    y = x32 * jax.lax.rsqrt(jnp.mean(x32 * x32, axis=-1, keepdims=True) + eps)
    return (y * scale.astype(jnp.float32)).astype(x.dtype)


def _layer(params: Params, i: int, dt) -> dict[str, Any]:
    layers = params["layers"]
    if isinstance(layers, (list, tuple)):  # unstacked (see unstack_layers)
        return {k: layers[i][k].astype(dt) for k in _LAYER_KEYS}
    return {k: layers[k][i].astype(dt) for k in _LAYER_KEYS}


def unstack_layers(params: Params) -> Params:
    """The same parameters with ``layers`` as a tuple of per-layer dicts instead of stacked (L, …) arrays.

    Every function here accepts both. Training keeps the stacked form (one
    array per weight, easy to shard and save); decoding should use this one:
    inside a jitted decode loop XLA copies a slice of a stacked weight on
    every step, which measured about 2x the cost of a ``small`` decode step
    on a CPU.
    """
    layers = params["layers"]
    if isinstance(layers, (list, tuple)):
        return params
    n = next(iter(layers.values())).shape[0]
    out = dict(params)
    out["layers"] = tuple({k: layers[k][i] for k in _LAYER_KEYS} for i in range(n))
    return out


def _qkv(lp, x, cfg: ModelConfig):
    """x (..., D) → q, k, v (..., H, Dh)."""
    h = _rms(x, lp["ln1"]) @ lp["wqkv"] + lp["bqkv"]
    q, k, v = jnp.split(h, 3, axis=-1)
    shape = x.shape[:-1] + (cfg.n_heads, cfg.head_dim)
    return q.reshape(shape), k.reshape(shape), v.reshape(shape)


def _mlp_out(lp, x, attn):
    """Residual attention output projection then the MLP block; attn (..., H, Dh)."""
    x = x + attn.reshape(attn.shape[:-2] + (-1,)) @ lp["wo"] + lp["bo"]
    h = _rms(x, lp["ln2"]) @ lp["w1"] + lp["b1"]
    return x + jax.nn.gelu(h) @ lp["w2"] + lp["b2"]


def output_head(params: Params, cfg: ModelConfig, ids=None):
    """(D, V') output projection for the model ids ``ids`` (V' = len(ids)), or for the whole vocabulary.

    Decoders that only ever sample a few ids (the action block and the
    terminators) gather these columns once (``Policy`` once per process,
    :func:`fasttok.policy.decode.step_head`) and pass them to
    :func:`decode_step` as ``head``, instead of computing every logit and
    gathering on every step.
    """
    w = params["embed"].T if cfg.tie_embeddings else params["head"]
    return w if ids is None else jnp.take(w, jnp.asarray(ids, jnp.int32), axis=1)


def _logits(params: Params, cfg: ModelConfig, x, head=None):
    """Final norm and the output projection (tied to the embeddings unless configured otherwise) → float32.

    ``head``: None (the whole vocabulary), a (D, V') array, or a tuple of
    (D, V_i) column blocks of one (one matmul per block, the logits
    concatenated in order).
    """
    dt = x.dtype
    h = _rms(x, params["ln_f"])
    w = output_head(params, cfg) if head is None else head
    if isinstance(w, tuple):
        return jnp.concatenate([(h @ blk.astype(dt)).astype(jnp.float32) for blk in w], axis=-1)
    return (h @ w.astype(dt)).astype(jnp.float32)


def _embed(params: Params, cfg: ModelConfig, tokens, positions, state, dt, *, prompt: bool = True):
    """Token + position embeddings (..., D); in a prompt, state slots get the state projection added."""
    x = params["embed"][tokens] + params["pos"][jnp.clip(positions, 0, cfg.max_len - 1)]
    if prompt and cfg.uses_state_projection:
        if state is None:
            raise InputError("this model projects the state vector into its prompt: pass state (B, state_dim)")
        feats = state.astype(jnp.float32)
        if cfg.state_hidden:
            feats = jax.nn.gelu(feats @ params["state_w1"] + params["state_b1"])
        proj = jnp.einsum("bs,snd->bnd", feats, params["state_w"]) + params["state_b"]
        rel = tokens - cfg.state_slot_base
        is_slot = (rel >= 0) & (rel < cfg.n_state_slots)
        slot = jnp.clip(rel, 0, cfg.n_state_slots - 1)
        extra = jnp.take_along_axis(proj, slot.reshape(slot.shape[0], -1)[..., None], axis=1)
        x = x + jnp.where(is_slot[..., None], extra.reshape(x.shape), 0.0)
    return x.astype(dt)


def _attention_mask(ar_mask, valid):
    """(B, T, T) bool: i attends to j iff valid[j] and cumsum(ar)[j] <= cumsum(ar)[i]."""
    cum = jnp.cumsum(ar_mask.astype(jnp.int32), axis=1)
    return valid[:, None, :] & (cum[:, None, :] <= cum[:, :, None])


def _softmax_masked(scores, mask):
    scores = jnp.where(mask, scores.astype(jnp.float32), jnp.finfo(jnp.float32).min)
    return jax.nn.softmax(scores, axis=-1)


def _full(params: Params, cfg: ModelConfig, tokens, ar_mask, valid, state):
    """Full-sequence pass: (hidden (B, T, D), keys (L, B, T, H, Dh), values)."""
    dt = _compute_dtype(cfg)
    tokens = tokens.astype(jnp.int32)
    valid = valid.astype(bool)
    positions = jnp.cumsum(valid.astype(jnp.int32), axis=1) - 1
    x = _embed(params, cfg, tokens, positions, state, dt)
    mask = _attention_mask(ar_mask, valid)[:, None]  # (B, 1, T, T)
    scale = 1.0 / math.sqrt(cfg.head_dim)
    ks, vs = [], []
    for i in range(cfg.n_layers):
        lp = _layer(params, i, dt)
        q, k, v = _qkv(lp, x, cfg)
        w = _softmax_masked(jnp.einsum("bihd,bjhd->bhij", q, k) * scale, mask).astype(dt)
        x = _mlp_out(lp, x, jnp.einsum("bhij,bjhd->bihd", w, v))
        ks.append(k)
        vs.append(v)
    return x, jnp.stack(ks), jnp.stack(vs)


# ---------------------------------------------------------------------- public
def forward(params: Params, cfg: ModelConfig, tokens: JaxTokens, ar_mask: JaxMask, valid: JaxMask,
            state: JaxState | None = None, *, start: int = 0) -> JaxLogits:
    """logits float32 (B, T − start, V) for tokens int32 (B, T), ar_mask int32 (B, T), valid bool (B, T), state (B, S) | None.

    ``start`` (static): the first position whose logits are computed (training skips the prompt's, which carry no
    target; the output projection over the whole vocabulary is the costliest part of the head).
    """
    x, _, _ = _full(params, cfg, tokens, ar_mask, valid, state)
    return _logits(params, cfg, x[:, start:] if start else x)


def forward_with_chunks(params: Params, cfg: ModelConfig, tokens: JaxTokens, ar_mask: JaxMask, valid: JaxMask,
                        state: JaxState | None, headers, *, start: int = 0) -> tuple[JaxLogits, Any]:
    """(logits as :func:`forward`, chunk regression float32 (B, P, cfg.chunk_head)) in one pass.

    ``headers`` int32 (B, P): the positions of the P header tokens (``Action:``, ``Next Action:``) whose final
    hidden state (after the last norm) the ``chunk_w``/``chunk_b`` head maps to the normalized actions of the
    chunk that follows (training only).
    """
    x, _, _ = _full(params, cfg, tokens, ar_mask, valid, state)
    logits = _logits(params, cfg, x[:, start:] if start else x)
    h = jnp.take_along_axis(x, headers.astype(jnp.int32)[..., None], axis=1)  # (B, P, D)
    h = _rms(h, params["ln_f"]).astype(jnp.float32)
    return logits, h @ params["chunk_w"] + params["chunk_b"]


def prefill(params: Params, cfg: ModelConfig, tokens: JaxTokens, ar_mask: JaxMask, valid: JaxMask,
            state: JaxState | None = None) -> tuple[Any, PrefixCache]:
    """Run the prompt once: (logits of its last valid token float32 (B, V), :class:`PrefixCache`)."""
    x, k, v = _full(params, cfg, tokens, ar_mask, valid, state)
    valid = valid.astype(bool)
    P = tokens.shape[1]
    last = P - 1 - jnp.argmax(valid[:, ::-1], axis=1)  # (B,) index of the last valid token
    h_last = jnp.take_along_axis(x, last[:, None, None], axis=1)[:, 0]
    length = valid.sum(axis=1).astype(jnp.int32)
    return _logits(params, cfg, h_last), PrefixCache(k, v, valid, length)


def init_decode_cache(cfg: ModelConfig, batch: int, n: int, max_new: int) -> DecodeCache:
    """Zeroed per-trajectory cache for up to ``max_new`` decoded tokens: L arrays (batch·n·H, max_new, Dh) each.

    Head-major (heads before token slots), so that each layer's attention
    over its own tokens is one batched matmul over batch·n·H without a
    transpose of the cache on every step.
    """
    shape = (batch * n * cfg.n_heads, max_new, cfg.head_dim)
    zeros = lambda: tuple(jnp.zeros(shape, _compute_dtype(cfg)) for _ in range(cfg.n_layers))  # noqa: E731
    return DecodeCache(zeros(), zeros())


def shared_prefix(prefix: PrefixCache) -> SharedPrefix:
    """The prompt's cache laid out for :func:`decode_step` (:class:`SharedPrefix`), one copy per prompt.

    Call it once per prompt (outside the decode loop); :func:`decode_step`
    also accepts the :class:`PrefixCache` itself and converts it.
    """
    L = prefix.k.shape[0]
    k = tuple(jnp.transpose(prefix.k[i], (0, 2, 1, 3)) for i in range(L))  # (B, H, P, Dh)
    v = tuple(jnp.transpose(prefix.v[i], (0, 2, 3, 1)) for i in range(L))  # (B, H, Dh, P): as the weights·V matmul reads it
    return SharedPrefix(k, v, prefix.valid, prefix.length)


def decode_step(params: Params, cfg: ModelConfig, prefix: PrefixCache | SharedPrefix, cache: DecodeCache,
                tokens: JaxTokens, step: Any, head: Any = None) -> tuple[Any, DecodeCache]:
    """Feed one token per trajectory: tokens int32 (B, N) at decode index ``step`` (int32 scalar, 0-based).

    The token's position is ``prefix.length + step``; it attends to every
    valid prompt token and to the decoded tokens 0…step of its own
    trajectory. The prompt part is one batched matmul per (prompt, head)
    with the N queries as its rows, against the one shared copy of the
    prompt's keys and values (never broadcast to N copies). Returns (logits
    float32 (B, N, V), the cache with index ``step`` written); with ``head``
    (D, V') from :func:`output_head`, the logits of those V' ids only (or a
    tuple of column blocks of it, see :func:`_logits`).
    """
    if isinstance(prefix, PrefixCache):
        prefix = shared_prefix(prefix)
    dt = _compute_dtype(cfg)
    tokens = tokens.astype(jnp.int32)
    step = jnp.asarray(step, jnp.int32)
    positions = prefix.length[:, None] + step  # (B, N) by broadcasting
    positions = jnp.broadcast_to(positions, tokens.shape)
    x = _embed(params, cfg, tokens, positions, None, dt, prompt=False)  # decoded tokens are never state slots
    max_new = cache.k[0].shape[1]
    P = prefix.k[0].shape[2]
    ok = jnp.concatenate([  # (B, 1, 1, P + max_new): valid prompt tokens, then own tokens 0…step
        jnp.broadcast_to(prefix.valid[:, None, None, :], (tokens.shape[0], 1, 1, P)),
        jnp.broadcast_to((jnp.arange(max_new) <= step)[None, None, None, :], (tokens.shape[0], 1, 1, max_new)),
    ], axis=-1)
    scale = 1.0 / math.sqrt(cfg.head_dim)
    Bn, N, H, Dh = tokens.shape + (cfg.n_heads, cfg.head_dim)
    ks, vs = [], []
    for i in range(cfg.n_layers):
        lp = _layer(params, i, dt)
        q, k, v = _qkv(lp, x, cfg)  # (B, N, H, Dh)
        ck = jax.lax.dynamic_update_slice(cache.k[i], k.reshape(Bn * N * H, 1, Dh).astype(cache.k[i].dtype), (0, step, 0))
        cv = jax.lax.dynamic_update_slice(cache.v[i], v.reshape(Bn * N * H, 1, Dh).astype(cache.v[i].dtype), (0, step, 0))
        kp, vp = prefix.k[i].astype(dt), prefix.v[i].astype(dt)  # (B, H, P, Dh), (B, H, Dh, P): shared by all N
        s_pre = jnp.einsum("bnhd,bhpd->bnhp", q, kp) * scale  # rows: the N queries of one (prompt, head)
        s_own = jnp.einsum("xd,xjd->xj", q.reshape(-1, Dh), ck.astype(dt)).reshape(Bn, N, H, max_new) * scale
        w = _softmax_masked(jnp.concatenate([s_pre, s_own], axis=-1), ok).astype(dt)
        attn = jnp.einsum("bnhp,bhdp->bnhd", w[..., :P], vp) + jnp.einsum(
            "xj,xjd->xd", w[..., P:].reshape(-1, max_new), cv.astype(dt)).reshape(Bn, N, H, Dh)
        x = _mlp_out(lp, x, attn)
        ks.append(ck)
        vs.append(cv)
    return _logits(params, cfg, x, head), DecodeCache(tuple(ks), tuple(vs))
