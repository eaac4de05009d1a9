"""What makes a saved tokenizer directory load with ``transformers.AutoProcessor``.

Every tokenizer directory fasttok writes carries ``processing_fasttok.py``
(fasttok's own processor, ``fasttok/resources/hf/``; it needs numpy, scipy and
transformers only) and an ``auto_map`` in ``processor_config.json`` naming it,
so ``AutoProcessor.from_pretrained(dir, trust_remote_code=True)`` gives the
reference interface: ``proc(chunks)`` → id lists, ``proc.decode(ids,
time_horizon=H, action_dim=d)`` → (N, H, d). fasttok itself never executes it.

When the directory reuses FAST+'s vocabulary (its ``tokenizer.json`` is
FAST+'s, byte for byte), FAST+'s NOTICE goes with it, with a line saying what
fasttok changed.
"""

from __future__ import annotations

from functools import lru_cache
from importlib import resources
from pathlib import Path

from fasttok.artifacts import sha256_file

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


def processor_source() -> str:
    """The text of fasttok's processor module (copied into each saved directory)."""
    return (resources.files("fasttok") / "resources" / "hf" / PROCESSOR_MODULE).read_text(encoding="utf-8")


@lru_cache(maxsize=1)
def fast_plus_sha256() -> str:
    """sha256 of the bundled FAST+ ``tokenizer.json``."""
    return sha256_file(Path(str(resources.files("fasttok") / "resources" / "fast-plus" / "tokenizer.json")))


def fast_plus_notice() -> str:
    """The bundled FAST+ NOTICE text."""
    return (resources.files("fasttok") / "resources" / "fast-plus" / NOTICE).read_text(encoding="utf-8")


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
