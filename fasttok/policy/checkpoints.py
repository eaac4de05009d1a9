"""Resumable training checkpoints (orbax) and the self-contained run bundle.

RUN directory (``fasttok finetune -o RUN``)::

    policy.json       format, kind, model and train configs, prompt spec, template, m, H, d, fps,
                      state dim, tokenizer sha256, tables B and coverage, provenance (written last)
    vocab.json        the :class:`~fasttok.policy.vocab.Vocabulary` (id map included)
    tokenizer/        a copy of the tokenizer directory
    norm_stats.json   {"actions": NormStats, "states": NormStats | null}
    params/           the EMA parameters (orbax PyTree checkpoint)
    constraints/      build-dp tables for m and d (``--tables`` copy, or built from the training data)
    metrics.jsonl     one JSON object per logged step (step, loss, lr, tokens_per_s, …)
    loss.png          the loss curve
    checkpoints/      resumable training state (orbax CheckpointManager: params, optimizer, EMA, step)

Every file is written atomically (orbax writes into a temporary directory and
renames it; JSON through :func:`fasttok.artifacts.write_json_atomic`), and
``policy.json`` last, so a directory holding it is complete. Loading refuses
a tokenizer other than the one recorded (sha256).
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fasttok.artifacts import (
    DirectoryKind,
    check_header,
    load_json_object,
    provenance,
    read_json_or_none,
    write_json_atomic,
)
from fasttok.errors import ArtifactError, MissingExtraError
from fasttok.normalize import NormStats
from fasttok.policy.config import ModelConfig, TrainConfig
from fasttok.policy.prompt import PromptSpec
from fasttok.policy.vocab import Vocabulary
from fasttok.state_features import StateFeatures, state_features

try:
    import jax
    import orbax.checkpoint as ocp
except ImportError as exc:  # pragma: no cover - depends on the environment
    raise MissingExtraError("policy", exc.name or "orbax.checkpoint") from exc

POLICY_FORMAT = 1
POLICY_KIND = "fasttok-policy"
RUN_ENTRIES = frozenset(
    {"policy.json", "vocab.json", "tokenizer", "norm_stats.json", "params", "constraints", "metrics.jsonl",
     "loss.png", "checkpoints"}
)


def _is_run(path: Path) -> bool:
    pj = read_json_or_none(path / "policy.json")
    return (isinstance(pj, dict) and pj.get("kind") == POLICY_KIND) or (path / "checkpoints").is_dir()


RUN_DIR = DirectoryKind("policy run", RUN_ENTRIES, _is_run)


# ---------------------------------------------------------------------- training checkpoints
class CheckpointStore:
    """The resumable state of one run: ``RUN/checkpoints/<step>/{state,meta}`` (keeps the last 2).

    ``meta`` holds the train config, the tokenizer sha256 and the model
    config; :meth:`restore` refuses a checkpoint made for another tokenizer.
    """

    def __init__(self, run_dir: str | Path, max_to_keep: int = 2) -> None:
        self.directory = Path(run_dir).absolute() / "checkpoints"
        options = ocp.CheckpointManagerOptions(max_to_keep=max_to_keep, enable_async_checkpointing=False, create=True)
        self.manager = ocp.CheckpointManager(self.directory, options=options, item_names=("state", "meta"))

    def latest_step(self) -> int | None:
        return self.manager.latest_step()

    def save(self, step: int, state: Any, meta: dict[str, Any]) -> None:
        self.manager.save(
            int(step),
            args=ocp.args.Composite(state=ocp.args.StandardSave(state), meta=ocp.args.JsonSave(meta)),
            force=True,
        )
        self.manager.wait_until_finished()

    def read_meta(self, step: int | None = None) -> dict[str, Any]:
        step = self.latest_step() if step is None else step
        if step is None:
            raise ArtifactError(f"{self.directory} holds no checkpoint", hint="start the run without --resume")
        got = self.manager.restore(step, args=ocp.args.Composite(meta=ocp.args.JsonRestore()))
        return dict(got["meta"])

    def restore(self, abstract_state: Any, tokenizer_sha256: str, step: int | None = None) -> tuple[Any, dict[str, Any]]:
        """(state shaped like ``abstract_state``, meta) of ``step`` (default: the latest)."""
        step = self.latest_step() if step is None else step
        meta = self.read_meta(step)
        check_tokenizer(meta.get("tokenizer_sha256"), tokenizer_sha256, f"checkpoint {self.directory / str(step)}")
        got = self.manager.restore(step, args=ocp.args.Composite(state=ocp.args.StandardRestore(abstract_state)))
        return got["state"], meta

    def close(self) -> None:
        self.manager.close()


def check_tokenizer(have: str | None, want: str, where: str) -> None:
    """ArtifactError unless the recorded tokenizer sha256 ``have`` equals ``want``."""
    if have != want:
        raise ArtifactError(
            f"{where} was trained with tokenizer sha256 {str(have)[:12]}…, not with this tokenizer ({want[:12]}…)",
            hint="pass the --tokenizer the run was trained with",
        )


def save_params(directory: str | Path, params: Any) -> None:
    """Write a parameter tree as an orbax PyTree checkpoint (atomic: temporary directory, then rename)."""
    directory = Path(directory).absolute()
    if directory.exists():
        shutil.rmtree(directory)
    with ocp.StandardCheckpointer() as ckpt:
        ckpt.save(directory, jax.device_get(params))
        ckpt.wait_until_finished()


def load_params(directory: str | Path) -> Any:
    """A parameter tree saved by :func:`save_params` (numpy arrays on the host)."""
    directory = Path(directory).absolute()
    if not directory.is_dir():
        raise ArtifactError(f"{directory} is missing", hint="the run bundle is incomplete; retrain or copy it whole")
    with ocp.StandardCheckpointer() as ckpt:
        return jax.device_get(ckpt.restore(directory))


# ---------------------------------------------------------------------- the bundle
@dataclass
class Bundle:
    """A loaded run: everything needed to deploy the policy."""

    path: Path
    policy: dict[str, Any]
    model_config: ModelConfig
    train_config: TrainConfig
    spec: PromptSpec
    vocab: Vocabulary
    tokenizer: Any
    action_stats: NormStats
    state_stats: NormStats | None
    params: Any
    tables: Any

    @property
    def template(self) -> str:
        return str(self.policy["template"])

    @property
    def horizon_steps(self) -> int:
        """m (realfast) or H (fast): the steps of one decoded chunk."""
        return int(self.policy["horizon_steps"])

    @property
    def window_steps(self) -> int:
        return int(self.policy["window_steps"])

    @property
    def action_dim(self) -> int:
        return int(self.policy["action_dim"])

    @property
    def state_dim(self) -> int:
        """Dimension of the state features the model reads (after :attr:`state_features`)."""
        return int(self.policy["state_dim"])

    @property
    def state_features(self) -> StateFeatures:
        """The feature map from the robot's state to the model's (``raw`` for runs written before it was kept)."""
        return state_features(str(self.policy.get("state_features") or "raw"))

    @property
    def input_state_dim(self) -> int:
        """Dimension of the robot's state vector a caller passes (0: a state-free policy)."""
        f = self.state_features
        return self.state_dim if f.is_raw or not self.state_dim else int(f.in_dim or 0)

    @property
    def fps(self) -> float | None:
        return self.policy.get("fps")


def write_bundle(
    run_dir: str | Path,
    *,
    model_config: ModelConfig,
    train_config: TrainConfig,
    spec: PromptSpec,
    vocab: Vocabulary,
    tokenizer: Any,
    action_stats: NormStats,
    state_stats: NormStats | None,
    ema_params: Any,
    tables: Any,
    facts: dict[str, Any],
) -> Path:
    """Write the bundle files into ``run_dir`` (metrics/loss/checkpoints are written by training); policy.json last."""
    run = Path(run_dir)
    run.mkdir(parents=True, exist_ok=True)
    write_json_atomic(run / "vocab.json", vocab.to_json())
    tokenizer.with_config().save(run / "tokenizer")  # a copy: saving never changes the caller's tokenizer
    write_json_atomic(run / "norm_stats.json", {
        "actions": action_stats.to_dict(),
        "states": None if state_stats is None else state_stats.to_dict(),
        "action_norm_source": facts.get("action_norm_source"),
    })
    save_params(run / "params", ema_params)
    tables.save(run / "constraints")
    policy = {
        "format": POLICY_FORMAT,
        "kind": POLICY_KIND,
        "template": spec.template,
        "horizon_steps": facts["horizon_steps"],
        "window_steps": facts["window_steps"],
        "action_dim": facts["action_dim"],
        "state_dim": spec.state_dim,
        "fps": facts.get("fps"),
        "tokenizer_sha256": tokenizer.sha256,
        "model": model_config.to_dict(),
        "train": train_config.to_dict(),
        "prompt": {"template": spec.template, "state_format": spec.state_format, "state_dim": spec.state_dim,
                   "max_task_tokens": spec.max_task_tokens, "max_chunk_tokens": spec.max_chunk_tokens},
        "tables": {"B": int(tables.B), "mode": tables.mode, "source": facts.get("tables_source")},
        "params": "EMA",
        **{k: v for k, v in facts.items() if k not in ("horizon_steps", "window_steps", "action_dim", "fps")},
        **provenance(),
    }
    write_json_atomic(run / "policy.json", policy)
    return run


def load_bundle(path: str | Path, *, tokenizer_sha256: str | None = None) -> Bundle:
    """Load a RUN directory; refuses another format, an incomplete bundle, or (given) another tokenizer."""
    from fasttok.constraints import ConstraintTables
    from fasttok.tokenizer import FastTokenizer

    run = Path(path)
    if not (run / "policy.json").is_file():
        hint = "training did not finish; rerun with --resume" if (run / "checkpoints").is_dir() else "train one with `fasttok finetune -o RUN`"
        raise ArtifactError(f"{run} is not a policy run (no policy.json)", hint=hint)
    policy = load_json_object(run / "policy.json")
    check_header(policy, kind=POLICY_KIND, format_version=POLICY_FORMAT, tokenizer_sha256=None, where=str(run))
    tok = FastTokenizer.load(run / "tokenizer")
    check_tokenizer(policy.get("tokenizer_sha256"), tok.sha256, f"{run}/tokenizer")
    if tokenizer_sha256 is not None:
        check_tokenizer(policy.get("tokenizer_sha256"), tokenizer_sha256, str(run))
    vocab = Vocabulary.from_json(load_json_object(run / "vocab.json"), where=str(run / "vocab.json"))
    norm = load_json_object(run / "norm_stats.json")
    action_stats = NormStats.from_dict(norm["actions"], where=f"{run}/norm_stats.json actions")
    state_stats = None if norm.get("states") is None else NormStats.from_dict(norm["states"], where=f"{run}/norm_stats.json states")
    p = policy["prompt"]
    spec = PromptSpec(template=p["template"], state_format=p["state_format"], state_dim=int(p["state_dim"]),
                      max_task_tokens=int(p["max_task_tokens"]), max_chunk_tokens=int(p["max_chunk_tokens"]))
    tables = ConstraintTables.load(run / "constraints", tokenizer=tok)
    return Bundle(
        path=run, policy=policy, model_config=ModelConfig.from_dict(policy["model"], where=f"{run}/policy.json model"),
        train_config=TrainConfig.from_dict(policy["train"], where=f"{run}/policy.json train"), spec=spec, vocab=vocab,
        tokenizer=tok, action_stats=action_stats, state_stats=state_stats, params=load_params(run / "params"),
        tables=tables,
    )
