"""``fasttok inspect TOKENIZER IDS…``: the bytes, C_v and coefficients of token ids."""

from __future__ import annotations

from typing import List

import typer
from rich.table import Table

from fasttok.bytelevel import is_continuation
from fasttok.errors import InputError
from fasttok_cli import console
from fasttok_cli.common import TOKENIZER_HELP, load_tokenizer


def describe_id(tok, token_id: int) -> dict:
    """One id: raw bytes, their UTF-8 roles, C_v, complete coefficients it carries."""
    raw = tok.id_bytes()[token_id]
    roles = []
    for b in raw:
        if is_continuation(b):
            roles.append("cont")
        elif b < 0x80:
            roles.append("ascii")
        elif 0xC0 <= b <= 0xDF:
            roles.append("lead2")
        elif 0xE0 <= b <= 0xEF:
            roles.append("lead3")
        elif 0xF0 <= b <= 0xF7:
            roles.append("lead4")
        else:
            roles.append("invalid")
    dead = bool(token_id in set(tok.dead_ids().tolist()))
    return {
        "id": token_id,
        "bytes_hex": raw.hex(" "),
        "byte_roles": roles,
        "C_v": sum(1 for b in raw if not is_continuation(b)),
        "coefficients": list(tok.token_coefficients(token_id)),
        "dead": dead,
    }


def char_groups(roles: list[str]) -> list[str]:
    """Byte roles → one label per UTF-8 piece: ``ascii``, ``2-byte char``, ``lead of a 2-byte char``
    (completed by the next token), ``cont`` (completes the previous token's character)."""
    out: list[str] = []
    i = 0
    while i < len(roles):
        role = roles[i]
        if role.startswith("lead"):
            need = int(role[-1]) - 1
            j = i + 1
            while j < len(roles) and j - i <= need and roles[j] == "cont":
                j += 1
            out.append(f"{need + 1}-byte char" if j - i == need + 1 else f"lead of a {need + 1}-byte char")
            i = j
        else:
            out.append(role)
            i += 1
    return out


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
        for i in ids:
            if not 0 <= i < tok.vocab_size:
                raise InputError(f"token id {i} is outside the vocab [0, {tok.vocab_size})")
        rows = [describe_id(tok, i) for i in ids]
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
