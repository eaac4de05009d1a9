"""Policy.load/infer on a tiny trained run, and the policy-bench command (profile read back by build-dp)."""

from __future__ import annotations

import json

import jax  # noqa: F401  the policy extra: a missing one must fail, not skip
import numpy as np
import pytest
from test_policy_train import tiny, write_demo_npz

from fasttok.constraints import build_tables
from fasttok.constraints.latency import LatencyProfile
from fasttok.deployment import DEPLOY_SAMPLES, DEPLOY_TEMPERATURE, deploy_facts
from fasttok.errors import InputError
from fasttok.policy import Policy


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A tiny realfast run (m = 4, d = 2, 3-D states) overfit on 6 windows of 2 episodes."""
    from fasttok.policy.train import main

    root = tmp_path_factory.mktemp("policy")
    data = write_demo_npz(root / "few.npz", n_episodes=2, T=10)
    main(tiny(data, root / "run", steps=150, checkpoint_every=150, noise_mode="none"))
    return root / "run", np.load(data)


def _windows(data):
    """(task, state, A[0:4], A[4:8]) of each training window (H = 8, stride 1)."""
    ends = [0, *data["episode_ends"].tolist()]
    out = []
    for e in range(len(ends) - 1):
        a, s = data["actions"][ends[e] : ends[e + 1]], data["states"][ends[e] : ends[e + 1]]
        for t in range(len(a) - 8 + 1):
            out.append((str(data["tasks"][e]), s[t], a[t : t + 4], a[t + 4 : t + 8]))
    return out


def test_an_overfit_run_decodes_its_training_chunks_back_exactly(run):
    path, data = run
    policy = Policy.load(path)
    tok, stats = policy.tokenizer, policy.bundle.action_stats
    enc = lambda a: tuple(tok.encode(stats.normalize(a)[0][None])[0])  # noqa: E731
    wins = _windows(data)
    assert len(wins) == 6
    hits = 0
    for task, state, first, second in wins:
        out = policy.infer(state, task, prefix=first)
        assert out.valid and out.actions.shape == (4, 2) and out.next_actions is None
        hits += out.fast_ids == (enc(second),)
        start = policy.infer({"state": state}, task)  # episode start: both chunks
        assert start.valid and start.next_actions.shape == (4, 2)
        hits += start.fast_ids == (enc(first), enc(second))
    assert hits == 12
    # and the decoded chunk is the training chunk in robot units, up to the tokenizer's quantization
    task, state, first, second = wins[0]
    out = policy.infer(state, task, prefix=first)
    assert np.abs(out.actions - second).max() < 0.1


def test_infer_contract_best_of_n_and_beam(run):
    path, data = run
    task, state, first, _ = _windows(data)[2]
    p4 = Policy.load(path, n_samples=4, temperature=1.0, seed=3)
    assert (p4.template, p4.horizon_steps, p4.action_dim, p4.state_dim, p4.fps) == ("realfast", 4, 2, 3, 20.0)
    out = p4.infer(state, task, prefix=first)
    assert out.latency_ms > 0 and out.n_valid == 4 and out.logliks.shape == (4,)
    assert out.loglik == pytest.approx(out.logliks.max())
    assert out.n_tokens == len(out.fast_ids[0]) + 1
    beam = Policy.load(path, n_samples=3, temperature=0.0)
    b = beam.infer(state, task, prefix=first)
    greedy = Policy.load(path, n_samples=1, temperature=0.0).infer(state, task, prefix=first)
    assert b.valid and b.loglik == pytest.approx(b.logliks.max()) and b.loglik >= greedy.loglik - 1e-4
    free = Policy.load(path, constraint_mode="none").infer(state, task, prefix=first)
    assert free.actions.shape == (4, 2)
    # a queue no chunk looked like (noisy actions) longer than the prefix budget: its high frequencies are dropped
    noisy = first + np.random.default_rng(0).normal(0, 2.0, first.shape)
    stats = p4.bundle.action_stats
    n_noisy = len(p4.tokenizer.encode(stats.normalize(noisy)[0][None])[0])
    p4._prefix_budget = min(p4._prefix_budget, n_noisy - 1)  # (a budget this prefix exceeds)
    ids = p4._encode_prefix(noisy)
    assert len(ids) <= p4._prefix_budget
    out = p4.infer(state, task, prefix=noisy)
    assert out.valid and out.actions.shape == (4, 2)


def test_one_deployment_default_for_policy_load_and_eval(run):
    """A user's ``Policy.load(RUN)`` decodes as ``fasttok eval`` measures by default (beam search over 4 beams)."""
    from fasttok.sim.evaluate import DEFAULT_POLICY_SAMPLES, EvalConfig

    path, data = run
    policy = Policy.load(path)
    assert (policy.n_samples, policy.temperature) == (DEPLOY_SAMPLES, DEPLOY_TEMPERATURE) == (4, 0.0)
    assert DEFAULT_POLICY_SAMPLES == DEPLOY_SAMPLES
    assert EvalConfig.__dataclass_fields__["temperature"].default == DEPLOY_TEMPERATURE
    assert policy.decoding == deploy_facts() == {"samples": 4, "temperature": 0.0, "decoding": "beam search, 4 beams"}
    assert policy.spec_for(True).beam and policy.spec_for(True).n == 4
    task, state, first, _ = _windows(data)[1]
    out = policy.infer(state, task, prefix=first)
    assert out.valid and out.logliks.shape == (4,)  # four beams decoded


def test_bad_inputs_are_refused(run, tmp_path):
    path, data = run
    task, state, first, _ = _windows(data)[0]
    policy = Policy.load(path)
    with pytest.raises(InputError, match="3"):
        policy.infer(state[:2], task)
    with pytest.raises(InputError, match="state"):
        policy.infer({"pos": state}, task)
    with pytest.raises(InputError, match="prefix"):
        policy.infer(state, task, prefix=first[:3])
    with pytest.raises(InputError, match="mode"):
        Policy.load(path, constraint_mode="greedy")
    other = build_tables(policy.tokenizer, B=6, horizon_steps=3, action_dim=2)
    with pytest.raises(InputError):
        Policy.load(path, tables=other)


def test_tables_with_a_larger_B_take_any_prefix_and_too_large_ones_are_refused_at_load(run):
    path, data = run
    task, state, _, _ = _windows(data)[0]
    from dataclasses import replace

    from fasttok.policy.checkpoints import load_bundle

    own = Policy.load(path)
    # a run whose prompt layout holds 3-token chunks (this tiny run's chunks take 5-7), given tables of B = 10
    bundle = load_bundle(path)
    narrow = replace(bundle, spec=replace(bundle.spec, max_chunk_tokens=3))
    wider = Policy(narrow, tables=build_tables(own.tokenizer, B=10, horizon_steps=4, action_dim=2))
    rng = np.random.default_rng(0)
    for _ in range(10):  # prefixes longer than the layout's chunks but within B: refused as "exceeds B = 3" before
        prefix = rng.uniform(-1, 1, (4, 2))
        assert len(wider._encode_prefix(prefix)) > 3
        assert wider.infer(state, task, prefix=prefix).actions.shape == (4, 2)
    with pytest.raises(InputError, match="more than the model's max_len"):
        Policy.load(path, tables=build_tables(own.tokenizer, B=200, horizon_steps=4, action_dim=2))


def test_policy_bench_json_profile_and_build_dp_reads_it(run, run_cli, tmp_path):
    path, _ = run
    prof = tmp_path / "profile.json"
    code, out, err = run_cli("policy-bench", path, "--json", "-o", prof, "--repeats", "2", "--no-beam", "--no-unconstrained")
    assert code == 0, err
    d = json.loads(out)
    for k in ("prefill_ms", "chunk_ms"):
        assert set(d[k]) == {"1", "2", "4"} and all(v > 0 for v in d[k].values())
    profile = LatencyProfile.load(prof)
    B = d["B"]
    # by default the profile is of the deployment decoding, the one Policy.load and eval use (beam search, 4 beams)
    assert sorted(profile.latency_ms) == list(range(1, B + 1)) and profile.n_trajectories == DEPLOY_SAMPLES == 4
    raw = json.loads(prof.read_text())
    want = {"samples": DEPLOY_SAMPLES, "temperature": DEPLOY_TEMPERATURE, "decoding": "beam search, 4 beams"}
    assert d["deploy"] == raw["deploy"] == want and raw["temperature"] == 0.0
    for L, v in raw["measured_max_ms"].items():  # the stated margin: 20 %, at least 1 ms
        assert profile.latency_ms[int(L)] == pytest.approx(v + max(0.2 * v, 1.0))
    # closing the loop: build-dp chooses B from the measured profile
    code, out, err = run_cli("build-dp", "-o", tmp_path / "t", "--latency-profile", prof, "--tokenizer", path / "tokenizer",
                             "--steps", "4", "--action-dim", "2", "--control-period", "10s", "--json")
    assert code == 0, err
    assert json.loads(out)["B"] == B


def test_policy_bench_bad_inputs_exit_2(run, run_cli, tmp_path):
    path, _ = run
    policy = Policy.load(path)
    build_tables(policy.tokenizer, B=6, horizon_steps=3, action_dim=2).save(tmp_path / "m3")
    code, out, err = run_cli("policy-bench", path, "--tables", tmp_path / "m3")
    assert code == 2 and err.startswith("fasttok: error:") and "m = 3" in err and len(err.strip().splitlines()) == 1
    code, _, err = run_cli("policy-bench", tmp_path / "nothing")
    assert code == 2 and "not a policy run" in err
    code, _, err = run_cli("policy-bench", path, "--n", "0,4")
    assert code == 2 and "--n" in err


def test_fast_template_bins_state_and_state_free_runs_decode_valid_chunks(tmp_path):
    """Barely trained runs of the other prompt variants: exact constraints still give valid chunks."""
    from fasttok.policy.train import main

    data = write_demo_npz(tmp_path / "d.npz", n_episodes=2, T=12)
    main(tiny(data, tmp_path / "fast", template="fast", state_format="bins", steps=3, checkpoint_every=3))
    fast = Policy.load(tmp_path / "fast", n_samples=2, temperature=1.0)
    assert (fast.template, fast.horizon_steps, fast.state_dim) == ("fast", 4, 3)
    out = fast.infer(np.zeros(3), "reach")
    assert out.valid and out.actions.shape == (4, 2) and out.next_actions is None
    with pytest.raises(InputError, match="prefix"):
        fast.infer(np.zeros(3), "reach", prefix=out.actions)
    bare = tmp_path / "bare.npz"
    np.savez(bare, actions=np.random.default_rng(0).uniform(-1, 1, (40, 2)), episode_ends=np.array([20, 40]))
    main(tiny(bare, tmp_path / "free", steps=3, checkpoint_every=3, allow_no_state=True, allow_no_task=True))
    free = Policy.load(tmp_path / "free")
    assert free.state_dim == 0
    start = free.infer(None, None)
    out = free.infer(None, "an instruction never seen", prefix=start.next_actions)  # unseen words → UNK
    assert start.valid and out.valid and out.actions.shape == (4, 2)
