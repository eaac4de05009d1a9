"""Encode/decode speed: fasttok vs the reference path, side by side, on the same chunks.

Reference encode = the published processor's __call__: per chunk,
``"".join(map(chr, ...))`` string building, then ``PreTrainedTokenizerFast.__call__``
on that string. Reference decode = per-sequence ``PreTrainedTokenizerFast.decode``
+ ``ord`` per character + ``idct``. Ids and decoded coefficients are checked
to be identical before any number is printed.

Two data sets of ≥ 100k chunks over H ∈ {4, 6, 10, 32}, d ∈ {4, 7, 8}:
- distinct: random smooth chunks (nearly all distinct) — no caching benefit;
- natural: windows of slowly varying episodes at stride 1 with coarse
  quantization, where many chunks repeat (fasttok's per-call dedup is fair here).

Run: ``.venv/bin/python benchmarks/encode.py [--chunks 100000]``
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from scipy.fft import dct, idct

from fasttok.chunks import episode_windows
from fasttok.tokenizer import FastTokenizer

SHAPES = [(4, 4), (6, 8), (10, 7), (32, 4), (6, 7), (10, 8), (4, 7), (32, 8)]


def distinct_data(rng, n_total):
    per = n_total // len(SHAPES) + 1
    out = []
    for h, d in SHAPES:
        start = rng.uniform(-0.8, 0.8, (per, 1, d))
        out.append(np.clip(start + np.cumsum(rng.normal(0, 0.1, (per, h, d)), axis=1), -1, 1))
    return out


def natural_data(rng, n_total):
    """Windows of piecewise-constant-ish trajectories (robots hold still a lot)."""
    per = n_total // len(SHAPES) + 1
    out = []
    for h, d in SHAPES:
        steps = per + h - 1
        levels = rng.uniform(-0.5, 0.5, (steps // 40 + 1, d))
        ep = np.repeat(levels, 40, axis=0)[:steps]
        ep = ep + (rng.random((steps, d)) < 0.02) * rng.normal(0, 0.05, (steps, d))
        out.append(np.ascontiguousarray(episode_windows(ep, h)[:per]))
    return out


def reference_encode(ref, chunks, scale, min_token):
    coef = np.around(dct(chunks, axis=1, norm="ortho") * scale)
    tokens = []
    for elem in coef:
        token_str = "".join(map(chr, np.maximum(elem.flatten() - min_token, 0).astype(int)))
        tokens.append(ref(token_str)["input_ids"])
    return tokens


def reference_decode(ref, ids, h, d, scale, min_token):
    out = np.zeros((len(ids), h, d))
    for i, seq in enumerate(ids):
        text = ref.decode(seq, clean_up_tokenization_spaces=False)
        q = np.array(list(map(ord, text))) + min_token
        out[i] = idct(q.reshape(h, d) / scale, axis=0, norm="ortho")
    return out


def bench(name, tok, ref, batches, repeats=3):
    n = sum(len(b) for b in batches)
    # warm both paths once
    tok.encode(batches[0][:100]); reference_encode(ref, batches[0][:100], tok.scale, tok.min_token)
    t_ref = t_ours = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        ref_ids = [reference_encode(ref, b, tok.scale, tok.min_token) for b in batches]
        t_ref = min(t_ref, time.perf_counter() - t0)
        t0 = time.perf_counter()
        our_ids = [tok.encode(b) for b in batches]
        t_ours = min(t_ours, time.perf_counter() - t0)
    assert our_ids == ref_ids, "ids differ from the reference"
    distinct = len({tuple(s) for ids in our_ids for s in ids})
    print(f"encode  {name:9s} {n:7d} chunks ({distinct / n:6.1%} distinct id sequences): "
          f"reference {n / t_ref:9.0f} chunks/s | fasttok {n / t_ours:9.0f} chunks/s | ratio {t_ref / t_ours:5.2f}x")
    # decode (same protocol: warm once, best of `repeats`)
    t_ref_d = t_ours_d = float("inf")
    tok.decode(our_ids[0][:100], horizon=batches[0].shape[1], action_dim=batches[0].shape[2])
    for _ in range(repeats):
        t0 = time.perf_counter()
        ref_dec = [reference_decode(ref, ids, b.shape[1], b.shape[2], tok.scale, tok.min_token)
                   for ids, b in zip(our_ids, batches)]
        t_ref_d = min(t_ref_d, time.perf_counter() - t0)
        t0 = time.perf_counter()
        our_dec = [tok.decode(ids, horizon=b.shape[1], action_dim=b.shape[2]) for ids, b in zip(our_ids, batches)]
        t_ours_d = min(t_ours_d, time.perf_counter() - t0)
    for r, o in zip(ref_dec, our_dec):
        assert o.valid.all()
        np.testing.assert_array_equal(r, o.actions)
    print(f"decode  {name:9s} {n:7d} chunks: reference {n / t_ref_d:9.0f} chunks/s | fasttok {n / t_ours_d:9.0f} chunks/s"
          f" | ratio {t_ref_d / t_ours_d:5.2f}x")
    return t_ref / t_ours, t_ref_d / t_ours_d


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--chunks", type=int, default=100_000)
    args = ap.parse_args()
    os.environ.setdefault("TRANSFORMERS_VERBOSITY", "error")  # no "PyTorch was not found" notice
    from transformers import PreTrainedTokenizerFast

    tok = FastTokenizer.load("fast-plus")
    ref = PreTrainedTokenizerFast(tokenizer_file=str(tok.path / "tokenizer.json"))
    rng = np.random.default_rng(0)
    enc_d, dec_d = bench("distinct", tok, ref, distinct_data(rng, args.chunks))
    enc_n, dec_n = bench("natural", tok, ref, natural_data(rng, args.chunks))
    print(f"targets: encode >= 3x on distinct ({enc_d:.2f}x), >= 5x on natural ({enc_n:.2f}x); "
          f"decode faster than reference ({dec_d:.2f}x / {dec_n:.2f}x)")


if __name__ == "__main__":
    main()
