"""Constrained-decoding tables (numpy only; no JAX here).

* :mod:`~fasttok.constraints.capacity`: C_v, the paper's T_DP, the smallest feasible B.
* :mod:`~fasttok.constraints.automaton`: the exact UTF-8 × coefficient-range automaton.
* :mod:`~fasttok.constraints.tables`: :class:`ConstraintTables` (save, load, masks).
* :mod:`~fasttok.constraints.build`: :func:`build_tables` (capacity DP + automaton → tables).
* :mod:`~fasttok.constraints.coverage`: share of real chunks whose encoding fits in B tokens.
* :mod:`~fasttok.constraints.latency`: latency profiles and the choice of B from them.
* :mod:`~fasttok.constraints.budget`: :class:`BudgetSpec`, the one rule for (m, d, B) and the control period.

JAX versions of the masks live in :mod:`fasttok.policy.constraints_jax`.
"""

from fasttok.constraints.automaton import Utf8RangeAutomaton, allowed_code_points, finish_steps, finish_table
from fasttok.constraints.budget import BudgetRequest, BudgetSpec, resolve_budget
from fasttok.constraints.build import build_tables, code_range
from fasttok.constraints.capacity import (
    build_dp_table,
    capacity_from_bytes,
    capacity_per_id,
    min_tokens_capacity,
    token_bytes,
)
from fasttok.constraints.tables import (
    CONSTRAINTS_FORMAT,
    CONSTRAINTS_KIND,
    MODES,
    ConstraintTables,
    DecodeState,
    InfeasibleBError,
)

__all__ = [
    "BudgetRequest",
    "BudgetSpec",
    "CONSTRAINTS_FORMAT",
    "CONSTRAINTS_KIND",
    "MODES",
    "ConstraintTables",
    "DecodeState",
    "InfeasibleBError",
    "Utf8RangeAutomaton",
    "allowed_code_points",
    "build_dp_table",
    "build_tables",
    "capacity_from_bytes",
    "capacity_per_id",
    "code_range",
    "finish_steps",
    "finish_table",
    "min_tokens_capacity",
    "resolve_budget",
    "token_bytes",
]
