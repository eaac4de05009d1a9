"""The README's constrained decoding loop runs as written (random logits stand in for a policy)."""

import re
from pathlib import Path

import numpy as np

from fasttok.constraints import build_tables
from fasttok.tokenizer import FastTokenizer

README = Path(__file__).parents[2] / "README.md"


def test_readme_decoding_loop(tmp_path):
    text = README.read_text()
    block = re.search(r"```python\n(.*?)```", text, re.S).group(1)
    start = block.index("tables = ConstraintTables.load")
    loop = block[start:]
    tok = FastTokenizer.load("fast-plus")
    build_tables(tok, B=20, horizon_steps=6, action_dim=8).save(tmp_path / "dp")
    rng = np.random.default_rng(0)
    n = 64
    env = {
        "np": np, "tok": tok, "n": n,
        "ConstraintTables": __import__("fasttok.constraints", fromlist=["ConstraintTables"]).ConstraintTables,
        "policy_logits": lambda *_: rng.standard_normal((n, tok.vocab_size)),
    }
    exec(loop.replace('"dp/"', repr(str(tmp_path / "dp"))), env)  # noqa: S102 - our own README
    assert len(env["seqs"]) == n and max(len(s) for s in env["seqs"]) <= 20
