"""--workers: the same JSON for any number of worker processes (floats included), and the engine options."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import LEROBOT_V3

from fasttok.parallel import shard_positions
from fasttok.testing.data import sine_episodes


def _npz(path, seed: int, nan: bool = False):
    eps = sine_episodes(np.random.default_rng(seed), 23, 5, lo=4, hi=90)
    if nan:
        eps[3][7, 2] = np.nan  # a dropped chunk, counted
    np.savez(path, actions=np.concatenate(eps), episode_ends=np.cumsum([len(e) for e in eps]), fps=np.array(10.0))
    return path


def test_shards_are_contiguous_and_cover_every_position():
    assert shard_positions(7, 3) == [[0, 1], [2, 3, 4], [5, 6]]
    assert shard_positions(2, 5) == [[0], [1]]
    assert shard_positions(0, 3) == []


def test_stats_json_is_identical_for_1_2_and_3_workers(run_cli, tmp_path):
    sources = [_npz(tmp_path / "a.npz", 0), _npz(tmp_path / "b.npz", 1, nan=True), LEROBOT_V3]
    outs = {}
    for w in (1, 2, 3):
        code, out, err = run_cli("stats", *sources, "--horizon", "300ms,1s", "--robot-units", "--json",
                                 "--workers", w)
        assert code == 0, err
        outs[w] = json.loads(out)
        assert outs[w].pop("engine", None) == (None if w == 1 else {"name": "local", "workers": w})
    assert len(outs[1]["results"]) == 6 and outs[1]["results"][1]["nonfinite_chunks_dropped"] == 0
    assert outs[1]["results"][2]["nonfinite_chunks_dropped"] > 0
    assert outs[1] == outs[2] == outs[3]  # every float bit for bit


@pytest.mark.parametrize("args, message", [
    (("--workers", "0"), "--workers"),
    (("--address", "auto"), "--address applies to --engine ray only"),
    (("--engine", "spark"), "unknown --engine 'spark'"),
])
def test_bad_engine_options_are_one_line_errors(run_cli, tmp_path, args, message):
    code, out, err = run_cli("stats", _npz(tmp_path / "a.npz", 0), *args)
    assert code == 2 and message in err and out == ""


def test_build_dp_coverage_is_identical_for_1_and_2_workers(run_cli, tmp_path):
    src = _npz(tmp_path / "a.npz", 2, nan=True)
    outs = []
    for w in (1, 2):
        code, out, err = run_cli("build-dp", "-o", tmp_path / f"dp{w}", "--auto-B", "0.99", "--horizon", "500ms",
                                 "--coverage", src, "--json", "--workers", w)
        assert code == 0, err
        res = json.loads(out)
        for key in ("build_time_s", "output", "engine"):
            res.pop(key, None)
        outs.append(res)
    assert outs[0]["coverage"]["n_chunks"] > 0 and outs[0]["coverage"]["nonfinite_chunks_dropped"] > 0
    assert outs[0] == outs[1]


def test_streamed_quantile_passes_mapped_over_worker_shards_are_exact(tmp_path):
    from fasttok.normalize import compute_norm_stats
    from fasttok.parallel import Engine, Runner
    from fasttok.parallel.tasks import pass_runner, shard_refs
    from fasttok.readers import ReadOptions, open_source

    rng = np.random.default_rng(5)
    eps = [rng.standard_normal((int(rng.integers(500, 1500)), 3)) for _ in range(12)]
    eps[4][10, 1] = 1e9  # an outlier: refinement passes, not one gather
    path = tmp_path / "q.npz"
    np.savez(path, actions=np.concatenate(eps), episode_ends=np.cumsum([len(e) for e in eps]), fps=np.array(10.0))
    source = open_source(path)
    ref = compute_norm_stats(source, in_memory_limit=1000, gather_limit=2000)
    engine = Engine("local", 2)
    with Runner(engine) as runner:
        run_pass = pass_runner(shard_refs(path, ReadOptions(), source.count(), engine), runner)
        par = compute_norm_stats(source, in_memory_limit=1000, gather_limit=2000, run_pass=run_pass)
    allv = np.concatenate(eps)
    np.testing.assert_array_equal(par.q01, np.quantile(allv, 0.01, axis=0))
    np.testing.assert_array_equal(par.q99, ref.q99)


def test_the_moments_pass_in_workers_gives_the_same_floats_as_one_process(tmp_path):
    """Mean, std, min, max and count computed in 2 workers (per-block moments merged in order) equal one
    process's bit for bit, on a directory of files (with NaN rows) and on one long episode in blocks."""
    from fasttok.multisource import open_many
    from fasttok.normalize import compute_norm_stats
    from fasttok.parallel import Engine, Runner
    from fasttok.parallel.tasks import moments_runner, pass_runner
    from fasttok.readers import ReadOptions, open_source
    from fasttok_cli.source_options import CliSource

    rng = np.random.default_rng(11)
    root = tmp_path / "eps"
    root.mkdir()
    for i in range(9):
        a = rng.standard_normal((int(rng.integers(200, 900)), 3)) * (i + 1) + 100.0 * i
        a[5, 2] = np.nan
        np.save(root / f"e{i}.npy", a)
    engine = Engine("local", 2)
    with Runner(engine) as runner:
        many, read = open_many(str(root), ReadOptions(fps=10.0), runner)
        source = CliSource(root, many, read, many=True)
        calls = []
        run_moments = moments_runner(source.refs(engine), runner)

        def counted(rows: int):
            calls.append(rows)
            return run_moments(rows)

        par = compute_norm_stats(many, in_memory_limit=1000, run_pass=pass_runner(source.refs(engine), runner),
                                 run_moments=counted)
    one = compute_norm_stats(open_source(root, read), in_memory_limit=1000)
    whole = compute_norm_stats(open_source(root, read))  # values kept: in-memory quantiles, moments here
    assert len(calls) == 1 and len(source.refs(engine)) > 1
    for field in ("mean", "std", "min", "max", "q01", "q99"):
        np.testing.assert_array_equal(getattr(par, field), getattr(one, field), err_msg=field)
        np.testing.assert_array_equal(getattr(par, field), getattr(whole, field), err_msg=field)
    assert par.count == one.count == whole.count

    from fasttok.moments import moment_blocks

    long = rng.standard_normal((5000, 2)) + 3.0
    one_ep = tmp_path / "long.npy"
    np.save(one_ep, long)
    acc_blocks = moment_blocks(open_source(one_ep, fps=10.0), 1024)
    assert list(acc_blocks.counts) == [1024] * 4 + [904]  # blocks counted from the episode's first step


def test_train_evaluation_in_workers_gives_the_same_json(run_cli, tmp_path):
    src = _npz(tmp_path / "a.npz", 3)
    outs = []
    for w in (1, 2):
        code, out, err = run_cli("train", src, "--horizon", "500ms", "--vocab-size", "300", "-o", tmp_path / f"t{w}",
                                 "--json", "--workers", w)
        assert code == 0, err
        res = json.loads(out)
        res.pop("output")
        res.pop("engine", None)
        outs.append(res)
    assert [r["split"] for r in outs[0]["results"]] == ["train", "held_out"]
    assert outs[0] == outs[1]


def test_an_error_in_a_worker_comes_back_as_the_same_one_line_error():
    import pickle

    from fasttok.errors import HorizonError, MissingExtraError
    from fasttok.horizon import parse_horizon
    from fasttok.parallel import Engine, run_tasks

    err = pickle.loads(pickle.dumps(MissingExtraError("ray", "ray")))
    assert type(err) is MissingExtraError and str(err) == str(MissingExtraError("ray", "ray"))
    with pytest.raises(HorizonError) as got:
        run_tasks([(parse_horizon, ("400ms",)), (parse_horizon, ("four",))], Engine("local", 2))
    with pytest.raises(HorizonError) as direct:
        parse_horizon("four")
    assert str(got.value) == str(direct.value)


def test_stats_json_names_the_bpe_engine_and_workers_encode_with_the_callers_engine(run_cli, tmp_path):
    from fasttok.parallel.tasks import TokenizerRef
    from fasttok.tokenizer import FastTokenizer

    auto = FastTokenizer.load("fast-plus")
    code, out, err = run_cli("stats", _npz(tmp_path / "a.npz", 0), "--horizon", "300ms", "--json")
    assert code == 0, err
    assert json.loads(out)["results"][0]["bpe_engine"] == auto.engine in ("hf", "tiktoken")
    for engine in ("hf", "auto"):
        tok = FastTokenizer.load("fast-plus", engine=engine)
        rebuilt = TokenizerRef.of(tok).load()  # what a worker process encodes with
        assert rebuilt.engine == tok.engine and rebuilt.engine_request == engine


def test_one_long_episode_is_cut_into_step_ranges_and_the_json_is_identical(run_cli, tmp_path, monkeypatch):
    """A single-episode .npy spreads over the workers in step ranges (forced small here): windows that
    straddle a range boundary are measured once (each range reads H − 1 steps past its end), on the
    episode's stride grid; the episode, its values and clips are counted once. --json equals --workers 1."""
    from fasttok import normalize
    from fasttok.normalize import compute_norm_stats
    from fasttok.parallel import Engine, Runner, tasks
    from fasttok.parallel.tasks import moments_runner, pass_runner
    from fasttok_cli.source_options import open_data
    from fasttok_cli.source_params import SourceOptions

    monkeypatch.setattr(normalize, "MOMENTS_BLOCK_ROWS", 256)
    monkeypatch.setattr(tasks, "RANGE_STEPS", 512)
    rng = np.random.default_rng(2)
    a = np.cumsum(rng.standard_normal((5003, 3)) * 0.05, axis=0)
    a[767, 1] = np.nan  # a dropped row next to a range boundary (768)
    path = tmp_path / "long.npy"
    np.save(path, a)
    engine = Engine("local", 2)
    refs = open_data(path, SourceOptions(fps=10.0)).refs(engine, step_ranges=True)
    bounds = [r.steps for r in refs]
    assert len(bounds) > 4 and bounds[0][0] == 0 and bounds[-1][1] == 5003
    assert all(s % 256 == 0 and e == nxt for (s, e, _), (nxt, _, _) in zip(bounds, bounds[1:]))
    docs = {}
    for w in ("1", "2"):
        code, out, err = run_cli("stats", path, "--fps", "10", "--horizon", "1s,2500ms", "--stride", "3",
                                 "--robot-units", "--json", "--workers", w)
        assert code == 0, err
        docs[w] = json.loads(out)
        docs[w].pop("engine", None)
    first = docs["1"]["results"][0]
    assert first["n_episodes"] == 1 and first["n_chunks"] == len(range(0, 5003 - 10 + 1, 3)) - 3
    assert first["nonfinite_chunks_dropped"] == 3 and first["n_values"] == 5003 * 3
    assert docs["1"] == docs["2"]  # every float bit for bit
    source = open_data(path, SourceOptions(fps=10.0)).episodes
    one = compute_norm_stats(source, in_memory_limit=100)
    with Runner(engine) as runner:
        par = compute_norm_stats(source, in_memory_limit=100, run_pass=pass_runner(refs, runner),
                                 run_moments=moments_runner(refs, runner))
    for field in ("mean", "std", "min", "max", "q01", "q99"):
        np.testing.assert_array_equal(getattr(par, field), getattr(one, field), err_msg=field)
