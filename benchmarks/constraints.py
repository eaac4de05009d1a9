"""Benchmark the constrained-decoding masks: failure rates, table build time, per-step cost.

Run: ``.venv/bin/python benchmarks/constraints.py [--n 100000] [--batch 10000]``

1. Samples ``--n`` sequences with random logits (argmax over the allowed ids;
   a complete row stops with probability ½, and when nothing else is allowed)
   under the capacity-only mask (the paper's) and the exact mask, on FAST+
   (m = 6, d = 8, B = 20) and on a scale-100 tokenizer trained here on noisy
   Meta-World actions (the committed LeRobot sample; synthetic smooth motion if
   it cannot be read), and prints the share that fails to detokenize.
2. Times the table build at V = 2048 (FAST+), C = 400 (m = 50, d = 8), B = 256.
3. Times one decode step's mask next to an unconstrained step (argmax over
   the logits), in numpy and in jitted JAX (CPU here), for a few batch sizes.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fasttok.constraints import build_dp_table, build_tables, capacity_per_id  # noqa: E402
from fasttok.tokenizer import FastTokenizer  # noqa: E402


def sample(tables, n: int, rng: np.random.Generator, stop_p: float = 0.5) -> list[list[int]]:
    """n sequences under ``tables``' mask; vectorized over rows, one loop iteration per decode step."""
    state = tables.initial_state(n)
    out = np.full((n, tables.B), -1, dtype=np.int64)
    done = np.zeros(n, dtype=bool)
    for j in range(tables.B + 1):
        mask = tables.allowed(state)
        complete = tables.is_complete(state)
        any_ok = mask.any(axis=1)
        done |= (complete & ((rng.random(n) < stop_p) | ~any_ok)) | (~complete & ~any_ok)
        rows = np.flatnonzero(~done)
        if rows.size == 0:
            break
        logits = rng.random((rows.size, tables.vocab_size), dtype=np.float32)
        logits[~mask[rows]] = -1.0
        ids = logits.argmax(axis=1)
        sub = type(state)(state.step[rows], state.used[rows], state.auto[rows])
        nxt = tables.advance(sub, ids)
        state.step[rows], state.used[rows], state.auto[rows] = nxt.step, nxt.used, nxt.auto
        out[rows, j] = ids
    return [row[row >= 0].tolist() for row in out]


def failure_rate(tok, tables, n: int, batch: int, seed: int) -> tuple[float, int, dict[str, int]]:
    rng = np.random.default_rng(seed)
    fails = total = 0
    maxlen = 0
    reasons: dict[str, int] = {}
    for start in range(0, n, batch):
        seqs = sample(tables, min(batch, n - start), rng)
        res = tok.decode(seqs, horizon=tables.horizon_steps, action_dim=tables.action_dim)
        fails += int((~res.valid).sum())
        total += len(seqs)
        maxlen = max(maxlen, max(len(s) for s in seqs))
        for r in res.reasons:
            if r:
                key = r.split(",")[0] if r.startswith("decodes to") else r
                key = "wrong length" if key.startswith("decodes to") else key
                reasons[key] = reasons.get(key, 0) + 1
    return fails / total, maxlen, reasons


def metaworld_tokenizer(scale: float = 100.0, m: int = 10) -> tuple[FastTokenizer, str]:
    """Scale-100 tokenizer on noisy Meta-World actions (noise 0.1 in normalized units)."""
    from fasttok.normalize import compute_norm_stats

    rng = np.random.default_rng(0)
    eps = None
    where = "synthetic smooth motion"
    try:
        from fasttok.readers import open_source

        eps_all = []
        for task in ("pick-place-v3", "push-v3", "reach-v3"):
            p = ROOT / "datasets" / "samples" / "lerobot" / task
            if p.exists():
                eps_all.extend(list(open_source(p)))
        if eps_all:
            eps = eps_all
            where = f"Meta-World LeRobot samples ({len(eps)} episodes) + noise"
    except Exception as exc:  # noqa: BLE001 - a benchmark falls back rather than stopping
        print(f"(Meta-World samples unreadable: {exc}; using synthetic data)")
    if eps is None:
        t = np.linspace(0, 8, 400)[:, None]
        eps = [np.sin(t * rng.uniform(0.5, 2, 4) + rng.uniform(0, 6, 4)) for _ in range(20)]
    stats = compute_norm_stats(eps)
    chunks = []
    for e in eps:
        y, _ = stats.normalize(e)
        for _ in range(3):
            noisy = np.clip(y + 0.1 * rng.standard_normal(y.shape), -1, 1)
            w = np.lib.stride_tricks.sliding_window_view(noisy, m, axis=0).transpose(0, 2, 1)
            chunks.append(np.ascontiguousarray(w))
    data = np.concatenate(chunks)
    tok = FastTokenizer.fit(data, vocab_size=1024, scale=scale)
    return tok, where


def time_it(fn, repeat: int = 50) -> float:
    fn()
    t0 = time.perf_counter()
    for _ in range(repeat):
        fn()
    return (time.perf_counter() - t0) / repeat


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100_000)
    ap.add_argument("--batch", type=int, default=10_000)
    args = ap.parse_args()

    fast = FastTokenizer.load("fast-plus")
    mw, where = metaworld_tokenizer()
    lo, hi = mw.coef_range()
    print(f"scale-100 tokenizer: trained on {where}; V = {mw.vocab_size}, coef range [{lo}, {hi}] "
          f"(code points {lo - mw.min_token}..{hi - mw.min_token})")

    print("\n== failure rates (random logits, argmax over allowed ids, stop w.p. 1/2 once complete) ==")
    setups = [("FAST+", fast, 6, 8, 20), ("scale-100 Meta-World", mw, 10, 4, None)]
    for name, tok, m, d, B in setups:
        probe = build_tables(tok, B=1, horizon_steps=m, action_dim=d, allow_infeasible=True)
        if B is None:
            B = max(20, probe.min_B() + 10)
        tables = build_tables(tok, B=B, horizon_steps=m, action_dim=d)
        for mode in ("capacity", "exact"):
            t0 = time.perf_counter()
            rate, maxlen, reasons = failure_rate(tok, tables.with_mode(mode), args.n, args.batch, seed=1)
            dt = time.perf_counter() - t0
            top = ", ".join(f"{k}: {v}" for k, v in sorted(reasons.items(), key=lambda kv: -kv[1])[:3])
            print(f"{name:22s} m={m} d={d} B={B:3d} {mode:8s}: {rate:8.4%} of {args.n} fail to detokenize "
                  f"(max length {maxlen}; {dt:.1f} s){'; ' + top if top else ''}")

    print("\n== table build (FAST+, V = 2048, m = 50, d = 8 → C = 400, B = 256) ==")
    cv = capacity_per_id(fast)
    t_dp = min(time_it(lambda: build_dp_table(cv, 256, 400), repeat=5) for _ in range(3))
    t0 = time.perf_counter()
    big = build_tables(fast, B=256, horizon_steps=50, action_dim=8)
    t_all = time.perf_counter() - t0
    print(f"T_DP (paper, vectorized): {t_dp * 1000:.1f} ms;  everything (bytes, C_v, T_DP, automaton, "
          f"finish table {big.finish.shape}): {t_all * 1000:.1f} ms; automaton states {big.n_states}")

    print("\n== per decode step: mask vs unconstrained (FAST+, m = 6, d = 8, B = 20) ==")
    tables = build_tables(fast, B=20, horizon_steps=6, action_dim=8)
    rng = np.random.default_rng(0)
    for n in (1, 16, 256):
        logits = rng.standard_normal((n, tables.vocab_size)).astype(np.float32)
        st = tables.initial_state(n)
        ids0 = logits.argmax(axis=1)

        def plain(logits=logits):
            return logits.argmax(axis=1)

        def masked(mode_tables=tables, st=st, logits=logits):
            mask = mode_tables.allowed(st)
            ids = np.where(mask, logits, -np.inf).argmax(axis=1)
            return mode_tables.advance(st, ids, check=False)  # ids come from the mask: skip the re-check

        t_plain = time_it(plain)
        t_exact = time_it(masked)
        cap_tables = tables.with_mode("capacity")
        t_cap = time_it(lambda cap_tables=cap_tables: masked(cap_tables))
        print(f"numpy n={n:4d}: unconstrained {t_plain * 1e6:8.1f} us | exact mask+advance {t_exact * 1e6:8.1f} us | "
              f"capacity {t_cap * 1e6:8.1f} us")
        del ids0
    try:
        import jax
        import jax.numpy as jnp

        from fasttok.policy import constraints_jax as cj

        dev = cj.DeviceTables.from_tables(tables)
        dev_cap = cj.DeviceTables.from_tables(tables, mode="capacity")

        @jax.jit
        def plain_j(logits):
            return jnp.argmax(logits, axis=1)

        @jax.jit
        def masked_j(dt, state, logits):
            ids = jnp.argmax(cj.masked_logits(dt, state, logits), axis=1)
            return cj.advance(dt, state, ids)

        for n in (1, 16, 256):
            lg = jnp.asarray(rng.standard_normal((n, tables.vocab_size)), dtype=jnp.float32)
            s0 = cj.initial_state(n)
            tp = time_it(lambda lg=lg: plain_j(lg).block_until_ready(), repeat=200)
            te = time_it(lambda s0=s0, lg=lg: masked_j(dev, s0, lg).step.block_until_ready(), repeat=200)
            tc = time_it(lambda s0=s0, lg=lg: masked_j(dev_cap, s0, lg).step.block_until_ready(), repeat=200)
            print(f"jax {jax.default_backend()} n={n:4d}: unconstrained {tp * 1e6:8.1f} us | exact {te * 1e6:8.1f} us | "
                  f"capacity {tc * 1e6:8.1f} us")
    except ImportError:
        print("(jax not installed: skipped the JAX timings)")


if __name__ == "__main__":
    main()
