"""``fasttok info TOKENIZER``: what a tokenizer is and what its ids carry."""

from __future__ import annotations

from typing import Optional

import numpy as np
import typer
from rich.markup import escape
from rich.table import Table

from fasttok_cli import console
from fasttok_cli.common import TOKENIZER_HELP, load_tokenizer, require_positive


def tokenizer_info(tok, horizon_steps: int | None) -> dict:
    """JSON-ready facts: hash, scale, range, vocab, dead ids, C_v histogram."""
    cv = tok.capacity_per_id()
    dead = tok.dead_ids()
    hist = np.bincount(cv)
    info = tok.describe()
    h = horizon_steps if horizon_steps is not None else tok.time_horizon
    info["horizon_steps"] = h
    if tok.max_token is not None:
        info["coef_range"] = list(tok.coef_range())
        info["coef_range_rule"] = "[max(min_token, min_coefficient), max_token] from processor_config.json"
    elif h is not None:
        info["coef_range"] = list(tok.coef_range(h))
        info["coef_range_rule"] = f"|q| <= round(scale*sqrt(H)) at H={h}, and q >= min_token"
    else:
        info["coef_range"] = None
        info["coef_range_rule"] = "depends on the horizon H: |q| <= round(scale*sqrt(H)), q >= min_token (pass --horizon-steps)"
        info["coef_range_examples"] = {str(x): list(tok.coef_range(x)) for x in (4, 6, 10, 15, 20, 50)}
    info["dead_ids"] = dead.tolist()
    info["C_v_histogram"] = {str(k): int(v) for k, v in enumerate(hist) if v}
    info["max_C_v"] = int(cv.max()) if cv.size else 0
    return info


def register(app: typer.Typer) -> None:
    @app.command("info")
    def info_cmd(
        tokenizer: str = typer.Argument("fast-plus", help=TOKENIZER_HELP),
        horizon_steps: Optional[int] = typer.Option(
            None, "--horizon-steps", help="Horizon H in steps for the coefficient range (FAST+ has none of its own)."
        ),
        json_out: bool = typer.Option(False, "--json", help="One JSON object on stdout (fields: docs/json.md)."),
    ) -> None:
        """Show what a tokenizer is: hash, scale, range, vocab, dead ids, C_v, BPE engine.

        Shows a tokenizer's sha256, scale, min_token, coefficient range, vocab size,
        dead ids, the histogram of C_v (coefficients each id contributes: its bytes
        that are not UTF-8 continuation bytes) and the BPE engine it encodes with
        (tiktoken where it gives the same ids as HF tokenizers, else HF, with why)."""
        require_positive("--horizon-steps", horizon_steps, hint="the horizon H in control steps, e.g. --horizon-steps 10")
        tok = load_tokenizer(tokenizer)
        info = tokenizer_info(tok, horizon_steps)
        if json_out:
            console.emit_json(info)
            return
        t = Table(title=f"tokenizer {info['path'] or tokenizer}", show_header=False)
        t.add_column("key", style="bold", no_wrap=True)
        t.add_column("value", overflow="fold")
        for key in ("sha256", "scale", "min_token", "max_token", "vocab_size", "time_horizon", "action_dim"):
            t.add_row(key, str(info[key]))
        t.add_row("coef_range", escape(f"{info['coef_range']}  ({info['coef_range_rule']})"))
        if "coef_range_examples" in info:
            t.add_row("", escape(", ".join(f"H={k}: {v}" for k, v in info["coef_range_examples"].items())))
        t.add_row("dead ids", f"{len(info['dead_ids'])}" + (f": {info['dead_ids'][:20]}" if info["dead_ids"] else ""))
        t.add_row("norm stats", "yes" if info["has_norm_stats"] else "no")
        t.add_row("BPE engine", info["engine"] + (escape(f"  ({info['engine_reason']})") if info["engine_reason"] else ""))
        t.add_row("C_v histogram", ", ".join(f"{k}: {v}" for k, v in info["C_v_histogram"].items()))
        console.print_table(t)
