"""Write robot logs as ROS1 ``.bag`` files and rosbag2 directories (sqlite3 or mcap storage).

Messages are given as :class:`LogMessage` — topic, ROS2-style type name
(``std_msgs/msg/Float64MultiArray``), log time in int ns and the fields as a
plain dict (nested dicts for sub-messages, lists/arrays for sequences; fields
left out take their zero value). The same records feed the MCAP writers
(:mod:`fasttok.testing.mcap_writer`), so one recording becomes every format.

Custom types (``fasttok_msgs/msg/EefDelta``) are registered from
:data:`CUSTOM_MSG_DEFS` and embedded in the files.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator, Sequence

import numpy as np

CUSTOM_MSG_DEFS: dict[str, str] = {
    "fasttok_msgs/msg/EefDelta": (
        "# End-effector delta command: xyz delta (units of the controller, Meta-World: x0.01 m) + gripper.\n"
        "std_msgs/Header header\n"
        "float64[3] delta\n"
        "float64 gripper\n"
    ),
    # control_msgs is not in the rosbags stores; its JointJog, as shipped by ros2_control.
    "control_msgs/msg/JointJog": (
        "std_msgs/Header header\n"
        "string[] joint_names\n"
        "float64[] displacements\n"
        "float64[] velocities\n"
        "float64 duration\n"
    ),
}
"""ROS .msg text of the custom message types the recorder uses."""


@dataclass(frozen=True)
class LogMessage:
    """One message to write: ``log_ns`` int nanoseconds, ``data`` the fields as a dict.

    ``publisher``: the publishing node; ROS1 bags record it per connection
    (``callerid``), the other formats have no place for it and ignore it.
    """

    topic: str
    msgtype: str
    log_ns: int
    data: dict[str, Any]
    publisher: str | None = None


def typestore(ros1: bool = False, custom: dict[str, str] | None = None) -> Any:
    """A rosbags typestore (ROS2 Humble or ROS1 Noetic) with the custom types registered."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    typs: dict[str, Any] = {}
    for name, text in (custom if custom is not None else CUSTOM_MSG_DEFS).items():
        typs.update(get_types_from_msg(text, name))
    if typs:
        ts.register(typs)
    return ts


_NP = {
    "float64": np.float64, "float32": np.float32, "int8": np.int8, "int16": np.int16, "int32": np.int32,
    "int64": np.int64, "uint8": np.uint8, "uint16": np.uint16, "uint32": np.uint32, "uint64": np.uint64,
    "byte": np.uint8, "char": np.uint8, "bool": np.bool_,
}


def _zero(ts: Any, desc: Any) -> Any:
    from rosbags.interfaces import Nodetype

    kind, sub = desc
    if kind == Nodetype.BASE:
        base = sub[0]
        return "" if base == "string" else (False if base == "bool" else 0)
    if kind == Nodetype.NAME:
        return to_ros(ts, sub, {})
    (ekind, esub), count = sub
    if ekind == Nodetype.BASE and esub[0] != "string":
        return np.zeros(count if kind == Nodetype.ARRAY else 0, dtype=_NP[esub[0]])
    if kind == Nodetype.ARRAY:
        return [_zero(ts, (ekind, esub)) for _ in range(count)]
    return []


def to_ros(ts: Any, msgtype: str, data: dict[str, Any]) -> Any:
    """Build a rosbags message object of ``msgtype`` from a (nested) dict."""
    from rosbags.interfaces import Nodetype

    _, fields = ts.fielddefs[msgtype]
    kwargs: dict[str, Any] = {}
    for name, desc in fields:
        if name not in data:
            kwargs[name] = _zero(ts, desc)
            continue
        value = data[name]
        kind, sub = desc
        if kind == Nodetype.NAME:
            kwargs[name] = to_ros(ts, sub, value) if isinstance(value, dict) else value
        elif kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            (ekind, esub), _count = sub
            if ekind == Nodetype.BASE and esub[0] != "string":
                kwargs[name] = np.asarray(value, dtype=_NP[esub[0]])
            elif ekind == Nodetype.NAME:
                kwargs[name] = [to_ros(ts, esub, v) if isinstance(v, dict) else v for v in value]
            else:
                kwargs[name] = [str(v) for v in value]
        else:
            base = sub[0]
            if base == "string":
                kwargs[name] = str(value)
            elif base == "bool":
                kwargs[name] = bool(value)
            elif base.startswith("float"):
                kwargs[name] = float(value)
            else:
                kwargs[name] = int(value)
    return ts.types[msgtype](**kwargs)


@contextlib.contextmanager
def fresh_output(path: str | Path) -> Iterator[Path]:
    """Yield a path to write to, renamed to ``path`` when the block succeeds; nothing is ever removed at ``path``.

    ``path`` must be absent, or an empty folder (a rosbag2 directory may take
    its place); anything else raises :class:`~fasttok.errors.ArtifactError`,
    since these fixture writers cannot tell their own files from others'. The
    yielded path lies in a temporary folder beside ``path``, gone afterwards.
    """
    from fasttok.errors import ArtifactError

    path = Path(os.path.abspath(path))
    if path.exists() and not (path.is_dir() and not any(path.iterdir())):
        raise ArtifactError(f"{path} exists; the log fixture writers never replace a file or folder",
                            hint="choose another path or remove it yourself")
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        yield tmp / path.name
        os.replace(tmp / path.name, path)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def write_rosbag1(path: str | Path, messages: Iterable[LogMessage]) -> Path:
    """Write a ROS1 ``.bag`` (version 2.0, uncompressed chunks, definitions embedded) at an absent ``path``."""
    from rosbags.rosbag1 import Writer

    ts = typestore(ros1=True)
    with fresh_output(path) as tmp, Writer(tmp) as writer:
        _write_all(writer, messages, ts, ts.serialize_ros1, callerid=True)
    return Path(path)


def write_rosbag2(path: str | Path, messages: Iterable[LogMessage], storage: str = "sqlite3") -> Path:
    """Write a rosbag2 directory (format version 8, CDR), ``storage`` ``"sqlite3"`` or ``"mcap"``.

    ``path`` must be absent or an empty folder.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer

    plugin = {"sqlite3": StoragePlugin.SQLITE3, "mcap": StoragePlugin.MCAP}.get(storage)
    if plugin is None:
        raise ValueError(f"storage must be sqlite3 or mcap, got {storage!r}")
    ts = typestore(ros1=False)
    with fresh_output(path) as tmp, Writer(tmp, version=8, storage_plugin=plugin) as writer:
        _write_all(writer, messages, ts, ts.serialize_cdr)
    return Path(path)


def _write_all(writer: Any, messages: Iterable[LogMessage], ts: Any, serialize: Any, callerid: bool = False) -> None:
    """The bag writing loop (ROS1 or rosbag2), messages at their log time: one connection per topic,
    or with ``callerid`` (ROS1) per (topic, publisher), the publisher recorded as the connection's callerid."""
    conns: dict[tuple[str, str | None], Any] = {}
    for m in messages:
        key = (m.topic, m.publisher if callerid else None)
        conn = conns.get(key)
        if conn is None:
            extra = {"callerid": m.publisher} if callerid and m.publisher is not None else {}
            conn = conns[key] = writer.add_connection(m.topic, m.msgtype, typestore=ts, **extra)
        writer.write(conn, int(m.log_ns), serialize(to_ros(ts, m.msgtype, m.data), m.msgtype))


def sorted_by_time(messages: Sequence[LogMessage]) -> list[LogMessage]:
    """Messages in log-time order (stable), as bag writers expect."""
    return sorted(messages, key=lambda m: m.log_ns)
