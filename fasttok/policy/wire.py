"""The frames ``fasttok serve`` and :class:`~fasttok.policy.remote.RemotePolicy` exchange (numpy and sockets only).

One frame is::

    b"FTOK"  u16 wire format  u32 header length  header (UTF-8 JSON object)  array bytes ...

The header's ``"arrays"`` entry lists ``[name, dtype, shape]`` for each array
that follows, in order, as raw C-ordered bytes. Only numeric and boolean
dtypes travel (never pickles or objects), a header is at most 1 MiB and an
array at most 64 MiB, so a stray peer cannot make either side allocate or
execute anything. Integers are big-endian in the prefix; array bytes carry
their dtype's byte order (``"<f8"``).
"""

from __future__ import annotations

import json
import socket
import struct
from typing import Any

import numpy as np

from fasttok.errors import ServeError

WIRE_FORMAT: int = 1
"""Bumped when a frame or a request changes incompatibly; both sides refuse another."""

DEFAULT_PORT: int = 8765
"""The port ``fasttok serve`` listens on and ``RemotePolicy`` connects to when none is given."""

MAGIC: bytes = b"FTOK"
MAX_HEADER_BYTES: int = 1 << 20
MAX_ARRAY_BYTES: int = 64 << 20
_PREFIX = struct.Struct(">4sHI")  # magic, wire format, header length
_KINDS = "biuf"  # bool, signed and unsigned integers, floats


class FrameTimeout(ServeError):
    """The peer sent nothing within the socket's timeout (the stream is then out of step: close it)."""


def pack(header: dict[str, Any], arrays: dict[str, np.ndarray] | None = None) -> bytes:
    """One frame holding ``header`` (a JSON-able dict without an ``"arrays"`` key) and ``arrays``."""
    arrays = arrays or {}
    listed, blobs = [], []
    for name, a in arrays.items():
        a = np.ascontiguousarray(a)
        if a.dtype.kind not in _KINDS:
            raise ServeError(f"array {name!r} has dtype {a.dtype}, which does not travel (numbers and booleans do)")
        if a.nbytes > MAX_ARRAY_BYTES:
            raise ServeError(f"array {name!r} holds {a.nbytes} bytes, over the frame limit of {MAX_ARRAY_BYTES}")
        listed.append([name, a.dtype.str, list(a.shape)])
        blobs.append(a.tobytes())
    text = json.dumps({**header, "arrays": listed}, allow_nan=True).encode("utf-8")
    if len(text) > MAX_HEADER_BYTES:
        raise ServeError(f"a frame header of {len(text)} bytes is over the limit of {MAX_HEADER_BYTES}")
    return b"".join([_PREFIX.pack(MAGIC, WIRE_FORMAT, len(text)), text, *blobs])


def send(sock: socket.socket, header: dict[str, Any], arrays: dict[str, np.ndarray] | None = None) -> None:
    """Send one frame (:func:`pack`) on ``sock``."""
    sock.sendall(pack(header, arrays))


def recv(sock: socket.socket) -> tuple[dict[str, Any], dict[str, np.ndarray]] | None:
    """The next frame on ``sock`` as (header without ``"arrays"``, arrays by name), or None when the peer
    closed the connection between frames. ServeError on a malformed frame or a connection cut inside one."""
    first = _read(sock, _PREFIX.size, at_start=True)
    if first is None:
        return None
    magic, version, n = _PREFIX.unpack(first)
    if magic != MAGIC:
        raise ServeError("the peer does not speak fasttok's policy protocol (a frame without the FTOK magic)")
    if version != WIRE_FORMAT:
        raise ServeError(f"the peer speaks wire format {version}, this fasttok speaks {WIRE_FORMAT}",
                         hint="run the same fasttok version on the robot and on the server")
    if n > MAX_HEADER_BYTES:
        raise ServeError(f"a frame header of {n} bytes is over the limit of {MAX_HEADER_BYTES}")
    raw = _read(sock, n)
    assert raw is not None
    try:
        header = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ServeError(f"a frame header is not JSON ({exc})") from None
    if not isinstance(header, dict):
        raise ServeError("a frame header is not a JSON object")
    arrays = {}
    for entry in header.pop("arrays", []):
        name, dtype, shape = _array_entry(entry)
        size = int(np.prod(shape, dtype=np.int64)) * dtype.itemsize
        if size > MAX_ARRAY_BYTES:
            raise ServeError(f"array {name!r} would hold {size} bytes, over the frame limit of {MAX_ARRAY_BYTES}")
        blob = _read(sock, size)
        assert blob is not None
        arrays[name] = np.frombuffer(blob, dtype=dtype).reshape(shape).copy()
    return header, arrays


def _array_entry(entry: Any) -> tuple[str, np.dtype, tuple[int, ...]]:
    try:
        name, dtype_str, shape = entry
        dtype = np.dtype(str(dtype_str))
        dims = tuple(int(x) for x in shape)
    except (TypeError, ValueError):
        raise ServeError(f"a frame lists an array as {entry!r}, not [name, dtype, shape]") from None
    if dtype.kind not in _KINDS or dtype.hasobject or min(dims, default=0) < 0:
        raise ServeError(f"a frame lists array {name!r} as {dtype_str} {list(dims)}, which does not travel")
    return str(name), dtype, dims


def _read(sock: socket.socket, n: int, *, at_start: bool = False) -> bytes | None:
    """Exactly ``n`` bytes; None if the peer closed before the first byte of a frame (``at_start``)."""
    buf = bytearray()
    while len(buf) < n:
        try:
            part = sock.recv(min(n - len(buf), 1 << 20))
        except socket.timeout:
            raise FrameTimeout("nothing came within the timeout of "
                               f"{sock.gettimeout():g} s", hint="is the server busy or stalled?") from None
        except OSError as exc:
            raise ServeError(f"the connection failed ({exc.strerror or exc})") from None
        if not part:
            if at_start and not buf:
                return None
            raise ServeError("the peer closed the connection inside a frame")
        buf += part
    return bytes(buf)
