"""Old home of the byte-level alphabet and C_v helpers: now :mod:`fasttok.tokenizer.vocab` (re-exported here)."""

from fasttok.tokenizer.bpe import lost_bytes_error
from fasttok.tokenizer.vocab import (
    bytes_to_unicode,
    capacity_from_bytes,
    entry_bytes,
    is_continuation,
    missing_byte_symbols,
    row_byte_totals,
    unicode_to_bytes,
    utf8_row_lengths,
)

__all__ = [
    "bytes_to_unicode",
    "capacity_from_bytes",
    "entry_bytes",
    "is_continuation",
    "lost_bytes_error",
    "missing_byte_symbols",
    "row_byte_totals",
    "unicode_to_bytes",
    "utf8_row_lengths",
]
