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
from fasttok.state_features import check_choice

DTYPES: tuple[str, ...] = ("float32", "bfloat16")
MAX_STATE_SHIFT = 0.2  # metres: a larger translation would carry a Meta-World layout off the table



def _check_fields(cls: type, d: Any, where: str) -> None:
    """ArtifactError unless ``d`` is a JSON object whose keys are all fields of the dataclass ``cls``."""
    if not isinstance(d, dict):
        raise ArtifactError(f"{where} must be a JSON object")
    unknown = sorted(set(d) - {f.name for f in fields(cls)})
    if unknown:
        raise ArtifactError(f"{where} has unknown field(s) {', '.join(unknown)}", hint="written by a newer fasttok?")

@dataclass(frozen=True)
class ModelConfig:
    """A decoder-only transformer over one vocabulary (sizes in tokens and features).

    ``vocab_size``: model vocabulary (specials, words, state tokens, action
    block). ``d_model``/``n_layers``/``n_heads``/``d_ff``: the usual sizes;
    ``max_len``: longest sequence (prompt + decoded tokens), the size of the
    learned position table. ``state_dim``: length of the normalized state
    vector fed to the compact state projection (0: no projection);
    ``n_state_slots`` embeddings it produces, replacing the embeddings of the
    tokens ``state_slot_base … state_slot_base + n_state_slots − 1``;
    ``state_hidden``: width of one GELU hidden layer in front of that
    projection (0: the projection is linear in the state).
    ``chunk_head``: width k = (chunk steps) · d of the auxiliary chunk-regression
    head (training only: the normalized actions of each chunk regressed from the
    final hidden state at its header token; 0: no head). Decoding never reads it.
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
    state_hidden: int = 0
    chunk_head: int = 0
    dtype: str = "float32"
    tie_embeddings: bool = True
    init_std: float = 0.02
    name: str = "custom"

    def __post_init__(self) -> None:
        for f in ("d_model", "n_layers", "n_heads", "d_ff", "max_len"):
            if int(getattr(self, f)) <= 0:
                raise InputError(f"model config: {f} must be positive, got {getattr(self, f)}")
        for f in ("vocab_size", "state_dim", "n_state_slots", "state_slot_base", "state_hidden", "chunk_head"):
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
            width = self.state_hidden or self.state_dim
            n += width * self.n_state_slots * D + self.n_state_slots * D
            if self.state_hidden:
                n += self.state_dim * self.state_hidden + self.state_hidden
        if self.chunk_head:
            n += D * self.chunk_head + self.chunk_head
        return n

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: Any, where: str = "model config") -> "ModelConfig":
        _check_fields(cls, d, where)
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


# ---------------------------------------------------------------------- training (i9-train)
@dataclass(frozen=True)
class TrainConfig:
    """Everything ``fasttok finetune`` decides, as plain data (saved in ``policy.json`` and every checkpoint).

    Source: ``data`` (any reader source), ``keys``/``dims``/``state_key``/``fps``
    (as the other commands' source options); ``allow_no_state``/``allow_no_task``
    admit a source without states or instructions. Prompt: ``template``
    (``realfast``/``fast``), ``horizon`` (m for realfast, H for fast, in the
    horizon grammar: ``8steps``, ``0.1s``), ``state_format`` (``slots`` or
    ``bins``), ``n_state_slots``, ``state_hidden`` (width of the GELU layer in
    front of the slot projection; 0: linear). Model: ``model`` (a :data:`MODEL_CONFIGS`
    name), ``bf16`` (bfloat16 compute, float32 parameters). Optimizer:
    ``steps`` (None: the preset's), ``batch_size`` (global, split over the
    devices), ``lr`` (None: ``preset lr``, or ``finetune_lr`` with ``init``),
    ``weight_decay``, ``warmup_frac`` (linear warmup share of the steps, then
    cosine), ``clip_norm``, ``ema`` (decay, warmed up as min(ema, (1+t)/(10+t))).
    Prefix perturbation (realfast): ``noise_mode`` (``dct``; ``executed``:
    the recording's executed actions; ``auto``: executed when the source
    records them, else dct; ``none``),
    ``noise_prob``, ``noise_std`` (per step, normalized units), ``noise_freqs``.
    ``chunk_loss``: weight of the auxiliary chunk regression (the mean squared
    error of each chunk's normalized actions, predicted from the final hidden state
    at its header, ``Action:`` / ``Next Action:``), added to the token loss; it
    makes the state and the prefix be read precisely (0: off, no head).
    ``state_noise``: std of Gaussian noise added to every varying dimension of
    the normalized training states, drawn per example (normalized units; 0: off).
    ``state_shift``: the scene shift's largest translation in metres (x and y,
    drawn uniformly per example; 0: off; it acts only with a feature map that
    declares world-frame positions, :mod:`fasttok.policy.augment`).
    ``state_features``: the feature map the policy sees of the state
    (:mod:`fasttok.state_features`: ``auto``, ``raw``, ``metaworld-relative``;
    with ``init``, ``auto`` keeps the init run's).
    Run: ``out`` (RUN dir), ``init`` (a RUN to fine-tune from), ``resume``,
    ``tables`` (build-dp tables to copy; None: built at the end covering
    ``coverage`` of the training chunks), ``log_every``/``checkpoint_every``
    (steps), ``length_buckets`` (sequence-length groups, each one compiled shape; 1: pad all to the longest),
    ``seed``, ``name`` (the preset).
    """

    data: str = ""
    out: str = ""
    tokenizer: str = "fast-plus"
    template: str = "realfast"
    horizon: str = "8steps"
    keys: tuple[str, ...] = ("action",)
    dims: tuple[int, ...] | None = None
    state_key: str | None = None
    fps: float | None = None
    allow_no_state: bool = False
    allow_no_task: bool = False
    state_format: str = "slots"
    n_state_slots: int = 2
    state_hidden: int = 0
    model: str = "small"
    bf16: bool = False
    steps: int | None = None
    batch_size: int = 64
    lr: float | None = None
    base_lr: float = 1e-3
    finetune_lr: float = 3e-4
    weight_decay: float = 0.01
    warmup_frac: float = 0.1
    clip_norm: float = 1.0
    ema: float = 0.999
    default_steps: int = 2000
    noise_mode: str = "dct"
    noise_prob: float = 0.5
    noise_std: float = 0.1
    noise_freqs: int = 2
    state_noise: float = 0.0
    state_shift: float = 0.0
    state_features: str = "auto"
    chunk_loss: float = 1.0
    init: str | None = None
    resume: bool = False
    tables: str | None = None
    coverage: float = 0.99
    length_buckets: int = 3
    log_every: int = 5
    checkpoint_every: int = 200
    seed: int = 0
    name: str = "custom"

    def __post_init__(self) -> None:
        if self.template not in ("realfast", "fast"):
            raise InputError(f"unknown template '{self.template}'", hint="use realfast or fast")
        if self.state_format not in ("slots", "bins"):
            raise InputError(f"unknown state format '{self.state_format}'", hint="use slots or bins")
        if self.model not in MODEL_CONFIGS:
            raise InputError(f"unknown model config '{self.model}'", hint=f"use one of {', '.join(MODEL_CONFIGS)}")
        if self.steps is not None and self.steps < 1:
            raise InputError(f"--steps must be at least 1, got {self.steps}")
        if self.batch_size < 1 or not 0.0 <= self.warmup_frac < 1.0 or not 0.0 <= self.ema < 1.0:
            raise InputError("bad optimizer settings: batch_size ≥ 1, warmup_frac and ema in [0, 1)")
        if not 0.0 < self.coverage <= 1.0:
            raise InputError(f"coverage must be in (0, 1], got {self.coverage}")
        if not 0.0 <= self.state_noise <= 1.0:
            raise InputError(f"state noise must be in [0, 1] (normalized units), got {self.state_noise}")
        if not 0.0 <= self.state_shift <= MAX_STATE_SHIFT:
            raise InputError(f"state shift must be in [0, {MAX_STATE_SHIFT}] metres, got {self.state_shift}",
                             hint="0 turns it off")
        check_choice(self.state_features)
        if not 0.0 <= self.chunk_loss <= 100.0:
            raise InputError(f"chunk loss weight must be in [0, 100], got {self.chunk_loss}", hint="0 turns it off")
        if self.log_every < 1 or self.log_every > 5:
            raise InputError(f"log_every must be 1…5 steps, got {self.log_every}")

    @property
    def total_steps(self) -> int:
        return int(self.steps if self.steps is not None else self.default_steps)

    @property
    def learning_rate(self) -> float:
        if self.lr is not None:
            return float(self.lr)
        return float(self.finetune_lr if self.init else self.base_lr)

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        d["keys"] = list(self.keys)
        d["dims"] = None if self.dims is None else list(self.dims)
        return d

    @classmethod
    def from_dict(cls, d: Any, where: str = "train config") -> "TrainConfig":
        _check_fields(cls, d, where)
        d = dict(d)
        d["keys"] = tuple(d.get("keys") or ("action",))
        if d.get("dims") is not None:
            d["dims"] = tuple(d["dims"])
        return cls(**d)


# The presets' scene shift (metres, x and y): ±3 cm, paired on 8 Meta-World triples (180 episodes each), gained
# 4-30 episodes on 4, tied on 1, lost 8-10 on 3 (within the training seed's spread), +40 in all (README, "Quality
# so far"). The dataclass default stays 0, so a run whose checkpoints predate the option resumes only with
# --state-shift 0, as it was trained.
SCENE_SHIFT = 0.03

# Presets: the model, and steps/batch/lr that fit the hardware it is meant for. ``small``'s default steps finish
# ~150 Meta-World episodes (table build included) within 10 minutes on a 2-core CPU (measured; see the README).
TRAIN_CONFIGS: dict[str, TrainConfig] = {
    "tiny": TrainConfig(model="tiny", default_steps=60, batch_size=16, base_lr=1e-2, finetune_lr=3e-3,
                        checkpoint_every=20, state_shift=SCENE_SHIFT, name="tiny"),
    # small: batch 32 × 2000 steps (same tokens as 64 × 1000, twice the updates: lower loss in the same CPU time)
    "small": TrainConfig(model="small", default_steps=2000, batch_size=32, base_lr=3e-3, finetune_lr=1e-3,
                         state_shift=SCENE_SHIFT, name="small"),
    "base": TrainConfig(model="base", default_steps=20000, batch_size=256, base_lr=5e-4, finetune_lr=1e-4,
                        checkpoint_every=1000, state_shift=SCENE_SHIFT, name="base"),
    "large": TrainConfig(model="large", default_steps=50000, batch_size=512, base_lr=3e-4, finetune_lr=5e-5,
                         checkpoint_every=2000, state_shift=SCENE_SHIFT, name="large"),
}


def train_config(name: str, **overrides: Any) -> TrainConfig:
    """The preset ``name`` of :data:`TRAIN_CONFIGS` with ``overrides`` (data, out, steps, …) applied."""
    if name not in TRAIN_CONFIGS:
        raise InputError(f"unknown config '{name}'", hint=f"use one of {', '.join(TRAIN_CONFIGS)}")
    known = {f.name for f in fields(TrainConfig)}
    bad = sorted(set(overrides) - known)
    if bad:
        raise InputError(f"unknown train config field(s) {', '.join(bad)}", hint=f"fields: {', '.join(sorted(known))}")
    return replace(TRAIN_CONFIGS[name], **overrides)
