"""What one inference returns, and how an observation yields its state vector (numpy only).

Shared by the in-process :class:`fasttok.policy.Policy` (JAX) and the
network client :class:`fasttok.policy.remote.RemotePolicy`, which a robot
computer without JAX runs.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from fasttok.errors import InputError

STATE_KEYS: tuple[str, ...] = ("state", "observation.state")
"""The keys under which a dict observation holds its state vector, in the order they are looked up."""


@dataclass
class PolicyOutput:
    """One inference. ``actions`` (m, d) float64 robot units (the chunk to queue next); ``valid``: it
    detokenized to a full chunk (False: ``actions`` hold the last prefix action, or the normalized zero
    when there is no prefix, and must not be trusted); ``n_tokens``: tokens the chosen trajectory emitted
    (terminators included); ``loglik``: its summed log-likelihood on the constrained support;
    ``latency_ms``: wall time of the call (ms; for a :class:`~fasttok.policy.remote.RemotePolicy` the
    round trip, with the server's own part in ``server_ms``); ``next_actions``: at an episode's start with
    ``realfast``, the second chunk A[m:2m] (else None). ``fast_ids``: the FAST ids of each decoded chunk;
    ``n_valid``: trajectories that decoded; ``logliks``: every trajectory's log-likelihood."""

    actions: np.ndarray
    valid: bool
    n_tokens: int
    loglik: float
    latency_ms: float
    next_actions: np.ndarray | None = None
    fast_ids: tuple[tuple[int, ...], ...] = ()
    n_valid: int = 0
    logliks: np.ndarray | None = None
    server_ms: float | None = None


def state_vector(obs: Any, state_dim: int) -> np.ndarray:
    """The (state_dim,) float64 state of ``obs`` (a vector, or a dict holding it under ``"state"`` or
    ``"observation.state"``), in robot units; InputError when it is missing, of another length or not finite."""
    if isinstance(obs, dict):
        for k in STATE_KEYS:
            if k in obs:
                obs = obs[k]
                break
        else:
            raise InputError("obs is a dict without a 'state' entry", hint="pass the state vector or {'state': vec}")
    if obs is None:
        raise InputError(f"this policy needs the {state_dim}-dimensional state vector")
    try:
        s = np.asarray(obs, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(f"the state must be a vector of {state_dim} numbers, got {type(obs).__name__}") from None
    if s.shape[0] != state_dim:
        raise InputError(f"the state has {s.shape[0]} dimension(s), the policy expects {state_dim}")
    if not np.isfinite(s).all():
        raise InputError("the state holds NaN or inf")
    return s
