"""Shared by the log readers (MCAP, rosbag): flatten decoded messages, rank topics, build episodes.

Decoded messages come in four shapes, all handled here without conversion:
rosbags message dataclasses (numeric arrays as numpy), ``mcap_ros2``
namespaces (arrays as lists), protobuf messages, and JSON objects (dicts).

* :func:`build_extractor` looks at one sample message of a topic and returns
  an :class:`Extractor`: a per-schema plan (built once, reused for every
  message) that turns a message into a flat (d,) vector of numbers. Known
  command types are extracted by attribute access; any other message is
  flattened generically — numeric fields and numeric arrays in definition
  order, skipping headers/time stamps and strings.
* :func:`rank_topics` scores topics as action candidates; :func:`select_topic`
  applies ``--topic``, refuses ties and explains an empty choice;
  :func:`choose_topic` runs the whole probe → rank → select → extractor step
  for a reader that can list its topics and fetch a topic's first message.
* :func:`collect` streams (log_ns, message) pairs of one topic into a (T, d)
  float64 array; :func:`episodes_from_arrays` times it (``rate.py``), splits it
  at gaps and wraps it as :class:`~fasttok.episodes.Episodes`.
"""

from __future__ import annotations

import operator
import re
from dataclasses import dataclass
from typing import Any, Callable, Iterable, Iterator, Sequence

import numpy as np

from fasttok.episodes import Episodes
from fasttok.errors import SourceError
from fasttok.readers import ReadOptions
from fasttok.readers.named import NAME_FIELDS, SKIP_HINT, BadMessage, Skipped, keyed, names_field, no_points_check
from fasttok.readers.rate import analyze, choose_stamps

# --------------------------------------------------------------------------- types


def normalize_type(name: str | None) -> str:
    """``std_msgs/msg/Float64MultiArray`` / ``std_msgs.msg.Float64MultiArray`` → ``std_msgs/Float64MultiArray``."""
    if not name:
        return ""
    n = name.replace(".", "/") if "/" not in name else name
    return n.replace("/msg/", "/")


HEADER_TYPES = frozenset(
    {
        "std_msgs/Header",
        "builtin_interfaces/Time",
        "builtin_interfaces/Duration",
        "google/protobuf/Timestamp",
        "google/protobuf/Duration",
        "foxglove/Time",
    }
)
"""Message types skipped by generic flattening (time stamps are not actions)."""

_SKIP_NAMES = frozenset({"header", "stamp", "timestamp"})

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

# --------------------------------------------------------------------------- message shapes


def _type_of(obj: Any) -> str:
    t = getattr(obj, "__msgtype__", None)  # rosbags
    if t is None:
        t = getattr(obj, "_type", None)  # mcap_ros2
    if t is None:
        desc = getattr(obj, "DESCRIPTOR", None)  # protobuf
        t = getattr(desc, "full_name", None)
    return normalize_type(t) if isinstance(t, str) else ""


def _fields_of(obj: Any) -> list[str] | None:
    """Field names in definition order, or None when ``obj`` is not a message."""
    if isinstance(obj, dict):
        return list(obj.keys())
    dc = getattr(obj, "__dataclass_fields__", None)
    if dc is not None:
        return [k for k in dc.keys() if not k.startswith("_")]
    desc = getattr(obj, "DESCRIPTOR", None)
    if desc is not None and hasattr(desc, "fields"):
        return [f.name for f in desc.fields]
    slots = getattr(type(obj), "__slots__", None)
    if slots is not None and hasattr(obj, "_type"):
        return [s for s in slots if not s.startswith("_")]
    return None


def _is_number(v: Any) -> bool:
    return isinstance(v, (int, float, np.number, np.bool_)) and not isinstance(v, str)


def _numeric_sequence(v: Any) -> int | None:
    """Length when ``v`` is an array/list of numbers (or empty), else None."""
    if isinstance(v, np.ndarray):
        return int(v.size) if v.dtype.kind in "fiub" and v.ndim == 1 else None
    if isinstance(v, (str, bytes, bytearray, dict)) or _fields_of(v) is not None:
        return None
    try:
        items = list(v)
    except TypeError:
        return None
    if all(_is_number(x) for x in items):
        return len(items)
    return None


Step = tuple[str, Any]  # ("a", attr) | ("k", key) | ("i", index)


def _getter(steps: Sequence[Step]) -> Callable[[Any], Any]:
    """A fast accessor for a path: consecutive attributes fold into one dotted attrgetter."""
    fns: list[Callable[[Any], Any]] = []
    attrs: list[str] = []
    for kind, key in steps:
        if kind == "a":
            attrs.append(key)
            continue
        if attrs:
            fns.append(operator.attrgetter(".".join(attrs)))
            attrs = []
        fns.append(operator.itemgetter(key))
    if attrs:
        fns.append(operator.attrgetter(".".join(attrs)))
    if not fns:
        return lambda m: m
    if len(fns) == 1:
        return fns[0]

    def get(m: Any) -> Any:
        for f in fns:
            m = f(m)
        return m

    return get


def _step(obj: Any, name: str) -> Step:
    return ("k", name) if isinstance(obj, dict) else ("a", name)


def _path_text(steps: Sequence[Step]) -> str:
    out = ""
    for kind, key in steps:
        if kind == "i":
            out += f"[{key}]"
        else:
            out += ("." if out else "") + str(key)
    return out


@dataclass
class _Leaf:
    steps: tuple[Step, ...]
    vector: bool
    length: int


def _walk(obj: Any, steps: tuple[Step, ...], out: list[_Leaf], depth: int = 0) -> None:
    """Collect the numeric leaves of ``obj`` in definition order."""
    if depth > 12:
        return
    if isinstance(obj, (str, bytes, bytearray)):
        return
    if _is_number(obj):
        out.append(_Leaf(steps, False, 1))
        return
    names = _fields_of(obj)
    if names is not None:
        for name in names:
            value = obj[name] if isinstance(obj, dict) else getattr(obj, name)
            if name in _SKIP_NAMES and not _is_number(value) and _numeric_sequence(value) is None:
                continue  # header / stamp sub-messages
            if name in _SKIP_NAMES and isinstance(obj, dict):
                continue  # JSON "timestamp": 12.3 is time, not an action
            if _fields_of(value) is not None and _type_of(value) in HEADER_TYPES:
                continue
            _walk(value, steps + (_step(obj, name),), out, depth + 1)
        return
    n = _numeric_sequence(obj)
    if n is not None:
        out.append(_Leaf(steps, True, n))
        return
    try:
        items = list(obj)
    except TypeError:
        return
    for i, item in enumerate(items):
        _walk(item, steps + (("i", i),), out, depth + 1)


def _leaves_fn(leaves: list[_Leaf]) -> Callable[[Any], Any]:
    """msg → flat sequence, for a fixed list of leaves."""
    if len(leaves) == 1 and leaves[0].vector:
        return _getter(leaves[0].steps)
    if all(not lf.vector for lf in leaves):
        if all(all(k == "a" for k, _ in lf.steps) for lf in leaves) and len(leaves) > 1:
            return operator.attrgetter(*[".".join(s for _, s in lf.steps) for lf in leaves])
        getters = [_getter(lf.steps) for lf in leaves]
        return lambda m: [g(m) for g in getters]
    plan = [(_getter(lf.steps), lf.vector) for lf in leaves]

    def flat(m: Any) -> list[float]:
        row: list[float] = []
        for g, vec in plan:
            if vec:
                row.extend(g(m))
            else:
                row.append(g(m))
        return row

    return flat


def _leaves_fill(leaves: list[_Leaf]) -> Callable[[np.ndarray, int, Any], None] | None:
    """(values, i, msg) → None writing row i in place (no temporary list), checking each array's
    length (numpy would broadcast a 1-element array silently); None for scalar-only plans."""
    if not any(lf.vector for lf in leaves):
        return None
    if len(leaves) == 1:
        g1, n1 = _getter(leaves[0].steps), leaves[0].length

        def fill_one(values: np.ndarray, i: int, m: Any) -> None:
            v = g1(m)
            if len(v) != n1:
                raise ValueError("length changed")
            values[i] = v

        return fill_one
    plan = []
    col = 0
    for lf in leaves:
        g = _getter(lf.steps)
        plan.append((g, slice(col, col + lf.length) if lf.vector else col, lf.length if lf.vector else -1))
        col += lf.length

    def fill(values: np.ndarray, i: int, m: Any) -> None:
        row = values[i]
        for g, where, n in plan:
            v = g(m)
            if n >= 0 and len(v) != n:
                raise ValueError("length changed")
            row[where] = v

    return fill


def _leaf_names(leaves: list[_Leaf]) -> list[str]:
    names: list[str] = []
    for lf in leaves:
        base = _path_text(lf.steps) or "value"
        if lf.vector:
            names.extend(f"{base}[{i}]" for i in range(lf.length))
        else:
            names.append(base)
    return names


# --------------------------------------------------------------------------- extractors


@dataclass
class Extractor:
    """A per-schema plan: ``fn(msg)`` → a length-``dims`` sequence of numbers.

    ``names``: one name per dimension. ``stamp(msg)`` → header stamp in int ns
    (None when the type carries no header). ``field``: the path it reads.
    """

    fn: Callable[[Any], Any]
    dims: int
    names: list[str]
    field: str
    stamp: Callable[[Any], int] | None = None
    fill: Callable[[np.ndarray, int, Any], None] | None = None
    """optional fast path: write row ``i`` of a (T, d) array in place (same result as ``fn``)."""


def _stamp_getter(sample: Any) -> Callable[[Any], int] | None:
    """Header stamp accessor (ns) for ROS headers, protobuf Timestamps and JSON headers."""
    names = _fields_of(sample) or []
    if "header" in names:
        header = sample["header"] if isinstance(sample, dict) else sample.header
        hn = _fields_of(header) or []
        if "stamp" in hn:
            stamp = header["stamp"] if isinstance(header, dict) else header.stamp
            sn = _fields_of(stamp) or []
            for s_key, ns_key in (("sec", "nanosec"), ("secs", "nsecs"), ("seconds", "nanos")):
                if s_key in sn and ns_key in sn:
                    if isinstance(sample, dict):
                        return lambda m, a=s_key, b=ns_key: int(m["header"]["stamp"][a]) * 1_000_000_000 + int(
                            m["header"]["stamp"][b]
                        )
                    def header_ns(m: Any, a: str = s_key, b: str = ns_key) -> int:
                        st = m.header.stamp
                        return getattr(st, a) * 1_000_000_000 + getattr(st, b)

                    return header_ns
    for key in ("timestamp", "stamp"):
        if key in names:
            value = sample[key] if isinstance(sample, dict) else getattr(sample, key)
            sn = _fields_of(value) or []
            if "seconds" in sn and "nanos" in sn:
                g = operator.attrgetter(f"{key}.seconds", f"{key}.nanos")
                return lambda m: (lambda s: int(s[0]) * 1_000_000_000 + int(s[1]))(g(m))
            if "sec" in sn and "nanosec" in sn and not isinstance(sample, dict):
                g = operator.attrgetter(f"{key}.sec", f"{key}.nanosec")
                return lambda m: (lambda s: int(s[0]) * 1_000_000_000 + int(s[1]))(g(m))
            if isinstance(sample, dict) and _is_number(value):
                return lambda m, k=key: int(round(float(m[k]) * 1e9))
    return None


_PATH_PART = re.compile(r"^([A-Za-z_][A-Za-z0-9_]*)((?:\[\d+\])*)$")


def parse_field_path(path: str) -> list[tuple[str, list[int]]]:
    """``points[0].velocities`` → [("points", [0]), ("velocities", [])]."""
    parts = []
    for part in path.strip().split("."):
        m = _PATH_PART.match(part)
        if not m:
            raise SourceError(f"bad field path {path!r}", hint="write it like points[0].velocities")
        parts.append((m.group(1), [int(x) for x in re.findall(r"\[(\d+)\]", m.group(2))]))
    return parts


def _resolve(sample: Any, path: str) -> tuple[tuple[Step, ...], Any]:
    """Steps and value of ``path`` in ``sample``; SourceError naming the fields when missing."""
    steps: list[Step] = []
    obj = sample
    for name, indices in parse_field_path(path):
        names = _fields_of(obj)
        if names is None or name not in names:
            avail = ", ".join(names or []) or "none"
            raise SourceError(
                f"field {path!r}: no field {name!r} in the message (fields: {avail})", hint="check --field"
            )
        steps.append(_step(obj, name))
        obj = obj[name] if isinstance(obj, dict) else getattr(obj, name)
        for i in indices:
            try:
                obj = obj[i]
            except (IndexError, KeyError, TypeError):
                raise SourceError(
                    f"field {path!r}: index [{i}] is out of range in the first message", hint="check --field"
                ) from None
            steps.append(("i", i))
    return tuple(steps), obj


def _from_path(sample: Any, path: str, names: list[str] | None = None) -> Extractor:
    steps, value = _resolve(sample, path)
    leaves: list[_Leaf] = []
    _walk(value, steps, leaves)
    if not leaves:
        raise SourceError(f"field {path!r} holds no numbers", hint="pick a numeric field with --field")
    dims = sum(lf.length for lf in leaves)
    if names is None or len(names) != dims:
        names = _leaf_names(leaves)
    return Extractor(_leaves_fn(leaves), dims, names, path, _stamp_getter(sample), _leaves_fill(leaves))


def _nonempty(sample: Any, attr: str) -> bool:
    v = sample[attr] if isinstance(sample, dict) else getattr(sample, attr, None)
    return v is not None and _numeric_sequence(v) not in (None, 0)


def _joint_state(sample: Any, field_name: str | None) -> Extractor:
    """sensor_msgs/JointState: ``position`` (else the first non-empty of velocity, effort); read by name later."""
    if field_name is None:
        field_name = next((f for f in ("position", "velocity", "effort") if _nonempty(sample, f)), "position")
    return _from_path(sample, field_name)


def _by_name(sample: Any, t: str, ex: Extractor, joints: Sequence[str] | None = None) -> Extractor:
    """``ex`` read by joint name when the message names its array's entries (see :mod:`fasttok.readers.named`).

    Applies when the message has a ``name``/``joint_names``/``names`` string list
    and ``ex`` reads one numeric array (a JointTrajectory point counts). The
    first message fixes the order — or ``joints``, which also selects: then each
    message must name every one of them, other joints are left out. The first
    message must itself have one value per name.
    """
    nf = names_field(sample)
    if nf is None:
        if joints:
            raise SourceError(f"--joints: the messages do not name their values (no {'/'.join(NAME_FIELDS)} list)",
                              hint="drop --joints, or pick dimensions with --dims")
        return ex
    try:
        path = parse_field_path(ex.field)
    except SourceError:  # "(all numeric fields)", "linear+angular"
        path = []
    order = [str(n) for n in (sample[nf] if isinstance(sample, dict) else getattr(sample, nf))]
    one_array = (len(path) == 1 and not path[0][1]) or (t == "trajectory_msgs/JointTrajectory" and len(path) == 2)
    what = ex.field.rsplit(".", 1)[-1]
    if ex.field == "(all numeric fields)":  # one numeric array beside the names: names[i] == f"{base}[{i}]"
        what = ex.names[0].rsplit("[", 1)[0] if ex.names else ""
        one_array = ex.fill is not None and ex.names == [f"{what}[{i}]" for i in range(ex.dims)]
    if not one_array:
        if joints:
            raise SourceError(f"--joints: field {ex.field!r} is not one array beside the {nf!r} list",
                              hint="pick the array with --field, e.g. --field position")
        return ex
    if ex.dims != len(order):
        raise BadMessage("length", f"has {ex.dims} {what} value(s) for {len(order)} joint names")
    pre = no_points_check(sample) if t == "trajectory_msgs/JointTrajectory" else None
    if joints:
        want = [str(j) for j in joints]
        fn, fill = keyed(ex.fn, ex.fill, sample, nf, want, what, pre, subset=True)
        fn(sample)  # BadMessage when the first message lacks a joint
        return Extractor(fn, len(want), want, ex.field, ex.stamp, fill)
    fn, fill = keyed(ex.fn, ex.fill, sample, nf, order, what, pre)
    return Extractor(fn, ex.dims, order, ex.field, ex.stamp, fill)


def build_extractor(sample: Any, msgtype: str, field_path: str | None = None,
                    joints: Sequence[str] | None = None) -> Extractor:
    """The flattening plan for one topic, from its first decoded message.

    Known command types read a fixed field (JointTrajectory ``points[0].positions``
    or ``.velocities``, JointJog ``velocities``/``displacements``, Twist linear+angular
    → 6-d, ``*MultiArray`` ``data``, JointState ``position``); ``field_path``
    overrides; anything else is flattened generically. A message that names its
    array's entries (JointState ``name``, ``joint_names``) is read by name
    (:func:`_by_name`). Raises :class:`~fasttok.readers.named.BadMessage` when
    the sample itself cannot be read (a JointTrajectory without points, fewer
    values than names). ``joints`` (``--joints``) fixes the order and selects.
    """
    t = normalize_type(msgtype) or _type_of(sample)
    return _by_name(sample, t, _plain_extractor(sample, t, field_path), joints)


def _plain_extractor(sample: Any, t: str, field_path: str | None) -> Extractor:
    get = (lambda m, k, d=None: m.get(k, d)) if isinstance(sample, dict) else getattr
    if t == "sensor_msgs/JointState" and not field_path:
        return _joint_state(sample, None)
    if t == "trajectory_msgs/JointTrajectory" and not get(sample, "points", []):
        raise BadMessage("no points", "is a JointTrajectory with no points (a stop/cancel message)")
    if field_path:
        return _from_path(sample, field_path)
    if t.startswith("std_msgs/") and t.endswith("MultiArray"):
        return _from_path(sample, "data")
    if t == "trajectory_msgs/JointTrajectory":
        points = get(sample, "points", [])
        f = "positions" if _nonempty(points[0], "positions") else "velocities"
        return _from_path(sample, f"points[0].{f}")
    if t == "control_msgs/JointJog":
        f = "velocities" if _nonempty(sample, "velocities") else "displacements"
        return _from_path(sample, f)
    if t in ("geometry_msgs/Twist", "geometry_msgs/TwistStamped"):
        base = "twist." if t.endswith("Stamped") else ""
        paths = [f"{base}{part}.{ax}" for part in ("linear", "angular") for ax in "xyz"]
        if isinstance(sample, dict):
            leaves = [_Leaf(tuple(("k", p) for p in path.split(".")), False, 1) for path in paths]
            fn = _leaves_fn(leaves)
        else:
            fn = operator.attrgetter(*paths)
        return Extractor(fn, 6, [p[len(base):] for p in paths], f"{base}linear+angular", _stamp_getter(sample))
    leaves: list[_Leaf] = []
    _walk(sample, (), leaves)
    dims = sum(lf.length for lf in leaves)
    return Extractor(_leaves_fn(leaves) if leaves else (lambda m: ()), dims, _leaf_names(leaves),
                     "(all numeric fields)", _stamp_getter(sample), _leaves_fill(leaves))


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
    rows.sort(key=lambda r: (r["score"] is None, -(r["score"] or 0.0), r["topic"]))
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
class TopicChoice:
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
) -> TopicChoice:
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
    return TopicChoice(topic, msgtype, sample, extractor, ranking)


# --------------------------------------------------------------------------- collecting


def collect(
    messages: Iterable[tuple[int, Any]],
    extractor: Extractor,
    *,
    topic: str,
    n_hint: int = 0,
    block_rows: int = 1 << 16,
    spill_bytes: int | None = None,
    skipped: Skipped | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Stream one topic into arrays: (values (T, d) float64, log_ns (T,) int64, header_ns (T,) int64 | None).

    Messages are decoded into a reused block of ``block_rows`` rows; full
    blocks go to :class:`~fasttok.readers.spool.Spool` columns, which spill to
    a temporary memory-mapped file past ``spill_bytes`` (256 MiB per column by
    default), so memory stays bounded on DROID-sized logs. A message that
    cannot be read like the first (flattened length ≠ ``extractor.dims``, other
    joint names, a JointTrajectory without points) raises SourceError with its
    index (0-based, in the topic's file order) — or, given ``skipped``, is
    dropped and counted there.
    """
    from fasttok.readers.spool import DEFAULT_SPILL_BYTES, Spool

    d = extractor.dims
    limit = DEFAULT_SPILL_BYTES if spill_bytes is None else spill_bytes
    rows = max(16, min(int(block_rows), max(int(n_hint), 16)))
    values_sp = Spool((d,), np.float64, limit)
    log_sp = Spool((), np.int64, limit)
    header_sp: Spool | None = Spool((), np.int64, limit)
    values = np.empty((rows, d), dtype=np.float64)
    log_ns = np.empty(rows, dtype=np.int64)
    header = np.empty(rows, dtype=np.int64)
    stamp = extractor.stamp
    if stamp is None:
        header_sp = None
    fn = extractor.fn
    fill = extractor.fill
    i = j = 0  # i: messages so far; j: rows in the current block

    def flush(n: int) -> None:
        values_sp.append(values[:n])
        log_sp.append(log_ns[:n])
        if header_sp is not None:
            header_sp.append(header[:n])

    for t, msg in messages:
        try:
            if fill is not None:
                fill(values, j, msg)
            else:
                values[j] = fn(msg)
        except BadMessage as bad:
            if skipped is None:
                raise SourceError(f"topic {topic}: message {i} {bad.text}", hint=SKIP_HINT) from None
            skipped.add(i, bad)
            i += 1
            continue
        except (ValueError, TypeError) as exc:
            try:
                n = len(fn(msg))
            except Exception:  # noqa: BLE001 - report the original problem below
                n = None
            if n is not None and n != d:
                if skipped is not None:
                    skipped.add(i, BadMessage("length", f"has {n} values, the first had {d}"))
                    i += 1
                    continue
                raise SourceError(
                    f"topic {topic}: message {i} has {n} values, the first had {d} (varying action dimension)",
                    hint=f"pick a fixed-size field with --field; {SKIP_HINT}",
                ) from None
            raise SourceError(f"topic {topic}: message {i} cannot be read as numbers ({exc})") from None
        except (AttributeError, KeyError, IndexError) as exc:
            raise SourceError(
                f"topic {topic}: message {i} lacks the field {extractor.field!r} ({exc})",
                hint="pick another --field",
            ) from None
        log_ns[j] = t
        if header_sp is not None:
            try:
                header[j] = stamp(msg)
            except Exception:  # noqa: BLE001 - a missing stamp just disables header timing
                header_sp = None
                stamp = None
        i += 1
        j += 1
        if j == rows:
            flush(j)
            j = 0
            rows = min(int(block_rows), rows * 4)  # small topics stay small; big ones use full blocks
            if rows > len(log_ns):
                values = np.empty((rows, d), dtype=np.float64)
                log_ns = np.empty(rows, dtype=np.int64)
                header = np.empty(rows, dtype=np.int64)
    flush(j)
    return values_sp.finish(), log_sp.finish(), (header_sp.finish() if header_sp is not None else None)


def episodes_from_arrays(
    values: np.ndarray,
    log_ns: np.ndarray,
    header_ns: np.ndarray | None,
    *,
    source: str,
    format: str,
    topic: str,
    msgtype: str,
    extractor: Extractor,
    options: ReadOptions,
    ranking: list[dict[str, Any]],
    warnings: list[str] | None = None,
    metadata: dict[str, Any] | None = None,
    skipped: Skipped | None = None,
    interleave_hint: str | None = "the log records no per-message publisher: record one topic per publisher, "
                                  "or pick another --topic",
) -> Episodes:
    """Time, clean, check and split one topic's (T, d) values into :class:`Episodes`.

    One log is one episode, split at time gaps (``options.gap_factor`` × the
    median period). Re-sent duplicates (same stamp, same values) are dropped
    and counted (``metadata["duplicates_dropped"]``); bad messages dropped by
    :func:`collect` are reported from ``skipped`` (``metadata["skipped_messages"]``).
    Interleaved streams (:func:`~fasttok.readers.streams.interleave_evidence`)
    get a warning stating the numbers plus ``interleave_hint`` (None: not checked,
    e.g. when the publishers are already named). Non-finite values: refused with
    ``options.strict``, else kept and counted in ``metadata["nonfinite_values"]``
    (plus a warning). ``options.dims`` keeps a subset of dimensions.
    """
    from fasttok.readers.streams import interleave_evidence, resent_duplicates

    warnings = list(warnings or [])
    extra: dict[str, Any] = {}
    if skipped is not None and skipped.count:
        if len(values) == 0:
            raise SourceError(f"topic {topic} in {source}: all {skipped.count} message(s) cannot be read like the "
                              f"first (first: message {skipped.first_index} {skipped.first_text})",
                              hint="pick another --topic or --field")
        warnings.append(skipped.warning(topic, len(values) + skipped.count))
        extra["skipped_messages"] = skipped.to_dict()
    if len(values) == 0:
        raise SourceError(f"topic {topic} in {source} holds no steps (empty dataset: no messages on the topic)",
                          hint="pick another --topic")
    log_ns = np.asarray(log_ns, dtype=np.int64)
    by_header = header_ns is not None and len(header_ns) == len(log_ns) and bool(np.all(header_ns > 0))
    dups = resent_duplicates(values, header_ns if by_header else log_ns)
    keep: np.ndarray | None = None
    if len(dups):
        keep = np.setdiff1d(np.arange(len(values), dtype=np.int64), dups)
        log_ns = log_ns[keep]
        header_ns = header_ns[keep] if header_ns is not None else None
        warnings.append(f"topic {topic}: dropped {len(dups)} re-sent duplicate message(s) (the same "
                        f"{'header stamp' if by_header else 'log time'} and values as an earlier message)")
    extra["duplicates_dropped"] = int(len(dups))
    if interleave_hint is not None:
        evidence = interleave_evidence(log_ns, header_ns)
        if evidence is not None:
            warnings.append(f"topic {topic} holds interleaved message streams: {evidence['text']}; {interleave_hint}")
            extra["interleaved"] = {k: v for k, v in evidence.items() if k != "text"}
    stamps, stamp_label, w = choose_stamps(header_ns, log_ns)
    warnings += w
    est, index = analyze(stamps, gap_factor=options.gap_factor, source=stamp_label)
    warnings += est.warnings
    if keep is not None:
        index = keep[index]
    if len(index) != len(values) or np.any(index[:-1] > index[1:]):
        from fasttok.readers.spool import take_rows

        values = take_rows(values, index)  # block by block for a memmap: no full copy in RAM
    names = list(extractor.names)
    dims: list[int] | None = None
    if options.dims is not None:
        bad = [i for i in options.dims if not -values.shape[1] <= i < values.shape[1]]
        if bad:
            raise SourceError(f"--dims {bad} out of range for {values.shape[1]}-d actions on {topic}")
        dims = list(options.dims)
        names = [names[i] for i in dims]
    # count non-finite values block by block (values may be a memmap of a huge log)
    n_bad = 0
    bad_rows: list[np.ndarray] = []
    step = 1 << 20
    for start in range(0, len(values), step):
        block = values[start : start + step]
        if dims is not None:
            block = block[:, dims]
        fin = np.isfinite(block).all(axis=1)
        if not fin.all():
            n_bad += int(block.size - np.count_nonzero(np.isfinite(block)))
            bad_rows.append(np.flatnonzero(~fin) + start)
    meta: dict[str, Any] = {
        "topic": topic,
        "msgtype": msgtype,
        "field": extractor.field,
        "timestamps": stamp_label,
        "rate": est.to_dict(),
        "splits_at_gaps": est.n_gaps,
        "gap_factor": float(options.gap_factor),
        "n_messages": int(len(values)),
        "topic_ranking": ranking,
        "topic_auto": options.topic is None,
        **extra,
        **(metadata or {}),
    }
    if n_bad:
        rows = np.concatenate(bad_rows)
        if options.strict:
            raise SourceError(
                f"topic {topic}: {n_bad} NaN/inf value(s) in {len(rows)} message(s) (first at message {int(rows[0])})",
                hint="drop --strict to count and skip them",
            )
        meta["nonfinite_values"] = n_bad
        meta["nonfinite_messages"] = int(len(rows))
        warnings.append(f"topic {topic}: {n_bad} NaN/inf value(s) in {len(rows)} message(s); kept as-is, "
                        "stats/train drop the chunks that contain them (--strict refuses them)")
    segments = est.segments
    n_segments = len(segments)

    def factory() -> Iterator[np.ndarray]:
        for a, b in segments:
            seg = values[a:b]
            yield np.asarray(seg[:, dims] if dims is not None else seg)

    return Episodes(
        source=source,
        fps=est.fps,
        dim_names=names,
        iter_factory=factory,
        fps_source=est.fps_source,
        n_episodes=n_segments,
        n_steps=int(len(values)),
        format=format,
        metadata=meta,
        warnings=warnings,
    )
