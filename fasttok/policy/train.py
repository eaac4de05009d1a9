"""Training: ``main(TrainConfig) -> TrainResult`` and the jitted ``train_step`` (the ``policy`` extra).

One code path for one CPU and many accelerators: the global batch is split
over a 1-D ``jax.sharding.Mesh`` of all local devices (axis ``"data"``),
parameters, optimizer state and EMA are replicated, and XLA inserts the
gradient all-reduce. The loss is the mean over all target tokens of the
global batch, so 1 and N devices give the same loss up to float summation
order. Multi-host: call ``jax.distributed.initialize()`` on every host before
``main`` (the mesh then spans ``jax.devices()``; each host must feed the
same ``seed``: batches are a function of (seed, step)). Test on CPU with
``XLA_FLAGS=--xla_force_host_platform_device_count=2``.

Loss: next-token cross-entropy on the targets of ``loss_mask`` (action
headers, action tokens, EOS; see :mod:`fasttok.policy.prompt`), plus
``chunk_loss`` times the chunk regression's mean squared error (each chunk's
normalized actions regressed from the final hidden state at its header; an
auxiliary target that only training reads). ``metrics.jsonl`` logs the token
loss as ``loss`` and the regression as ``chunk_mse``.
"""

from __future__ import annotations

import functools
import json
import time
import warnings
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Callable, NamedTuple

import numpy as np

from fasttok.artifacts import ensure_replaceable, write_bytes_atomic
from fasttok.errors import ArtifactError, InputError, MissingExtraError
from fasttok.policy.config import ModelConfig, TrainConfig, model_config
from fasttok.state_features import StateFeatures, resolve_state_features

try:
    import jax
    import jax.numpy as jnp
    import optax
    from jax.sharding import Mesh, NamedSharding, PartitionSpec
except ImportError as exc:  # pragma: no cover - depends on the environment
    raise MissingExtraError("policy", exc.name or "jax") from exc

from fasttok.policy import model as model_lib
from fasttok.policy.checkpoints import RUN_DIR, CheckpointStore, check_tokenizer, load_bundle
from fasttok.policy.data import Batch, PrefixNoise, TrainingData, build_training_data, check_source
from fasttok.policy.optimizer import ema_update, lr_schedule, make_optimizer
from fasttok.policy.vocab import Vocabulary


class TrainState(NamedTuple):
    """step int32 scalar (updates done), params, opt_state, ema (EMA of params)."""

    step: Any
    params: Any
    opt_state: Any
    ema: Any


@dataclass
class Progress:
    """What the progress callback gets at each logged step."""

    step: int
    total: int
    loss: float
    tokens_per_s: float
    eta_s: float
    stage: str = "train"  # "train", "tables" (training done), or "warning" (``note`` says what)
    note: str = ""


@dataclass
class TrainResult:
    out: Path
    steps: int
    final_loss: float
    metrics: list[dict[str, Any]]
    seconds: float
    tokens_per_s: float
    B: int
    n_windows: int
    n_params: int
    resumed_from: int | None = None
    facts: dict[str, Any] = field(default_factory=dict)


# ---------------------------------------------------------------------- the step
def loss_fn(params: Any, cfg: ModelConfig, batch: dict[str, Any], start: int = 0,
            chunk_loss: float = 0.0) -> tuple[Any, dict[str, Any]]:
    """Mean next-token NLL over ``loss_mask`` targets of the batch (+ ``chunk_loss`` · chunk MSE); aux: the token
    loss, target count and accuracy (and ``chunk_mse``).

    ``start`` (static): logits are computed from position ``start`` on only (:meth:`TrainingData.first_target`:
    no target lies before it; the loss is the same as with 0, at ~10 % less compute per step).
    ``chunk_loss`` (static): weight of the chunk regression; used when > 0, the model has the head
    (``cfg.chunk_head``) and the batch carries ``chunk_headers``/``chunk_targets``.
    """
    regress = chunk_loss > 0 and cfg.chunk_head > 0 and "chunk_targets" in batch
    if regress:
        logits, chunks = model_lib.forward_with_chunks(params, cfg, batch["tokens"], batch["ar_mask"], batch["valid"],
                                                       batch.get("state"), batch["chunk_headers"], start=start)
    else:
        logits = model_lib.forward(params, cfg, batch["tokens"], batch["ar_mask"], batch["valid"], batch.get("state"),
                                   start=start)
    logits = logits[:, :-1]
    targets = batch["tokens"][:, start + 1:]
    mask = batch["loss_mask"][:, start + 1:].astype(jnp.float32)
    logp = jax.nn.log_softmax(logits, axis=-1)
    nll = -jnp.take_along_axis(logp, targets[..., None], axis=-1)[..., 0]
    n = jnp.maximum(mask.sum(), 1.0)
    loss = (nll * mask).sum() / n
    acc = ((jnp.argmax(logits, axis=-1) == targets) * mask).sum() / n
    aux = {"token_loss": loss, "n_targets": mask.sum(), "accuracy": acc}
    if not regress:
        return loss, aux
    mse = jnp.mean((chunks - batch["chunk_targets"]) ** 2)
    return loss + chunk_loss * mse, {**aux, "chunk_mse": mse}


def make_train_step(cfg: ModelConfig, optimizer: optax.GradientTransformation, ema: float, start: int = 0,
                    chunk_loss: float = 0.0) -> Callable:
    """A jitted ``train_step(state, batch) -> (state, metrics)`` (state donated); ``start``, ``chunk_loss`` as
    :func:`loss_fn`'s. ``metrics["loss"]`` is the token loss; the gradient is that of the total."""

    def train_step(state: TrainState, batch: dict[str, Any]):
        (_, aux), grads = jax.value_and_grad(loss_fn, has_aux=True)(state.params, cfg, batch, start, chunk_loss)
        updates, opt_state = optimizer.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        new_ema = ema_update(state.ema, params, state.step, ema)
        aux = dict(aux)
        metrics = {"loss": aux.pop("token_loss"), "grad_norm": optax.tree.norm(grads), **aux}
        return TrainState(state.step + 1, params, opt_state, new_ema), metrics

    return jax.jit(train_step, donate_argnums=0)


@functools.lru_cache(maxsize=8)
def _compiled(cfg: ModelConfig, lr: float, total: int, wd: float, warmup: float, clip: float, ema: float, start: int = 0,
              chunk_loss: float = 0.0):
    """(optimizer, jitted train_step) for one setting; cached so that runs in one process (resume) compile once."""
    optimizer = make_optimizer(lr, total, weight_decay=wd, warmup_frac=warmup, clip_norm=clip)
    return optimizer, make_train_step(cfg, optimizer, ema, start, chunk_loss)


def data_mesh() -> Mesh:
    """The 1-D mesh over all devices (axis ``data``)."""
    return Mesh(np.asarray(jax.devices()), ("data",))


def init_state(params: Any, optimizer: optax.GradientTransformation, mesh: Mesh) -> TrainState:
    """Step 0: the parameters, a fresh optimizer state and the EMA (a copy of the parameters), replicated on ``mesh``."""
    state = TrainState(jnp.zeros((), jnp.int32), params, optimizer.init(params), jax.tree_util.tree_map(jnp.array, params))
    return jax.device_put(state, NamedSharding(mesh, PartitionSpec()))


def batch_arrays(b: Batch) -> dict[str, np.ndarray]:
    out = {"tokens": b.seqs.tokens, "ar_mask": b.seqs.ar_mask, "valid": b.seqs.valid, "loss_mask": b.seqs.loss_mask}
    if b.states is not None:
        out["state"] = b.states.astype(np.float32)
    if b.chunk_targets is not None and b.chunk_headers is not None:
        out["chunk_headers"], out["chunk_targets"] = b.chunk_headers, b.chunk_targets
    return out


def shard_batch(arrays: dict[str, np.ndarray], mesh: Mesh) -> dict[str, Any]:
    """The global batch split along its rows over the mesh's ``data`` axis.

    Multi-host (``jax.process_count() > 1``): every process builds the same
    global batch (it is a function of seed and step) and contributes its own
    contiguous share of the rows (devices ordered by process, as
    ``jax.devices()`` lists them). Only the single-host path is tested here.
    """
    sharding = NamedSharding(mesh, PartitionSpec("data"))
    n_proc = jax.process_count()
    if n_proc == 1:
        return {k: jax.device_put(v, sharding) for k, v in arrays.items()}
    pid = jax.process_index()
    return {k: jax.make_array_from_process_local_data(sharding, np.array_split(v, n_proc)[pid], v.shape)
            for k, v in arrays.items()}


# ---------------------------------------------------------------------- setup
@dataclass
class Prepared:
    config: TrainConfig
    tokenizer: Any
    episodes: Any
    data: TrainingData
    model_config: ModelConfig
    params: Any
    horizon_steps: int
    init_facts: dict[str, Any]
    tables: Any = None


def _init_params_from(bundle, cfg: ModelConfig, vocab, rng) -> Any:
    """Fresh parameters for ``cfg`` with the --init run's weights copied in (embedding rows remapped on growth)."""
    fresh = model_lib.init_params(cfg, rng)
    old = jax.tree_util.tree_map(np.asarray, bundle.params)
    remap = vocab.remap_from(bundle.vocab)
    out = jax.tree_util.tree_map(np.asarray, fresh)
    for key, value in old.items():
        if key == "embed":
            rows = np.asarray(out["embed"]).copy()
            have = remap >= 0
            rows[have] = value[remap[have]]
            out["embed"] = rows
        elif key == "pos":
            rows = np.asarray(out["pos"]).copy()
            n = min(len(rows), len(value))
            rows[:n] = value[:n]
            out["pos"] = rows
        elif key in ("chunk_w", "chunk_b") and key in out and np.shape(value) != np.shape(out[key]):
            continue  # another chunk width (e.g. a fast base fine-tuned into realfast): the head starts fresh
        elif key in out:
            if jax.tree_util.tree_structure(value) != jax.tree_util.tree_structure(out[key]) or any(  # type: ignore[operator]  # PyTreeDef compares at run time
                a.shape != b.shape for a, b in zip(jax.tree_util.tree_leaves(value), jax.tree_util.tree_leaves(out[key]))
            ):
                raise ArtifactError(f"--init run's parameter '{key}' does not fit this model",
                                    hint="fine-tune with the --config and state format of the --init run")
            out[key] = value
    return jax.tree_util.tree_map(jnp.asarray, out)


def executed_features(config: TrainConfig) -> tuple[str, ...]:
    """The extra per-step features :func:`prepare` reads (``ReadOptions.extra_keys``): the executed actions
    for ``realfast`` with ``--prefix-noise executed|auto``, else none."""
    from fasttok.episodes import EXECUTED_KEY

    return (EXECUTED_KEY,) if config.template == "realfast" and config.noise_mode in ("auto", "executed") else ()


def _executed_actions(config: TrainConfig, episodes: Any, *, strict: bool) -> str | None:
    """The executed actions' feature name (``action.executed``) when ``episodes`` (an Episodes opened with
    :func:`executed_features`) carry it; None when not (an error when ``strict``: ``--prefix-noise
    executed`` was asked for)."""
    from fasttok.episodes import EXECUTED_KEY

    if EXECUTED_KEY in episodes.extra_names:
        return EXECUTED_KEY
    if strict:
        raise InputError(f"--prefix-noise executed: {config.data} has no '{EXECUTED_KEY}' feature",
                         hint="record with `fasttok record` (it writes it), or use --prefix-noise dct")
    return None


def _state_features(config: TrainConfig, episodes: Any, bundle: Any) -> StateFeatures:
    """The state feature map of this run: ``--state-features`` resolved for the source; with ``--init``,
    ``auto`` keeps the init run's map and another explicit one is refused (the model reads those features)."""
    dim = None if episodes.state_dim_names is None else len(episodes.state_dim_names)
    if bundle is not None:
        kept = bundle.state_features
        if config.state_features not in ("auto", kept.name):
            raise InputError(f"--state-features {config.state_features}: the --init run was trained on '{kept.name}'",
                             hint="leave --state-features at auto when fine-tuning")
        return resolve_state_features(kept.name, episodes.state_dim_names, dim)
    return resolve_state_features(config.state_features, episodes.state_dim_names, dim)


def prepare(config: TrainConfig, episodes: Any = None) -> Prepared:
    """Open the tokenizer and source, build the training data, the model config and the initial parameters.

    ``episodes``: the source, already opened by the caller (``fasttok finetune`` opens a directory or glob
    of files as one source, :func:`fasttok_cli.source_options.open_data`); None opens ``config.data``.
    """
    from fasttok.horizon import horizon_steps
    from fasttok.readers import ReadOptions, open_source
    from fasttok.tokenizer import FastTokenizer

    tok = FastTokenizer.load(config.tokenizer)
    if episodes is None:
        episodes = open_source(config.data, ReadOptions(keys=config.keys, dims=config.dims, fps=config.fps,
                                                        state_key=config.state_key,
                                                        extra_keys=executed_features(config)))
    check_source(episodes, allow_no_state=config.allow_no_state, allow_no_task=config.allow_no_task)
    m = horizon_steps(config.horizon, episodes.fps)
    tables = None
    if config.tables:  # checked before any training: tokenizer, m, d
        from fasttok.policy.finish import load_given_tables

        tables = load_given_tables(config.tables, tok, m, episodes.action_dim)
    noise = PrefixNoise(config.noise_mode, config.noise_prob, config.noise_std, config.noise_freqs)  # type: ignore[arg-type]
    executed = None
    if executed_features(config):
        executed = _executed_actions(config, episodes, strict=noise.mode == "executed")
    noise = noise.resolved(executed is not None)
    bundle = load_bundle(config.init, tokenizer_sha256=tok.sha256) if config.init else None
    features = _state_features(config, episodes, bundle)
    slots = config.n_state_slots if config.state_format == "slots" else 0
    data = build_training_data(
        episodes, tok, config.template, m, state_format=config.state_format, n_state_slots=slots,
        use_states=episodes.state_dim_names is not None, use_tasks=True,
        vocab=None if bundle is None else bundle.vocab,
        action_stats=None if bundle is None else bundle.action_stats,
        state_stats=None if bundle is None else bundle.state_stats, noise=noise,
        max_task_tokens=None if bundle is None else bundle.spec.max_task_tokens, executed_key=executed,
        executed_dims=config.dims, state_features=features, word_rule=_resumed_word_rule(config),
    )
    data.report["prefix_noise"] = noise.mode
    data.report["state_features"] = data.state_features
    data.length_buckets = config.length_buckets
    data.state_noise = config.state_noise
    data.state_shift = config.state_shift
    data.report["state_shift_m"] = config.state_shift if data.positions_present is not None else 0.0
    data.chunk_regression = config.chunk_loss > 0
    chunk_head = data.chunk_width if data.chunk_regression else 0
    vocab, spec = data.vocab, data.spec
    need = spec.max_len(vocab)
    if tables is not None:  # the deployed prompt takes prefixes and decodes up to the given tables' B
        wide = replace(spec, max_chunk_tokens=max(spec.max_chunk_tokens, int(tables.B)))
        need = max(need, wide.max_len(vocab))
    dtype = "bfloat16" if config.bf16 else "float32"
    slot_state = spec.state_dim if config.state_format == "slots" else 0
    rng = jax.random.key(config.seed)
    facts: dict[str, Any] = {}
    if bundle is None:
        base = model_config(config.model)
        cfg = model_config(config.model, vocab_size=vocab.size, state_dim=slot_state, n_state_slots=vocab.n_state_slots if slot_state else 0,
                           state_slot_base=vocab.state_slot_base, max_len=max(base.max_len, need), dtype=dtype,
                           state_hidden=config.state_hidden if slot_state else 0, chunk_head=chunk_head)
        params = model_lib.init_params(cfg, rng)
    else:
        if bundle.state_dim != data.state_dim or bundle.action_dim != data.action_dim:
            raise InputError(
                f"the --init run has state dim {bundle.state_dim} and action dim {bundle.action_dim}, "
                f"this data {data.state_dim} and {data.action_dim}",
                hint="fine-tune on data of the same robot (or select matching --dims / --state-key)",
            )
        old = bundle.model_config
        cfg = replace(old, vocab_size=vocab.size, state_slot_base=vocab.state_slot_base, max_len=max(old.max_len, need),
                      dtype=dtype, chunk_head=chunk_head)
        params = _init_params_from(bundle, cfg, vocab, rng)
        facts = {"init": str(config.init), "init_template": bundle.template,
                 "new_words": [w for w in vocab.words if w not in bundle.vocab.index]}
    return Prepared(config, tok, episodes, data, cfg, params, m, facts, tables)


# ---------------------------------------------------------------------- main
def _resumed_word_rule(config: TrainConfig) -> str | None:
    """The instruction word rule of the checkpoint ``--resume`` continues (None: not resuming a checkpoint);
    checkpoints written before the rule was recorded used the ``ascii`` split."""
    if not config.resume or config.init or not config.out or not (Path(config.out) / "checkpoints").is_dir():
        return None
    store = CheckpointStore(Path(config.out))
    try:
        vocab = store.read_meta().get("vocab") or {}
    except ArtifactError:
        return None  # main() refuses a store without checkpoints in one line
    finally:
        store.close()
    return str(vocab.get("word_rule", "ascii")) if isinstance(vocab, dict) else None


def _same_vocab(stored: Any, vocab: Vocabulary) -> bool:
    """The checkpoint's vocabulary (its JSON, of any format) is ``vocab``."""
    try:
        return isinstance(stored, dict) and Vocabulary.from_json(stored) == vocab
    except (ArtifactError, KeyError, TypeError, ValueError):
        return False


def _check_resume_config(stored: dict[str, Any], config: TrainConfig) -> None:
    now = config.to_dict()
    default = TrainConfig().to_dict()  # an option a run's checkpoints predate counts as its default then
    diff = sorted(k for k in now if k != "resume" and stored.get(k, default[k]) != now[k])
    if diff:
        k = diff[0]
        raise ArtifactError(
            f"--resume: the run was started with {k} = {stored.get(k, default[k])!r}, now {now[k]!r}",
            hint="resume with the original options, or start a new run in another -o",
        )


def main(config: TrainConfig, on_progress: Callable[[Progress], None] | None = None,
         episodes: Any = None) -> TrainResult:
    """Train a policy as ``config`` says and write the run bundle to ``config.out`` (no argument parsing here).

    ``episodes``: ``config.data`` already opened (see :func:`prepare`)."""
    if not config.data or not config.out:
        raise InputError("a training config needs data and out")
    out = ensure_replaceable(config.out, RUN_DIR)  # before any work
    store_exists = (out / "checkpoints").is_dir()
    if config.resume and not store_exists:
        raise ArtifactError(f"--resume: {out} holds no checkpoints", hint="start the run without --resume")
    if not config.resume and out.exists() and any(out.iterdir()):
        import shutil

        shutil.rmtree(out)  # ensure_replaceable proved it is a run fasttok wrote
    t_start = time.perf_counter()
    prep = prepare(config, episodes)
    data, cfg, tok = prep.data, prep.model_config, prep.tokenizer
    total = config.total_steps
    if prep.tables is not None:
        from fasttok.policy.finish import GIVEN_TABLES_MIN_SHARE, tables_share

        share = tables_share(prep.tables, data)
        if share < GIVEN_TABLES_MIN_SHARE:
            note = (f"--tables B = {prep.tables.B} fits {share:.1%} of the training chunks (the longest takes "
                    f"{int(data.chunk_token_lengths().max())} tokens): the policy can never emit the others; "
                    "`fasttok build-dp --auto-B 0.99 --coverage DATA` builds tables that fit them")
            if on_progress is not None:  # the CLI prints it as a warning line
                on_progress(Progress(0, total, float("nan"), 0.0, 0.0, stage="warning", note=note))
            else:
                warnings.warn(note, UserWarning, stacklevel=2)
    mesh = data_mesh()
    n_dev = mesh.devices.size
    if config.batch_size % n_dev:
        raise InputError(f"--batch-size {config.batch_size} is not divisible by the {n_dev} devices",
                         hint=f"use a multiple of {n_dev}")
    start_pos = data.first_target()
    optimizer, train_step = _compiled(cfg, config.learning_rate, total, config.weight_decay, config.warmup_frac,
                                      config.clip_norm, config.ema, start_pos, float(config.chunk_loss))
    schedule = lr_schedule(config.learning_rate, total, config.warmup_frac)
    replicated = NamedSharding(mesh, PartitionSpec())
    state = init_state(prep.params, optimizer, mesh)
    out.mkdir(parents=True, exist_ok=True)
    store = CheckpointStore(out)
    meta = {"train": config.to_dict(), "tokenizer_sha256": tok.sha256, "model": cfg.to_dict(),
            "vocab": data.vocab.to_json()}
    metrics: list[dict[str, Any]] = []
    resumed_from = None
    if config.resume:
        stored = store.read_meta()
        check_tokenizer(stored.get("tokenizer_sha256"), tok.sha256, f"{out}/checkpoints")
        _check_resume_config(stored.get("train", {}), config)
        if not _same_vocab(stored.get("vocab"), data.vocab) or stored.get("model") != meta["model"]:
            raise ArtifactError("--resume: the data gives another vocabulary or model than the checkpoint's",
                                hint="resume on the same data, or start a new run")
        state, _ = store.restore(state, tok.sha256)
        state = jax.device_put(state, replicated)
        resumed_from = int(state.step)
        metrics = [m for m in _read_metrics(out) if m["step"] <= resumed_from]
    start = int(state.step)
    # rates exclude the first step (compilation): tokens and time are counted from its end
    tokens_done, t_loop, timed_from = 0, time.perf_counter(), start + 1
    loss = float("nan")
    try:
        for step in range(start, total):
            arrays = batch_arrays(data.sample(step, config.batch_size, config.seed))
            if arrays["loss_mask"][:, : start_pos + 1].any():  # the skipped positions never hold a target
                raise AssertionError(f"a loss target lies before position {start_pos + 1}")
            state, m = train_step(state, shard_batch(arrays, mesh))
            done = step + 1
            if done == timed_from:
                jax.block_until_ready(m["loss"])
                t_loop = time.perf_counter()
            else:
                tokens_done += int(arrays["valid"].sum())
            if done % config.log_every == 0 or done == total:
                loss = float(m["loss"])
                now = time.perf_counter()
                rate = tokens_done / max(now - t_loop, 1e-9)
                eta = (now - t_loop) / max(done - timed_from, 1) * (total - done)
                metrics.append({"step": done, "loss": loss, "accuracy": float(m["accuracy"]),
                                "grad_norm": float(m["grad_norm"]), "lr": float(schedule(step)),
                                "tokens_per_s": round(rate, 1), "elapsed_s": round(now - t_start, 3),
                                **({"chunk_mse": float(m["chunk_mse"])} if "chunk_mse" in m else {})})
                _write_metrics(out, metrics)
                if on_progress is not None:
                    on_progress(Progress(done, total, loss, rate, eta))
            if done % config.checkpoint_every == 0 or done == total:
                store.save(done, state, meta)
    except KeyboardInterrupt:
        store.save(int(state.step), state, meta)
        store.close()
        raise
    seconds_train = time.perf_counter() - t_loop
    if on_progress is not None:
        on_progress(Progress(total, total, loss, tokens_done / max(seconds_train, 1e-9), 0.0, stage="tables"))
    from fasttok.policy.finish import finish_run

    facts = finish_run(out, prep, state, metrics)
    store.close()
    return TrainResult(
        out=out, steps=total, final_loss=metrics[-1]["loss"] if metrics else loss, metrics=metrics,
        seconds=time.perf_counter() - t_start, tokens_per_s=tokens_done / max(seconds_train, 1e-9),
        B=int(facts["tables_B"]), n_windows=data.n_windows, n_params=cfg.n_params(), resumed_from=resumed_from,
        facts=facts,
    )


def _write_metrics(out: Path, metrics: list[dict[str, Any]]) -> None:
    write_bytes_atomic(out / "metrics.jsonl", "".join(json.dumps(m) + "\n" for m in metrics).encode())


def _read_metrics(out: Path) -> list[dict[str, Any]]:
    p = out / "metrics.jsonl"
    if not p.is_file():
        return []
    return [json.loads(line) for line in p.read_text().splitlines() if line.strip()]
