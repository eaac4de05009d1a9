"""The byte-level alphabet of GPT-2-style BPE (the ``ByteLevel`` pre-tokenizer).

Each of the 256 byte values is shown as one printable unicode character; a
vocab entry is a string of such characters. Characters outside the map (the
reference ``fit`` recipe puts ``chr(0..32)`` and others into the vocab) stand
for their own UTF-8 bytes; the encoder can never emit them ("dead ids").
"""

from __future__ import annotations

from functools import lru_cache
from typing import TYPE_CHECKING, Any, Sequence

from fasttok.errors import InputError

if TYPE_CHECKING:
    import numpy as np


@lru_cache(maxsize=1)
def bytes_to_unicode() -> dict[int, str]:
    """byte value (0..255) → its printable stand-in character."""
    printable = (
        list(range(ord("!"), ord("~") + 1))
        + list(range(ord("¡"), ord("¬") + 1))
        + list(range(ord("®"), ord("ÿ") + 1))
    )
    table = {b: chr(b) for b in printable}
    extra = 0
    for b in range(256):
        if b not in table:
            table[b] = chr(256 + extra)
            extra += 1
    return table


@lru_cache(maxsize=1)
def unicode_to_bytes() -> dict[str, int]:
    """Inverse of :func:`bytes_to_unicode`."""
    return {c: b for b, c in bytes_to_unicode().items()}


def entry_bytes(entry: str) -> tuple[bytes, bool]:
    """Raw bytes of one vocab entry, as the ``ByteLevel`` decoder emits them, and whether it is live.

    An entry made only of byte-level characters maps to their bytes. An entry
    with *any* character outside the alphabet is emitted by the decoder as the
    UTF-8 of the whole entry (its fallback is per token, not per character);
    the encoder can never produce such an entry, so it is dead.
    """
    inverse = unicode_to_bytes()
    mapped = [inverse.get(ch) for ch in entry]
    if all(b is not None for b in mapped):
        return bytes(mapped), True  # type: ignore[arg-type]
    return entry.encode("utf-8", "surrogatepass"), False


def capacity_from_bytes(raw: "Sequence[bytes]") -> "np.ndarray":
    """C_v (V,) int32 from raw token bytes: the count of bytes outside 0x80–0xBF (vectorized)."""
    import numpy as np

    lengths = np.fromiter((len(b) for b in raw), dtype=np.int64, count=len(raw))
    if lengths.sum() == 0:
        return np.zeros(len(raw), dtype=np.int32)
    flat = np.frombuffer(b"".join(raw), dtype=np.uint8)
    lead = ((flat < 0x80) | (flat > 0xBF)).astype(np.int64)
    csum = np.concatenate([[0], np.cumsum(lead)])
    ends = np.cumsum(lengths)
    return (csum[ends] - csum[ends - lengths]).astype(np.int32)


def is_continuation(byte: int) -> bool:
    """UTF-8 continuation bytes are 0x80–0xBF."""
    return 0x80 <= byte <= 0xBF


def missing_byte_symbols(vocab: "dict[str, int]") -> list[int]:
    """Byte values (sorted) whose byte-level symbol is not a vocab entry.

    The BPE model splits a word into byte-level symbols and silently drops any
    symbol it has no id for (no ``unk_token`` in FAST vocabularies), so such a
    byte vanishes from every encoding that contains it.
    """
    return [b for b, ch in sorted(bytes_to_unicode().items()) if ch not in vocab]


def utf8_row_lengths(codes: "np.ndarray") -> "np.ndarray":
    """(N, L) code points → (N,) int64: bytes of each row's string in UTF-8 (vectorized)."""
    import numpy as np

    c = np.asarray(codes)
    return (1 + (c >= 0x80).astype(np.int64) + (c >= 0x800) + (c >= 0x10000)).sum(axis=1)


def row_byte_totals(ids: "Sequence[Sequence[int]]", id_lengths: "np.ndarray") -> "np.ndarray":
    """(N,) int64: Σ raw-byte length of each id sequence, given ``id_lengths`` (V,) (vectorized)."""
    from itertools import chain

    import numpy as np

    lengths = np.fromiter(map(len, ids), dtype=np.int64, count=len(ids))
    flat = np.fromiter(chain.from_iterable(ids), dtype=np.int64, count=int(lengths.sum()))
    csum = np.concatenate([[0], np.cumsum(id_lengths[flat], dtype=np.int64)])
    ends = np.cumsum(lengths)
    return csum[ends] - csum[ends - lengths]


def lost_bytes_error(lost_rows: Sequence[str], report: Any, vocab: "dict[str, int]") -> InputError:
    """The one-line refusal for chunks whose encoding lost bytes (``lost_rows``: some of their strings).

    ``report`` is the encode report with ``lost_chunks``, ``n_chunks`` and
    ``lost_bytes`` set; the bytes named are those of ``lost_rows`` that have
    no byte-level symbol in ``vocab``.
    """
    missing = set(missing_byte_symbols(vocab))
    seen = set().union(*(s.encode("utf-8") for s in lost_rows)) & missing
    why = (
        f"byte(s) {', '.join(f'0x{b:02x}' for b in sorted(seen))}: the tokenizer's vocab has no byte-level "
        "symbol for them, so the BPE drops them"
        if seen
        else "the BPE dropped them"
    )
    return InputError(
        f"{report.lost_chunks} of {report.n_chunks} chunk(s) lose {report.lost_bytes} byte(s) in encoding "
        f"({why}, and those chunks would not decode to H·d coefficients)",
        hint="retrain the tokenizer with this fasttok (fit always includes the 256 byte-level symbols), "
        "or encode with on_lost_bytes='count' to count the losses",
    )
