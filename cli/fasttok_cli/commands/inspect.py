"""``fasttok inspect TOKENIZER IDS…``: the bytes, C_v and coefficients of token ids."""

from __future__ import annotations

from typing import List

import typer
from rich.table import Table

from fasttok.tokenizer.vocab import char_groups
from fasttok_cli import console
from fasttok_cli.common import TOKENIZER_HELP, load_tokenizer


def register(app: typer.Typer) -> None:
    @app.command("inspect")
    def inspect_cmd(
        tokenizer: str = typer.Argument(..., help=TOKENIZER_HELP),
        ids: List[int] = typer.Argument(..., help="Token ids to show."),
        json_out: bool = typer.Option(False, "--json", help="JSON on stdout: one result per id (docs/json.md)."),
    ) -> None:
        """Show the bytes, C_v and coefficients of token ids.

        Shows each token id's bytes (hex, with UTF-8 roles), its C_v, and the
        quantized DCT coefficients it carries completely (partial characters are
        completed by neighbouring tokens)."""
        tok = load_tokenizer(tokenizer)
        rows = [tok.describe_id(i) for i in ids]
        if json_out:
            console.emit_results(rows, tokenizer_sha256=tok.sha256)
            return
        t = Table()
        def runs(items: list) -> str:
            out, i = [], 0
            while i < len(items):
                j = i
                while j < len(items) and items[j] == items[i]:
                    j += 1
                out.append(f"{items[i]}" + (f"×{j - i}" if j - i > 1 else ""))
                i = j
            return " ".join(out)

        for col in ("id", "bytes", "roles", "C_v", "coefficients", "dead"):
            t.add_column(col, overflow="fold")
        for r in rows:
            hexes = r["bytes_hex"].split()
            shown = " ".join(hexes[:12]) + (f" … ({len(hexes)} bytes)" if len(hexes) > 12 else "")
            t.add_row(str(r["id"]), shown, runs(char_groups(r["byte_roles"])), str(r["C_v"]), runs(r["coefficients"]),
                      "yes" if r["dead"] else "")
        console.print_table(t)
