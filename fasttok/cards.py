"""Dataset cards: the control rate, action layout and caveats of well-known robot datasets.

Cards are TOML files shipped inside the package (``fasttok/resources/cards/``),
read with :mod:`tomllib` and :mod:`importlib.resources`, so an installed
fasttok finds them without a source checkout and without the network. Keys:
``name``, ``description``, ``fps`` (Hz), ``action_dim``, ``dim_names`` (one
per dimension), ``notes`` (a list of strings).
"""

from __future__ import annotations

import tomllib
from dataclasses import asdict, dataclass, field
from importlib import resources
from typing import Any

from fasttok.errors import InputError

_CARDS_DIR = ("resources", "cards")


@dataclass(frozen=True)
class DatasetCard:
    """One dataset's action layout: ``action_dim`` dims named ``dim_names``, at ``fps`` Hz."""

    name: str
    fps: float
    action_dim: int
    dim_names: list[str]
    description: str = ""
    notes: list[str] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def _cards_root():
    root = resources.files("fasttok")
    for part in _CARDS_DIR:
        root = root / part
    return root


def _parse(name: str, text: str) -> DatasetCard:
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"dataset card '{name}' is not valid TOML: {exc}") from None
    try:
        card = DatasetCard(
            name=str(raw.get("name", name)),
            fps=float(raw["fps"]),
            action_dim=int(raw["action_dim"]),
            dim_names=[str(n) for n in raw["dim_names"]],
            description=str(raw.get("description", "")),
            notes=[str(n) for n in (raw.get("notes") or [])],
        )
    except KeyError as exc:
        raise InputError(f"dataset card '{name}' lacks '{exc.args[0]}'") from None
    if len(card.dim_names) != card.action_dim:
        raise InputError(f"dataset card '{name}': {len(card.dim_names)} dim_names for action_dim {card.action_dim}")
    return card


def list_cards() -> list[str]:
    """Names of the shipped cards, sorted."""
    return sorted(p.name[: -len(".toml")] for p in _cards_root().iterdir() if p.name.endswith(".toml"))


def load_card(name: str) -> DatasetCard:
    """The card called ``name`` (case-insensitive); InputError listing the cards if there is none."""
    key = str(name).strip().lower()
    path = _cards_root() / f"{key}.toml"
    if not key or not path.is_file():
        raise InputError(f"no dataset card '{name}'", hint=f"known cards: {', '.join(list_cards())}")
    return _parse(key, path.read_text(encoding="utf-8"))


def match_card(fps: float | None, action_dim: int, rel_tol: float = 0.01) -> DatasetCard | None:
    """The one card with this ``action_dim`` and ``fps`` (within ``rel_tol``), else None.

    With ``fps`` None the dimension alone must single out one card; when
    several cards match, None is returned (ambiguous).
    """
    found = []
    for name in list_cards():
        card = load_card(name)
        if card.action_dim != int(action_dim):
            continue
        if fps is not None and abs(card.fps - float(fps)) > rel_tol * card.fps:
            continue
        found.append(card)
    return found[0] if len(found) == 1 else None
