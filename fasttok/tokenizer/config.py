"""A tokenizer's settings: :class:`TokenizerConfig`, parsed and checked from ``processor_config.json``.

``processor_config.json`` fields are typed: ``scale`` a finite positive
number; ``min_token``, ``max_token``, ``min_coefficient`` integers;
``time_horizon``, ``action_dim``, ``vocab_size`` positive integers (each
but ``scale`` and ``min_token`` may be null). A ``fasttok`` block, when
present, must be an object whose ``format`` this fasttok reads.
``tokenizer.json`` must be UTF-8 text (a file cut mid-character is not).
A wrong field is one line naming the file and the field.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field, fields
from pathlib import Path
from types import MappingProxyType
from typing import Any, Mapping

from fasttok.errors import TokenizerError

TOKENIZER_FORMAT = 1
"""The ``fasttok.format`` this fasttok writes and reads in ``processor_config.json``."""

_INTEGERS = ("min_token", "max_token", "min_coefficient")
_POSITIVE_INTEGERS = ("time_horizon", "action_dim", "vocab_size")
_TYPED = ("scale",) + _INTEGERS + _POSITIVE_INTEGERS


def _is_int(value: Any) -> bool:
    if isinstance(value, bool):
        return False
    if isinstance(value, int):
        return True
    return isinstance(value, float) and math.isfinite(value) and value.is_integer()


def check_config(config: Mapping[str, Any], where: str, format_version: int = TOKENIZER_FORMAT) -> None:
    """Raise TokenizerError when a field of ``config`` (read from ``where``) has the wrong type or value."""
    scale = config.get("scale")
    if scale is not None and (isinstance(scale, bool) or not isinstance(scale, (int, float))
                              or not math.isfinite(scale) or scale <= 0):
        raise TokenizerError(f"{where}: 'scale' must be a positive number, got {scale!r}",
                             hint="e.g. \"scale\": 10")
    for key in _INTEGERS + _POSITIVE_INTEGERS:
        value = config.get(key)
        if value is None:
            continue
        if not _is_int(value) or (key in _POSITIVE_INTEGERS and value <= 0):
            kind = "a positive integer" if key in _POSITIVE_INTEGERS else "an integer"
            raise TokenizerError(f"{where}: '{key}' must be {kind} or null, got {value!r}")
    block = config.get("fasttok")
    if block is None:
        return
    if not isinstance(block, Mapping):
        raise TokenizerError(f"{where}: 'fasttok' must be an object, got {type(block).__name__}")
    if "format" in block and block["format"] != format_version:
        raise TokenizerError(
            f"{where}: fasttok.format is {block['format']!r}, this fasttok reads format {format_version}",
            hint="write it again with this fasttok: train or re-horizon",
        )


def read_tokenizer_json(path: Path) -> str:
    """The text of ``tokenizer.json``; TokenizerError naming the file when it cannot be read as UTF-8."""
    try:
        return Path(path).read_bytes().decode("utf-8")
    except OSError as exc:
        raise TokenizerError(f"cannot read {path}: {exc.strerror or exc}") from None
    except UnicodeDecodeError as exc:
        raise TokenizerError(
            f"{path} is not UTF-8 text (byte {exc.start}: {exc.reason}); the file is cut or damaged",
            hint="copy the tokenizer directory again",
        ) from None


def _opt_int(value: Any) -> int | None:
    return None if value is None else int(value)


@dataclass(frozen=True)
class TokenizerConfig:
    """The settings of a FAST tokenizer, typed (what ``processor_config.json`` says).

    ``scale``: quantization scale (coefficient q = round(scale · DCT)).
    ``min_token``: the coefficient whose character is chr(0). ``max_token``:
    the highest trained coefficient (None for FAST+, whose range then follows
    from the horizon). ``min_coefficient``: the lowest trained coefficient
    (``min_token`` when the file has none). ``time_horizon`` (steps) and
    ``action_dim``: decoding defaults, None when unset. ``vocab_size``: the
    size the file declares. ``code_start`` and ``first_code_point``: where
    ``fit`` placed the coefficient characters (from the ``fasttok`` block;
    None for other tokenizers). ``raw``: the whole file as read, read-only and
    in its key order (``save`` writes it back with these fields updated).
    """

    scale: float
    min_token: int
    max_token: int | None = None
    min_coefficient: int | None = None
    time_horizon: int | None = None
    action_dim: int | None = None
    vocab_size: int | None = None
    code_start: str | None = None
    first_code_point: int | None = None
    raw: Mapping[str, Any] = field(default_factory=dict, repr=False, hash=False)

    def __post_init__(self) -> None:
        if self.min_coefficient is None:
            object.__setattr__(self, "min_coefficient", self.min_token)
        if not self.raw:
            raw = {f.name: getattr(self, f.name) for f in fields(self)
                   if f.name in _TYPED and getattr(self, f.name) is not None}
            check_config(raw, "TokenizerConfig")
            object.__setattr__(self, "raw", MappingProxyType(raw))
        elif not isinstance(self.raw, MappingProxyType):
            object.__setattr__(self, "raw", MappingProxyType(copy.deepcopy(dict(self.raw))))

    @classmethod
    def from_dict(cls, config: Mapping[str, Any], where: str = "processor_config.json") -> "TokenizerConfig":
        """Parse and check a processor_config mapping (``where`` names it in errors); the mapping is copied."""
        check_config(config, where)
        for key in ("scale", "min_token"):
            if config.get(key) is None:
                raise TokenizerError(f"{Path(where).name} lacks '{key}'", hint="is this a FAST tokenizer?")
        block = config.get("fasttok") or {}
        return cls(
            scale=config["scale"],
            min_token=int(config["min_token"]),
            max_token=_opt_int(config.get("max_token")),
            min_coefficient=_opt_int(config.get("min_coefficient")),
            time_horizon=_opt_int(config.get("time_horizon")),
            action_dim=_opt_int(config.get("action_dim")),
            vocab_size=_opt_int(config.get("vocab_size")),
            code_start=block.get("code_start"),
            first_code_point=_opt_int(block.get("first_code_point")),
            raw=MappingProxyType(copy.deepcopy(dict(config))),
        )

    def replace(self, **changes: Any) -> "TokenizerConfig":
        """A new config with processor_config keys changed (e.g. ``time_horizon=6``), checked again."""
        return TokenizerConfig.from_dict({**self.raw, **changes}, where="TokenizerConfig")

    def to_dict(self) -> dict[str, Any]:
        """The processor_config mapping as a plain, independent dict (key order kept)."""
        return copy.deepcopy(dict(self.raw))

    def __reduce__(self) -> tuple[Any, ...]:  # pickle and deepcopy: the read-only mapping cannot be copied itself
        return (TokenizerConfig.from_dict, (self.to_dict(), "TokenizerConfig"))

    @property
    def fasttok(self) -> Mapping[str, Any]:
        """The ``fasttok`` block (training settings, provenance), empty when absent."""
        return self.raw.get("fasttok") or {}
