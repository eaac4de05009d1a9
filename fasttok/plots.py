"""Plots (matplotlib, Agg backend; imported only when a plot is asked for)."""

from __future__ import annotations

import io
from pathlib import Path
from typing import Sequence

from fasttok.artifacts import write_bytes_atomic
from fasttok.stats import TokenStats


def token_length_histogram(
    results: Sequence[TokenStats],
    path: str | Path,
    labels: Sequence[str] | None = None,
    budget: int | None = None,
) -> Path:
    """PNG histogram of token lengths per result, with p99 (and B, if given) marked.

    The paper's Figure 2a: how many tokens a chunk takes, and what B must cover.
    One panel per result, shared x axis. Written atomically.
    """
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    n = len(results)
    labels = list(labels) if labels else [f"{r.source} @ {r.horizon}" for r in results]
    fig, axes = plt.subplots(n, 1, figsize=(7.5, 2.6 * n + 0.6), sharex=True, squeeze=False)
    top = max((max(r.histogram) for r in results if r.histogram), default=1)
    for ax, r, label in zip(axes[:, 0], results, labels):
        xs = sorted(r.histogram)
        total = max(1, sum(r.histogram.values()))
        ax.bar(xs, [r.histogram[x] / total for x in xs], width=0.9, color="#4c72b0", label="chunks")
        p99 = r.suggested_B["0.99"]
        ax.axvline(p99, color="#dd8452", linestyle="--", linewidth=1.5, label=f"p99 = {p99} tokens")
        ax.axvline(r.token_length["mean"], color="#55a868", linestyle=":", linewidth=1.5,
                   label=f"mean = {r.token_length['mean']:.1f}")
        if budget is not None:
            ax.axvline(budget, color="#c44e52", linewidth=1.8, label=f"B = {budget} ({r.coverage(budget):.1%} covered)")
        ax.set_ylabel("share of chunks")
        ax.set_title(f"{label}: {r.n_chunks} chunks of {r.horizon_steps} steps × {r.action_dim} dims", fontsize=10)
        ax.legend(fontsize=8, loc="upper right")
        ax.set_xlim(0, top + 2)
    axes[-1, 0].set_xlabel("tokens per chunk")
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    path = Path(path)
    write_bytes_atomic(path, buf.getvalue())
    return path
