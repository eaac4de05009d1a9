"""The byte-level alphabet and vocab-entry bytes agree with the tokenizers ByteLevel decoder."""

from tokenizers import Tokenizer, decoders, models

from fasttok.bytelevel import bytes_to_unicode, capacity_from_bytes, entry_bytes


def test_alphabet_is_a_bijection_over_bytes():
    table = bytes_to_unicode()
    assert sorted(table) == list(range(256)) and len(set(table.values())) == 256


def test_entry_bytes_follow_the_rust_decoder():
    entries = ["Ā", "ÅĢ", "\x05", "Ā\x05", "a\x00b", "Ĳ"]
    vocab = {e: i for i, e in enumerate(entries)}
    bpe = Tokenizer(models.BPE(vocab=vocab, merges=[]))
    bpe.decoder = decoders.ByteLevel()
    for e, i in vocab.items():
        raw, live = entry_bytes(e)
        decoded = bpe.decode([i])
        assert raw.decode("utf-8", "replace") == decoded, e
        assert live == all(ch in set(bytes_to_unicode().values()) for ch in e)
    assert entry_bytes("Ā\x05") == (b"\xc4\x80\x05", False)  # whole-entry fallback, not per character


def test_capacity_counts_non_continuation_bytes():
    assert capacity_from_bytes([b"", b"a", b"\xc5\xa2", b"\xc5\xa2\xc5", b"\x80\x80"]).tolist() == [0, 1, 1, 2, 0]
