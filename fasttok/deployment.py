"""The one deployment default of a policy's decoding: how many trajectories, at which temperature (imports nothing).

``Policy.load`` / ``Policy(...)``, ``fasttok eval`` and ``fasttok policy-bench``
all take their default N and τ from here, so that a user's robot code decodes
as the evaluation measured and the latency profile (``policy-bench -o``) is
the one of that decoding.

The default is beam search over 4 beams (τ = 0, N = 4): in ``fasttok eval``
of a default ``small`` Meta-World run it succeeded more often than greedy
decoding (80/90 and 79/90 against 69/90 and 71/90 on two seed ranges, 0
decode failures either way), and per chunk it costs about 1.7× a greedy
decode on a 2-core CPU (19 ms against 11 ms, random-weight ``small``,
B = 24; ``benchmarks/policy_decode.py``).
``n_samples=1`` gives greedy decoding, τ > 0 best-of-N sampling.
"""

from __future__ import annotations

from typing import Any

DEPLOY_SAMPLES: int = 4
"""N trajectories decoded per inference (beam width at τ = 0)."""

DEPLOY_TEMPERATURE: float = 0.0
"""τ: 0 decodes greedily (N = 1) or by beam search (N > 1); τ > 0 samples N trajectories, best-of-N."""


def decoding_name(n: int, temperature: float) -> str:
    """What N and τ decode as, in words: greedy, beam search over N beams, or best-of-N sampling at τ."""
    if temperature == 0.0:
        return "greedy" if n == 1 else f"beam search, {n} beams"
    return f"sampling at τ = {temperature:g}" + (f", best of {n}" if n > 1 else "")


def deploy_facts(n: int = DEPLOY_SAMPLES, temperature: float = DEPLOY_TEMPERATURE) -> dict[str, Any]:
    """The JSON record of a deployment decoding: ``{"samples", "temperature", "decoding"}``."""
    return {"samples": int(n), "temperature": float(temperature), "decoding": decoding_name(int(n), float(temperature))}
