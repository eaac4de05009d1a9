"""Constrained multi-trajectory decoding: valid chunks within B, correct log-likelihoods, best-of-N and beam, sharing."""

from __future__ import annotations

import jax  # the policy extra: a missing one must fail, not skip
import jax.extend  # noqa: F401
import jax.numpy as jnp
import numpy as np
import pytest
from policy_helpers import BASE, EOS, NEXT, HandIdMap, HandPaliGemmaMap, fast_plus_tables, prompt, tiny_model

from fasttok.errors import InputError
from fasttok.policy import constraints_jax as cj
from fasttok.policy.decode import DecodeSpec, compiled_decoder, decode
from fasttok.policy.masks import device_tables, model_mask, support_ids, support_mask
from fasttok.policy.model import forward, output_head
from fasttok.tokenizer import FastTokenizer


def _run(mode="exact", n=4, tau=1.0, n_chunks=1, seed=0, B=10, P=6, logit_scale=1.0):
    tables = fast_plus_tables(B=B)
    cfg, params = tiny_model(logit_scale=logit_scale)
    idm = HandIdMap(BASE, tables.vocab_size, EOS, cfg.vocab_size)
    tokens, ar, valid = prompt(np.random.default_rng(seed), P=P)
    terms = [NEXT, EOS][-n_chunks:] if n_chunks == 1 else [NEXT, EOS]
    spec = DecodeSpec(n=n, B=B, n_chunks=n_chunks, mode=mode, temperature=tau)
    out = decode(params, cfg, spec, tables=device_tables(tables, mode), support=support_ids(idm), terminators=terms,
                 tokens=tokens, ar_mask=ar, valid=valid, key=jax.random.key(seed))
    return jax.tree_util.tree_map(np.asarray, out), (tables, cfg, params, tokens, ar, valid, terms)


def _emitted(out, j, terms):
    seq = []
    for k, term in enumerate(terms):
        seq += [int(v) + BASE for v in out.fast_ids[0, j, k, : out.chunk_len[0, j, k]]] + [term]
    return seq


_forward = jax.jit(forward, static_argnums=1)


def _masked_support(lg, terms, chunk, step, B, tables, state):
    """(masked support logits, their log-softmax): the action block plus the chunk's terminator, under the
    tables' exact/capacity mask (or only the B-token stop without tables)."""
    n_fast = 2048
    sup = np.concatenate([lg[BASE : BASE + n_fast], lg[[terms[chunk]]]])
    if tables is None:
        mask = np.concatenate([np.full(n_fast, step < B), [True]])
    else:
        complete = tables.is_complete(state)[0]
        act = tables.allowed(state)[0] & ~complete
        mask = np.concatenate([act, [complete or not act.any()]])
    x = np.where(mask, sup, -np.inf)
    return x, x - (x.max() + np.log(np.exp(x - x.max()).sum()))


def _replay_loglik(ctx, mode, seq):
    """Summed log-likelihood of ``seq`` on the constrained support, from the full forward pass (numpy masks)."""
    tables, cfg, params, tokens, ar, valid, terms = ctx
    tables = tables.with_mode(mode) if mode != "none" else None
    P, n_fast = tokens.shape[1], 2048
    width = 2 * (tables_B := 10) + 2  # padded to one length: one compilation for every replay
    assert len(seq) <= width and tables_B == ctx[0].B
    full = np.zeros((1, P + width), np.int32)
    full[0, :P], full[0, P : P + len(seq)] = tokens[0], seq
    ok = np.zeros(full.shape, bool)
    ok[0, : P + len(seq)] = True
    logits = np.asarray(_forward(params, cfg, full, np.concatenate([ar, np.ones((1, width), np.int32)], 1), ok))[0]
    state = None if tables is None else tables.initial_state(1)
    chunk, step, total = 0, 0, 0.0
    for i, tok in enumerate(seq):
        _, logp = _masked_support(logits[P - 1 + i], terms, chunk, step, tables_B, tables, state)
        is_term = tok == terms[chunk]
        total += logp[n_fast if is_term else tok - BASE]
        if is_term:
            chunk, step = chunk + 1, 0
            state = None if tables is None else tables.initial_state(1)
        else:
            step += 1
            if tables is not None:
                state = tables.advance(state, np.array([tok - BASE]), check=False)
    return total


def _reference_decode(ctx, mode, n, tau, key):
    """A straightforward decode: per trajectory and token, the full forward pass, numpy masks, the same uniforms.

    Returns each trajectory's emitted model ids (terminators included) and summed log-likelihood.
    """
    tables, cfg, params, tokens, ar, valid, terms = ctx
    tables = tables.with_mode(mode) if mode != "none" else None
    B, K, P, n_fast = ctx[0].B, len(terms), tokens.shape[1], 2048
    width = 2 * B + 2  # as _replay_loglik: one compilation
    uniforms = 1.0 - np.asarray(jax.random.uniform(key, (K * (B + 1), 1, n)), np.float64)
    seqs, logliks = [], []
    for j in range(n):
        seq, chunk, step, total = [], 0, 0, 0.0
        state = None if tables is None else tables.initial_state(1)
        for t in range(K * (B + 1)):
            full = np.zeros((1, P + width), np.int32)
            full[0, :P], full[0, P : P + len(seq)] = tokens[0], seq
            ok = np.zeros(full.shape, bool)
            ok[0, : P + len(seq)] = True
            lg = np.asarray(_forward(params, cfg, full, np.concatenate([ar, np.ones((1, width), np.int32)], 1), ok))
            lg = lg[0, P - 1 + len(seq)].astype(np.float64)
            x, logp = _masked_support(lg, terms, chunk, step, B, tables, state)
            p = np.exp((x - x.max()) / tau)
            cdf = np.cumsum(p / p.sum())
            choice = min(int(np.sum(cdf < uniforms[t, 0, j] * cdf[-1])), n_fast)
            total += logp[choice]
            if choice == n_fast:
                seq.append(terms[chunk])
                if chunk == K - 1:
                    break
                chunk, step = chunk + 1, 0
                state = None if tables is None else tables.initial_state(1)
            else:
                seq.append(BASE + choice)
                step += 1
                if tables is not None:
                    state = tables.advance(state, np.array([choice]), check=False)
        seqs.append(seq)
        logliks.append(total)
    return seqs, np.asarray(logliks)


@pytest.mark.parametrize("mode,tau,n_chunks", [("exact", 1.0, 1), ("exact", 1.0, 2), ("capacity", 0.7, 1),
                                               ("none", 1.0, 1)])
def test_decoded_ids_equal_a_straightforward_reference_decode(mode, tau, n_chunks):
    """The optimized loop (shared prompt cache, restricted head, one loop body) samples exactly the ids a
    per-token full-forward decode with the same uniforms samples, with the same log-likelihoods."""
    for seed in (0, 2):
        out, ctx = _run(mode=mode, n=4, tau=tau, n_chunks=n_chunks, seed=seed)
        seqs, ll = _reference_decode(ctx, mode, 4, tau, jax.random.key(seed))
        for j in range(4):
            assert _emitted(out, j, ctx[-1]) == seqs[j]
        np.testing.assert_allclose(out.loglik[0], ll, rtol=1e-4, atol=1e-3)


@pytest.mark.parametrize("n_chunks", [1, 2])
def test_exact_mode_random_weights_always_gives_valid_chunks_within_B(n_chunks):
    tok = FastTokenizer.load("fast-plus")
    for seed in range(3):
        out, (tables, *_rest) = _run(n=4, tau=1.0, n_chunks=n_chunks, seed=seed)  # specs shared with other tests
        assert out.valid.all()
        assert (out.chunk_len <= tables.B).all() and (out.chunk_len >= 1).all()
        for j in range(4):
            for k in range(n_chunks):
                ids = out.fast_ids[0, j, k, : out.chunk_len[0, j, k]].tolist()
                assert (out.fast_ids[0, j, k, out.chunk_len[0, j, k] :] == -1).all()
                assert tables.admits([ids])[0]
                assert tok.decode([ids], horizon=4, action_dim=2).valid[0]
        assert (out.n_tokens == out.chunk_len.sum(-1) + n_chunks).all()


def test_none_mode_stops_at_B():
    out, (tables, *_r) = _run(mode="none", n=4, tau=1.0)
    assert (out.chunk_len <= tables.B).all()
    assert out.valid.all()  # "ended within B"; whether it detokenizes is the caller's check


@pytest.mark.parametrize("mode,n,tau", [("exact", 4, 1.0), ("capacity", 4, 1.0), ("none", 4, 1.0),
                                        ("exact", 1, 0.0), ("exact", 4, 0.0)])
def test_loglik_is_the_constrained_support_likelihood_and_best_is_the_argmax(mode, n, tau):
    out, ctx = _run(mode=mode, n=n, tau=tau, n_chunks=2, seed=1)
    ll = out.loglik[0]
    for j in range(n):
        if np.isfinite(ll[j]):
            np.testing.assert_allclose(ll[j], _replay_loglik(ctx, mode, _emitted(out, j, ctx[-1])), rtol=1e-4, atol=1e-3)
    ok = out.valid[0].all(-1)
    # the best fully valid trajectory; when none is valid, the highest loglik (documented fallback)
    expected = np.argmax(np.where(ok, ll, -np.inf)) if ok.any() else np.argmax(ll)
    assert out.best[0] == int(expected)


def test_beam_search_returns_distinct_beams_and_beats_greedy():
    for seed in range(3):
        greedy, ctx = _run(n=1, tau=0.0, n_chunks=2, seed=seed, logit_scale=8.0)
        beam, _ = _run(n=4, tau=0.0, n_chunks=2, seed=seed, logit_scale=8.0)
        seqs = {tuple(_emitted(beam, j, ctx[-1])) for j in range(4)}
        assert len(seqs) == 4
        assert beam.loglik[0, beam.best[0]] >= greedy.loglik[0, 0] - 1e-4
        assert beam.loglik[0, beam.best[0]] == beam.loglik[0].max()


def test_prefix_cache_is_never_copied_per_trajectory():
    """No value in the compiled decoder holds N copies of the prompt's keys (shape …, N, P, H, Dh)."""
    tables = fast_plus_tables()
    cfg, params = tiny_model()
    N, P = 5, 7
    tokens, ar, valid = prompt(np.random.default_rng(0), P=P)
    spec = DecodeSpec(n=N, B=tables.B, mode="exact", temperature=1.0)
    dev = device_tables(tables, "exact")
    sup = jnp.asarray(support_ids(HandIdMap(BASE, 2048, EOS, cfg.vocab_size)))
    jaxpr = compiled_decoder(cfg, spec).trace(params, dev, sup, jnp.asarray([EOS]), tokens, ar, valid, None,
                                              jax.random.key(0), jnp.int32(0), jnp.int32(spec.max_new)).jaxpr
    shapes = []

    def walk(jx):
        for eqn in jx.eqns:
            shapes.extend(tuple(v.aval.shape) for v in eqn.outvars if hasattr(v.aval, "shape"))
            for sub in jax.extend.core.jaxprs_in_params(eqn.params):
                walk(sub)

    walk(jaxpr.jaxpr)
    bad = [s for s in shapes if any(s[i : i + 4] == (N, P, cfg.n_heads, cfg.head_dim) for i in range(len(s)))]
    assert shapes and not bad
    assert any(s[-4:] == (1, P, cfg.n_heads, cfg.head_dim) for s in shapes)  # the one shared copy


def _while_body(hlo: str) -> list[str]:
    """The instructions of the decode loop's body in an optimized HLO module (the while whose op is ``…/while``)."""
    import re

    body = next(re.search(r"body=%([\w.\-]+)", ln).group(1) for ln in hlo.splitlines()
                if " while(" in ln and 'op_name="jit(_decode)/while"' in ln)
    lines = hlo.split(f"%{body} ", 1)[1].split("\n}", 1)[0].splitlines()[1:]
    return [ln.strip() for ln in lines]


@pytest.mark.parametrize("n", [1, 3])
def test_decode_step_copies_no_cache_or_prompt_array(n):
    """Per loop iteration nothing of size of a layer's decoded-token cache or of the prompt's keys/values is copied:
    the cache is written in place and read where it lies, the prompt's arrays are read in the layout the matmuls
    use (a stacked cache or a transpose in the loop cost a copy per layer per step)."""
    tables = fast_plus_tables()
    cfg, params = tiny_model()
    P = 7
    tokens, ar, valid = prompt(np.random.default_rng(0), P=P)
    spec = DecodeSpec(n=n, B=tables.B, mode="exact", temperature=1.0)
    sup = jnp.asarray(support_ids(HandIdMap(BASE, 2048, EOS, cfg.vocab_size)))
    hlo = compiled_decoder(cfg, spec).lower(params, device_tables(tables, "exact"), sup, jnp.asarray([EOS]), tokens,
                                            ar, valid, None, jax.random.key(0), jnp.int32(0),
                                            jnp.int32(spec.max_new)).compile().as_text()
    H, Dh = cfg.n_heads, cfg.head_dim
    big = {f"f32[{n * H},{spec.max_new},{Dh}]", f"f32[{H},{P},{Dh}]", f"f32[{H},{Dh},{P}]",
           f"f32[1,{H},{P},{Dh}]", f"f32[1,{H},{Dh},{P}]"}
    body = _while_body(hlo)
    assert len(body) > 20
    made = [ln for ln in body if ln.split(" = ", 1)[-1].split(" ", 1)[0].split("{")[0] in big]
    # the only ops producing such arrays: the in-place slot writes (and free reinterpretations)
    bad = [ln for ln in made if not any(k in ln for k in ("dynamic-update-slice", "get-tuple-element(", " bitcast(",
                                                            " parameter("))]
    assert not bad, bad[:3]
    assert sum("dynamic-update-slice" in ln for ln in made) == 2 * cfg.n_layers


def test_one_compilation_per_spec():
    _run(n=4, tau=1.0, seed=0)
    _run(n=4, tau=1.0, seed=1)
    tables = fast_plus_tables()
    cfg, _ = tiny_model()
    assert compiled_decoder(cfg, DecodeSpec(n=4, B=tables.B, mode="exact", temperature=1.0))._cache_size() == 1


def test_bad_arguments_are_refused():
    tables = fast_plus_tables()
    cfg, params = tiny_model()
    idm = HandIdMap(BASE, 2048, EOS, cfg.vocab_size)
    tokens, ar, valid = prompt(np.random.default_rng(0))
    kw = dict(support=support_ids(idm), terminators=[EOS], tokens=tokens, ar_mask=ar, valid=valid)
    with pytest.raises(InputError, match="needs tables"):
        decode(params, cfg, DecodeSpec(B=tables.B), tables=None, **kw)
    with pytest.raises(InputError, match="B = "):
        decode(params, cfg, DecodeSpec(B=tables.B + 1), tables=device_tables(tables, "exact"), **kw)
    with pytest.raises(InputError, match="terminators"):
        decode(params, cfg, DecodeSpec(B=tables.B, n_chunks=2), tables=device_tables(tables, "exact"), **kw)
    with pytest.raises(InputError, match="max_len"):
        decode(params, cfg, DecodeSpec(B=tables.B, n_chunks=2), tables=device_tables(tables, "exact"),
               **dict(kw, terminators=[NEXT, EOS], tokens=np.zeros((1, 50), np.int32), ar_mask=np.zeros((1, 50)),
                      valid=np.ones((1, 50), bool)))
    with pytest.raises(InputError, match="FAST ids"):
        support_ids(HandIdMap(BASE, 100, EOS, cfg.vocab_size), n_fast=2048)
    with pytest.raises(InputError):
        DecodeSpec(mode="greedy")


def test_model_space_mask_through_the_paligemma_map():
    """The same tables drive an openpi decoder: the mask lands at V − 1 − 128 − v, EOS only when complete."""
    tables = fast_plus_tables()
    pg = HandPaliGemmaMap(2048)
    sup = support_ids(pg)
    assert sup[0] == 257152 - 129 and sup[2047] == 257152 - 129 - 2047
    dev = device_tables(tables, "exact")
    mmask = jax.jit(model_mask, static_argnums=(3, 4))
    state, np_state = cj.initial_state(2), tables.initial_state(2)
    seqs = [[int(t) for t in FastTokenizer.load("fast-plus").encode(np.zeros((4, 2)))[0]]] * 2
    for t in seqs[0]:
        mm = np.asarray(mmask(dev, state, jnp.asarray(sup), pg.eos_id, pg.model_vocab_size))
        sm = np.asarray(support_mask(dev, state, 2048, tables.B))
        np.testing.assert_array_equal(mm[:, sup], sm[:, :-1])
        assert not mm[:, pg.eos_id].any()
        assert mm.sum() == sm[:, :-1].sum()
        np.testing.assert_array_equal(sm[:, :-1], tables.allowed(np_state))
        assert mm[0, pg.to_model(t)]
        state = cj.advance(dev, state, jnp.asarray([t, t], jnp.int32))
        np_state = tables.advance(np_state, np.array([t, t]))
    mm = np.asarray(mmask(dev, state, jnp.asarray(sup), pg.eos_id, pg.model_vocab_size))
    assert mm[:, pg.eos_id].all() and mm.sum() == 2  # complete: EOS forced


def test_decode_loop_runs_no_op_split_across_threads():
    """On a CPU the decoder is compiled without XLA's parallel task assignment: no op of the loop body is split
    into per-thread partitions. At N > 1 with d_model ≥ 64 the next token's embedding gather was (and in ``small``
    the constraint row's too), and each split waited on a second thread on every step."""
    from fasttok.policy.config import model_config
    from fasttok.policy.model import init_params

    if jax.default_backend() != "cpu":
        pytest.skip("a CPU compilation option")  # pragma: no cover - the suite runs on CPU
    tables = fast_plus_tables()
    cfg = model_config("tiny", vocab_size=BASE + 2048, max_len=64, d_model=64, n_layers=1)
    params = init_params(cfg, jax.random.key(0))
    n = 4
    tokens, ar, valid = prompt(np.random.default_rng(0), P=7)
    spec = DecodeSpec(n=n, B=tables.B, mode="exact", temperature=1.0)
    sup = jnp.asarray(support_ids(HandIdMap(BASE, 2048, EOS, cfg.vocab_size)))
    hlo = compiled_decoder(cfg, spec).lower(params, device_tables(tables, "exact"), sup, jnp.asarray([EOS]), tokens,
                                            ar, valid, None, jax.random.key(0), jnp.int32(0),
                                            jnp.int32(spec.max_new)).compile().as_text()
    body = _while_body(hlo)
    assert len(body) > 20
    assert not [ln for ln in body if '"outer_dimension_partitions":["' in ln]


def test_head_blocks_give_the_same_logits():
    from fasttok.policy.decode import head_blocks
    from fasttok.policy.model import _logits

    cfg, params = tiny_model()
    ids = jnp.arange(BASE, BASE + 2048).tolist() + [EOS]
    head = output_head(params, cfg, jnp.asarray(ids))
    blocks = head_blocks(head, 256)
    assert [b.shape[1] for b in blocks] == [256] * 8 + [1]
    x = jax.random.normal(jax.random.key(1), (2, 4, cfg.d_model))
    np.testing.assert_allclose(np.asarray(_logits(params, cfg, x, blocks)), np.asarray(_logits(params, cfg, x, head)),
                               rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("n", [1, 4])
def test_a_head_computed_once_decodes_exactly_as_the_one_gathered_in_the_call(n):
    """Policy keeps the decode step's output head between calls (:func:`step_head`); handing it in changes nothing."""
    from fasttok.policy.decode import compiled_step_head, head_in_blocks

    out, (tables, cfg, params, tokens, ar, valid, terms) = _run(n=n, tau=1.0, seed=3)
    idm = HandIdMap(BASE, tables.vocab_size, EOS, cfg.vocab_size)
    head = compiled_step_head(cfg, head_in_blocks(n))(params, support_ids(idm), np.asarray(terms, np.int32))
    assert isinstance(head, tuple) == (n > 1)
    spec = DecodeSpec(n=n, B=tables.B, mode="exact", temperature=1.0)
    again = decode(params, cfg, spec, tables=device_tables(tables, "exact"), support=support_ids(idm), terminators=terms,
                   tokens=tokens, ar_mask=ar, valid=valid, key=jax.random.key(3), head=head)
    for a, b in zip(jax.tree_util.tree_leaves(out), jax.tree_util.tree_leaves(jax.tree_util.tree_map(np.asarray, again))):
        np.testing.assert_array_equal(a, b)
