"""Frozen configurations of the policy: the model architecture and a named registry.

``ModelConfig`` describes the decoder-only transformer of
:mod:`fasttok.policy.model`. Architecture sizes come from the registry
(``tiny`` for tests, ``small`` the CPU default, ``base``/``large`` for GPUs);
the data-dependent fields (``vocab_size``, ``state_dim``, ``n_state_slots``,
``state_slot_base``) are filled in from the run's vocabulary with
:func:`model_config`::

    cfg = model_config("small", vocab_size=vocab.size, state_dim=39,
                       n_state_slots=vocab.n_state_slots, state_slot_base=vocab.state_slot_base)

This module imports no JAX (configs are plain data, saved in ``policy.json``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields, replace
from typing import Any

from fasttok.errors import ArtifactError, InputError

DTYPES: tuple[str, ...] = ("float32", "bfloat16")


@dataclass(frozen=True)
class ModelConfig:
    """A decoder-only transformer over one vocabulary (sizes in tokens and features).

    ``vocab_size``: model vocabulary (specials, words, state tokens, action
    block). ``d_model``/``n_layers``/``n_heads``/``d_ff``: the usual sizes;
    ``max_len``: longest sequence (prompt + decoded tokens), the size of the
    learned position table. ``state_dim``: length of the normalized state
    vector fed to the compact state projection (0: no projection);
    ``n_state_slots`` embeddings it produces, replacing the embeddings of the
    tokens ``state_slot_base … state_slot_base + n_state_slots − 1``.
    ``dtype``: compute dtype (parameters stay float32; logits are float32).
    """

    vocab_size: int = 0
    d_model: int = 128
    n_layers: int = 4
    n_heads: int = 4
    d_ff: int = 512
    max_len: int = 256
    state_dim: int = 0
    n_state_slots: int = 0
    state_slot_base: int = 0
    dtype: str = "float32"
    tie_embeddings: bool = True
    init_std: float = 0.02
    name: str = "custom"

    def __post_init__(self) -> None:
        for f in ("d_model", "n_layers", "n_heads", "d_ff", "max_len"):
            if int(getattr(self, f)) <= 0:
                raise InputError(f"model config: {f} must be positive, got {getattr(self, f)}")
        for f in ("vocab_size", "state_dim", "n_state_slots", "state_slot_base"):
            if int(getattr(self, f)) < 0:
                raise InputError(f"model config: {f} must be ≥ 0, got {getattr(self, f)}")
        if self.d_model % self.n_heads:
            raise InputError(f"model config: d_model {self.d_model} is not divisible by n_heads {self.n_heads}")
        if self.dtype not in DTYPES:
            raise InputError(f"model config: unknown dtype '{self.dtype}'", hint=f"use one of {', '.join(DTYPES)}")
        if self.n_state_slots and self.vocab_size and self.state_slot_base + self.n_state_slots > self.vocab_size:
            raise InputError(
                f"model config: state slots {self.state_slot_base}…{self.state_slot_base + self.n_state_slots - 1} "
                f"lie outside the vocabulary of {self.vocab_size}"
            )

    @property
    def head_dim(self) -> int:
        return self.d_model // self.n_heads

    @property
    def uses_state_projection(self) -> bool:
        """True when the state vector is projected into ``n_state_slots`` embeddings."""
        return self.state_dim > 0 and self.n_state_slots > 0

    def require_vocab(self) -> "ModelConfig":
        """Self, or an InputError when the data-dependent vocabulary size is unset."""
        if self.vocab_size <= 0:
            raise InputError(
                f"model config '{self.name}' has no vocabulary size",
                hint="build it with model_config(name, vocab_size=vocab.size, ...)",
            )
        return self

    def n_params(self) -> int:
        """Number of parameters of :func:`fasttok.policy.model.init_params` for this config."""
        D, F, L, V = self.d_model, self.d_ff, self.n_layers, self.vocab_size
        per_layer = 2 * D + D * 3 * D + 3 * D + D * D + D + D * F + F + F * D + D
        n = V * D + self.max_len * D + L * per_layer + D
        if not self.tie_embeddings:
            n += D * V
        if self.uses_state_projection:
            n += self.state_dim * self.n_state_slots * D + self.n_state_slots * D
        return n

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: Any, where: str = "model config") -> "ModelConfig":
        if not isinstance(d, dict):
            raise ArtifactError(f"{where} must be a JSON object")
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ArtifactError(f"{where} has unknown field(s) {', '.join(unknown)}", hint="written by a newer fasttok?")
        return cls(**d)


MODEL_CONFIGS: dict[str, ModelConfig] = {
    # tests: compiles and trains in seconds
    "tiny": ModelConfig(d_model=32, n_layers=2, n_heads=2, d_ff=64, max_len=128, name="tiny"),
    # CPU default: ~0.8M parameters in the layers (+ V·d_model for the embeddings)
    "small": ModelConfig(d_model=128, n_layers=4, n_heads=4, d_ff=512, max_len=256, name="small"),
    # GPUs
    "base": ModelConfig(d_model=384, n_layers=8, n_heads=6, d_ff=1536, max_len=512, name="base"),
    "large": ModelConfig(d_model=768, n_layers=12, n_heads=12, d_ff=3072, max_len=1024, name="large"),
}


def model_config(name: str, **overrides: Any) -> ModelConfig:
    """The registry's config ``name`` with ``overrides`` (e.g. ``vocab_size=…``) applied."""
    if name not in MODEL_CONFIGS:
        raise InputError(f"unknown model config '{name}'", hint=f"use one of {', '.join(MODEL_CONFIGS)}")
    base = MODEL_CONFIGS[name]
    known = {f.name for f in fields(ModelConfig)}
    bad = sorted(set(overrides) - known)
    if bad:
        raise InputError(f"unknown model config field(s) {', '.join(bad)}", hint=f"fields: {', '.join(sorted(known))}")
    return replace(base, **overrides)
