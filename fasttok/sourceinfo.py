"""Typed facts a reader found about its source, carried by :class:`fasttok.episodes.Episodes`.

Other modules (writers, normalization, the CLI) read these fields, never a
reader's own ``metadata`` keys:

- :class:`RateEstimate`: what a log's timestamps say about the control rate (Hz).
- :class:`TopicChoice`: the log topic the actions came from, how it was timed and ranked.
- :class:`SourceStats`: the source's own per-dimension statistics (LeRobot ``meta/stats.json``).
- :class:`ReadCounts`: messages skipped or dropped and NaN/inf values kept while reading.

Each has ``to_dict()`` giving the JSON form ``--json`` reports (docs/json.md).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from typing import Any, Mapping


@dataclass
class RateEstimate:
    """What the timestamps of one log say about its control rate.

    ``fps``: the chosen rate in Hz (None with fewer than 2 distinct stamps).
    ``fps_source``: a printable sentence on how it was found.
    ``median_rate_hz``: 1 / median period within segments.
    ``count_rate_hz``: (samples − 1) / span, summed over segments (gaps excluded).
    ``snapped``: ``fps`` is a standard rate, or the nearest integer Hz, within 2 % of an estimate.
    ``snapped_to``: ``"standard"`` or ``"integer"`` when snapped, else None.
    ``n_gaps``: splits made at gaps (segments − 1).
    ``n_duplicates``: samples dropped for repeating the previous timestamp.
    ``n_nonmonotonic``: places where a stamp is earlier than its predecessor.
    ``segments``: [start, stop) sample indices into the cleaned sequence.
    ``period_s``: the median period in seconds.
    """

    fps: float | None
    fps_source: str
    median_rate_hz: float | None
    count_rate_hz: float | None
    snapped: bool
    n_gaps: int
    n_duplicates: int
    n_nonmonotonic: int
    warnings: list[str] = field(default_factory=list)
    segments: list[tuple[int, int]] = field(default_factory=list)
    period_s: float | None = None
    snapped_to: str | None = None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        d = asdict(self)
        d["segments"] = [list(s) for s in self.segments]
        return d


@dataclass(frozen=True)
class TopicChoice:
    """The log topic a reader took the actions from.

    ``topic``, ``msgtype`` (normalized ``pkg/msg/Name``), ``field`` (the field
    path read, None for the whole message), ``timestamps`` (which stamps timed
    it: header or log time), ``gap_factor`` (episodes split at gaps above this
    × the median period), ``n_messages`` (messages read, after dropping
    duplicates), ``ranking`` (one dict per topic: topic, type, count, dims,
    score, note — best first), ``auto`` (True when ranking chose the topic,
    False when ``--topic`` named it).
    """

    topic: str
    msgtype: str
    field: str | None
    timestamps: str
    gap_factor: float
    n_messages: int
    ranking: tuple[dict[str, Any], ...] = ()
    auto: bool = True


@dataclass(frozen=True)
class SourceStats:
    """The source's own statistics of the selected action dimensions.

    ``stats``: per-statistic lists, one value per selected dimension (``min``,
    ``max``, ``mean``, ``std``, and ``q01`` … ``q99`` where the source has them),
    in robot units. ``where``: the file they came from, relative to the
    source, plus how (``"meta/stats.json"``, ``"meta/episodes_stats.jsonl (aggregated …)"``).
    """

    stats: Mapping[str, Any]
    where: str = "meta/stats.json"

    @property
    def file(self) -> str:
        """The file name alone (the first word of ``where``)."""
        return self.where.split(" ")[0]


@dataclass(frozen=True)
class ReadCounts:
    """What a reader dropped or kept-but-flagged while reading.

    ``skipped_messages``: logs with ``--skip-bad-messages``: ``{"count", "by_kind",
    "first_index", "first"}`` (None when none were skipped). ``duplicates_dropped``:
    logs: re-sent duplicate messages dropped (None for sources without messages).
    ``nonfinite_values``: NaN/inf values kept (stats/train drop their chunks).
    ``nonfinite_messages``: logs: messages holding them (None for other sources).
    """

    skipped_messages: Mapping[str, Any] | None = None
    duplicates_dropped: int | None = None
    nonfinite_values: int = 0
    nonfinite_messages: int | None = None
