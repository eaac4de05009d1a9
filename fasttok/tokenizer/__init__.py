"""The FAST action tokenizer (:class:`FastTokenizer`) and its parts, one job per module.

* :mod:`~fasttok.tokenizer.config`: :class:`TokenizerConfig`, processor_config.json parsed and checked.
* :mod:`~fasttok.tokenizer.codec`: DCT-II, quantization, coefficient ↔ character, the coefficient range.
* :mod:`~fasttok.tokenizer.bpe`: coefficient strings → ids through the BPE, with its fast paths.
* :mod:`~fasttok.tokenizer.engines`: the BPE engines (HF ``tokenizers``, ``tiktoken`` where it is exact).
* :mod:`~fasttok.tokenizer.vocab`: each id's bytes, dead ids, C_v, UTF-8 byte roles.
* :mod:`~fasttok.tokenizer.training`: fitting the BPE on normalized chunks.
* :mod:`~fasttok.tokenizer.storage`: loading and saving directories (HF layout), the bundled FAST+.
* :mod:`~fasttok.tokenizer.results`: :class:`EncodeReport` and :class:`DecodeResult`.
* :mod:`~fasttok.tokenizer.core`: :class:`FastTokenizer`, the composition of those.

Shapes: a chunk is (H, d) — H time steps, d action dims — of normalized
actions in [-1, 1]; a batch is (N, H, d).
"""

from fasttok.errors import InputError, TokenizerError
from fasttok.tokenizer.bpe import BpePipeline, lost_bytes_error
from fasttok.tokenizer.codec import (
    COEF_BOUND_MARGIN,
    LETTER_BLOCKS,
    REPLACEMENT_CHAR,
    SURROGATE_HI,
    SURROGATE_LO,
    codes_to_strings,
    coef_bound,
    letter_block_start,
)
from fasttok.tokenizer.config import TOKENIZER_FORMAT, TokenizerConfig, check_config, read_tokenizer_json
from fasttok.tokenizer.core import FastTokenizer
from fasttok.tokenizer.engines import ENGINES, Engine, tiktoken_blockers
from fasttok.tokenizer.results import DecodeResult, EncodeReport
from fasttok.tokenizer.storage import BUNDLED_NAMES, TOKENIZER_DIR, bundled_path
from fasttok.tokenizer.vocab import (
    bytes_to_unicode,
    capacity_from_bytes,
    entry_bytes,
    row_byte_totals,
    utf8_row_lengths,
)

__all__ = [
    "BUNDLED_NAMES",
    "ENGINES",
    "Engine",
    "COEF_BOUND_MARGIN",
    "LETTER_BLOCKS",
    "REPLACEMENT_CHAR",
    "SURROGATE_HI",
    "SURROGATE_LO",
    "TOKENIZER_DIR",
    "TOKENIZER_FORMAT",
    "BpePipeline",
    "DecodeResult",
    "EncodeReport",
    "FastTokenizer",
    "InputError",
    "TokenizerConfig",
    "TokenizerError",
    "bundled_path",
    "bytes_to_unicode",
    "capacity_from_bytes",
    "check_config",
    "codes_to_strings",
    "coef_bound",
    "entry_bytes",
    "letter_block_start",
    "lost_bytes_error",
    "tiktoken_blockers",
    "read_tokenizer_json",
    "row_byte_totals",
    "utf8_row_lengths",
]
