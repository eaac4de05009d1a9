"""Shape-annotated array aliases used in fasttok's public signatures.

Each alias is ``Annotated[array type, "shape", "dtype and units"]``, in the
spirit of jaxtyping's ``Float[np.ndarray, "N H d"]`` but with no dependency:
type checkers see the plain array type, readers (and ``help()``, and
``typing.get_type_hints(f, include_extras=True)``) see the shape. Axis names:

* ``T``: control steps of one episode; ``H``: steps of one chunk (the
  horizon, in steps, not seconds); ``d``: action dimensions; ``N``: chunks
  in a batch; ``n``: trajectories decoded side by side; ``V``: vocabulary
  size; ``...``: any leading axes.
* JAX (``fasttok.policy``): ``B`` prompts in a batch, ``P``/``T`` prompt
  tokens, ``S`` state dimensions. JAX aliases are ``Any`` to type checkers,
  so this module never imports JAX.

Use :func:`shape_of` to read an alias's shape string (tests and docs do).
"""

from __future__ import annotations

from typing import Annotated, Any, get_args

import numpy as np

# --- actions (numpy) -------------------------------------------------------------------------------------------
Actions = Annotated[np.ndarray, "T d", "float, robot units: one episode"]
ActionWindows = Annotated[np.ndarray, "N H d", "float, robot units: every window of an episode"]
RobotUnits = Annotated[np.ndarray, "... d", "float, robot units"]
Normalized = Annotated[np.ndarray, "... d", "float in [-1, 1]"]
Chunks = Annotated[np.ndarray, "N H d", "float in [-1, 1] (a single (H, d) chunk is accepted too)"]
Coefficients = Annotated[np.ndarray, "N H d", "int64 quantized DCT coefficients"]
DimStat = Annotated[np.ndarray, "d", "float64, one value per action dimension"]

# --- tokens and decoding (numpy) -------------------------------------------------------------------------------
TokenIds = list[list[int]]  # N sequences of token ids, one per chunk (ragged)
TokenBatch = Annotated[np.ndarray, "n", "int token id per trajectory"]
RowMask = Annotated[np.ndarray, "n", "bool per trajectory"]
Logits = Annotated[np.ndarray, "n V", "float logits per trajectory"]
VocabMask = Annotated[np.ndarray, "n V", "bool: token ids each trajectory may emit"]

# --- JAX (fasttok.policy; Any to type checkers) ----------------------------------------------------------------
JaxTokens = Annotated[Any, "B T", "int32 jax.Array of model token ids"]
JaxMask = Annotated[Any, "B T", "bool or int32 jax.Array"]
JaxState = Annotated[Any, "B S", "float jax.Array of normalized robot state"]
JaxLogits = Annotated[Any, "B T V", "float32 jax.Array"]

__all__ = [
    "ActionWindows",
    "Actions",
    "Chunks",
    "Coefficients",
    "DimStat",
    "JaxLogits",
    "JaxMask",
    "JaxState",
    "JaxTokens",
    "Logits",
    "Normalized",
    "RobotUnits",
    "RowMask",
    "TokenBatch",
    "TokenIds",
    "VocabMask",
    "shape_of",
]


def shape_of(alias: Any) -> str:
    """The shape string of an alias (``shape_of(Chunks) == "N H d"``); ValueError for a type without one."""
    args = get_args(alias)
    if len(args) < 2 or not isinstance(args[1], str):
        raise ValueError(f"{alias!r} carries no shape annotation")
    return args[1]
