"""The training recipe's optimizer: AdamW, warmup + cosine, clipping, and an EMA of the weights.

* AdamW with β = (0.9, 0.95) and decoupled weight decay on the matrices only
  (embeddings and weights of ndim ≥ 2; norms and biases are not decayed).
* Learning rate: linear warmup from 0 over ``warmup_frac`` of the steps, then
  cosine decay to ``final_frac`` × peak at the last step.
* Gradients clipped to a global norm of ``clip_norm`` (1.0) first.
* EMA of the parameters with decay ``min(ema, (1 + t) / (10 + t))`` at step t
  (the warm-up keeps a short run's EMA from staying near the initial weights).
"""

from __future__ import annotations

from typing import Any

from fasttok.errors import MissingExtraError

try:
    import jax
    import jax.numpy as jnp
    import optax
except ImportError as exc:  # pragma: no cover - depends on the environment
    raise MissingExtraError("policy", exc.name or "jax") from exc

BETAS = (0.9, 0.95)


def lr_schedule(peak: float, total_steps: int, warmup_frac: float = 0.1, final_frac: float = 0.05) -> optax.Schedule:
    """Linear warmup over ⌈warmup_frac · steps⌉ steps (≥ 1), then cosine to ``final_frac · peak``."""
    total = max(int(total_steps), 1)
    warmup = max(1, int(round(warmup_frac * total))) if warmup_frac > 0 else 0
    if warmup >= total:
        return optax.linear_schedule(0.0, peak, max(total, 1))
    return optax.warmup_cosine_decay_schedule(
        init_value=0.0, peak_value=peak, warmup_steps=warmup, decay_steps=total, end_value=peak * final_frac
    )


def _decay_mask(params: Any) -> Any:
    return jax.tree_util.tree_map(lambda p: p.ndim >= 2, params)


def make_optimizer(
    peak_lr: float,
    total_steps: int,
    *,
    weight_decay: float = 0.01,
    warmup_frac: float = 0.1,
    clip_norm: float = 1.0,
) -> optax.GradientTransformation:
    """clip(global norm) → AdamW(β = (0.9, 0.95), decay on matrices) with :func:`lr_schedule`."""
    return optax.chain(
        optax.clip_by_global_norm(clip_norm),
        optax.adamw(
            lr_schedule(peak_lr, total_steps, warmup_frac),
            b1=BETAS[0],
            b2=BETAS[1],
            weight_decay=weight_decay,
            mask=_decay_mask,
        ),
    )


def ema_decay(step: Any, ema: float) -> Any:
    """The EMA decay used after ``step`` updates: min(ema, (1 + t)/(10 + t)) (jnp scalar)."""
    t = jnp.asarray(step, jnp.float32)
    return jnp.minimum(jnp.float32(ema), (1.0 + t) / (10.0 + t))


def ema_update(ema_params: Any, params: Any, step: Any, ema: float) -> Any:
    """One EMA step: e ← d·e + (1 − d)·p with d = :func:`ema_decay` (step = updates done before this one)."""
    d = ema_decay(step, ema)
    return jax.tree_util.tree_map(lambda e, p: d * e + (1.0 - d) * p, ema_params, params)
