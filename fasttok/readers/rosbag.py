"""ROS bags → :class:`~fasttok.episodes.Episodes`: ROS1 ``.bag`` files and rosbag2 directories.

Read through ``rosbags.highlevel.AnyReader`` (rosbag2 storage: sqlite3 or
mcap). Bags that embed no message definitions are decoded with a default
typestore (ROS1 Noetic for ``.bag``, ROS2 Humble for rosbag2). Topic ranking,
flattening, timing and gap splitting are the same as for MCAP
(:mod:`fasttok.readers.messages`, :mod:`fasttok.readers.rate`); only the
chosen topic's connections are read.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Iterator

from fasttok.episodes import Episodes
from fasttok.errors import SourceError
from fasttok.readers import ReaderSpec, ReadOptions, register
from fasttok.readers.messages import (
    TopicInfo,
    build_extractor,
    collect,
    episodes_from_arrays,
    is_excluded,
    rank_topics,
    select_topic,
)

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
        raise SourceError(f"{path} cannot be read as a {'ROS1 bag' if ros1 else 'rosbag2'}: {exc}") from None
    try:
        return _read(reader, path, options, ros1, fmt)
    finally:
        reader.close()


def _read(reader: Any, path: Path, options: ReadOptions, ros1: bool, fmt: str) -> Episodes:
    by_topic: dict[str, list[Any]] = {}
    for conn in reader.connections:
        by_topic.setdefault(conn.topic, []).append(conn)
    infos: list[TopicInfo] = []
    samples: dict[str, Any] = {}
    for topic, conns in sorted(by_topic.items()):
        msgtype = conns[0].msgtype
        n = sum(c.msgcount for c in conns)
        info = TopicInfo(topic, msgtype, n)
        wanted = options.topic is None or options.topic == topic
        if wanted and n > 0 and (options.topic == topic or is_excluded(topic, msgtype) is None):
            try:
                _conn, _t, raw = next(iter(reader.messages(connections=conns)))
                sample = _deserializer(reader, msgtype, ros1)(raw)
                info.dims = build_extractor(sample, msgtype, options.field if options.topic == topic else None).dims
                samples[topic] = sample
            except SourceError:
                if options.topic == topic:
                    raise
                info.note = "cannot decode"
            except Exception as exc:  # noqa: BLE001 - an undecodable topic is not a candidate
                if options.topic == topic:
                    raise SourceError(f"cannot decode topic {topic} ({msgtype}): {exc}") from None
                info.note = f"cannot decode ({type(exc).__name__})"
        infos.append(info)
    ranking = rank_topics(infos)
    topic = select_topic(ranking, infos, str(path), options.topic)
    if topic not in samples:
        raise SourceError(f"topic {topic} in {path} has no readable messages", hint="pick another --topic")
    conns = by_topic[topic]
    msgtype = conns[0].msgtype
    extractor = build_extractor(samples[topic], msgtype, options.field)
    if extractor.dims == 0:
        raise SourceError(f"topic {topic} ({msgtype}) has no numeric fields", hint="pick another --topic or --field")
    deser = _deserializer(reader, msgtype, ros1)

    def stream() -> Iterator[tuple[int, Any]]:
        try:
            for _conn, t, raw in reader.messages(connections=conns):
                yield t, deser(raw)
        except SourceError:
            raise
        except Exception as exc:  # noqa: BLE001 - corrupt record or message body
            raise SourceError(f"{path}: cannot read a message on {topic}: {exc}") from None

    values, log_ns, header_ns = collect(stream(), extractor, topic=topic, n_hint=sum(c.msgcount for c in conns))
    return episodes_from_arrays(
        values, log_ns, header_ns, source=str(path), format=fmt, topic=topic, msgtype=msgtype,
        extractor=extractor, options=options, ranking=ranking,
        metadata={"storage": "bag" if ros1 else _storage(path)},
    )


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
