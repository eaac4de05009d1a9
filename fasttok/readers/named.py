"""Messages read by joint name, and the bookkeeping for messages that cannot be read like the first.

``sensor_msgs/JointState`` (``name`` beside ``position``/``velocity``/``effort``),
``trajectory_msgs/JointTrajectory`` and ``control_msgs/JointJog`` (``joint_names``)
and any message with a string list ``name``/``names``/``joint_names`` beside one
numeric array of the same length are read **by name**: the first message fixes
the order (and the dimension names); a message with the same names in another
order is reordered; one with other names or another length is a
:class:`BadMessage`. So is a JointTrajectory with empty ``points`` (a stop or
cancel). :func:`fasttok.readers.messages.collect` refuses a bad message with
its index, or drops and counts it in a :class:`Skipped` with
``ReadOptions.skip_bad_messages``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np

SKIP_HINT = "--skip-bad-messages drops such messages and counts them"

NAME_FIELDS = ("joint_names", "name", "names")
"""Fields that name the entries of a message's array (checked in this order)."""


class BadMessage(Exception):
    """A message that cannot be read like the first: ``kind`` (``names``, ``length``, ``no points``) and ``text``."""

    def __init__(self, kind: str, text: str) -> None:
        super().__init__(text)
        self.kind = kind
        self.text = text


@dataclass
class Skipped:
    """Bad messages dropped under ``--skip-bad-messages``: total, per kind, first index (messages of the topic, 0-based)."""

    count: int = 0
    by_kind: dict[str, int] = field(default_factory=dict)
    first_index: int | None = None
    first_text: str = ""

    def add(self, index: int, bad: BadMessage) -> None:
        self.count += 1
        self.by_kind[bad.kind] = self.by_kind.get(bad.kind, 0) + 1
        if self.first_index is None:
            self.first_index, self.first_text = index, bad.text

    def to_dict(self) -> dict[str, Any]:
        return {"count": self.count, "by_kind": dict(self.by_kind), "first_index": self.first_index,
                "first": self.first_text}

    def warning(self, topic: str, total: int) -> str:
        kinds = ", ".join(f"{n} {k}" for k, n in sorted(self.by_kind.items()))
        return (f"topic {topic}: dropped {self.count} of {total} message(s) that cannot be read like the first "
                f"({kinds}; first: message {self.first_index} {self.first_text}) (--skip-bad-messages)")


def _get(sample: Any) -> Callable[[Any, str], Any]:
    return (lambda m, k: m[k]) if isinstance(sample, dict) else getattr


def names_field(sample: Any) -> str | None:
    """The field naming the array entries (``joint_names``, ``name``, ``names``), when a non-empty string list."""
    keys = sample.keys() if isinstance(sample, dict) else None
    get = _get(sample)
    for f in NAME_FIELDS:
        if keys is not None and f not in keys:
            continue
        try:
            v = get(sample, f)
        except AttributeError:
            continue
        if isinstance(v, (str, bytes)) or v is None:
            continue
        try:
            items = list(v)
        except TypeError:
            continue
        if items and all(isinstance(x, str) for x in items):
            return f
    return None


def keyed(
    fn: Callable[[Any], Any],
    fill: Callable[[np.ndarray, int, Any], None] | None,
    sample: Any,
    name_field: str,
    order: Sequence[str],
    what: str,
    precheck: Callable[[Any], None] | None = None,
    subset: bool = False,
) -> tuple[Callable[[Any], Any], Callable[[np.ndarray, int, Any], None]]:
    """(fn, fill) reading ``fn``'s vector in the name ``order`` (n = len(order) values per row).

    ``fn(m)`` reads the vector in ``m``'s own name order; ``what`` names it in
    messages (``position``). Same names in another order: reordered (one
    permutation per distinct order, cached). Other names or another length:
    :class:`BadMessage`. With ``subset`` (``--joints``) a message may name more
    joints than ``order``; those are left out. ``precheck(m)`` may raise BadMessage first.
    """
    order = [str(n) for n in order]
    n = len(order)
    known = set(order)
    get = _get(sample)
    perms: dict[tuple[str, ...], list[int]] = {}

    def names_of(m: Any) -> list[str]:
        names = get(m, name_field)
        return names if type(names) is list else [str(x) for x in names]

    def perm_for(names: list[str]) -> list[int]:
        key = tuple(names)
        p = perms.get(key)
        if p is None:
            if subset:
                missing = [x for x in order if x not in names]
                if missing or len(set(names)) != len(names):
                    raise BadMessage("names", f"has joint names {names}, without {missing} (--joints)"
                                     if missing else f"has joint names {names}, some repeated")
            elif len(names) != n or set(names) != known or len(set(names)) != n:
                raise BadMessage("names", f"has joint names {names}, the first message had {order}")
            pos = {x: i for i, x in enumerate(names)}
            p = perms[key] = [pos[x] for x in order]
        return p

    def check_len(v: Any, k: int = n) -> Any:
        if len(v) != k:
            raise BadMessage("length", f"has {len(v)} {what} value(s) for {k} joint names")
        return v

    def read(m: Any) -> Any:
        if precheck is not None:
            precheck(m)
        names = names_of(m)
        if names == order:
            return check_len(fn(m))
        p = perm_for(names)
        v = check_len(fn(m), len(names))
        return [v[i] for i in p]

    def fill_row(values: np.ndarray, i: int, m: Any) -> None:
        if precheck is not None:
            precheck(m)
        names = names_of(m)
        if names == order:
            if fill is not None:
                try:
                    fill(values, i, m)
                    return
                except ValueError:
                    pass  # length changed: say which below
            values[i] = check_len(fn(m))
            return
        p = perm_for(names)
        values[i] = np.asarray(check_len(fn(m), len(names)), dtype=np.float64)[p]

    return read, fill_row


def no_points_check(sample: Any) -> Callable[[Any], None]:
    """A precheck refusing JointTrajectory messages with empty ``points`` (stop / cancel)."""
    get = _get(sample)

    def check(m: Any) -> None:
        if not len(get(m, "points")):
            raise BadMessage("no points", "is a JointTrajectory with no points (a stop/cancel message)")

    return check
