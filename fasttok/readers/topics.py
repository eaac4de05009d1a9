"""Topic ranking: which topic of a log holds the actions.

:func:`rank_topics` scores topics as action candidates (command words and
types up, state words, excluded types and topics out); :func:`select_topic`
applies ``--topic``, refuses ties and explains an empty choice;
:func:`choose_topic` runs the whole probe → rank → select → extractor step for
a reader that can list its topics and fetch a topic's first message.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Sequence

from fasttok.errors import SourceError
from fasttok.readers import ReadOptions
from fasttok.readers.extract import Extractor, build_extractor
from fasttok.readers.flatten import normalize_type
from fasttok.readers.named import (
    SKIP_HINT,
    BadMessage,
)

EXCLUDED_TYPES = frozenset(
    {
        "sensor_msgs/Image",
        "sensor_msgs/CompressedImage",
        "sensor_msgs/CameraInfo",
        "sensor_msgs/PointCloud2",
        "sensor_msgs/PointCloud",
        "sensor_msgs/LaserScan",
        "sensor_msgs/Imu",
        "tf2_msgs/TFMessage",
        "tf/tfMessage",
        "std_msgs/String",
        "rcl_interfaces/Log",
        "rosgraph_msgs/Log",
        "rosgraph_msgs/Clock",
        "rcl_interfaces/ParameterEvent",
        "diagnostic_msgs/DiagnosticArray",
        "foxglove/CompressedImage",
        "foxglove/RawImage",
        "foxglove/Log",
    }
)
EXCLUDED_TOPICS = frozenset(
    {"/tf", "/tf_static", "/rosout", "/rosout_agg", "/parameter_events", "/clock", "/diagnostics"}
)

COMMAND_TYPE_SCORES: dict[str, int] = {
    "trajectory_msgs/JointTrajectory": 3,
    "control_msgs/JointJog": 3,
    "geometry_msgs/Twist": 3,
    "geometry_msgs/TwistStamped": 3,
    "std_msgs/Float64MultiArray": 2,
    "std_msgs/Float32MultiArray": 2,
    "sensor_msgs/JointState": -3,
    "nav_msgs/Odometry": -4,
    "geometry_msgs/PoseWithCovarianceStamped": -2,
}
_COMMAND_WORDS = frozenset(
    {"cmd", "command", "commands", "action", "actions", "target", "targets", "goal", "setpoint",
     "teleop", "control", "ctrl", "cmd_vel", "desired"}
)
_STATE_WORDS = frozenset(
    {"state", "states", "joint_states", "odom", "odometry", "feedback", "status", "obs",
     "observation", "observations", "measured", "sensor", "sensors", "current", "actual", "log"}
)


# --------------------------------------------------------------------------- topic ranking


@dataclass
class TopicInfo:
    """One topic of a log as the ranking sees it (``dims`` None when not sampled)."""

    topic: str
    type: str
    n_messages: int
    dims: int | None = None
    note: str = ""


def _words(topic: str) -> set[str]:
    parts = [p for p in re.split(r"[/_\-.]+", topic.lower()) if p]
    words = set(parts)
    segs = [s for s in topic.lower().split("/") if s]
    words.update(segs)
    return words


def is_excluded(topic: str, msgtype: str) -> str | None:
    """Why a topic can never be an action topic (images, tf, strings ...), or None."""
    t = normalize_type(msgtype)
    if topic in EXCLUDED_TOPICS:
        return f"excluded: {topic} is infrastructure"
    if t in EXCLUDED_TYPES:
        return f"excluded: {t} is not an action type"
    return None


def score_topic(info: TopicInfo) -> tuple[float | None, str]:
    """(score, reason): higher is more likely the action topic; None = excluded."""
    why = is_excluded(info.topic, info.type)
    if why:
        return None, why
    if info.dims is not None and info.dims == 0:
        return None, "excluded: no numeric fields"
    if info.note:
        return None, f"excluded: {info.note}"
    t = normalize_type(info.type)
    score = 1.0
    reasons = ["numeric"]
    ts = COMMAND_TYPE_SCORES.get(t)
    if ts:
        score += ts
        reasons.append(f"{'command' if ts > 0 else 'state'} type {t} ({ts:+d})")
    words = _words(info.topic)
    if words & _COMMAND_WORDS:
        score += 4
        reasons.append(f"name says command ({', '.join(sorted(words & _COMMAND_WORDS))}) (+4)")
    if words & _STATE_WORDS:
        score -= 4
        reasons.append(f"name says state ({', '.join(sorted(words & _STATE_WORDS))}) (-4)")
    if info.n_messages < 2:
        score -= 2
        reasons.append("fewer than 2 messages (-2)")
    return score, "; ".join(reasons)


def rank_topics(infos: Iterable[TopicInfo]) -> list[dict[str, Any]]:
    """Printable ranking, best first: [{topic, type, score, n_messages, dims, reason}]."""
    rows = []
    for info in infos:
        score, reason = score_topic(info)
        rows.append({"topic": info.topic, "type": info.type, "score": score,
                     "n_messages": info.n_messages, "dims": info.dims, "reason": reason})
    rows.sort(key=lambda r: (r["score"] is None, -float(r["score"] or 0.0), str(r["topic"])))
    return rows


def _topic_list(infos: Sequence[TopicInfo]) -> str:
    return ", ".join(f"{i.topic} ({normalize_type(i.type) or '?'}, {i.n_messages} msgs)" for i in infos) or "none"


def select_topic(
    ranking: list[dict[str, Any]], infos: Sequence[TopicInfo], source: str, override: str | None
) -> str:
    """The action topic: ``override`` when given, else the unique best candidate (score > 0)."""
    if override is not None:
        known = {i.topic: i for i in infos}
        if override not in known:
            raise SourceError(f"topic {override!r} is not in {source}; topics: {_topic_list(infos)}",
                              hint="pick one with --topic")
        return override
    cands = [r for r in ranking if r["score"] is not None and r["score"] > 0]
    if not cands:
        raise SourceError(f"no action topic found in {source}; topics: {_topic_list(infos)}",
                          hint="pick one with --topic")
    if len(cands) > 1 and cands[0]["score"] == cands[1]["score"]:
        tied = [r["topic"] for r in cands if r["score"] == cands[0]["score"]]
        raise SourceError(
            f"ambiguous action topic in {source}: {', '.join(tied)} score equally ({cands[0]['score']:g})",
            hint="choose one with --topic",
        )
    return str(cands[0]["topic"])


@dataclass
class TopicPlan:
    """What :func:`choose_topic` settled on: the action topic, its type, first message and plan."""

    topic: str
    msgtype: str
    sample: Any
    extractor: Extractor
    ranking: list[dict[str, Any]]


SAMPLE_SEARCH = 1000
"""How many messages of a topic :func:`choose_topic` reads to find one to plan from, past bad ones."""


def _sample(topic: str, msgtype: str, first: Any, messages_of: Callable[[str], Iterable[Any]] | None,
            field_path: str | None, joints: Sequence[str] | None = None) -> tuple[Any, Extractor]:
    """The first message of a topic that can be planned from (past stop/cancel and other bad messages)."""
    try:
        return first, build_extractor(first, msgtype, field_path, joints)
    except BadMessage as exc:
        if messages_of is None:
            raise SourceError(f"topic {topic}: message 0 {exc.text}", hint=SKIP_HINT) from None
        for k, msg in enumerate(messages_of(topic)):
            if k >= SAMPLE_SEARCH:
                break
            try:
                return msg, build_extractor(msg, msgtype, field_path, joints)
            except BadMessage:
                continue
        raise SourceError(f"topic {topic}: message 0 {exc.text}, and no later message (of the first "
                          f"{SAMPLE_SEARCH}) can be read either", hint="pick another --topic or --field") from None


def choose_topic(
    topics: Sequence[tuple[str, str, int]],
    first_message: Callable[[str], Any],
    options: ReadOptions,
    source: str,
    messages_of: Callable[[str], Iterable[Any]] | None = None,
) -> TopicPlan:
    """Probe, rank and pick the action topic of a log; build its extractor (shared by MCAP and rosbag).

    ``topics``: (topic, message type, message count) per topic. ``first_message(topic)``
    returns the topic's first decoded message (or None); it may raise, which
    makes the topic a non-candidate (or a SourceError when ``--topic`` named it).
    ``messages_of(topic)``, when given, iterates a topic's decoded messages: a
    first message that cannot be planned from (a JointTrajectory stop without
    points) is then passed over for the next good one (the plan's sample;
    :func:`collect` still meets the bad one at its index). Only candidates (not
    excluded, with messages) and the ``--topic`` topic are decoded. Raises
    SourceError for a log without messages, no or tied candidates, a topic
    without readable messages or without numbers.
    """
    if sum(n for _t, _m, n in topics) == 0:
        what = "no messages on any topic" if topics else "no topics"
        raise SourceError(f"{source} holds no steps (empty dataset: {what})",
                          hint="record some data first")
    infos: list[TopicInfo] = []
    samples: dict[str, tuple[Any, Extractor]] = {}
    for topic, msgtype, n in sorted(topics):
        info = TopicInfo(topic, msgtype, n)
        given = options.topic == topic
        if (options.topic is None or given) and n > 0 and (given or is_excluded(topic, msgtype) is None):
            try:
                sample = first_message(topic)
                if sample is None:
                    raise SourceError(f"topic {topic} has no readable messages")
                samples[topic] = _sample(topic, msgtype, sample, messages_of, options.field if given else None,
                                         options.joints if given else None)
                info.dims = samples[topic][1].dims
            except SourceError as exc:
                if given:
                    raise
                info.note = f"cannot decode ({exc.message})"
            except Exception as exc:  # noqa: BLE001 - an undecodable topic is just not a candidate
                if given:
                    raise SourceError(f"cannot decode topic {topic} ({msgtype}): {exc}") from None
                info.note = f"cannot decode ({type(exc).__name__})"
        infos.append(info)
    ranking = rank_topics(infos)
    topic = select_topic(ranking, infos, source, options.topic)
    if topic not in samples:
        raise SourceError(f"topic {topic} in {source} has no readable messages", hint="pick another --topic")
    msgtype = next(i.type for i in infos if i.topic == topic)
    sample, extractor = samples[topic]
    if (options.field or options.joints) and options.topic is None:  # probed without --field / --joints
        sample, extractor = _sample(topic, msgtype, sample, messages_of, options.field, options.joints)
    if extractor.dims == 0:
        raise SourceError(f"topic {topic} ({msgtype}) has no numeric fields", hint="pick another --topic or --field")
    return TopicPlan(topic, msgtype, sample, extractor, ranking)


