"""Shared by the log readers (MCAP, rosbag), by job; this module re-exports them under their old names.

* :mod:`fasttok.readers.flatten`: message types and shapes, generic flattening.
* :mod:`fasttok.readers.extract`: :func:`build_extractor` → :class:`Extractor`, a per-schema plan
  (message → flat (d,) vector), ``--field`` paths.
* :mod:`fasttok.readers.topics`: :func:`rank_topics`, :func:`select_topic`, :func:`choose_topic`.
* :mod:`fasttok.readers.assemble`: :func:`collect` (messages → (T, d) array) and
  :func:`episodes_from_arrays` (timed, cleaned, split :class:`~fasttok.episodes.Episodes`).
"""

from __future__ import annotations

from fasttok.readers.assemble import collect, episodes_from_arrays
from fasttok.readers.extract import Extractor, build_extractor, parse_field_path
from fasttok.readers.flatten import HEADER_TYPES, normalize_type
from fasttok.readers.topics import (
    EXCLUDED_TOPICS,
    EXCLUDED_TYPES,
    SAMPLE_SEARCH,
    TopicInfo,
    TopicPlan,
    choose_topic,
    is_excluded,
    rank_topics,
    score_topic,
    select_topic,
)

__all__ = [
    "EXCLUDED_TOPICS", "EXCLUDED_TYPES", "HEADER_TYPES", "SAMPLE_SEARCH", "Extractor", "TopicInfo", "TopicPlan",
    "build_extractor", "choose_topic", "collect", "episodes_from_arrays", "is_excluded", "normalize_type",
    "parse_field_path", "rank_topics", "score_topic", "select_topic",
]
