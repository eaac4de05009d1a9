"""The end of a training run: constraint tables, the loss curve, and the bundle files (numpy + matplotlib).

Tables: ``--tables DIR`` (checked up front by :func:`load_given_tables`
against the tokenizer, m and d) are copied into the run; otherwise they are
built with :func:`fasttok.constraints.build_tables` for the chunk horizon
(m for realfast, H for fast) and d, with the smallest B that covers
``coverage`` (99 %) of the training data's chunks
(:func:`fasttok.constraints.coverage.token_lengths` with the run's action
normalization), raised to the smallest feasible B if needed.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np

from fasttok.artifacts import write_bytes_atomic
from fasttok.errors import ArtifactError

GIVEN_TABLES_MIN_SHARE = 0.95
"""``--tables`` whose B fits fewer of the training chunks than this are trained with a warning."""


def tables_share(tables: Any, data: Any) -> float:
    """Share of the training data's clean chunks whose token count is within ``tables.B``."""
    lengths = data.chunk_token_lengths()
    return float(np.mean(lengths <= int(tables.B))) if lengths.size else 1.0


def load_given_tables(path: str | Path, tok: Any, horizon_steps: int, action_dim: int):
    """``--tables DIR`` loaded and checked: this tokenizer, chunk horizon m (or H) and action dim d."""
    from fasttok.constraints import ConstraintTables

    tables = ConstraintTables.load(path, tokenizer=tok)
    if tables.horizon_steps != horizon_steps or tables.action_dim != action_dim:
        raise ArtifactError(
            f"--tables {path} were built for m = {tables.horizon_steps} steps and d = {tables.action_dim}, "
            f"this run needs m = {horizon_steps} and d = {action_dim}",
            hint=f"rebuild them with `fasttok build-dp --horizon {horizon_steps}steps` on this data, or drop --tables",
        )
    return tables


def build_run_tables(tok: Any, episodes: Any, horizon_steps: int, action_dim: int, action_stats: Any, coverage: float):
    """(tables, coverage report) for the training data: B covers ``coverage`` of its chunks (at least the feasible minimum)."""
    from fasttok.constraints import build_tables
    from fasttok.constraints.coverage import token_lengths

    report = token_lengths(tok, episodes, horizon_steps, action_dim=action_dim, norm_stats=action_stats)
    B = max(1, report.smallest_B(coverage))
    extra = {"coverage_target": coverage, "coverage_source": str(getattr(episodes, "source", ""))}
    tables = build_tables(tok, B=B, horizon_steps=horizon_steps, action_dim=action_dim, allow_infeasible=True,
                          manifest_extra=extra)
    if not tables.feasible():
        smallest = tables.min_B()
        if smallest is None:  # no B at all (was a TypeError from int(None))
            from fasttok.constraints.tables import InfeasibleBError

            raise InfeasibleBError(B, tables.C, tables.mode, None)
        B = smallest
        tables = build_tables(tok, B=B, horizon_steps=horizon_steps, action_dim=action_dim, manifest_extra=extra)
    return tables, report


def loss_curve(metrics: list[dict[str, Any]], path: str | Path, title: str = "") -> Path:
    """PNG of loss against step (log scale), written atomically."""
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    steps = [m["step"] for m in metrics]
    losses = [m["loss"] for m in metrics]
    fig, ax = plt.subplots(figsize=(7, 3.6))
    ax.plot(steps, losses, color="#4c72b0", linewidth=1.4, label="training loss (target tokens)")
    ax.set_xlabel("step")
    ax.set_ylabel("cross-entropy (nats/token)")
    if losses and min(losses) > 0:
        ax.set_yscale("log")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    if title:
        ax.set_title(title, fontsize=10)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    write_bytes_atomic(path, buf.getvalue())
    return Path(path)


def finish_run(out: Path, prep: Any, state: Any, metrics: list[dict[str, Any]]) -> dict[str, Any]:
    """Tables, loss.png and the bundle (EMA parameters); returns the facts recorded in policy.json."""
    from fasttok.policy.checkpoints import write_bundle

    cfg, data, tok = prep.config, prep.data, prep.tokenizer
    m, d = prep.horizon_steps, data.action_dim
    if prep.tables is not None:
        tables, source, share = prep.tables, f"--tables {cfg.tables}", tables_share(prep.tables, data)
    else:
        tables, report = build_run_tables(tok, prep.episodes, m, d, data.action_stats, cfg.coverage)
        source, share = f"built from the training data ({cfg.coverage:.0%} of chunks)", report.share(tables.B)
    if metrics:
        loss_curve(metrics, out / "loss.png", title=f"{cfg.name} {cfg.template} m={m} on {Path(cfg.data).name}")
    facts = {
        "horizon_steps": m,
        "window_steps": 2 * m if cfg.template == "realfast" else m,
        "action_dim": d,
        "fps": data.fps,
        "tables_B": int(tables.B),
        "tables_source": source,
        "tables_share_within_B": share,
        "n_windows": data.n_windows,
        "n_episodes": data.n_episodes,
        "instructions": sorted({t for t in data.task_texts if t}),
        "steps": int(state.step),
        "final_loss": metrics[-1]["loss"] if metrics else None,
        "action_norm_source": data.action_norm_source,
        "state_features": data.state_features,
        "state_shift_m": data.report.get("state_shift_m", 0.0),
        "data_report": data.report,
        "prefix_noise": {"mode": data.noise.mode, "prob": data.noise.prob, "std": data.noise.std,
                         "n_freqs": data.noise.n_freqs},
        "source": str(cfg.data),
        **prep.init_facts,
    }
    write_bundle(out, model_config=prep.model_config, train_config=cfg, spec=data.spec, vocab=data.vocab,
                 tokenizer=tok, action_stats=data.action_stats, state_stats=data.state_stats,
                 ema_params=state.ema, tables=tables, facts=facts)
    return facts
