"""The frames ``fasttok serve`` and :class:`~fasttok.policy.remote.RemotePolicy` exchange (numpy and sockets only).

One frame is::

    b"FTOK"  u16 wire format  u32 header length  header (UTF-8 JSON object)  array bytes ...

The header's ``"arrays"`` entry lists ``[name, dtype, shape]`` for each array
that follows, in order, as raw C-ordered bytes. Only numeric and boolean
dtypes travel (never pickles or objects), the header is strict JSON (no
NaN: non-finite numbers travel in arrays), and a frame is bounded: a header
of at most 1 MiB, at most 16 arrays, at most 64 MiB of array bytes in all (the
server asks less of a request: :data:`REQUEST_LIMITS`). The limits are
checked before anything is allocated, so a stray peer cannot make either side
allocate or execute anything. Integers are big-endian in the prefix; array
bytes carry their dtype's byte order (``"<f8"``).
"""

from __future__ import annotations

import json
import math
import socket
import struct
from dataclasses import dataclass
from typing import Any

import numpy as np

from fasttok.errors import ServeError

WIRE_FORMAT: int = 1
"""Bumped when a frame or a request changes incompatibly; both sides refuse another."""

DEFAULT_PORT: int = 8765
"""The port ``fasttok serve`` listens on and ``RemotePolicy`` connects to when none is given."""

MAGIC: bytes = b"FTOK"
_PREFIX = struct.Struct(">4sHI")  # magic, wire format, header length
_KINDS = "biuf"  # bool, signed and unsigned integers, floats


@dataclass(frozen=True)
class Limits:
    """What one frame may hold: header bytes, arrays, array bytes in all, and (None: any) the array names."""

    header_bytes: int = 1 << 20
    arrays: int = 16
    array_bytes: int = 64 << 20
    names: frozenset[str] | None = None


FRAME_LIMITS = Limits()
REQUEST_LIMITS = Limits(header_bytes=64 << 10, arrays=2, array_bytes=1 << 20, names=frozenset({"state", "prefix"}))
"""A request to the server: a task string, a state vector and a prefix chunk need far less."""


class FrameTimeout(ServeError):
    """The peer sent nothing within the socket's timeout (the stream is then out of step: close it)."""


class WireMismatch(ServeError):
    """The peer speaks another wire format (another fasttok version)."""


def pack(header: dict[str, Any], arrays: dict[str, np.ndarray] | None = None, limits: Limits = FRAME_LIMITS) -> bytes:
    """One frame holding ``header`` (strict JSON, without an ``"arrays"`` key) and ``arrays``."""
    arrays = arrays or {}
    if len(arrays) > limits.arrays:
        raise ServeError(f"a frame may hold {limits.arrays} arrays, not {len(arrays)}")
    listed, blobs, total = [], [], 0
    for name, a in arrays.items():
        a = np.asarray(a)  # (ascontiguousarray would make a 0-d array 1-d)
        if a.dtype.kind not in _KINDS:
            raise ServeError(f"array {name!r} has dtype {a.dtype}, which does not travel (numbers and booleans do)")
        total += a.nbytes
        listed.append([name, a.dtype.str, list(a.shape)])
        blobs.append(a.tobytes(order="C"))
    if total > limits.array_bytes:
        raise ServeError(f"a frame's arrays hold {total} bytes, over the limit of {limits.array_bytes}")
    try:
        text = json.dumps({**header, "arrays": listed}, allow_nan=False).encode("utf-8")
    except ValueError as exc:  # NaN or inf in the header
        raise ServeError(f"a frame header must be strict JSON ({exc}); send non-finite numbers in arrays") from None
    if len(text) > limits.header_bytes:
        raise ServeError(f"a frame header of {len(text)} bytes is over the limit of {limits.header_bytes}")
    return b"".join([_PREFIX.pack(MAGIC, WIRE_FORMAT, len(text)), text, *blobs])


def send(sock: socket.socket, header: dict[str, Any], arrays: dict[str, np.ndarray] | None = None) -> None:
    """Send one frame (:func:`pack`) on ``sock``."""
    sock.sendall(pack(header, arrays))


def recv(sock: socket.socket, limits: Limits = FRAME_LIMITS, *, frame_timeout: float | None = None
         ) -> tuple[dict[str, Any], dict[str, np.ndarray]] | None:
    """The next frame on ``sock`` as (header without ``"arrays"``, arrays by name), or None when the peer
    closed the connection between frames. The socket's own timeout applies to the wait for a frame;
    ``frame_timeout`` (seconds), when given, to the rest of it once its first bytes came. ServeError on a
    malformed frame, a frame over ``limits``, or a connection cut inside one (:class:`WireMismatch` for
    another wire format, :class:`FrameTimeout` for a timeout)."""
    first = _read(sock, _PREFIX.size, at_start=True)
    if first is None:
        return None
    waited = sock.gettimeout()
    if frame_timeout is not None:
        sock.settimeout(frame_timeout)
    try:
        return _rest(sock, first, limits)
    finally:
        if frame_timeout is not None:
            sock.settimeout(waited)


def _rest(sock: socket.socket, first: bytes, limits: Limits) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    magic, version, n = _PREFIX.unpack(first)
    if magic != MAGIC:
        raise ServeError("the peer does not speak fasttok's policy protocol (a frame without the FTOK magic)")
    if version != WIRE_FORMAT:
        raise WireMismatch(f"the peer speaks wire format {version}, this fasttok speaks {WIRE_FORMAT}",
                           hint="run the same fasttok version on the robot and on the server")
    if n > limits.header_bytes:
        raise ServeError(f"a frame header of {n} bytes is over the limit of {limits.header_bytes}")
    raw = _read(sock, n)
    assert raw is not None
    try:
        header = json.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise ServeError(f"a frame header is not JSON ({type(exc).__name__})") from None
    if not isinstance(header, dict):
        raise ServeError("a frame header is not a JSON object")
    entries = header.pop("arrays", [])
    if not isinstance(entries, list) or len(entries) > limits.arrays:
        raise ServeError(f"a frame header's 'arrays' must list at most {limits.arrays} arrays")
    plan = [_array_entry(e, limits) for e in entries]
    total = sum(math.prod(shape) * dtype.itemsize for _, dtype, shape in plan)
    if total > limits.array_bytes:
        raise ServeError(f"a frame's arrays would hold {total} bytes, over the limit of {limits.array_bytes}")
    arrays = {}
    for name, dtype, shape in plan:
        blob = _read(sock, math.prod(shape) * dtype.itemsize)
        assert blob is not None
        arrays[name] = np.frombuffer(blob, dtype=dtype).reshape(shape).copy()
    return header, arrays


def _array_entry(entry: Any, limits: Limits) -> tuple[str, np.dtype, tuple[int, ...]]:
    """(name, dtype, shape) of one listed array, checked without allocating anything."""
    ok = isinstance(entry, list) and len(entry) == 3 and isinstance(entry[0], str) and isinstance(entry[1], str) \
        and isinstance(entry[2], list) and len(entry[2]) <= 32 \
        and all(isinstance(x, int) and not isinstance(x, bool) and 0 <= x <= limits.array_bytes for x in entry[2])
    if not ok:
        raise ServeError(f"a frame lists an array as {str(entry)[:80]}, not [name, dtype, shape]")
    name, dtype_str, shape = entry
    try:
        dtype = np.dtype(dtype_str)
    except TypeError:
        dtype = None
    if dtype is None or dtype.kind not in _KINDS or dtype.hasobject:
        raise ServeError(f"a frame lists array {name!r} as {dtype_str[:20]}, which does not travel")
    if limits.names is not None and name not in limits.names:
        raise ServeError(f"a request may hold arrays {sorted(limits.names)}, not {name[:40]!r}")
    return name, dtype, tuple(shape)


def _read(sock: socket.socket, n: int, *, at_start: bool = False) -> bytes | None:
    """Exactly ``n`` bytes; None if the peer closed before the first byte of a frame (``at_start``)."""
    buf = bytearray()
    while len(buf) < n:
        try:
            part = sock.recv(min(n - len(buf), 1 << 20))
        except socket.timeout:
            raise FrameTimeout(f"nothing came within the timeout of {sock.gettimeout():g} s",
                               hint="is the server busy or stalled?") from None
        except OSError as exc:
            raise ServeError(f"the connection failed ({exc.strerror or exc})") from None
        if not part:
            if at_start and not buf:
                return None
            raise ServeError("the peer closed the connection inside a frame")
        buf += part
    return bytes(buf)
