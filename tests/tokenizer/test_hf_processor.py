"""Saved tokenizer directories load with transformers' AutoProcessor, as openpi and LeRobot load FAST.

The processor runs in a subprocess where ``import fasttok`` fails, with its own
HF modules cache and the Hub offline: a user without fasttok gets the same ids
and actions as fasttok.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fasttok.testing.data import walk_chunks
from fasttok.tokenizer import FastTokenizer

LOADER = r"""
import json, sys
sys.modules["fasttok"] = None  # a user without fasttok installed
import numpy as np
from transformers import AutoProcessor

directory, data, out = sys.argv[1:4]
proc = AutoProcessor.from_pretrained(directory, trust_remote_code=True)
arrays = dict(np.load(data))
result = {"class": type(proc).__name__, "vocab_size": proc.vocab_size, "encode": {}, "decode": {}}
decoded = {}
for name, chunks in arrays.items():
    if name.startswith("chunks_"):
        ids = proc(chunks)
        result["encode"][name] = ids
        h, d = chunks.shape[-2:]
        actions, valid = proc.decode(ids, time_horizon=h, action_dim=d, return_valid=True)
        decoded[name] = actions
        decoded["valid_" + name] = valid
for name, spec in json.loads(arrays["bad"].tobytes().decode()).items():
    actions, valid = proc.decode(spec["ids"], time_horizon=spec["h"], action_dim=spec["d"], return_valid=True)
    decoded["bad_" + name] = actions
    decoded["valid_bad_" + name] = valid
np.savez(out + ".npz", **decoded)
with open(out + ".json", "w") as fh:
    json.dump(result, fh)
"""


def _run_processor(directory: Path, arrays: dict[str, np.ndarray], bad: dict, tmp_path: Path):
    data = tmp_path / f"{directory.name}-in.npz"
    np.savez(data, **arrays, bad=np.frombuffer(json.dumps(bad).encode(), dtype=np.uint8))
    out = tmp_path / f"{directory.name}-out"
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH",)}
    env.update(HF_MODULES_CACHE=str(tmp_path / "hf-modules"), HF_HUB_OFFLINE="1", TRANSFORMERS_VERBOSITY="error")
    proc = subprocess.run(
        [sys.executable, "-c", LOADER, str(directory), str(data), str(out)],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    return json.loads((out.with_suffix(".json")).read_text()), dict(np.load(out.with_suffix(".npz")))


def _bad_sequences(tok: FastTokenizer, good: list[list[int]], h: int, d: int) -> dict:
    rng = np.random.default_rng(5)
    return {
        "truncated": {"ids": [s[:-1] for s in good[:5]], "h": h, "d": d},
        "random": {"ids": [rng.integers(0, tok.vocab_size, 7).tolist() for _ in range(20)], "h": h, "d": d},
        "out_of_vocab": {"ids": [good[0] + [tok.vocab_size + 3], [-1] + good[1]], "h": h, "d": d},
        "empty": {"ids": [[]], "h": h, "d": d},
    }


def _check(tok: FastTokenizer, directory: Path, shapes: list[tuple[int, int, int]], tmp_path: Path) -> None:
    rng = np.random.default_rng(11)
    arrays = {f"chunks_{n}x{h}x{d}": walk_chunks(rng, n, h, d, step=0.3) for n, h, d in shapes}
    # values at the edges of [-1, 1] and beyond the trained range exercise clamping
    n, h, d = shapes[0]
    arrays[f"chunks_edge_{h}x{d}"] = rng.choice([-1.0, 1.0], size=(8, h, d))
    first = arrays[f"chunks_{n}x{h}x{d}"]
    bad = _bad_sequences(tok, tok.encode(first), h, d)
    meta, decoded = _run_processor(directory, arrays, bad, tmp_path)
    assert meta["class"] == "FasttokActionProcessor" and meta["vocab_size"] == tok.vocab_size
    for name, chunks in arrays.items():
        ids = tok.encode(chunks)
        assert meta["encode"][name] == ids, name
        ref = tok.decode(ids, horizon=chunks.shape[1], action_dim=chunks.shape[2])
        np.testing.assert_array_equal(decoded[name], ref.actions, err_msg=name)
        np.testing.assert_array_equal(decoded["valid_" + name], ref.valid)
    for name, spec in bad.items():
        ref = tok.decode(spec["ids"], horizon=spec["h"], action_dim=spec["d"])
        np.testing.assert_array_equal(decoded["valid_bad_" + name], ref.valid, err_msg=name)
        np.testing.assert_array_equal(decoded["bad_" + name], ref.actions, err_msg=name)
    assert not decoded["valid_bad_truncated"].any() and not decoded["valid_bad_out_of_vocab"].any()


def test_a_trained_directory_loads_with_auto_processor(run_cli, episodes_npz, tmp_path):
    path, _ = episodes_npz
    out = tmp_path / "trained"
    code, _, err = run_cli("train", path, "--horizon", "8steps", "--vocab-size", "400", "-o", out)
    assert code == 0, err
    cfg = json.loads((out / "processor_config.json").read_text())
    assert cfg["auto_map"] == {"AutoProcessor": "processing_fasttok.FasttokActionProcessor"}
    assert (out / "processing_fasttok.py").is_file()
    assert not (out / "NOTICE").exists()  # its own vocabulary: no FAST+ notice
    tok = FastTokenizer.load(out)
    assert tok.max_token is not None
    _check(tok, out, [(40, 8, 7), (30, 5, 7), (20, 12, 3), (10, 1, 2)], tmp_path)


def test_a_re_horizoned_fast_plus_loads_with_auto_processor_and_keeps_the_notice(run_cli, tmp_path, fast_plus):
    out = tmp_path / "fastplus-6"
    code, _, err = run_cli("re-horizon", "fast-plus", "--horizon", "6", "--action-dim", "3", "-o", out)
    assert code == 0, err
    notice = (out / "NOTICE").read_text()
    assert notice.startswith((fast_plus.path / "NOTICE").read_text().rstrip("\n"))
    assert "Modified by fasttok" in notice and fast_plus.sha256 in notice
    tok = FastTokenizer.load(out)
    assert tok.sha256 == fast_plus.sha256 and tok.max_token is None
    # re-horizoned again: the notice is carried once more, the change note not repeated
    again = tmp_path / "fastplus-10"
    assert run_cli("re-horizon", out, "--horizon", "10", "--action-dim", "2", "-o", again)[0] == 0
    assert (again / "NOTICE").read_text() == notice
    _check(tok, out, [(40, 6, 3), (30, 10, 7), (20, 4, 1), (10, 50, 2)], tmp_path)


def test_a_fast_plus_download_without_notice_gets_it_on_re_horizon(run_cli, tmp_path, fast_plus):
    import shutil

    hf = tmp_path / "hf-fast"
    shutil.copytree(fast_plus.path, hf)
    (hf / "NOTICE").unlink()
    out = tmp_path / "rh"
    assert run_cli("re-horizon", hf, "--horizon", "6", "--action-dim", "3", "-o", out)[0] == 0
    assert "Physical Intelligence" in (out / "NOTICE").read_text()


def test_the_processor_module_stands_alone():
    source = (Path(__file__).parents[2] / "fasttok" / "resources" / "hf" / "processing_fasttok.py").read_text()
    imports = {line.split()[1].split(".")[0] for line in source.splitlines() if line.startswith(("import ", "from "))}
    assert imports <= {"__future__", "math", "typing", "numpy", "scipy", "transformers"}


@pytest.mark.parametrize("h", [1, 2, 4, 6, 10, 15, 20, 50, 100])
def test_the_processor_range_rule_is_fasttok_s(h, fast_plus):
    """The module keeps its own copy of coef_range (it cannot import fasttok): the two must agree."""
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "processing_fasttok", Path(__file__).parents[2] / "fasttok" / "resources" / "hf" / "processing_fasttok.py"
    )
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    rule = module.FasttokActionProcessor.coef_range
    for tok in (fast_plus, fast_plus.with_config(max_token=40, min_coefficient=-30)):
        fake = type("Cfg", (), {"scale": tok.scale, "min_token": tok.min_token, "max_token": tok.max_token,
                                "min_coefficient": tok.config.get("min_coefficient")})()
        assert rule(fake, h) == tok.coef_range(h)


def test_fasttok_never_runs_the_processor_module_it_writes(tmp_path, fast_plus):
    out = fast_plus.with_config(time_horizon=6, action_dim=2).save(tmp_path / "t")
    marker = tmp_path / "executed"
    (out / "processing_fasttok.py").write_text(f"open({str(marker)!r}, 'w').write('ran')\n")
    FastTokenizer.load(out).encode(np.zeros((1, 6, 2)))
    assert not marker.exists()
