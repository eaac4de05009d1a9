"""Encode/decode speed: fasttok on both BPE engines vs the reference path, on the same chunks.

Reference encode = the published processor's __call__: per chunk,
``"".join(map(chr, ...))`` string building, then ``PreTrainedTokenizerFast.__call__``
on that string. fasttok encodes the same chunks with ``engine="hf"`` (HF
``tokenizers``, batched) and ``engine="tiktoken"`` (tiktoken built from the
same vocabulary, see fasttok/tokenizer/engines.py). Reference decode =
per-sequence ``PreTrainedTokenizerFast.decode`` + ``ord`` per character +
``idct``. Ids (all three) and decoded actions are checked identical before a
number is printed. Every figure is the best of ``--repeats`` runs (the
machine may be shared; best-of-N is the least disturbed run).

Shape groups (H steps × d dims):
- short: 6×8 (400 ms at 15 Hz, 8 dims: DROID) and 6×7;
- long: 50×7 and 50×8 (1 s at 50 Hz);
- mixed: H ∈ {4, 6, 10, 32}, d ∈ {4, 7, 8}.
Each on two data sets: distinct (random smooth chunks, nearly all distinct:
no dedup benefit) and natural (windows of slowly varying episodes at stride
1, many chunks repeat: fasttok's per-call dedup is fair there).

``--threads 1`` limits HF ``tokenizers`` to one thread (tiktoken is called
per string, on one thread, either way), for per-core figures.

Run: ``.venv/bin/python benchmarks/encode.py [--chunks 30000] [--repeats 3] [--threads 1] [--groups short,long]``
"""

from __future__ import annotations

import argparse
import os

import numpy as np
from timing import best_of  # benchmarks/timing.py: the benchmarks' one timing loop (this script's folder)

from fasttok.testing.data import walk_chunks

GROUPS = {
    "short": [(6, 8), (6, 7)],
    "long": [(50, 7), (50, 8)],
    "mixed": [(4, 4), (6, 8), (10, 7), (32, 4), (6, 7), (10, 8), (4, 7), (32, 8)],
}


def distinct_data(rng, shapes, n_total):
    per = n_total // len(shapes) + 1
    out = []
    for h, d in shapes:
        out.append(walk_chunks(rng, per, h, d))
    return out


def natural_data(rng, shapes, n_total):
    """Windows of piecewise-constant-ish trajectories (robots hold still a lot)."""
    from fasttok.chunks import episode_windows

    per = n_total // len(shapes) + 1
    out = []
    for h, d in shapes:
        steps = per + h - 1
        levels = rng.uniform(-0.5, 0.5, (steps // 40 + 1, d))
        ep = np.repeat(levels, 40, axis=0)[:steps]
        ep = ep + (rng.random((steps, d)) < 0.02) * rng.normal(0, 0.05, (steps, d))
        out.append(np.ascontiguousarray(episode_windows(ep, h)[:per]))
    return out


def reference_encode(ref, chunks, scale, min_token):
    from scipy.fft import dct

    coef = np.around(dct(chunks, axis=1, norm="ortho") * scale)
    tokens = []
    for elem in coef:
        token_str = "".join(map(chr, np.maximum(elem.flatten() - min_token, 0).astype(int)))
        tokens.append(ref(token_str)["input_ids"])
    return tokens


def reference_decode(ref, ids, h, d, scale, min_token):
    from scipy.fft import idct

    out = np.zeros((len(ids), h, d))
    for i, seq in enumerate(ids):
        text = ref.decode(seq, clean_up_tokenization_spaces=False)
        q = np.array(list(map(ord, text))) + min_token
        out[i] = idct(q.reshape(h, d) / scale, axis=0, norm="ortho")
    return out


def bench(name, tok, ref, batches, repeats):
    n = sum(len(b) for b in batches)
    tok.encode(batches[0][:100], engine="hf"), tok.encode(batches[0][:100], engine="tiktoken")  # warm
    reference_encode(ref, batches[0][:100], tok.scale, tok.min_token)
    t_ref, ref_ids = best_of(lambda: [reference_encode(ref, b, tok.scale, tok.min_token) for b in batches], repeats)
    t_hf, hf_ids = best_of(lambda: [tok.encode(b, engine="hf") for b in batches], repeats)
    t_tt, tt_ids = best_of(lambda: [tok.encode(b, engine="tiktoken") for b in batches], repeats)
    assert hf_ids == ref_ids, "HF engine ids differ from the reference"
    assert tt_ids == ref_ids, "tiktoken engine ids differ from the reference"
    distinct = len({tuple(s) for ids in ref_ids for s in ids}) / n
    tokens = sum(len(s) for ids in ref_ids for s in ids) / n
    print(f"encode {name:16s} {n:6d} chunks ({distinct:6.1%} distinct, {tokens:5.1f} tokens/chunk): "
          f"reference {n / t_ref:7.0f}/s | hf {n / t_hf:7.0f}/s ({t_ref / t_hf:5.2f}x) | "
          f"tiktoken {n / t_tt:7.0f}/s ({t_ref / t_tt:5.2f}x) | tiktoken/hf {t_hf / t_tt:4.2f}x", flush=True)
    shape = [(b.shape[1], b.shape[2]) for b in batches]
    t_rd, ref_dec = best_of(lambda: [reference_decode(ref, ids, h, d, tok.scale, tok.min_token)
                                              for ids, (h, d) in zip(ref_ids, shape)], repeats)
    t_od, our_dec = best_of(lambda: [tok.decode(ids, horizon=h, action_dim=d)
                                              for ids, (h, d) in zip(ref_ids, shape)], repeats)
    for r, o in zip(ref_dec, our_dec):
        assert o.valid.all()
        np.testing.assert_array_equal(r, o.actions)
    print(f"decode {name:16s} {n:6d} chunks: reference {n / t_rd:7.0f}/s | fasttok {n / t_od:7.0f}/s "
          f"({t_rd / t_od:5.2f}x)", flush=True)
    return t_ref / t_tt, t_ref / t_hf


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--chunks", type=int, default=30_000, help="chunks per group and data set (long: a quarter)")
    ap.add_argument("--repeats", type=int, default=3, help="best of this many runs")
    ap.add_argument("--threads", type=int, default=None, help="HF tokenizers threads (default: all cores)")
    ap.add_argument("--groups", default="short,long,mixed", help=f"comma-separated, of {', '.join(GROUPS)}")
    args = ap.parse_args()
    if args.threads is not None:
        os.environ["RAYON_NUM_THREADS"] = os.environ["RAYON_RS_NUM_CPUS"] = str(args.threads)  # before tokenizers runs
    os.environ.setdefault("TRANSFORMERS_VERBOSITY", "error")  # no "PyTorch was not found" notice
    from transformers import PreTrainedTokenizerFast

    from fasttok.tokenizer import FastTokenizer

    tok = FastTokenizer.load("fast-plus")
    ref = PreTrainedTokenizerFast(tokenizer_file=str(tok.path / "tokenizer.json"))
    print(f"FAST+ (engine auto: {tok.engine}); {os.cpu_count()} cores, HF threads "
          f"{args.threads or 'default'}, load average {os.getloadavg()[0]:.1f}; best of {args.repeats}")
    rng = np.random.default_rng(0)
    summary = []
    for group in args.groups.split(","):
        shapes = GROUPS[group]
        n = args.chunks // 4 if group == "long" else args.chunks
        label = f"{group} {'/'.join(f'{h}x{d}' for h, d in shapes)}"
        for kind, make in (("distinct", distinct_data), ("natural", natural_data)):
            tt, hf = bench(f"{group}-{kind}", tok, ref, make(rng, shapes, n), args.repeats)
            summary.append(f"{label} {kind}: tiktoken {tt:.2f}x, hf {hf:.2f}x the reference")
    print("\n".join(summary))
    print(f"load average at the end {os.getloadavg()[0]:.1f} (the compass goal: >= 10x on short, realistic chunks)")


if __name__ == "__main__":
    main()
