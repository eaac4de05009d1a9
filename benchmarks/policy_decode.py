"""Benchmark the policy's decoding: sharing across N, the cost of the constraints, the latency bound.

Run: ``.venv/bin/python benchmarks/policy_decode.py [--run RUN] [--config small] [--decodes 1000]``

Without ``--run`` it builds a ``small`` policy with random weights in memory
(FAST+, m = 8, d = 4, a 39-D state as Meta-World's, B = ``--B``): latency
does not depend on the weights, because every timed decode is forced to run
its full token count. All times are end-to-end ``Policy`` calls in ms after
compilation (prompt, prefill, decode loop, copy back, detokenization), on the
deployment path (a prefix chunk given, one chunk decoded). Measurements of
the two sides of a ratio are interleaved (A B A B …) so that load from other
processes hits both alike; each ratio is of medians.

Prints (with ``uptime``'s load average first: on a shared machine timings are only indicative):

1. prefill N = 4 / N = 1 (target: does not grow, ≈ 1);
2. chunk N = 4 / N = 1, best-of-N sampling at τ = 1, a full B-token
   constrained decode (target ≤ 1.5 on a CPU, ≤ 1.15 on a GPU);
3. constrained (exact) / unconstrained (no table mask) per token, N = 1 and
   N = 4 (target ≤ 1.05);
4. the latency bound: the profile of ``policy-bench`` (max over
   ``--repeats`` forced L-token decodes + its stated margin) for the
   deployment decoding (default: :mod:`fasttok.deployment`', beam search
   over 4 beams, as ``Policy.load`` and ``eval``), then ``--decodes`` real
   decodes (random states and prefix chunks, exact mode) with it: their
   maximum latency against δ_B.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import jax  # noqa: E402
from timing import load_line  # noqa: E402

from fasttok.constraints import build_tables  # noqa: E402
from fasttok.deployment import DEPLOY_SAMPLES, DEPLOY_TEMPERATURE, decoding_name  # noqa: E402
from fasttok.normalize import compute_norm_stats  # noqa: E402
from fasttok.policy.bench import _timed, deployment_inputs, device_name, measure  # noqa: E402
from fasttok.policy.checkpoints import Bundle  # noqa: E402
from fasttok.policy.config import TrainConfig, model_config  # noqa: E402
from fasttok.policy.model import init_params  # noqa: E402
from fasttok.policy.policy import Policy  # noqa: E402
from fasttok.policy.prompt import PromptSpec  # noqa: E402
from fasttok.policy.vocab import Vocabulary  # noqa: E402
from fasttok.tokenizer import FastTokenizer  # noqa: E402


def synthetic_policy(config: str, B: int, m: int = 8, d: int = 4, state_dim: int = 39, n: int = 1,
                     temperature: float = 1.0, mode: str = "exact") -> Policy:
    """A realfast policy with random weights: FAST+, m·d actions, a state projection, 12 instruction words."""
    tok = FastTokenizer.load("fast-plus")
    rng = np.random.default_rng(0)
    words = ("pick place the puck reach push door open drawer close button press")
    vocab = Vocabulary.build([words], n_fast=tok.vocab_size, n_state_slots=1)
    spec = PromptSpec(template="realfast", state_format="slots", state_dim=state_dim, max_task_tokens=12,
                      max_chunk_tokens=B)
    cfg = model_config(config, vocab_size=vocab.size, state_dim=state_dim, n_state_slots=1,
                       state_slot_base=vocab.state_slot_base, max_len=max(model_config(config).max_len, spec.max_len(vocab)))
    params = jax.device_get(init_params(cfg, jax.random.key(0)))
    tables = build_tables(tok, B=B, horizon_steps=m, action_dim=d)
    bundle = Bundle(
        path=Path("<synthetic>"), policy={"template": "realfast", "horizon_steps": m, "window_steps": 2 * m,
                                          "action_dim": d, "state_dim": state_dim, "fps": 80.0},
        model_config=cfg, train_config=TrainConfig(), spec=spec, vocab=vocab, tokenizer=tok,
        action_stats=compute_norm_stats([rng.uniform(-1, 1, (500, d))]),
        state_stats=compute_norm_stats([rng.normal(0, 1, (500, state_dim))]), params=params, tables=tables,
    )
    return Policy(bundle, n_samples=n, temperature=temperature, constraint_mode=mode)


def interleaved(a, b, repeats: int, q: float = 50.0) -> tuple[float, float]:
    """Medians (or the ``q`` percentile) in ms of two zero-argument timers called alternately."""
    ta, tb = interleaved_samples(a, b, repeats)
    return float(np.percentile(ta, q)), float(np.percentile(tb, q))


def interleaved_samples(a, b, repeats: int) -> tuple[np.ndarray, np.ndarray]:
    """All timings (ms) of two zero-argument timers called alternately (after one warm-up call each)."""
    a(), b()  # warm
    ta, tb = [], []
    for _ in range(repeats):
        ta.append(a())
        tb.append(b())
    return np.asarray(ta), np.asarray(tb)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--run", type=Path, help="a trained RUN (default: a random-weight policy built here)")
    ap.add_argument("--config", default="small")
    ap.add_argument("--B", type=int, default=24, help="token budget of the synthetic policy")
    ap.add_argument("--repeats", type=int, default=30, help="timings per median / per profile entry")
    ap.add_argument("--decodes", type=int, default=1000, help="real decodes checked against the profile")
    ap.add_argument("--deploy-n", type=int, default=DEPLOY_SAMPLES, help="N of the latency-bound check (default: the "
                    "deployment default)")
    ap.add_argument("--deploy-temperature", type=float, default=DEPLOY_TEMPERATURE,
                    help="τ of the latency-bound check (default: the deployment default; 0 = beam search for N > 1)")
    args = ap.parse_args()

    def make(n: int, temperature: float = 1.0, mode: str = "exact") -> Policy:
        if args.run:
            return Policy.load(args.run, n_samples=n, temperature=temperature, constraint_mode=mode)
        return synthetic_policy(args.config, args.B, n=n, temperature=temperature, mode=mode)

    pol = make(1)
    cfg = pol.cfg
    print(load_line())
    print(f"device: {device_name()}; model {cfg.name}: d_model {cfg.d_model}, {cfg.n_layers} layers, "
          f"{cfg.n_params():,} parameters, vocabulary {cfg.vocab_size}; B = {pol.B}, m = {pol.horizon_steps}, "
          f"d = {pol.action_dim}; end-to-end ms after compilation")
    inputs = deployment_inputs(pol)
    full = pol.B + 1
    timer = lambda spec, lo, hi: (lambda: _timed(pol, spec, inputs, min_steps=lo, max_steps=hi))  # noqa: E731
    s1, s4 = pol.spec_for(True, n=1, temperature=1.0), pol.spec_for(True, n=4, temperature=1.0)
    p1, p4 = interleaved(timer(s1, 0, 0), timer(s4, 0, 0), args.repeats)
    print(f"1. prefill             N=1 {p1:8.3f}  N=4 {p4:8.3f}  ratio N4/N1 {p4 / p1:.3f}  (target: ≈ 1, no growth)")
    t1, t4 = interleaved_samples(timer(s1, full, full), timer(s4, full, full), args.repeats)
    c1, c4 = float(np.median(t1)), float(np.median(t4))
    q1, q4 = float(np.percentile(t1, 10)), float(np.percentile(t4, 10))
    print(f"2. chunk (B tokens)    N=1 {c1:8.3f}  N=4 {c4:8.3f}  ratio N4/N1 {c4 / c1:.3f}  "
          f"(best-of-N, τ = 1; target ≤ 1.5 CPU, ≤ 1.15 GPU); p10 N=1 {q1:.3f} N=4 {q4:.3f} ratio {q4 / q1:.3f}")
    for n, s in ((1, s1), (4, s4)):
        free = pol.spec_for(True, n=n, temperature=1.0, mode="none")
        ce, cn = interleaved(timer(s, full, full), timer(free, full, full), args.repeats)
        print(f"3. N={n} per token        exact {ce / full:7.4f}  none {cn / full:7.4f}  ratio {ce / cn:.3f}  "
              f"(target ≤ 1.05)")
    b2, b4 = (pol.spec_for(True, n=n, temperature=0.0) for n in (2, 4))
    tb2, tb4 = interleaved(timer(b2, full, full), timer(b4, full, full), args.repeats)
    print(f"   beam search chunk   N=2 {tb2:8.3f}  N=4 {tb4:8.3f}  (τ = 0; timed apart from best-of-N)")

    dep = make(args.deploy_n, temperature=args.deploy_temperature)
    how = decoding_name(args.deploy_n, args.deploy_temperature)
    res = measure(dep, ns=(args.deploy_n,), repeats=args.repeats, beam=False, unconstrained=False)
    # δ_B as build-dp reads the profile: the running maximum over L ≤ B (a constrained decode may stop early)
    deltaB = max(res.profile.latency_ms[L] for L in range(1, dep.B + 1))
    raw = max(res.measured_max_ms[L] for L in range(1, dep.B + 1))
    rng = np.random.default_rng(1)
    lat, tokens, invalid = [], [], 0
    st = dep.bundle.state_stats
    for _ in range(args.decodes):
        state = st.denormalize(rng.uniform(-1, 1, st.dim))[: dep.state_dim]  # a feature map keeps the raw state first
        prefix = dep.bundle.action_stats.denormalize(np.clip(rng.normal(0, 0.3, (dep.horizon_steps, dep.action_dim)), -1, 1))
        out = dep.infer(state, "pick the puck", prefix=prefix)
        lat.append(out.latency_ms)
        tokens.append(out.n_tokens - 1)
        invalid += not out.valid
    lat = np.asarray(lat)
    ok = lat.max() <= deltaB
    print(f"4. latency bound (N={args.deploy_n}, exact, {how}): profile δ_B = {deltaB:.3f} ms (running max over L ≤ B, "
          f"as build-dp reads it, of the max over {args.repeats} forced decodes per L = {raw:.3f} ms + margin max({res.margin_frac:.0%}, {res.margin_ms:g} ms)); "
          f"{args.decodes} real decodes ({np.mean(tokens):.1f} tokens on average, {invalid} invalid): "
          f"median {np.median(lat):.3f}, p99 {np.percentile(lat, 99):.3f}, max {lat.max():.3f} ms -> "
          f"{'within' if ok else 'EXCEEDS'} δ_B ({lat.max() / deltaB:.3f} of it)")
    print(load_line())


if __name__ == "__main__":
    main()
