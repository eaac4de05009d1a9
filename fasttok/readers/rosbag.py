"""ROS bags → :class:`~fasttok.episodes.Episodes`: ROS1 ``.bag`` files and rosbag2 directories.

Read through ``rosbags.highlevel.AnyReader`` (rosbag2 storage: sqlite3 or
mcap). Bags that embed no message definitions are decoded with a default
typestore (ROS1 Noetic for ``.bag``, ROS2 Humble for rosbag2). Topic ranking,
flattening, timing and gap splitting are the same as for MCAP
(:mod:`fasttok.readers.messages`, :mod:`fasttok.readers.rate`); only the
chosen topic's connections are read.
"""

from __future__ import annotations

import re
from array import array
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from fasttok.episodes import Episodes
from fasttok.errors import SourceError
from fasttok.readers import ReaderSpec, ReadOptions, register
from fasttok.readers.messages import choose_topic, collect, episodes_from_arrays
from fasttok.readers.named import Skipped
from fasttok.readers.streams import publisher_summary, publisher_text

ROS1_MAGIC = b"#ROSBAG V2.0"


def sniff(path: Path) -> bool:
    """A ROS1 ``.bag`` file or a rosbag2 directory (``metadata.yaml`` inside)."""
    if path.is_dir():
        return (path / "metadata.yaml").is_file()
    if path.is_file() and path.suffix.lower() == ".bag":
        return True
    if path.is_file() and path.name == "metadata.yaml":
        return True
    return False


def _default_typestore(ros1: bool) -> Any:
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)


def _deserializer(reader: Any, msgtype: str, ros1: bool) -> Any:
    """bytes → message for one type, calling the generated function directly (no per-call lookups)."""
    ts = reader.typestore
    msgdef = ts.get_msgdef(msgtype)
    cls = msgdef.cls
    if ros1:
        f = msgdef.deserialize_ros1
        return lambda raw: f(raw, 0, cls, ts)[0]
    le, be = msgdef.deserialize_cdr_le, msgdef.deserialize_cdr_be

    def cdr(raw: Any) -> Any:
        view = memoryview(raw)
        return (le if raw[1] else be)(view[4:], 0, cls, ts)[0]

    return cdr


def _error_text(exc: BaseException) -> str:
    """One clean line from a rosbags error: ``Bag index looks damaged: ('Header could not ...',)`` →
    ``Bag index looks damaged: Header could not ...``."""
    text = str(exc) or type(exc).__name__
    m = re.fullmatch(r"(.*?):\s*\((?P<q>['\"])(?P<inner>.*)(?P=q),?\)", text, re.S)
    if m:
        text = f"{m.group(1)}: {m.group('inner')}"
    return " ".join(text.split()).rstrip(".")


def _open_error(path: Path, ros1: bool, exc: BaseException) -> SourceError:
    detail = _error_text(exc)
    if ros1 and "index looks damaged" in detail.lower():
        inner = detail.split(":", 1)[1].strip() if ":" in detail else detail
        return SourceError(
            f"{path} is damaged or truncated: its index (at the end of a ROS1 bag) cannot be read "
            f"({inner[:1].lower() + inner[1:]})",
            hint="a bag cut short while recording loses its index; rebuild it with `rosbag reindex`",
        )
    return SourceError(f"{path} cannot be read as a {'ROS1 bag' if ros1 else 'rosbag2'}: {detail}")


def open_rosbag(path: Path, options: ReadOptions) -> Episodes:
    """Read the action topic of a ROS1 bag or rosbag2 directory as episodes."""
    from rosbags.highlevel import AnyReader

    path = Path(path)
    if path.name == "metadata.yaml":
        path = path.parent
    ros1 = path.is_file()
    if ros1:
        with open(path, "rb") as fh:
            if fh.read(len(ROS1_MAGIC)) != ROS1_MAGIC:
                raise SourceError(f"{path} is not a ROS1 bag (no '#ROSBAG V2.0' header)")
    fmt = "rosbag1" if ros1 else "rosbag2"
    try:
        reader = AnyReader([path], default_typestore=_default_typestore(ros1))
        reader.open()
    except SourceError:
        raise
    except Exception as exc:  # noqa: BLE001 - rosbags raises several error types
        raise _open_error(path, ros1, exc) from None
    try:
        return _read(reader, path, options, ros1, fmt)
    finally:
        reader.close()


def _read(reader: Any, path: Path, options: ReadOptions, ros1: bool, fmt: str) -> Episodes:
    by_topic: dict[str, list[Any]] = {}
    for conn in reader.connections:
        by_topic.setdefault(conn.topic, []).append(conn)
    topics = [(t, conns[0].msgtype, sum(c.msgcount for c in conns)) for t, conns in by_topic.items()]

    def first_message(topic: str) -> Any:
        for msg in messages_of(topic):
            return msg
        return None

    def messages_of(topic: str) -> Iterator[Any]:
        conns = by_topic[topic]
        deser = _deserializer(reader, conns[0].msgtype, ros1)
        for _conn, _t, raw in reader.messages(connections=conns):
            yield deser(raw)

    if options.publisher is not None and not ros1:
        raise SourceError(f"--publisher {options.publisher}: {path} is a rosbag2, which records no per-message "
                          "publisher (ROS1 bags do, as callerid)",
                          hint="record one topic per publisher, or pick another --topic")
    choice = choose_topic(topics, first_message, options, str(path), messages_of)
    topic, msgtype, extractor, ranking = choice.topic, choice.msgtype, choice.extractor, choice.ranking
    conns = by_topic[topic]
    names = sorted({_callerid(c) for c in conns})
    conns, chosen = _select_publisher(conns, names, options.publisher, topic, path)
    deser = _deserializer(reader, msgtype, ros1)
    pub_of = {c.id: names.index(_callerid(c)) for c in conns}
    pub_index = array("b" if len(names) < 128 else "q")
    log_times = array("q")

    def stream() -> Iterator[tuple[int, Any]]:
        try:
            for conn, t, raw in reader.messages(connections=conns):
                pub_index.append(pub_of[conn.id])
                log_times.append(t)
                yield t, deser(raw)
        except SourceError:
            raise
        except Exception as exc:  # noqa: BLE001 - corrupt record or message body
            raise SourceError(f"{path}: cannot read a message on {topic}: {exc}") from None

    skipped = Skipped() if options.skip_bad_messages else None
    values, log_ns, header_ns = collect(stream(), extractor, topic=topic, n_hint=sum(c.msgcount for c in conns),
                                        skipped=skipped)
    meta: dict[str, Any] = {"storage": "bag" if ros1 else _storage(path)}
    warnings: list[str] = []
    named = ros1 and "" not in names
    hint: str | None
    if named:
        hint = f"the bag's connection headers (callerid) name one publisher for these messages: {chosen or names[0]}"
    else:
        hint = (f"{'this bag' if ros1 else 'rosbag2'} records no per-message publisher: if several publishers "
                "share the topic, record one topic per publisher, or pick another --topic")
    if named:
        pubs = publisher_summary(np.frombuffer(pub_index, dtype=np.int8 if pub_index.typecode == "b" else np.int64),
                                 np.frombuffer(log_times, dtype=np.int64), names)
        meta["publishers"] = pubs if chosen is None else [p for p in pubs if p["name"] == chosen]
        meta["publisher"] = chosen
        if chosen is None and len(names) > 1:
            warnings.append(f"topic {topic} has {len(names)} publishers (callerid in the bag's connection headers): "
                            f"{publisher_text(pubs)}; read merged, pick one with --publisher NAME")
            hint = None  # the publishers are named: no need to infer them from the pattern
    return episodes_from_arrays(
        values, log_ns, header_ns, source=str(path), format=fmt, topic=topic, msgtype=msgtype,
        extractor=extractor, options=options, ranking=ranking, warnings=warnings, metadata=meta,
        skipped=skipped, interleave_hint=hint,
    )


def _callerid(conn: Any) -> str:
    """The publishing node of a ROS1 connection ("" when the bag does not say)."""
    return str(getattr(conn.ext, "callerid", None) or "")


def _select_publisher(conns: list[Any], names: list[str], publisher: str | None, topic: str,
                      path: Path) -> tuple[list[Any], str | None]:
    """The connections of ``publisher`` (a leading "/" optional), or all of them when None."""
    if publisher is None:
        return conns, None
    for name in (publisher, "/" + publisher.lstrip("/")):
        if name and name in names:
            return [c for c in conns if _callerid(c) == name], name
    known = ", ".join(f"{n} ({sum(c.msgcount for c in conns if _callerid(c) == n)} msgs)" for n in names if n)
    raise SourceError(f"topic {topic} in {path} has no publisher {publisher!r}; publishers: {known or 'not recorded'}",
                      hint="pick one with --publisher" if known else "this bag names no publisher: drop --publisher")


def _storage(path: Path) -> str:
    try:
        text = (path / "metadata.yaml").read_text()
    except OSError:
        return "unknown"
    for line in text.splitlines():
        if "storage_identifier" in line:
            return line.split(":", 1)[1].strip()
    return "unknown"


SPEC = register(ReaderSpec(name="rosbag", sniff=sniff, open=open_rosbag,
                           description="ROS bag (.bag, rosbag2 directory with sqlite3 or mcap storage)"))
