"""Write robot logs as MCAP files: ROS2 CDR (``ros2msg`` or ``ros2idl`` schemas), JSON, protobuf.

Input records are :class:`fasttok.testing.rosbag_writer.LogMessage` (topic,
ROS2 type name, log time in ns, fields as a dict). CDR payloads are encoded
with the rosbags typestore; the protobuf schemas are generated from the same
ROS definitions (``pkg/msg/Type`` → ``pkg.msg.Type``), so a recording reads
back identically from every encoding.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from fasttok.testing.rosbag_writer import LogMessage, fresh_output, to_ros, typestore

_IDL_BASE = {
    "float64": "double", "float32": "float", "int8": "int8", "uint8": "uint8", "int16": "int16",
    "uint16": "uint16", "int32": "int32", "uint32": "uint32", "int64": "int64", "uint64": "uint64",
    "bool": "boolean", "byte": "octet", "char": "uint8", "string": "string",
}


def _deps(ts: Any, msgtype: str, out: list[str]) -> list[str]:
    """``msgtype`` and every type it uses, main type first, each once."""
    from rosbags.interfaces import Nodetype

    if msgtype in out:
        return out
    out.append(msgtype)
    for _, (kind, sub) in ts.fielddefs[msgtype][1]:
        if kind == Nodetype.NAME:
            _deps(ts, sub, out)
        elif kind in (Nodetype.ARRAY, Nodetype.SEQUENCE) and sub[0][0] == Nodetype.NAME:
            _deps(ts, sub[0][1], out)
    return out


def idl_text(ts: Any, msgtype: str) -> str:
    """The ``ros2idl`` schema text for ``msgtype`` (sections for it and its dependencies)."""
    from rosbags.interfaces import Nodetype

    sections = []
    for t in _deps(ts, msgtype, []):
        pkg, mid, name = t.split("/")
        lines = []
        for fname, (kind, sub) in ts.fielddefs[t][1]:
            if kind == Nodetype.BASE:
                lines.append(f"      {_IDL_BASE[sub[0]]} {fname};")
            elif kind == Nodetype.NAME:
                lines.append(f"      {sub.replace('/', '::')} {fname};")
            else:
                (ekind, esub), count = sub
                et = _IDL_BASE[esub[0]] if ekind == Nodetype.BASE else esub.replace("/", "::")
                if kind == Nodetype.ARRAY:
                    lines.append(f"      {et} {fname}[{count}];")
                else:
                    lines.append(f"      sequence<{et}> {fname};")
        body = "\n".join(lines) or "      uint8 structure_needs_at_least_one_member;"
        sections.append(
            "=" * 80 + f"\nIDL: {t}\nmodule {pkg} {{\n  module {mid} {{\n    struct {name} {{\n{body}\n    }};\n  }};\n}};\n"
        )
    return "".join(sections)


def write_mcap_ros2(
    path: str | Path,
    messages: Iterable[LogMessage],
    *,
    schema_encoding: str = "ros2msg",
    chunk_size: int = 1 << 20,
    compression: str = "zstd",
    indexes: str = "all",
) -> Path:
    """Write a ``ros2``-profile MCAP (CDR messages; ``schema_encoding`` ``ros2msg`` or ``ros2idl``).

    Header stamps are whatever the messages' ``header.stamp`` fields say; the
    log time is ``LogMessage.log_ns``. ``compression``: ``zstd``, ``lz4`` or ``none``
    (per chunk of about ``chunk_size`` bytes); ``indexes``: ``all``, ``chunks`` (chunk
    indexes without message indexes) or ``none`` (no chunk index: readers scan the file).
    """
    if schema_encoding not in ("ros2msg", "ros2idl"):
        raise ValueError(f"schema_encoding must be ros2msg or ros2idl, got {schema_encoding!r}")
    ts = typestore(ros1=False)

    def schema(msgtype: str) -> bytes:
        text = ts.generate_msgdef(msgtype, ros_version=2)[0] if schema_encoding == "ros2msg" else idl_text(ts, msgtype)
        return text.encode()

    def encode(m: LogMessage) -> bytes:
        return bytes(ts.serialize_cdr(to_ros(ts, m.msgtype, m.data), m.msgtype))

    return _write_mcap(path, messages, profile="ros2", schema_encoding=schema_encoding, schema=schema,
                       message_encoding="cdr", encode=encode, chunk_size=chunk_size,
                       compression=compression, indexes=indexes)


def _write_mcap(
    path: str | Path,
    messages: Iterable[LogMessage],
    *,
    profile: str,
    schema_encoding: str,
    schema: Callable[[str], bytes],
    message_encoding: str,
    encode: Callable[[LogMessage], bytes],
    chunk_size: int,
    compression: str = "zstd",
    indexes: str = "all",
) -> Path:
    """The MCAP writing loop: one schema per message type, one channel per topic, log time = publish time."""
    from mcap.writer import CompressionType, IndexType, Writer

    codec = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]
    index = {"all": IndexType.ALL, "chunks": IndexType.ALL & ~IndexType.MESSAGE,
             "none": IndexType.ALL & ~IndexType.CHUNK & ~IndexType.MESSAGE}[indexes]

    channels: dict[str, int] = {}
    schemas: dict[str, int] = {}
    with fresh_output(path) as tmp, open(tmp, "wb") as fh:
        w = Writer(fh, chunk_size=chunk_size, compression=codec, index_types=index)
        w.start(profile=profile, library="fasttok")
        for m in messages:
            cid = channels.get(m.topic)
            if cid is None:
                sid = schemas.get(m.msgtype)
                if sid is None:
                    sid = schemas[m.msgtype] = w.register_schema(m.msgtype, schema_encoding, schema(m.msgtype))
                cid = channels[m.topic] = w.register_channel(m.topic, message_encoding, sid)
            w.add_message(cid, log_time=int(m.log_ns), data=encode(m), publish_time=int(m.log_ns))
        w.finish()
    return Path(path)


def _jsonable(v: Any) -> Any:
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.generic):
        return v.item()
    return v


def write_mcap_json(path: str | Path, messages: Iterable[LogMessage], *, chunk_size: int = 1 << 20) -> Path:
    """Write an MCAP with ``json`` messages (``jsonschema`` schemas named after the ROS type).

    NaN/inf are written as the JSON extensions ``NaN``/``Infinity`` (Python's json reads them).
    """
    return _write_mcap(
        path, messages, profile="", schema_encoding="jsonschema",
        schema=lambda msgtype: json.dumps({"title": msgtype, "type": "object"}).encode(),
        message_encoding="json", encode=lambda m: json.dumps(_jsonable(m.data)).encode(), chunk_size=chunk_size,
    )


# protobuf ------------------------------------------------------------------------------------

_PB_BASE = {
    "float64": 1, "float32": 2, "int64": 3, "uint64": 4, "int32": 5, "int16": 5, "int8": 5,
    "uint32": 13, "uint16": 13, "uint8": 13, "byte": 13, "char": 13, "bool": 8, "string": 9,
}


class ProtobufTypes:
    """Protobuf message classes generated from ROS definitions (``pkg/msg/Type`` → ``pkg.msg.Type``)."""

    def __init__(self) -> None:
        from google.protobuf import descriptor_pool

        self.ts = typestore(ros1=False)
        self.pool = descriptor_pool.DescriptorPool()
        self._classes: dict[str, Any] = {}

    def _add(self, msgtype: str) -> None:
        from google.protobuf import descriptor_pb2
        from rosbags.interfaces import Nodetype

        fname = msgtype + ".proto"
        try:
            self.pool.FindFileByName(fname)
            return
        except KeyError:
            pass
        pkg, mid, name = msgtype.split("/")
        fd = descriptor_pb2.FileDescriptorProto(name=fname, package=f"{pkg}.{mid}", syntax="proto3")
        mt = fd.message_type.add(name=name)
        for number, (field_name, (kind, sub)) in enumerate(self.ts.fielddefs[msgtype][1], start=1):
            f = mt.field.add(name=field_name, number=number, label=1)
            elem = (kind, sub) if kind in (Nodetype.BASE, Nodetype.NAME) else sub[0]
            if kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
                f.label = 3
            if elem[0] == Nodetype.NAME:
                self._add(elem[1])
                f.type = 11
                f.type_name = "." + elem[1].replace("/", ".")
                if elem[1] + ".proto" not in fd.dependency:
                    fd.dependency.append(elem[1] + ".proto")
            else:
                f.type = _PB_BASE[elem[1][0]]
        self.pool.Add(fd)

    def cls(self, msgtype: str) -> Any:
        """The generated message class for a ROS type name."""
        c = self._classes.get(msgtype)
        if c is None:
            from google.protobuf import message_factory

            self._add(msgtype)
            c = self._classes[msgtype] = message_factory.GetMessageClass(
                self.pool.FindMessageTypeByName(msgtype.replace("/", "."))
            )
        return c

    def build(self, msgtype: str, data: dict[str, Any]) -> Any:
        """A protobuf message of ``msgtype`` filled from a dict."""
        msg = self.cls(msgtype)()
        self._fill(msg, data)
        return msg

    def _fill(self, msg: Any, data: dict[str, Any]) -> None:
        for f in msg.DESCRIPTOR.fields:
            if f.name not in data:
                continue
            v = data[f.name]
            repeated = f.is_repeated
            if f.type == 11:
                if repeated:
                    for item in v:
                        self._fill(getattr(msg, f.name).add(), item)
                else:
                    self._fill(getattr(msg, f.name), v)
            elif repeated:
                getattr(msg, f.name).extend(np.asarray(v).tolist() if f.type != 9 else [str(x) for x in v])
            else:
                setattr(msg, f.name, v.item() if isinstance(v, np.generic) else v)


def write_mcap_protobuf(path: str | Path, messages: Iterable[LogMessage], *, chunk_size: int = 1 << 20) -> Path:
    """Write an MCAP with ``protobuf`` messages (FileDescriptorSet schemas) generated from the ROS types."""
    from mcap_protobuf.writer import Writer

    types = ProtobufTypes()
    with fresh_output(path) as tmp, open(tmp, "wb") as fh:
        w = Writer(fh, chunk_size=chunk_size)
        for m in messages:
            w.write_message(m.topic, types.build(m.msgtype, m.data), log_time=int(m.log_ns),
                            publish_time=int(m.log_ns))
        w.finish()
    return Path(path)
