"""Per-schema extraction plans: one sample message → an :class:`Extractor` (message → flat (d,) vector).

:func:`build_extractor` looks at one sample message of a topic; known command
types are read by attribute access, any other message is flattened
generically (:mod:`fasttok.readers.flatten`); ``--field`` picks a path and
``--joints`` the joints of a named message.
"""

from __future__ import annotations

import operator
import re
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

from fasttok.errors import SourceError
from fasttok.readers.flatten import (
    Step,
    _fields_of,
    _is_number,
    _Leaf,
    _leaf_names,
    _leaves_fill,
    _leaves_fn,
    _numeric_sequence,
    _step,
    _type_of,
    _walk,
    normalize_type,
)
from fasttok.readers.named import (
    NAME_FIELDS,
    BadMessage,
    keyed,
    names_field,
    no_points_check,
)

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

                        def header_ns_dict(m: Any, a: str = s_key, b: str = ns_key) -> int:
                            st = m["header"]["stamp"]
                            return int(st[a]) * 1_000_000_000 + int(st[b])

                        return header_ns_dict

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

                def seconds_ns(m: Any, k: str = key) -> int:
                    return int(round(float(m[k]) * 1e9))

                return seconds_ns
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
            twist_leaves = [_Leaf(tuple(("k", p) for p in path.split(".")), False, 1) for path in paths]
            fn = _leaves_fn(twist_leaves)
        else:
            fn = operator.attrgetter(*paths)
        return Extractor(fn, 6, [p[len(base):] for p in paths], f"{base}linear+angular", _stamp_getter(sample))
    leaves: list[_Leaf] = []
    _walk(sample, (), leaves)
    dims = sum(lf.length for lf in leaves)
    return Extractor(_leaves_fn(leaves) if leaves else (lambda m: ()), dims, _leaf_names(leaves),
                     "(all numeric fields)", _stamp_getter(sample), _leaves_fill(leaves))


