"""``RemotePolicy``: a policy served by ``fasttok serve``, used as if it were loaded here (numpy and sockets only).

The robot computer needs fasttok's numpy core only, no JAX::

    from fasttok.policy.remote import RemotePolicy
    from fasttok.policy.realtime import RealtimeRunner

    policy = RemotePolicy("gpu-box:8765")            # the server has compiled its decoders already
    runner = RealtimeRunner(policy, "pick up the puck", hold=lambda last: robot.hold_action(last))

It has a ``Policy``'s facts (``template``, ``horizon_steps`` m, ``action_dim``
d, ``state_dim``, ``fps``, ``B``, ``decoding``, ``tokenizer_sha256``) and its
``infer(obs, task, prefix=None)``, returning the same
:class:`~fasttok.policy.output.PolicyOutput`: ``latency_ms`` is the round
trip measured here (what the deadline sees), ``server_ms`` the server's own
part. The state is checked here before it is sent; an error the server
reports for bad input is raised here as :class:`~fasttok.errors.InputError`
with the server's message. A connection found broken when a request is about
to go out is opened again (once), and every new connection first checks that
the server still serves the same policy (wire format, tokenizer, template,
m, d, state dimension): a server restarted with another run is refused, never
used. A request already sent is never sent again (a decode is not run twice);
a reply is matched to its request by id. A server that cannot be reached,
stops, or takes longer than ``timeout`` raises
:class:`~fasttok.errors.ServeError` in one line.
"""

from __future__ import annotations

import select
import socket
import threading
import time
from typing import Any

import numpy as np

from fasttok.errors import InputError, ServeError
from fasttok.policy import wire
from fasttok.policy.output import PolicyOutput, state_vector
from fasttok.policy.wire import DEFAULT_PORT


def parse_address(address: str | tuple[str, int]) -> tuple[str, int]:
    """``"host:port"``, ``"host"`` (the default port), ``":port"`` (localhost) or (host, port) → (host, port)."""
    port: object
    if isinstance(address, tuple):
        host, port = address
    else:
        text = str(address).strip()
        if text.startswith("[") and "]" in text:  # [::1]:8765
            host, _, rest = text[1:].partition("]")
            port = rest.lstrip(":") or DEFAULT_PORT
        elif text.count(":") == 1:
            host, _, port = text.partition(":")
        else:
            host, port = text, DEFAULT_PORT
    try:
        port_n = int(port)
    except (TypeError, ValueError):
        raise InputError(f"the server address {address!r} has no port number", hint="write it host:port") from None
    if not 0 < port_n < 65536:
        raise InputError(f"port {port_n} is out of range (1-65535)")
    return (str(host) or "127.0.0.1"), port_n


class RemotePolicy:
    """A ``Policy`` on another machine; see the module docstring. ``timeout``: seconds one request may take
    (a decode included); ``connect_timeout``: seconds to reach the server; ``tokenizer_sha256``: refuse a
    server whose tokenizer has another hash (e.g. the one your recorded data was tokenized with)."""

    def __init__(self, address: str | tuple[str, int], *, timeout: float = 30.0, connect_timeout: float = 5.0,
                 tokenizer_sha256: str | None = None) -> None:
        self.host, self.port = parse_address(address)
        self.timeout, self.connect_timeout = float(timeout), float(connect_timeout)
        self._lock = threading.Lock()
        self._sock: socket.socket | None = None
        self._closed = False
        self._next_id = 0
        self.info: dict[str, Any] = {}
        with self._lock:
            self._connect()  # reads the server's info
        have = self.info.get("tokenizer_sha256")
        if tokenizer_sha256 is not None and have != tokenizer_sha256:
            self.close()
            raise ServeError(f"the server at {self.where} decodes with tokenizer sha256 {str(have)[:12]}…, "
                             f"not {tokenizer_sha256[:12]}…", hint="serve the run trained with your tokenizer")

    # ------------------------------------------------------------------ facts (a Policy's)
    @property
    def where(self) -> str:
        return f"{self.host}:{self.port}"

    @property
    def template(self) -> str | None:
        return self.info.get("template")

    @property
    def horizon_steps(self) -> int:
        """m (realfast) or H (fast): steps per decoded chunk."""
        return int(self.info["horizon_steps"])

    @property
    def action_dim(self) -> int:
        return int(self.info["action_dim"])

    @property
    def state_dim(self) -> int:
        return int(self.info.get("state_dim") or 0)

    @property
    def fps(self) -> float | None:
        return self.info.get("fps")

    @property
    def B(self) -> int | None:
        return self.info.get("B")

    @property
    def decoding(self) -> dict[str, Any] | None:
        return self.info.get("decoding")

    @property
    def tokenizer_sha256(self) -> str | None:
        return self.info.get("tokenizer_sha256")

    # ------------------------------------------------------------------ inference
    def infer(self, obs: Any, task: str | None, prefix: np.ndarray | None = None) -> PolicyOutput:
        """Decode the next chunk on the server: ``obs`` the state vector (robot units) or a dict holding it
        under ``"state"``, ``prefix`` the (m, d) actions still queued (robot units) or None."""
        t0 = time.perf_counter()
        arrays: dict[str, np.ndarray] = {}
        if self.state_dim:
            arrays["state"] = state_vector(obs, self.state_dim)
        if prefix is not None:
            p = np.asarray(prefix, dtype=np.float64)
            if p.shape != (self.horizon_steps, self.action_dim):
                raise InputError(f"the prefix has shape {p.shape}, the policy expects "
                                 f"({self.horizon_steps}, {self.action_dim}): the m actions still queued")
            arrays["prefix"] = p
        if task is not None and not isinstance(task, str):
            raise InputError(f"the task must be a string or None, got {type(task).__name__}")
        reply, back = self._request({"op": "infer", "task": task}, arrays)
        m_d = (self.horizon_steps, self.action_dim)
        actions, nxt = back.get("actions"), back.get("next_actions")
        if actions is None or actions.shape != m_d or (nxt is not None and nxt.shape != m_d):
            raise ServeError(f"the server at {self.where} sent a chunk of shape "
                             f"{None if actions is None else actions.shape}, not {m_d}")
        return PolicyOutput(actions=actions, valid=bool(reply["valid"]), n_tokens=int(reply["n_tokens"]),
                            loglik=float(back["loglik"]), latency_ms=(time.perf_counter() - t0) * 1e3,
                            next_actions=nxt, fast_ids=tuple(tuple(c) for c in reply.get("fast_ids", ())),
                            n_valid=int(reply.get("n_valid", 0)), logliks=back.get("logliks"),
                            server_ms=float(reply["server_ms"]))

    def warmup(self) -> None:
        """Nothing to compile here (the server warmed up before it listened); checks the server answers."""
        self._request({"op": "hello"})

    def close(self) -> None:
        """Close the connection; a request in flight on another thread ends at once with ServeError."""
        self._closed = True
        sock = self._sock
        if sock is not None:
            try:
                sock.shutdown(socket.SHUT_RDWR)  # wakes a recv in flight without waiting for the lock
            except OSError:
                pass
        with self._lock:
            self._drop()

    def __enter__(self) -> "RemotePolicy":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # ------------------------------------------------------------------ transport
    def _request(self, header: dict[str, Any], arrays: dict[str, np.ndarray] | None = None
                 ) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        with self._lock:
            if self._closed:
                raise ServeError(f"this RemotePolicy ({self.where}) was closed", hint="make a new one")
            if self._sock is not None and _dead(self._sock):
                self._drop()  # the server went away while idle: nothing was sent yet
            if self._sock is None:
                self._connect()
            try:
                reply, back = self._exchange(header, arrays)
            except BaseException:  # a failed or interrupted exchange leaves the stream out of step
                self._drop()
                raise
        return _checked(reply), back

    def _exchange(self, header: dict[str, Any], arrays: dict[str, np.ndarray] | None
                  ) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """Send one request on the open connection and read its reply (an error reply too: the stream is in step)."""
        sock = self._sock
        assert sock is not None
        self._next_id += 1
        rid = self._next_id
        frame = wire.pack({**header, "id": rid}, arrays)
        try:
            sock.sendall(frame)
            got = wire.recv(sock)
        except wire.WireMismatch as exc:
            raise ServeError(f"the server at {self.where} speaks another wire format: {exc.message}",
                             hint=exc.hint) from None
        except ServeError as exc:
            raise ServeError(f"the policy server at {self.where} did not answer: {exc.message}",
                             hint=exc.hint or "is `fasttok serve` still running there?") from None
        except OSError as exc:
            raise ServeError(f"the policy server at {self.where} did not answer: {exc.strerror or exc}",
                             hint="is `fasttok serve` still running there?") from None
        if got is None:
            raise ServeError(f"the policy server at {self.where} closed the connection",
                             hint="is `fasttok serve` still running there? (it also closes connections over its limit)")
        reply, back = got
        if reply.get("id") != rid:
            raise ServeError(f"the server at {self.where} answered request {reply.get('id')!r}, not {rid}")
        return reply, back

    def _connect(self) -> None:
        """Open a connection and check, by its hello, that the server serves this policy (the first one's
        facts become :attr:`info`)."""
        try:
            sock = socket.create_connection((self.host, self.port), timeout=self.connect_timeout)
        except OSError as exc:
            raise ServeError(f"cannot reach a policy server at {self.where} ({exc.strerror or exc})",
                             hint="start one there with `fasttok serve RUN`, or check the address") from None
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.settimeout(self.timeout)
        self._sock = sock
        try:
            info = _checked(self._exchange({"op": "hello"}, None)[0])["info"]
        except BaseException:
            self._drop()
            raise
        if not isinstance(info, dict) or info.get("wire_format") != wire.WIRE_FORMAT:
            self._drop()
            raise ServeError(f"the server at {self.where} speaks wire format "
                             f"{info.get('wire_format') if isinstance(info, dict) else '?'}, this fasttok "
                             f"{wire.WIRE_FORMAT}", hint="run the same fasttok version on both sides")
        if self.info:
            changed = [k for k in _SAME if info.get(k) != self.info.get(k)]
            if changed:
                self._drop()
                raise ServeError(f"the server at {self.where} now serves another policy ({', '.join(changed)} "
                                 "differ from the one this RemotePolicy connected to)",
                                 hint="make a new RemotePolicy for the new run")
        else:
            self.info = info

    def _drop(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


def _checked(reply: dict[str, Any]) -> dict[str, Any]:
    """``reply`` if the server answered ok, else its error raised here (InputError for bad input)."""
    if not reply.get("ok"):
        cls = InputError if reply.get("kind") == "input" else ServeError
        raise cls(f"the policy server says: {reply.get('error')}", hint=reply.get("hint"))
    return reply


_SAME = ("tokenizer_sha256", "template", "horizon_steps", "action_dim", "state_dim")
"""What a reconnection must find unchanged: the facts a caller's queue and prefixes depend on."""


def _dead(sock: socket.socket) -> bool:
    """True when the peer closed ``sock`` (or it failed) while no request was in flight."""
    try:
        readable, _, _ = select.select([sock], [], [], 0)
        if not readable:
            return False
        return sock.recv(1, socket.MSG_PEEK) == b""
    except OSError:
        return True
