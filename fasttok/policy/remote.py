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
with the server's message. A connection that broke is opened again at the
next call (one try); a server that cannot be reached raises
:class:`~fasttok.errors.ServeError` in one line.
"""

from __future__ import annotations

import socket
import threading
import time
from typing import Any

import numpy as np

from fasttok.errors import FasttokError, InputError, ServeError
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
        self.info = self._request({"op": "hello"})[0]["info"]
        if self.info.get("wire_format") != wire.WIRE_FORMAT:
            self.close()
            raise ServeError(f"the server at {self.where} speaks wire format {self.info.get('wire_format')}, "
                             f"this fasttok {wire.WIRE_FORMAT}", hint="run the same fasttok version on both sides")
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
        reply, back = self._request({"op": "infer", "task": task}, arrays)
        return PolicyOutput(actions=back["actions"], valid=bool(reply["valid"]), n_tokens=int(reply["n_tokens"]),
                            loglik=float(reply["loglik"]), latency_ms=(time.perf_counter() - t0) * 1e3,
                            next_actions=back.get("next_actions"),
                            fast_ids=tuple(tuple(c) for c in reply.get("fast_ids", ())),
                            n_valid=int(reply.get("n_valid", 0)), logliks=back.get("logliks"),
                            server_ms=float(reply["server_ms"]))

    def warmup(self) -> None:
        """Nothing to compile here (the server warmed up before it listened); checks the server answers."""
        self._request({"op": "hello"})

    def close(self) -> None:
        with self._lock:
            if self._sock is not None:
                self._sock.close()
                self._sock = None

    def __enter__(self) -> "RemotePolicy":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    # ------------------------------------------------------------------ transport
    def _request(self, header: dict[str, Any], arrays: dict[str, np.ndarray] | None = None
                 ) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        frame = wire.pack(header, arrays)
        got: tuple[dict[str, Any], dict[str, np.ndarray]] | None = None
        with self._lock:
            for attempt in (0, 1):
                fresh = self._sock is None
                sock = self._connect() if fresh else self._sock
                assert sock is not None
                try:
                    sock.sendall(frame)
                    got = wire.recv(sock)
                    if got is None:
                        raise ServeError(f"the server at {self.where} closed the connection")
                    break
                except (ServeError, OSError) as exc:
                    sock.close()
                    self._sock = None
                    if isinstance(exc, wire.FrameTimeout):  # a stalled decode: trying again would double the wait
                        raise ServeError(f"the policy server at {self.where} did not answer: {exc.message}",
                                         hint=exc.hint) from None
                    if fresh or attempt == 1:  # a fresh connection failed too: the server is gone or broken
                        msg = exc.message if isinstance(exc, FasttokError) else (exc.strerror or str(exc))
                        raise ServeError(f"the policy server at {self.where} did not answer: {msg}",
                                         hint="is `fasttok serve` still running there?") from None
        assert got is not None
        reply, back = got
        if not reply.get("ok"):
            cls = InputError if reply.get("kind") == "input" else ServeError
            raise cls(f"the policy server says: {reply.get('error')}", hint=reply.get("hint"))
        return reply, back

    def _connect(self) -> socket.socket:
        try:
            sock = socket.create_connection((self.host, self.port), timeout=self.connect_timeout)
        except OSError as exc:
            raise ServeError(f"cannot reach a policy server at {self.where} ({exc.strerror or exc})",
                             hint="start one there with `fasttok serve RUN`, or check the address") from None
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.settimeout(self.timeout)
        self._sock = sock
        return sock
