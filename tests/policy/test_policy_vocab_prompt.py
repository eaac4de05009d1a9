"""Vocabulary layout, id maps and prompt templates (numpy only, no JAX)."""

from __future__ import annotations

import numpy as np
import pytest

from fasttok.errors import ArtifactError, InputError
from fasttok.policy.prompt import PromptSpec, deployment_prefix, split_generated, training_batch, training_sequence
from fasttok.policy.vocab import ActionIdMap, BlockIdMap, PaliGemmaIdMap, Vocabulary, instruction_words

TASKS = ["pick-place-v3", "push_v3", "Reach the goal"]


def test_words_and_unk():
    assert instruction_words("Pick_place-V3  now") == ["pick", "place", "v3", "now"]
    v = Vocabulary.build(TASKS, n_fast=2048, n_state_slots=2)
    assert v.words == tuple(sorted({"pick", "place", "v3", "push", "reach", "the", "goal"}))
    ids = v.encode_task("pick the banana")
    assert ids[0] == v.index["pick"] and ids[1] == v.index["the"] and ids[2] == v.unk_id
    assert v.encode_task(None) == []


def test_words_of_any_script_are_kept_and_old_vocabularies_keep_their_split():
    tasks = ["Öffne die Tür, bitte!", "拿起杯子", "move -> left; (fast)"]
    assert instruction_words(tasks[0]) == ["öffne", "die", "tür", "bitte"] and instruction_words(tasks[1]) == ["拿起杯子"]
    assert instruction_words("नमस्ते दरवाज़ा खोलो") == ["नमस्ते", "दरवाज़ा", "खोलो"]  # combining marks stay in the word
    assert instruction_words("เปิดประตู") == ["เปิดประตู"]
    assert instruction_words("cafe\u0301 au lait") == instruction_words("café au lait") == ["café", "au", "lait"]  # NFC
    for ascii_text in ("Pick_place-V3  now", "reach the goal (x2)", "a-b;c"):
        assert instruction_words(ascii_text) == instruction_words(ascii_text, "ascii")  # ASCII: both rules agree
    v = Vocabulary.build(tasks, n_fast=100)
    assert {"öffne", "tür", "拿起杯子", "move", "left", "fast"} <= set(v.words)
    assert v.encode_task("拿起杯子") != v.encode_task("") and v.unk_id not in v.encode_task("öffne die tür")
    w = Vocabulary.from_json(v.to_json())
    assert w == v and w.word_rule == "unicode"
    assert v.to_json()["format"] == 2
    old_file = {k: x for k, x in v.to_json().items() if k != "word_rule"} | {"format": 1}  # before the rule was kept
    with pytest.raises(ArtifactError):
        Vocabulary.from_json({**old_file, "format": 2})  # format 2 must say its rule
    old_file["words"] = ["bitte", "die", "ffne", "r", "t"]
    old_file["size"] = v.size - len(v.words) + 5
    old = Vocabulary.from_json(old_file)
    assert old.word_rule == "ascii" and old.encode_task("Öffne die Tür") == [old.index[x] for x in ("ffne", "die", "t", "r")]
    assert old.grown(["Tür zu"]).words[-1:] == ("zu",)  # growth keeps the run's own split
    with pytest.raises(ArtifactError, match="unknown instruction word rule"):
        Vocabulary.from_json({**v.to_json(), "word_rule": "klingon"})


def test_layout_blocks_are_contiguous_and_named():
    v = Vocabulary.build(TASKS, n_fast=2048, n_state_slots=3)
    assert (v.pad_id, v.bos_id, v.eos_id, v.unk_id) == (0, 1, 2, 3)
    assert v.state_bin_base == v.word_base + len(v.words)
    assert v.state_slot_base == v.state_bin_base + 256
    assert v.action_base == v.state_slot_base + 3
    assert v.size == v.action_base + 2048
    assert v.token_name(v.next_action_id) == "Next Action:"
    assert v.token_name(v.action_base + 5) == "<fast5>"
    assert v.token_name(v.state_slot_base + 2) == "<state2>"
    with pytest.raises(InputError):
        v.token_name(v.size)


def test_vocab_json_roundtrip_and_refusal():
    v = Vocabulary.build(TASKS, n_fast=100, n_state_slots=1)
    w = Vocabulary.from_json(v.to_json())
    assert w == v and w.size == v.size and w.index == v.index
    bad = {**v.to_json(), "format": 99}
    with pytest.raises(ArtifactError):
        Vocabulary.from_json(bad)


def test_growth_remaps_old_rows():
    old = Vocabulary.build(["push v3"], n_fast=50)
    new = old.grown(["pick place v3"])
    assert new.words[: len(old.words)] == old.words
    remap = new.remap_from(old)
    assert remap[new.index["push"]] == old.index["push"]
    assert remap[new.index["pick"]] == -1
    assert remap[new.action_base + 7] == old.action_base + 7
    assert remap[new.eos_id] == old.eos_id
    with pytest.raises(ArtifactError):
        new.remap_from(Vocabulary.build(["push"], n_fast=51))


def test_block_id_map_roundtrip_and_mask():
    v = Vocabulary.build(TASKS, n_fast=64)
    m = v.id_map
    assert isinstance(m, ActionIdMap)
    fast = np.arange(64)
    assert np.array_equal(m.to_fast(m.to_model(fast)), fast)
    assert m.is_action(m.to_model(fast)).all() and not m.is_action(np.array([m.eos_id])).any()
    mask = np.zeros((2, 64), dtype=bool)
    mask[0, 3] = mask[1, 63] = True
    full = m.scatter_mask(mask)
    assert full.shape == (2, v.size)
    assert np.flatnonzero(full[0]).tolist() == [v.action_base + 3]
    assert np.flatnonzero(full[1]).tolist() == [v.action_base + 63]
    with pytest.raises(InputError):
        BlockIdMap(base=10, n_fast=10, eos_id=2, model_vocab_size=15)


def test_paligemma_map_is_openpi_layout():
    m = PaliGemmaIdMap()
    assert m.model_vocab_size == 257152
    # openpi: paligemma_vocab_size - 1 - 128 - fast_id
    assert int(m.to_model(np.int64(0))) == 257152 - 1 - 128
    assert int(m.to_model(np.int64(2047))) == 257152 - 1 - 128 - 2047
    ids = np.array([0, 1, 500, 2047])
    assert np.array_equal(m.to_fast(m.to_model(ids)), ids)
    assert m.is_action(m.to_model(ids)).all()
    assert not m.is_action(np.array([257151, 1])).any()  # the skipped top 128 and EOS are not action ids
    assert m.eos_id == 1 and m.stop_ids == (1,)
    assert PaliGemmaIdMap(bar_id=1234).stop_ids == (1234, 1)
    # the constraint masks index FAST ids; through the map they select the matching PaliGemma ids
    allowed = np.array([2, 9])
    assert sorted(m.to_model(allowed).tolist()) == [257152 - 129 - 9, 257152 - 129 - 2]


def _names(v, ids, mask=None):
    return [v.token_name(t) for i, t in enumerate(ids) if mask is None or mask[i]]


def test_fast_template_masks():
    v = Vocabulary.build(TASKS, n_fast=64, n_state_slots=2)
    spec = PromptSpec(template="fast", state_dim=4, max_chunk_tokens=8)
    tok, ar, loss = training_sequence(v, spec, "push v3", np.zeros(4), [[5, 6, 7]])
    assert _names(v, tok) == ["<bos>", "Task:", "push", "v3", ",", "State:", "<state0>", "<state1>", ";",
                              "Action:", "<fast5>", "<fast6>", "<fast7>", "<eos>"]
    assert _names(v, tok, loss) == ["Action:", "<fast5>", "<fast6>", "<fast7>", "<eos>"]
    n_prefix = tok.index(v.semicolon_id) + 1
    assert ar == [0] * n_prefix + [1] * (len(tok) - n_prefix)


def test_realfast_template_masks_cover_both_headers():
    v = Vocabulary.build(TASKS, n_fast=64, n_state_slots=1)
    spec = PromptSpec(template="realfast", state_dim=3, max_chunk_tokens=8)
    tok, ar, loss = training_sequence(v, spec, "reach", None, [[1, 2], [3]])
    assert _names(v, tok, loss) == ["Action:", "<fast1>", "<fast2>", "Next Action:", "<fast3>", "<eos>"]
    assert not any(loss[: tok.index(v.action_id)])  # nothing of task or state
    with pytest.raises(InputError):
        training_sequence(v, spec, "reach", None, [[1, 2]])


def test_bins_state_and_batch_padding():
    v = Vocabulary.build(TASKS, n_fast=64)
    spec = PromptSpec(template="fast", state_format="bins", state_dim=3, max_chunk_tokens=4)
    batch = training_batch(v, spec, ["push", None], np.array([[-1.0, 0.0, 1.0], [0.5, 0.5, 0.5]]), [[[1]], [[2, 3]]])
    assert batch.tokens.shape == (2, spec.max_len(v))
    row = batch.tokens[0][batch.valid[0]].tolist()
    bins = [t - v.state_bin_base for t in row if v.state_bin_base <= t < v.state_slot_base]
    assert bins == [0, 128, 255]
    assert not batch.loss_mask[~batch.valid].any()
    assert (batch.tokens[~batch.valid] == v.pad_id).all()
    with pytest.raises(InputError):
        training_batch(v, spec, ["push"], None, [[[1, 2, 3, 4, 5]]])  # chunk longer than B


def test_deployment_prefix_matches_training_layout():
    v = Vocabulary.build(TASKS, n_fast=64, n_state_slots=1)
    spec = PromptSpec(template="realfast", state_dim=2, max_chunk_tokens=8)
    tok, ar, _ = training_sequence(v, spec, "push", None, [[1, 2], [3, 4]])
    p, par = deployment_prefix(v, spec, "push", None, [1, 2])
    assert p.tolist() == tok[: len(p)] and par.tolist() == ar[: len(p)]
    assert v.token_name(p[-1]) == "Next Action:"
    start, _ = deployment_prefix(v, spec, "push", None, None)
    assert v.token_name(start[-1]) == "Action:" and start.tolist() == tok[: len(start)]
    chunks, ended = split_generated(v, tok[len(start):])
    assert chunks == [[1, 2], [3, 4]] and ended
    with pytest.raises(InputError):
        deployment_prefix(v, PromptSpec(template="fast"), "push", None, [1])
