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
    tokenizer: str | None = None,
) -> Path:
    """PNG histogram of token lengths per result, with the mean, p99 and B (if given) marked.

    The paper's Figure 2a: how many tokens a chunk takes, and what B must
    cover. One panel per result, shared x axis. A budget line sits at the
    bin edge B + ½, so the bars left of it are the covered chunks. Written
    atomically.
    """
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    n = len(results)
    labels = list(labels) if labels else [f"{r.source} @ {r.horizon}" for r in results]
    fig, axes = plt.subplots(n, 1, figsize=(8.5, 2.5 * n + 0.9), sharex=True, squeeze=False)
    lows = [min(r.histogram) for r in results if r.histogram]
    highs = [max(r.histogram) for r in results if r.histogram]
    lo = max(0, min(lows, default=0) - 2)
    hi = max(highs + ([budget] if budget else []), default=1) + 2
    for ax, r, label in zip(axes[:, 0], results, labels):
        xs = sorted(r.histogram)
        total = max(1, sum(r.histogram.values()))
        ax.bar(xs, [r.histogram[x] / total for x in xs], width=0.9, color="#4c72b0", label="share of chunks")
        p99 = r.suggested_B["0.99"]
        if p99 is not None:
            ax.axvline(p99 + 0.5, color="#dd8452", linestyle="--", linewidth=1.5,
                       label=f"p99: {p99} tokens cover 99 %")
        ax.axvline(r.token_length["mean"], color="#55a868", linestyle=":", linewidth=1.5,
                   label=f"mean {r.token_length['mean']:.1f} tokens")
        if budget is not None:
            ax.axvline(budget + 0.5, color="#c44e52", linewidth=1.8,
                       label=f"B = {budget}: {r.coverage(budget):.1%} of chunks fit")
        ax.set_ylabel("share of chunks")
        ax.set_title(f"{label}: {r.n_chunks} chunks of {r.horizon_steps} steps × {r.action_dim} dims", fontsize=10)
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
        ax.set_xlim(lo, hi)
    axes[-1, 0].set_xlabel("tokens per chunk")
    if tokenizer:
        fig.suptitle(f"token lengths with {tokenizer}", fontsize=11)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    path = Path(path)
    write_bytes_atomic(path, buf.getvalue())
    return path
