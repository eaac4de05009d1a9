"""The byte-level alphabet of GPT-2-style BPE (the ``ByteLevel`` pre-tokenizer).

Each of the 256 byte values is shown as one printable unicode character; a
vocab entry is a string of such characters. Characters outside the map (the
reference ``fit`` recipe puts ``chr(0..32)`` and others into the vocab) stand
for their own UTF-8 bytes; the encoder can never emit them ("dead ids").
"""

from __future__ import annotations

from functools import lru_cache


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
    """Raw bytes of one vocab entry, and whether the encoder can ever emit it.

    Characters in the byte-level alphabet map to their byte; any other
    character stands for its own UTF-8 bytes and makes the entry dead.
    """
    inverse = unicode_to_bytes()
    out = bytearray()
    live = True
    for ch in entry:
        b = inverse.get(ch)
        if b is None:
            live = False
            out.extend(ch.encode("utf-8", "surrogatepass"))
        else:
            out.append(b)
    return bytes(out), live


def is_continuation(byte: int) -> bool:
    """UTF-8 continuation bytes are 0x80–0xBF."""
    return 0x80 <= byte <= 0xBF
