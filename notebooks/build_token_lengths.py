"""Builds notebooks/token_lengths.ipynb from the cells below (run after editing them)."""

from pathlib import Path

import nbformat as nbf

CELLS = [
    ("md", """# Token lengths of FAST chunks: per horizon, FAST+ vs a tokenizer trained on the data

The paper's analysis (its Figure 2a) on the bundled Meta-World sample: how many tokens a chunk takes
at each horizon, which budget **B** covers 99 % of chunks, and what a tokenizer trained on the data
itself buys over the universal FAST+. Everything runs on the CPU in a few seconds."""),
    ("code", """from pathlib import Path
import matplotlib.pyplot as plt

from fasttok.readers import open_source
from fasttok.normalize import compute_norm_stats
from fasttok.stats import token_stats
from fasttok.tokenizer import FastTokenizer
from fasttok.fitting import train_tokenizer

ROOT = Path.cwd() if (Path.cwd() / "datasets").exists() else Path.cwd().parent
episodes = open_source(ROOT / "datasets/samples/metaworld-demo.npz")
print(episodes.summary())"""),
    ("md", "## FAST+ at several horizons\nNormalization: exact q01/q99 of the sample (FAST+ ships no stats)."),
    ("code", """fast_plus = FastTokenizer.load("fast-plus")
norm = compute_norm_stats(episodes)
horizons = {"100ms": 8, "200ms": 16, "400ms": 32, "1s": 80}
per_horizon = {name: token_stats(fast_plus, episodes, steps, norm=norm, horizon=name, fps=episodes.fps)
               for name, steps in horizons.items()}
print(f"{'horizon':>8} {'chunks':>7} {'mean':>7} {'p99':>5} {'B(100%)':>8} {'MSE':>10}")
for name, r in per_horizon.items():
    print(f"{name:>8} {r.n_chunks:7d} {r.token_length['mean']:7.1f} {r.token_length['p99']:5d} "
          f"{r.suggested_B['1.0']:8d} {r.mse:10.2e}")
means = [r.token_length["mean"] for r in per_horizon.values()]
assert all(a < b for a, b in zip(means, means[1:])), "longer chunks must take more tokens"
"""),
    ("code", """fig, ax = plt.subplots(figsize=(7, 3.5))
for name, r in per_horizon.items():
    xs = sorted(r.histogram); total = sum(r.histogram.values())
    ax.step(xs, [r.histogram[x] / total for x in xs], where="mid", label=f"{name} (p99 {r.token_length['p99']})")
ax.set_xlabel("tokens per chunk"); ax.set_ylabel("share of chunks"); ax.legend(); ax.set_title("FAST+ token lengths per horizon")
fig.tight_layout(); plt.close(fig)
fig"""),
    ("md", "## FAST+ vs a tokenizer trained on this data (400 ms, judged on held-out episodes)"),
    ("code", """trained = train_tokenizer(episodes, 32, vocab_size=512, val_fraction=0.2, seed=0)
val_eps = episodes.split(0.2, seed=0)[1]
plus_val = token_stats(fast_plus, val_eps, 32, norm=trained.norm, horizon="400ms", fps=episodes.fps)
for label, r in [("FAST+", plus_val), ("trained (val)", trained.val)]:
    print(f"{label:>14}: mean {r.token_length['mean']:.1f} tokens, p99 {r.token_length['p99']}, "
          f"MSE {r.mse:.2e}, compression {r.compression_ratio:.2f}")
assert trained.val.decode_failures == 0 and plus_val.decode_failures == 0
comparison = {"fast_plus_mean": plus_val.token_length["mean"], "trained_mean": trained.val.token_length["mean"]}
comparison"""),
]


def build(path: Path) -> None:
    nb = nbf.v4.new_notebook()
    nb.metadata["kernelspec"] = {"name": "python3", "display_name": "Python 3", "language": "python"}
    nb.cells = [nbf.v4.new_markdown_cell(src) if kind == "md" else nbf.v4.new_code_cell(src) for kind, src in CELLS]
    nbf.write(nb, str(path))


if __name__ == "__main__":
    build(Path(__file__).with_name("token_lengths.ipynb"))
