"""Loading and saving tokenizer directories (the Hugging Face layout), and the bundled FAST+.

A directory holds ``tokenizer.json`` (the BPE), ``processor_config.json``
(:class:`~fasttok.tokenizer.config.TokenizerConfig`), optionally
``norm_stats.json`` and ``NOTICE``. Code files in a directory are never
executed by fasttok.

Every directory fasttok writes also carries ``processing_fasttok.py``
(fasttok's own processor, ``fasttok/resources/hf/``; it needs numpy, scipy
and transformers only) and an ``auto_map`` in ``processor_config.json``
naming it, so ``AutoProcessor.from_pretrained(dir, trust_remote_code=True)``
gives the reference interface: ``proc(chunks)`` → id lists, ``proc.decode(ids,
time_horizon=H, action_dim=d)`` → (N, H, d). When the directory reuses
FAST+'s vocabulary (its ``tokenizer.json`` is FAST+'s, byte for byte), FAST+'s
NOTICE goes with it, with a line saying what fasttok changed.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from functools import lru_cache
from importlib import resources
from pathlib import Path
from typing import Any, Mapping

from fasttok.artifacts import (
    DirectoryKind,
    atomic_directory,
    load_json_object,
    provenance,
    read_json_or_none,
    sha256_file,
    write_json_atomic,
)
from fasttok.errors import TokenizerError
from fasttok.tokenizer.config import TOKENIZER_FORMAT, TokenizerConfig, read_tokenizer_json

BUNDLED_NAMES = ("fast-plus", "fast+")
TOKENIZER_DIR = DirectoryKind(
    what="tokenizer directory",
    entries=frozenset({"tokenizer.json", "processor_config.json", "tokenizer_config.json",
                       "special_tokens_map.json", "norm_stats.json", "processing_fasttok.py", "NOTICE"}),
    is_ours=lambda p: isinstance(cfg := read_json_or_none(p / "processor_config.json"), dict) and "fasttok" in cfg,
)
"""A tokenizer directory fasttok wrote (its processor_config.json has a ``fasttok`` block)."""

PROCESSOR_MODULE = "processing_fasttok.py"
PROCESSOR_CLASS = "FasttokActionProcessor"
AUTO_MAP = {"AutoProcessor": f"{PROCESSOR_MODULE[:-3]}.{PROCESSOR_CLASS}"}
NOTICE = "NOTICE"
MODIFIED_MARK = "Modified by fasttok:"
_MODIFIED_NOTE = (
    f"{MODIFIED_MARK} processor_config.json (time_horizon, action_dim, a fasttok block, and an auto_map\n"
    f"naming {PROCESSOR_MODULE}, fasttok's own processor code, which is not Physical Intelligence's);\n"
    "tokenizer.json is FAST+'s, unchanged (sha256 above); norm_stats.json, if present, is fasttok's.\n"
)


def bundled_path(name: str = "fast-plus") -> Path:
    """Directory of a tokenizer shipped inside the package (only ``fast-plus`` now)."""
    if name.lower() not in BUNDLED_NAMES:
        raise TokenizerError(f"unknown bundled tokenizer '{name}'", hint="use fast-plus or a directory")
    return Path(str(resources.files("fasttok") / "resources" / "fast-plus"))


# ---------------------------------------------------------------------- loading
@dataclass(frozen=True)
class TokenizerFiles:
    """What a tokenizer directory holds, read and checked (``norm_stats``: a NormStats or None)."""

    path: Path
    tokenizer_json: str
    config: TokenizerConfig
    sha256: str
    norm_stats: Any
    notice: str | None


def read_directory(path_or_name: str | os.PathLike) -> TokenizerFiles:
    """Read a tokenizer directory (a file inside it counts) or the bundled ``"fast-plus"``.

    A path that exists takes precedence over the name.
    """
    p = Path(path_or_name)
    if not p.exists():
        if str(path_or_name).lower() in BUNDLED_NAMES:
            p = bundled_path()
        else:
            raise TokenizerError(
                f"tokenizer not found: {path_or_name}",
                hint="give a directory with tokenizer.json and processor_config.json, or 'fast-plus'",
            )
    if p.is_file():
        p = p.parent
    tj, pc = p / "tokenizer.json", p / "processor_config.json"
    for f in (tj, pc):
        if not f.is_file():
            raise TokenizerError(f"{p} has no {f.name}", hint="a FAST tokenizer directory holds tokenizer.json and processor_config.json")
    config = TokenizerConfig.from_dict(load_json_object(pc, TokenizerError), where=str(pc))
    text = read_tokenizer_json(tj)
    norm = None
    ns = p / "norm_stats.json"
    if ns.is_file():
        from fasttok.normalize import NormStats

        norm = NormStats.load(ns)
        if config.action_dim is not None and config.action_dim != norm.dim:
            raise TokenizerError(
                f"{ns} has {norm.dim} dimension(s) but {pc.name} says action_dim {config.action_dim}",
                hint="the directory's files disagree; rewrite it with fasttok train or re-horizon",
            )
    notice = (p / NOTICE).read_text(encoding="utf-8") if (p / NOTICE).is_file() else None
    return TokenizerFiles(p, text, config, sha256_file(tj), norm, notice)


# ---------------------------------------------------------------------- saving
def saved_config(config: TokenizerConfig, vocab_size: int, meta: Mapping[str, Any]) -> dict[str, Any]:
    """The processor_config.json a save writes: ``config`` with the typed fields, ``auto_map`` and provenance."""
    out = config.to_dict()
    out.update(
        scale=config.scale,
        vocab_size=vocab_size,
        min_token=config.min_token,
        time_horizon=config.time_horizon,
        action_dim=config.action_dim,
    )
    if config.max_token is not None:
        out["max_token"] = config.max_token
    out["auto_map"] = dict(AUTO_MAP)  # fasttok's own processor module (fasttok never runs it)
    out["processor_class"] = PROCESSOR_CLASS
    block = dict(out.get("fasttok", {}))
    block.update({"format": TOKENIZER_FORMAT, **provenance(), **meta})
    out["fasttok"] = block
    return out


def write_directory(
    directory: Path, tokenizer_json: str, config: dict[str, Any], *, sha256: str, notice: str | None,
    norm_stats: Any, extra_files: Mapping[str, Any],
) -> None:
    """Write the HF-layout directory atomically (``config`` as :func:`saved_config` made it)."""
    notice = notice_for(sha256, notice)
    with atomic_directory(directory, TOKENIZER_DIR) as tmp:
        (tmp / "tokenizer.json").write_text(tokenizer_json, encoding="utf-8")
        write_json_atomic(tmp / "processor_config.json", config)
        write_json_atomic(
            tmp / "tokenizer_config.json",
            {
                "tokenizer_class": "PreTrainedTokenizerFast",
                "clean_up_tokenization_spaces": False,
                "model_max_length": 1000000,
            },
        )
        write_json_atomic(tmp / "special_tokens_map.json", {})
        (tmp / PROCESSOR_MODULE).write_text(processor_source(), encoding="utf-8")
        if notice is not None:
            (tmp / NOTICE).write_text(notice, encoding="utf-8")
        if norm_stats is not None:
            norm_stats.save(tmp / "norm_stats.json")
        for name, content in extra_files.items():
            (tmp / name).write_text(content if isinstance(content, str) else json.dumps(content, indent=2))


def processor_source() -> str:
    """The text of fasttok's processor module (copied into each saved directory)."""
    return (resources.files("fasttok") / "resources" / "hf" / PROCESSOR_MODULE).read_text(encoding="utf-8")


@lru_cache(maxsize=1)
def fast_plus_sha256() -> str:
    """sha256 of the bundled FAST+ ``tokenizer.json``."""
    return sha256_file(bundled_path() / "tokenizer.json")


def fast_plus_notice() -> str:
    """The bundled FAST+ NOTICE text."""
    return (bundled_path() / NOTICE).read_text(encoding="utf-8")


def notice_for(sha256: str, loaded_notice: str | None) -> str | None:
    """The NOTICE a directory with this ``tokenizer.json`` must carry, or None.

    A NOTICE the tokenizer was loaded with is kept; FAST+'s vocabulary (by
    sha256) brings FAST+'s NOTICE even when the source directory had none (a
    Hugging Face download). Either way fasttok's change note is added once.
    """
    text = loaded_notice
    if text is None and sha256 == fast_plus_sha256():
        text = fast_plus_notice()
    if text is None:
        return None
    if MODIFIED_MARK not in text:
        text = text.rstrip("\n") + "\n\n" + _MODIFIED_NOTE
    return text
