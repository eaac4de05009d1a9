"""Plots (matplotlib, Agg backend; imported only when a plot is asked for).

The format follows the file's extension: ``.png``, ``.svg`` or ``.pdf``
(anything else is refused). Every plot carries the marker ``fasttok-plot`` in
its metadata (PNG: a ``fasttok`` text chunk; SVG: ``dc:description``; PDF:
the ``Subject`` entry), so fasttok recognizes its own plots and replaces only
those (:data:`PLOT_FILE`, checked by :func:`fasttok.outputs.check_output`).
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Sequence

from fasttok.artifacts import write_bytes_atomic
from fasttok.errors import InputError
from fasttok.outputs import FileKind, file_holds
from fasttok.stats import TokenStats

PLOT_FORMATS = {".png": "png", ".svg": "svg", ".pdf": "pdf"}
PLOT_MARKER = "fasttok-plot"
_METADATA_KEY = {"png": "fasttok", "svg": "Description", "pdf": "Subject"}


def plot_format(path: str | Path, option: str = "--plot") -> str:
    """``png``, ``svg`` or ``pdf`` from ``path``'s extension; InputError for any other."""
    fmt = PLOT_FORMATS.get(Path(path).suffix.lower())
    if fmt is None:
        raise InputError(f"{option} {path}: the format follows the extension, which must be .png, .svg or .pdf",
                         hint="e.g. --plot lengths.png")
    return fmt


def is_fasttok_plot(path: Path) -> bool:
    """True when ``path`` is a plot fasttok wrote (its metadata holds the ``fasttok-plot`` marker)."""
    return Path(path).suffix.lower() in PLOT_FORMATS and file_holds(Path(path), PLOT_MARKER.encode())


PLOT_FILE = FileKind(what="plot written by fasttok", is_ours=is_fasttok_plot)


def token_length_histogram(
    results: Sequence[TokenStats],
    path: str | Path,
    labels: Sequence[str] | None = None,
    budget: int | None = None,
    tokenizer: str | None = None,
) -> Path:
    """Histogram (PNG, SVG or PDF by ``path``'s extension) of token lengths per result, with the mean, p99 and B (if given) marked.

    The paper's Figure 2a: how many tokens a chunk takes, and what B must
    cover. One panel per result, shared x axis. A budget line sits at the
    bin edge B + ½, so the bars left of it are the covered chunks. Written
    atomically.
    """
    fmt = plot_format(path)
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
    from fasttok import __version__

    marker = f"{PLOT_MARKER} (fasttok {__version__})"
    fig.savefig(buf, format=fmt, dpi=110, bbox_inches="tight", metadata={_METADATA_KEY[fmt]: marker})
    plt.close(fig)
    path = Path(path)
    write_bytes_atomic(path, buf.getvalue())
    return path
