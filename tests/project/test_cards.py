"""Dataset cards shipped inside the package."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import pytest

import fasttok
from fasttok.cards import DatasetCard, list_cards, load_card, match_card
from fasttok.errors import InputError

ROOT = Path(__file__).resolve().parents[2]


def test_cards_listed_and_valid():
    assert {"droid", "libero", "metaworld"} <= set(list_cards())
    for name in list_cards():
        card = load_card(name)
        assert isinstance(card, DatasetCard) and card.name == name
        assert card.fps > 0 and len(card.dim_names) == card.action_dim
        assert card.description and card.notes


@pytest.mark.parametrize(
    "name, fps, dim, first, last",
    [
        ("droid", 15, 8, "joint_0_velocity", "gripper_position"),
        ("libero", 10, 7, "dx", "gripper"),
        ("metaworld", 80, 4, "dx", "gripper"),
    ],
)
def test_card_contents(name, fps, dim, first, last):
    card = load_card(name)
    assert card.fps == fps and card.action_dim == dim
    assert card.dim_names[0] == first and card.dim_names[-1] == last


def test_metaworld_card_matches_fixture_and_notes():
    info = json.loads((ROOT / "tests/fixtures/metaworld-lerobot-v3/meta/info.json").read_text())
    card = load_card("MetaWorld")
    assert card.fps == info["fps"] and card.dim_names == info["features"]["action"]["names"]
    text = " ".join(card.notes)
    assert "0.01 m" in text and "[-1, 1]" in text


def test_match_card():
    assert match_card(80, 4).name == "metaworld"
    assert match_card(15.0, 8).name == "droid"
    assert match_card(None, 7).name == "libero"
    assert match_card(30, 7) is None
    assert match_card(10, 5) is None


def test_unknown_card_lists_known():
    with pytest.raises(InputError, match="metaworld"):
        load_card("aloha")


def test_cards_live_inside_the_package_and_are_package_data():
    pkg_cards = Path(fasttok.__file__).parent / "resources" / "cards"
    assert sorted(p.stem for p in pkg_cards.glob("*.toml")) == list_cards()
    pyproject = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert "resources/cards/*" in pyproject["tool"]["setuptools"]["package-data"]["fasttok"]
    assert "fasttok/resources/cards" in (ROOT / "datasets/cards/README.md").read_text()
