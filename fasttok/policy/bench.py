"""Decode latency of a policy: prefill and chunk times per N, and the latency profile ``build-dp`` reads.

Every time is the wall time of an end-to-end call in milliseconds, measured
after compilation: prompt building, prefill, the decode loop, the copy back
to the host, detokenization and denormalization (what
:meth:`fasttok.policy.Policy.infer` reports as ``latency_ms``). The
deployment path is timed: a prefix chunk is given and one chunk is decoded.

* ``prefill_ms[N]``: the call with zero decode steps (the prompt's one
  prefill plus the N-trajectory setup), median over repeats;
* ``chunk_ms[N]``: a full B-token constrained decode (B action tokens and
  EOS, the loop forced to run that long), best-of-N sampling at τ > 0,
  median over repeats; ``beam_chunk_ms[N]`` the same with beam search (τ = 0)
  and ``unconstrained_chunk_ms[N]`` without a table mask (mode none);
* the profile: for the deployment N and τ (decoding as the policy is
  configured; by default :mod:`fasttok.deployment`' beam search over 4
  beams, recorded under ``"deploy"``) and every token count L = 1 … B, the
  *maximum* over ``repeats`` forced L-token decodes, plus a stated margin
  (``margin_frac`` of it, at least ``margin_ms``); the file records the raw
  maxima and the margin next to the margined ``latency_ms`` that
  ``build-dp --latency-profile`` uses.
"""

from __future__ import annotations

import platform
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from fasttok.artifacts import write_json_atomic
from fasttok.constraints.latency import LatencyProfile
from fasttok.deployment import deploy_facts
from fasttok.errors import InputError


@dataclass
class BenchResult:
    """What :func:`measure` found (all times ms)."""

    B: int
    ns: tuple[int, ...]
    deploy_n: int
    temperature: float
    mode: str
    repeats: int
    device: str
    prefill_ms: dict[int, float]
    chunk_ms: dict[int, float]
    beam_chunk_ms: dict[int, float]
    unconstrained_chunk_ms: dict[int, float]
    measured_max_ms: dict[int, float]
    margin_frac: float
    margin_ms: float
    profile: LatencyProfile
    extra: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        key = lambda d: {str(k): round(float(v), 4) for k, v in sorted(d.items())}  # noqa: E731
        n1, nmax = min(self.ns), max(self.ns)
        return {
            "B": self.B,
            "device": self.device,
            "mode": self.mode,
            "temperature": self.temperature,
            "repeats": self.repeats,
            "deploy_n": self.deploy_n,
            "prefill_ms": key(self.prefill_ms),
            "chunk_ms": key(self.chunk_ms),
            "per_token_ms": key({n: v / (self.B + 1) for n, v in self.chunk_ms.items()}),
            "beam_chunk_ms": key(self.beam_chunk_ms),
            "unconstrained_chunk_ms": key(self.unconstrained_chunk_ms),
            "chunk_ratio": {f"{n}/{n1}": round(self.chunk_ms[n] / self.chunk_ms[n1], 4) for n in self.ns if n != n1},
            "constrained_over_unconstrained": {
                str(n): round(self.chunk_ms[n] / self.unconstrained_chunk_ms[n], 4) for n in self.unconstrained_chunk_ms
            },
            "profile": {
                "statistic": f"max over {self.repeats} decodes + margin",
                "margin": {"frac": self.margin_frac, "min_ms": self.margin_ms},
                "measured_max_ms": key(self.measured_max_ms),
                "latency_ms": key(self.profile.latency_ms),
                "n_trajectories": self.deploy_n,
            },
            **({"largest_n": nmax} if nmax != n1 else {}),
            **self.extra,
            "deploy": self.deploy,
        }

    @property
    def deploy(self) -> dict[str, Any]:
        """The decoding the profile is for: ``{"samples", "temperature", "decoding"}``."""
        return deploy_facts(self.deploy_n, self.extra.get("deploy_temperature", self.temperature))

    def profile_dict(self) -> dict[str, Any]:
        """The latency-profile JSON (format 1) with the statistic and margin stated."""
        d = self.profile.to_dict()
        d.update({
            "statistic": f"max over {self.repeats} end-to-end decodes per token count, plus a margin",
            "margin": {"frac": self.margin_frac, "min_ms": self.margin_ms},
            "measured_max_ms": {str(k): float(v) for k, v in sorted(self.measured_max_ms.items())},
            "mode": self.mode,
            "temperature": self.extra.get("deploy_temperature", self.temperature),
            "deploy": self.deploy,
        })
        return d

    def save_profile(self, path: str | Path) -> Path:
        write_json_atomic(path, self.profile_dict())
        return Path(path)


def device_name() -> str:
    import jax

    dev = jax.devices()[0]
    kind = getattr(dev, "device_kind", dev.platform)
    if dev.platform == "cpu":
        return f"cpu ({platform.processor() or platform.machine()}, {len(jax.devices())} device(s))"
    return f"{dev.platform} {kind}"


def margin_of(ms: float, frac: float, min_ms: float) -> float:
    return max(ms * frac, min_ms)


def _timed(policy, spec, inputs, *, min_steps: int, max_steps: int | None) -> float:
    """One end-to-end call (ms): the decode, the copy back, detokenization, as ``infer`` does."""
    tokens, ar, valid, state, prefix = inputs
    t0 = time.perf_counter()
    out = policy.run_decode(spec, tokens, ar, valid, state, min_steps=min_steps, max_steps=max_steps)
    policy.finish(out, spec, prefix, t0)
    return (time.perf_counter() - t0) * 1000.0


def deployment_inputs(policy, with_prefix: bool = True):
    """A deployment prompt: mid-range state, an empty instruction, a mid-range prefix chunk."""
    m, d = policy.horizon_steps, policy.action_dim
    state = policy.neutral_state()
    prefix = policy.bundle.action_stats.denormalize(np.zeros((m, d))) if with_prefix else None
    policy._last = None
    return policy.prompt(state, "", prefix if policy.template == "realfast" else None)


def measure(policy, *, ns: Sequence[int] = (1, 2, 4), deploy_n: int | None = None, repeats: int = 20,
            temperature: float | None = None, margin_frac: float = 0.2, margin_ms: float = 1.0, beam: bool = True,
            unconstrained: bool = True, on_progress: Callable[[str], None] | None = None) -> BenchResult:
    """Time ``policy`` (see the module docstring). ``temperature``: the sampling τ for best-of-N (default the
    policy's, or 1.0 when it decodes greedily)."""
    ns = tuple(sorted({int(n) for n in ns}))
    if not ns or ns[0] < 1:
        raise InputError("--n needs trajectory counts ≥ 1, e.g. 1,2,4")
    if repeats < 1:
        raise InputError(f"--repeats must be ≥ 1, got {repeats}")
    deploy_n = policy.n_samples if deploy_n is None else int(deploy_n)
    tau = policy.temperature if temperature is None else float(temperature)
    tau = tau if tau > 0 else 1.0
    B = policy.B
    inputs = deployment_inputs(policy)
    say = on_progress or (lambda s: None)
    full = B + 1  # B action tokens and the EOS
    mode = policy.constraint_mode

    def median(spec, min_steps, max_steps) -> float:
        _timed(policy, spec, inputs, min_steps=min_steps, max_steps=max_steps)  # compile / warm
        return float(np.median([_timed(policy, spec, inputs, min_steps=min_steps, max_steps=max_steps)
                                for _ in range(repeats)]))

    prefill, chunk, beam_ms, free = {}, {}, {}, {}
    for n in ns:
        say(f"N = {n}: prefill and a full {B}-token decode")
        spec = policy.spec_for(True, n=n, temperature=tau)
        prefill[n] = median(spec, 0, 0)
        chunk[n] = median(spec, full, full)
        if unconstrained and mode != "none":
            free[n] = median(policy.spec_for(True, n=n, temperature=tau, mode="none"), full, full)
        if beam and n > 1:
            beam_ms[n] = median(policy.spec_for(True, n=n, temperature=0.0), full, full)
    say(f"latency profile: N = {deploy_n}, L = 1…{B}, {repeats} decodes each")
    spec = policy.spec_for(True, n=deploy_n)  # as deployed: the policy's τ (beam search when τ = 0 and N > 1)
    for steps in (2, full, 2):  # compile and warm the decoding timed below, whichever timings ran before it
        _timed(policy, spec, inputs, min_steps=steps, max_steps=steps)
    worst: dict[int, float] = {}
    for L in range(1, B + 1):
        worst[L] = max(_timed(policy, spec, inputs, min_steps=L + 1, max_steps=L + 1) for _ in range(repeats))
    profile = LatencyProfile(
        latency_ms={L: v + margin_of(v, margin_frac, margin_ms) for L, v in worst.items()},
        device=device_name(), n_trajectories=deploy_n,
    )
    return BenchResult(B=B, ns=ns, deploy_n=deploy_n, temperature=tau, mode=mode, repeats=repeats,
                       device=device_name(), prefill_ms=prefill, chunk_ms=chunk, beam_chunk_ms=beam_ms,
                       unconstrained_chunk_ms=free, measured_max_ms=worst, margin_frac=margin_frac,
                       margin_ms=margin_ms, profile=profile, extra={"deploy_temperature": policy.temperature})
