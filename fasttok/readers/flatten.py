"""Flatten decoded log messages: their types and shapes, numeric leaves, paths like ``points[0].positions``.

Decoded messages come in four shapes, all handled here without conversion:
rosbags message dataclasses (numeric arrays as numpy), ``mcap_ros2``
namespaces (arrays as lists), protobuf messages, and JSON objects (dicts).
Generic flattening takes numeric fields and numeric arrays in definition
order, skipping headers/time stamps (:data:`HEADER_TYPES`) and strings.
"""

from __future__ import annotations

import operator
from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np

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


