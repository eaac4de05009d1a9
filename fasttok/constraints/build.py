"""Building :class:`~fasttok.constraints.tables.ConstraintTables` for a tokenizer, horizon and budget.

The capacity DP (:mod:`~fasttok.constraints.capacity`) and the UTF-8 range
automaton (:mod:`~fasttok.constraints.automaton`) are computed here, over
m = horizon steps (control steps, not seconds), d action dims and B tokens,
and put together with the manifest that the artifact carries.
"""

from __future__ import annotations

import time
from typing import Any

from fasttok.artifacts import provenance
from fasttok.constraints.automaton import Utf8RangeAutomaton, finish_steps, finish_table
from fasttok.constraints.capacity import build_dp_table, min_tokens_capacity, token_bytes
from fasttok.constraints.tables import CONSTRAINTS_FORMAT, CONSTRAINTS_KIND, MODES, ConstraintTables, InfeasibleBError
from fasttok.errors import InputError


def code_range(tok, horizon_steps: int) -> tuple[int, int]:
    """Allowed characters' code points [a, b] = coef_range(H) − min_token (the one range shared with decode)."""
    lo, hi = tok.coef_range(horizon_steps)
    return max(0, lo - tok.min_token), max(0, hi - tok.min_token)


def build_tables(
    tok,
    *,
    B: int,
    horizon_steps: int,
    action_dim: int,
    mode: str = "exact",
    allow_infeasible: bool = False,
    manifest_extra: dict[str, Any] | None = None,
) -> ConstraintTables:
    """Build both modes' tables for ``tok`` at m = ``horizon_steps``, d = ``action_dim``, budget B tokens.

    Raises :class:`InfeasibleBError` (with the smallest feasible B) when no
    sequence of ≤ B tokens fills C = m·d in ``mode``, unless ``allow_infeasible``.
    """
    if mode not in MODES:
        raise InputError(f"unknown constraint mode '{mode}'", hint="use exact or capacity")
    for name, value in (("B", B), ("horizon", horizon_steps), ("action dim", action_dim)):
        if int(value) <= 0:
            raise InputError(f"{name} must be positive, got {value}")
    B, m, d = int(B), int(horizon_steps), int(action_dim)
    C = m * d
    t0 = time.perf_counter()
    raw = token_bytes(tok)
    C_v = tok.capacity_per_id()
    T_DP = build_dp_table(C_v, B, C)
    t_dp = time.perf_counter() - t0
    a, b = code_range(tok, m)
    auto = Utf8RangeAutomaton.build(a, b)
    nxt = auto.compile_tokens(raw)
    s = auto.n_states
    dist = finish_steps(nxt, C_v, C, idle=auto.idle, dead=auto.dead, max_steps=s * (C + 1) + 1)
    F = finish_table(dist, B)
    t_all = time.perf_counter() - t0
    min_exact = None if dist[auto.idle, C] < 0 else int(dist[auto.idle, C])
    min_cap = min_tokens_capacity(C_v, C)
    lo, hi = tok.coef_range(m)
    manifest: dict[str, Any] = {
        "format": CONSTRAINTS_FORMAT,
        "kind": CONSTRAINTS_KIND,
        "mode": mode,
        "B": B,
        "C": C,
        "horizon_steps": m,
        "action_dim": d,
        "vocab_size": int(C_v.shape[0]),
        "tokenizer_sha256": tok.sha256,
        "scale": tok.scale,
        "min_token": int(tok.min_token),
        "tokenizer_config": {"time_horizon": tok.time_horizon, "action_dim": tok.action_dim},
        "coef_range": [int(lo), int(hi)],
        "code_point_range": [int(a), int(b)],
        "min_B": {"exact": min_exact, "capacity": min_cap},
        "feasible": {"exact": bool(F[B, auto.idle, C]), "capacity": bool(T_DP[B, C])},
        "automaton": {"n_states": s, "states": auto.describe()},
        "n_ids_never_valid": int((nxt == auto.dead).all(axis=1).sum()),
        "build_time_s": {"capacity": round(t_dp, 6), "total": round(t_all, 6)},
        **provenance(),
    }
    if manifest_extra:
        manifest.update(manifest_extra)
    tables = ConstraintTables(
        mode=mode,
        B=B,
        C=C,
        horizon_steps=m,
        action_dim=d,
        C_v=C_v,
        T_DP=T_DP,
        next_state=nxt,
        finish=F,
        min_tokens=dist,
        pending=auto.pending,
        manifest=manifest,
    )
    if not allow_infeasible and not tables.feasible():
        raise InfeasibleBError(B, C, mode, tables.min_B())
    return tables
