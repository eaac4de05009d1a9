"""A policy served over TCP (``fasttok serve``): the robot runs the client, a GPU machine the decodes.

:class:`PolicyServer` wraps any object with a ``Policy``'s facts and
``infer(obs, task, prefix)`` (normally a loaded :class:`fasttok.policy.Policy`)
and answers :mod:`fasttok.policy.wire` frames from any number of
connections, one decode at a time (a lock: the policy's jitted calls and its
prefix cache are not shared between threads). Requests:

* ``{"op": "hello"}`` → ``{"ok": true, "info": {...}}``: the wire format, the
  run, template, m (``horizon_steps``), d, the state dimension, fps, B, the
  decoding and the tokenizer's sha256 (so a client can refuse a server
  whose actions it would misread).
* ``{"op": "infer", "task": str | null}`` with arrays ``state`` (S,) and
  ``prefix`` (m, d) (both optional, float64, robot units) → ``{"ok": true,
  "valid", "n_tokens", "loglik", "n_valid", "server_ms", "fast_ids"}`` with
  arrays ``actions`` (m, d), ``logliks`` (N,) and, at an episode's start
  with realfast, ``next_actions`` (m, d).

Every reply echoes the request's ``"id"``, so a client never takes one reply
for another. An error the policy raises for bad input (a state of the wrong
length, a prefix of the wrong shape) comes back as ``{"ok": false, "error",
"hint", "kind": "input"}``, and the connection stays open; any other
exception is answered with ``"kind": "internal"`` and printed with its
traceback on the server's stderr. A malformed frame, one over
:data:`~fasttok.policy.wire.REQUEST_LIMITS` or one that stalls for
:data:`FRAME_TIMEOUT_S` once begun closes that connection only (a client of
another wire format is told so first); at most :data:`MAX_CONNECTIONS` are
open at once. The server binds 127.0.0.1 unless told otherwise, and has no
authentication: expose it (``--host 0.0.0.0``) only on a network you trust.
"""

from __future__ import annotations

import socket
import socketserver
import sys
import threading
import time
import traceback
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from fasttok.errors import FasttokError, InputError, ServeError
from fasttok.policy import wire
from fasttok.policy.wire import DEFAULT_PORT

FRAME_TIMEOUT_S: float = 10.0
"""Seconds a request frame may take to arrive once its first bytes came (the wait between requests is free)."""

MAX_CONNECTIONS: int = 32
"""Connections open at once; a further one is closed at once (its client sees the connection close)."""


def policy_info(policy: Any, run: str | None = None) -> dict[str, Any]:
    """The facts a client needs about ``policy`` (see the module docstring's ``hello``)."""
    tok = getattr(policy, "tokenizer", None)
    return {
        "wire_format": wire.WIRE_FORMAT,
        "run": run,
        "template": getattr(policy, "template", None),
        "horizon_steps": int(policy.horizon_steps),
        "action_dim": int(policy.action_dim),
        "state_dim": int(getattr(policy, "state_dim", 0) or 0),
        "fps": getattr(policy, "fps", None),
        "B": getattr(policy, "B", None),
        "decoding": getattr(policy, "decoding", None),
        "tokenizer_sha256": getattr(tok, "sha256", None),
    }


@dataclass
class ServerStats:
    """Counts since the server started: ``connections`` accepted, ``requests`` answered, ``errors`` among
    them (input or internal), ``bad_frames`` (connections closed for a malformed or stalled frame),
    ``refused`` (connections over :data:`MAX_CONNECTIONS`)."""

    connections: int = 0
    requests: int = 0
    errors: int = 0
    bad_frames: int = 0
    refused: int = 0


class PolicyServer:
    """Serve ``policy`` on ``host:port`` (port 0: a free one, see :attr:`address`; an IPv6 host such as ``::1``
    listens on IPv6). ``on_event`` receives one line per connection opened or closed (e.g. the CLI's stderr
    printer). Use :meth:`serve_forever` in the foreground, or :meth:`start` / :meth:`close` (also a context
    manager) to serve from a thread. The socket is bound at construction, so a port in use fails first."""

    def __init__(self, policy: Any, host: str = "127.0.0.1", port: int = DEFAULT_PORT, *, run: str | None = None,
                 on_event: Callable[[str], None] | None = None) -> None:
        self.policy = policy
        self.info = policy_info(policy, run)
        self.stats = ServerStats()
        self._lock = threading.Lock()  # one decode at a time
        self._count = threading.Lock()  # stats and the open connections
        self._on_event = on_event or (lambda line: None)
        self._thread: threading.Thread | None = None
        self._serving = threading.Event()
        server_cls = _TCPServer6 if ":" in host else _TCPServer
        try:
            self._tcp = server_cls((host, int(port)), _Handler)
        except OSError as exc:
            if getattr(exc, "errno", None) in (98, 48):  # EADDRINUSE on Linux, macOS
                raise InputError(f"port {port} on {host} is in use",
                                 hint="choose another with --port, or --port 0 for a free one") from None
            raise InputError(f"cannot listen on {host}:{port} ({exc.strerror or exc})",
                             hint="check --host: an address of this machine, 127.0.0.1 or 0.0.0.0") from None
        self._tcp.owner = self

    @property
    def address(self) -> tuple[str, int]:
        """(host, port) the server listens on."""
        host, port = self._tcp.server_address[:2]
        return str(host), int(port)

    def serve_forever(self) -> None:
        """Answer requests until :meth:`close` (from another thread) or KeyboardInterrupt."""
        self._serving.set()
        try:
            self._tcp.serve_forever(poll_interval=0.2)
        finally:
            self._serving.clear()
            self._tcp.server_close()
            self._drop_connections()

    def start(self) -> "PolicyServer":
        """Serve from a daemon thread; returns self."""
        self._thread = threading.Thread(target=self.serve_forever, name="fasttok-policy-server", daemon=True)
        self._thread.start()
        self._serving.wait(timeout=5.0)
        return self

    def close(self, timeout: float = 30.0) -> None:
        """Stop accepting and close every open connection; returns once a decode in flight has finished (up to
        ``timeout`` seconds), so the policy is free for other use after it."""
        self._tcp.shutdown_requested = True
        if self._serving.is_set() and threading.current_thread() is not self._thread:
            self._tcp.shutdown()  # ends serve_forever, whichever thread runs it
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None
        self._tcp.server_close()
        self._drop_connections()
        if self._lock.acquire(timeout=timeout):
            self._lock.release()

    def __enter__(self) -> "PolicyServer":
        return self.start() if self._thread is None else self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def _drop_connections(self) -> None:
        with self._count:
            open_now = list(self._tcp.open_socks)
        for sock in open_now:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    # ------------------------------------------------------------------ requests
    def answer(self, header: dict[str, Any], arrays: dict[str, np.ndarray]) -> bytes:
        """The reply frame to one request, its ``id`` echoed (never raises for a request's content)."""
        op, rid = header.get("op"), header.get("id")
        try:
            if op == "hello":
                frame = wire.pack({"ok": True, "info": self.info, "id": rid})
            elif op == "infer":
                reply, back = self._infer(header, arrays)
                frame = wire.pack({**reply, "id": rid}, back)
            else:
                raise InputError(f"unknown request {str(op)[:40]!r} (hello and infer are)")
        except FasttokError as exc:
            self._counted("errors")
            kind = "input" if isinstance(exc, InputError) else "fasttok"
            frame = wire.pack({"ok": False, "error": exc.message, "hint": exc.hint, "kind": kind, "id": rid})
        except Exception as exc:  # noqa: BLE001 - reported to the client, printed here, and the server goes on
            self._counted("errors")
            print(f"fasttok serve: internal error answering {str(op)[:40]!r}:", file=sys.stderr)
            traceback.print_exc()
            frame = wire.pack({"ok": False, "error": f"internal error in the policy server: {type(exc).__name__}: {exc}",
                               "hint": "see the server's stderr", "kind": "internal", "id": rid})
        self._counted("requests")
        return frame

    def _infer(self, header: dict[str, Any], arrays: dict[str, np.ndarray]) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        task = header.get("task")
        if task is not None and not isinstance(task, str):
            raise InputError(f"the task must be a string or null, got {type(task).__name__}")
        state, prefix = arrays.get("state"), arrays.get("prefix")
        t0 = time.perf_counter()
        with self._lock:
            out = self.policy.infer(state, task, prefix)
        server_ms = (time.perf_counter() - t0) * 1e3
        reply = {"ok": True, "valid": bool(out.valid), "n_tokens": int(out.n_tokens),
                 "n_valid": int(getattr(out, "n_valid", 0)), "server_ms": server_ms,
                 "fast_ids": [list(map(int, c)) for c in getattr(out, "fast_ids", ())]}
        back = {"actions": np.asarray(out.actions, np.float64), "loglik": np.asarray(out.loglik, np.float64)}
        if out.next_actions is not None:
            back["next_actions"] = np.asarray(out.next_actions, np.float64)
        if getattr(out, "logliks", None) is not None:
            back["logliks"] = np.asarray(out.logliks)
        return reply, back

    def _counted(self, name: str) -> None:
        with self._count:
            setattr(self.stats, name, getattr(self.stats, name) + 1)


class _TCPServer(socketserver.ThreadingTCPServer):
    daemon_threads = True
    allow_reuse_address = True
    owner: PolicyServer
    shutdown_requested = False

    def __init__(self, *args: Any, **kw: Any) -> None:
        super().__init__(*args, **kw)
        self.open_socks: set[socket.socket] = set()


class _TCPServer6(_TCPServer):
    address_family = socket.AF_INET6


class _Handler(socketserver.BaseRequestHandler):
    def handle(self) -> None:
        server: PolicyServer = self.server.owner  # type: ignore[attr-defined]
        sock: socket.socket = self.request
        peer = "%s:%s" % self.client_address[:2]
        with server._count:
            full = len(self.server.open_socks) >= MAX_CONNECTIONS  # type: ignore[attr-defined]
            if full:
                server.stats.refused += 1
            else:
                server.stats.connections += 1
                self.server.open_socks.add(sock)  # type: ignore[attr-defined]
        if full:
            server._on_event(f"connection from {peer} refused: {MAX_CONNECTIONS} open already")
            return
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        server._on_event(f"connection from {peer}")
        why = "closed by the client"
        try:
            while not self.server.shutdown_requested:  # type: ignore[attr-defined]
                got = wire.recv(sock, wire.REQUEST_LIMITS, frame_timeout=FRAME_TIMEOUT_S)
                if got is None:
                    break
                sock.sendall(server.answer(*got))
        except wire.WireMismatch as exc:
            server._counted("bad_frames")
            why = f"dropped: {exc.message}"
            try:  # say why in this side's format: the client's recv names both formats
                wire.send(sock, {"ok": False, "error": exc.message, "kind": "wire_format"})
            except OSError:
                pass
        except ServeError as exc:
            server._counted("bad_frames")
            why = f"dropped: {exc.message}"
        except OSError as exc:
            why = f"dropped: {exc.strerror or exc}"
        finally:
            with server._count:
                self.server.open_socks.discard(sock)  # type: ignore[attr-defined]
        server._on_event(f"connection from {peer} {why}")
