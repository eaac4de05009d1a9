"""``fasttok serve`` / ``RemotePolicy``: frames, a served run decoding as the local one, errors, the runner over TCP."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from fasttok.errors import InputError, ServeError
from fasttok.policy import wire
from fasttok.policy.output import PolicyOutput
from fasttok.policy.realtime import RealtimeRunner
from fasttok.policy.remote import RemotePolicy, parse_address
from fasttok.policy.serving import PolicyServer

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Path:
    from test_policy_train import tiny, write_demo_npz

    from fasttok.policy.train import main

    tmp = tmp_path_factory.mktemp("serve")
    data = write_demo_npz(tmp / "few.npz", n_episodes=2, T=10)
    main(tiny(data, tmp / "run", steps=20, checkpoint_every=20))
    return tmp / "run"


@pytest.fixture(scope="module")
def policies(run):
    """(served Policy, local Policy) of the same run: beam search, deterministic."""
    from fasttok.policy import Policy

    served, local = Policy.load(run), Policy.load(run)
    served.warmup()
    local.warmup()
    return served, local


@pytest.fixture()
def server(policies):
    with PolicyServer(policies[0], "127.0.0.1", 0, run="run") as s:
        yield s


def _raw_frame(header_text: bytes, version: int = wire.WIRE_FORMAT) -> bytes:
    return b"FTOK" + version.to_bytes(2, "big") + len(header_text).to_bytes(4, "big") + header_text


def _recv_raw(data: bytes, limits=wire.FRAME_LIMITS):
    a, b = socket.socketpair()
    with a, b:
        a.sendall(data)
        a.shutdown(socket.SHUT_WR)
        return wire.recv(b, limits)


def test_frames_round_trip_numbers_and_refuse_what_does_not_travel():
    arrays = {"x": np.arange(6.0).reshape(2, 3), "i": np.array([1, -2], np.int32), "m": np.array([True, False]),
              "e": np.zeros((0, 4)), "big": np.array([1.5, -np.inf, np.nan], ">f8"), "s": np.float64(-np.inf)}
    header, got = _recv_raw(wire.pack({"op": "infer", "task": "pick ✓", "id": 3}, arrays))
    assert header == {"op": "infer", "task": "pick ✓", "id": 3} and set(got) == set(arrays)
    for k, v in arrays.items():
        assert got[k].dtype == v.dtype and got[k].shape == np.shape(v) and np.array_equal(got[k], v, equal_nan=True)
    with pytest.raises(ServeError, match="does not travel"):
        wire.pack({}, {"o": np.array([object()])})
    with pytest.raises(ServeError, match="strict JSON"):
        wire.pack({"v": float("nan")})  # non-finite numbers travel in arrays, so any JSON reader parses a header
    assert _recv_raw(b"") is None  # closed between frames
    cases = {
        b"GET / HTTP/1.1\r\n\r\n": "FTOK magic",
        wire.pack({"op": "hello"})[:-3]: "inside a frame",
        _raw_frame(b"{}", version=wire.WIRE_FORMAT + 1): "wire format 2",
        b"FTOK" + wire.WIRE_FORMAT.to_bytes(2, "big") + (wire.FRAME_LIMITS.header_bytes + 1).to_bytes(4, "big"):
            "over the limit",
        _raw_frame(b"[1, 2]"): "not a JSON object",
        _raw_frame(b"{\"a\": " + b"[" * 200_000): "not JSON",
        _raw_frame(b'{"arrays": null}'): "must list at most",
        _raw_frame(b'{"arrays": [["x", "<f8", [4611686018427387904, 3]]]}'): "not \\[name, dtype, shape\\]",
        _raw_frame(b'{"arrays": [["x", "<f8", [1e30]]]}'): "not \\[name, dtype, shape\\]",
        _raw_frame(b'{"arrays": [["x", "|O", [1]]]}'): "does not travel",
        _raw_frame(b'{"arrays": [["x", "nonsense", [1]]]}'): "does not travel",
        _raw_frame(b'{"arrays": [["x", "<f8", [5000000]], ["y", "<f8", [5000000]]]}'): "would hold 80000000 bytes",
    }
    for data, match in cases.items():
        with pytest.raises(ServeError, match=match):
            _recv_raw(data)
    with pytest.raises(ServeError, match="may hold arrays \\['prefix', 'state'\\], not 'junk'"):
        _recv_raw(wire.pack({"op": "infer"}, {"junk": np.zeros(3)}), wire.REQUEST_LIMITS)
    with pytest.raises(ServeError, match="at most 2 arrays"):
        _recv_raw(wire.pack({}, {"state": np.zeros(1), "prefix": np.zeros(1), "x": np.zeros(1)}), wire.REQUEST_LIMITS)
    assert parse_address("gpu:9000") == ("gpu", 9000) and parse_address(":9000") == ("127.0.0.1", 9000)
    assert parse_address("[::1]:81") == ("::1", 81) and parse_address("box") == ("box", wire.DEFAULT_PORT)
    with pytest.raises(InputError, match="no port number"):
        parse_address("box:http")


class Echo:
    """A stand-in policy (numpy only): the chunk is filled with the state's first value, after ``delay`` s."""

    template, horizon_steps, action_dim, state_dim, B = "realfast", 4, 2, 3, 10

    def __init__(self, delay: float = 0.0, action_dim: int = 2) -> None:
        self.delay, self.action_dim, self.calls = delay, action_dim, 0

    def infer(self, obs, task, prefix=None):
        self.calls += 1
        time.sleep(self.delay)
        return PolicyOutput(actions=np.full((4, self.action_dim), float(obs[0])), valid=True, n_tokens=3,
                            loglik=float("-inf"), latency_ms=0.0,
                            next_actions=None if prefix is not None else np.zeros((4, self.action_dim)))


def test_an_interrupted_call_never_leaves_a_reply_for_the_next(monkeypatch):
    with PolicyServer(Echo(delay=0.05), "127.0.0.1", 0) as s, RemotePolicy(s.address) as remote:
        real = wire.recv

        def interrupted(sock, *a, **k):
            monkeypatch.setattr(wire, "recv", real)
            raise KeyboardInterrupt  # Ctrl-C while the reply is on its way

        monkeypatch.setattr(wire, "recv", interrupted)
        with pytest.raises(KeyboardInterrupt):
            remote.infer([1.0, 0, 0], "x")
        for v in (2.0, 3.0):  # each call gets its own reply, not the one before
            out = remote.infer([v, 0, 0], "x")
            assert np.all(out.actions == v) and out.loglik == -np.inf and out.next_actions.shape == (4, 2)


def test_a_server_restarted_with_another_policy_is_refused_not_used():
    with PolicyServer(Echo(), "127.0.0.1", 0) as s:
        remote = RemotePolicy(s.address)
        assert remote.infer([1.0, 0, 0], "x").valid
        port = s.address[1]
    with PolicyServer(Echo(action_dim=7), "127.0.0.1", port):
        with pytest.raises(ServeError, match="now serves another policy \\(action_dim differ"):
            remote.infer([1.0, 0, 0], "x")
    with PolicyServer(Echo(), "127.0.0.1", port):  # the same policy again: the next call reconnects and goes on
        assert np.all(remote.infer([5.0, 0, 0], "x").actions == 5.0)
    remote.close()
    with pytest.raises(ServeError, match="was closed"):
        remote.infer([1.0, 0, 0], "x")


def test_serve_forever_stops_on_close_after_the_decode_in_flight(monkeypatch):
    from fasttok.policy import serving

    policy = Echo(delay=0.5)
    s = PolicyServer(policy, "127.0.0.1", 0)
    t = threading.Thread(target=s.serve_forever)
    t.start()
    remote = RemotePolicy(s.address, timeout=5)
    monkeypatch.setattr(serving, "MAX_CONNECTIONS", 1)
    with pytest.raises(ServeError, match="closed the connection"):
        RemotePolicy(s.address)  # over the limit: closed at once
    outcome = []

    def call():
        try:
            remote.infer([1.0, 0, 0], "x")
            outcome.append("answered")
        except ServeError as exc:
            outcome.append(exc.message)

    caller = threading.Thread(target=call)
    caller.start()
    time.sleep(0.2)
    t0 = time.perf_counter()
    s.close()  # from another thread than serve_forever's
    assert time.perf_counter() - t0 > 0.15  # waited for the decode that was running
    t.join(timeout=5)
    caller.join(timeout=5)
    assert not t.is_alive() and not caller.is_alive() and policy.calls == 1
    assert len(outcome) == 1 and "closed the connection" in outcome[0]
    assert (s.stats.connections, s.stats.refused) == (1, 1)


def test_a_remote_policy_decodes_as_the_local_one(server, policies):
    local = policies[1]
    with RemotePolicy(server.address) as remote:
        assert (remote.template, remote.horizon_steps, remote.action_dim, remote.state_dim, remote.fps, remote.B) == (
            local.template, local.horizon_steps, local.action_dim, local.state_dim, local.fps, local.B)
        assert remote.tokenizer_sha256 == local.tokenizer.sha256 and remote.decoding == local.decoding
        state = np.array([0.3, 0.5, 0.1])
        first, want = remote.infer({"state": state}, "push the block"), local.infer(state, "push the block")
        assert isinstance(first, PolicyOutput) and first.valid == want.valid and first.n_tokens == want.n_tokens
        assert np.array_equal(first.actions, want.actions) and np.array_equal(first.next_actions, want.next_actions)
        assert first.fast_ids == want.fast_ids and first.loglik == pytest.approx(want.loglik, abs=1e-6)
        assert 0 < first.server_ms <= first.latency_ms
        nxt, want = remote.infer(state, "a task never seen", first.actions), local.infer(state, "a task never seen",
                                                                                       want.actions)
        assert nxt.next_actions is None and np.array_equal(nxt.actions, want.actions) and nxt.valid == want.valid
        assert np.allclose(nxt.logliks, want.logliks, atol=1e-6)
    assert server.stats.requests == 3 and server.stats.errors == 0


def test_bad_input_is_one_line_and_the_connection_stays_open(server):
    with RemotePolicy(server.address) as remote:
        with pytest.raises(InputError, match="the state has 2 dimension"):
            remote.infer([1.0, 2.0], "reach")  # checked here
        with pytest.raises(InputError, match="the prefix has shape"):
            remote.infer(np.zeros(3), "reach", prefix=np.zeros((3, 2)))
        with pytest.raises(InputError, match="the policy server says: the state has 5 dimension"):
            remote._request({"op": "infer", "task": "reach"}, {"state": np.zeros(5)})  # as a client of another version
        with pytest.raises(InputError, match="unknown request 'reset'"):
            remote._request({"op": "reset"})
        assert remote.infer(np.zeros(3), "reach").valid  # the same connection goes on
    with socket.create_connection(server.address) as raw:  # a stray peer: its connection is dropped, not the server
        raw.sendall(b"\x00" * 64)
        assert raw.recv(10) == b""
    with RemotePolicy(server.address) as remote:
        assert remote.infer(np.zeros(3), None).actions.shape == (4, 2)
    assert server.stats.bad_frames == 1 and server.stats.errors == 2
    assert server.stats.connections == 3  # the two clients and the stray peer: no error reply cost a reconnect


def test_a_server_that_is_gone_stalls_or_differs_is_refused_in_one_line(policies):
    with PolicyServer(policies[0], "127.0.0.1", 0) as s:
        with pytest.raises(InputError, match="is in use"):
            PolicyServer(policies[0], "127.0.0.1", s.address[1])
        with pytest.raises(ServeError, match="decodes with tokenizer sha256"):
            RemotePolicy(s.address, tokenizer_sha256="0" * 64)
        remote = RemotePolicy(s.address)
        assert remote.infer(np.zeros(3), "reach").valid
        port = s.address[1]
    with pytest.raises(ServeError, match=f"cannot reach a policy server at 127.0.0.1:{port}"):
        remote.infer(np.zeros(3), "reach")  # the server stopped under an open connection: one reconnect, refused
    with pytest.raises(ServeError, match=f"cannot reach a policy server at 127.0.0.1:{port}"):
        RemotePolicy(("127.0.0.1", port), connect_timeout=2.0)

    class Stalled:
        template, horizon_steps, action_dim, state_dim, calls = "realfast", 4, 2, 0, 0

        def infer(self, obs, task, prefix=None):
            Stalled.calls += 1
            time.sleep(1.5)
            return PolicyOutput(actions=np.zeros((4, 2)), valid=True, n_tokens=1, loglik=0.0, latency_ms=0.0)

    with PolicyServer(Stalled(), "127.0.0.1", 0) as s:
        remote = RemotePolicy(s.address, timeout=0.3)
        with pytest.raises(ServeError, match="within the timeout of 0.3 s"):
            remote.infer(None, "x")
        assert Stalled.calls == 1  # not sent again: a retry would double the wait


@pytest.mark.filterwarnings("ignore:a decode took:RuntimeWarning")  # the loop is unpaced: chunks may land late
def test_the_runner_drives_a_remote_policy(server):
    with RemotePolicy(server.address) as remote, \
            RealtimeRunner(remote, "reach", hold=lambda last: np.full(2, 7.0)) as r:
        r.start(np.zeros(3), wait=True, timeout=60)
        executed = []
        for t in range(40):
            executed.append(r.step(np.array([t / 40, 0.0, 0.5])))
            time.sleep(0.002)
        s = r.stats()
    assert (s.ticks, s.initial_wait_ticks, s.decode_failures) == (40, 0, 0) and s.inferences >= 2
    assert sum(np.all(a == 7.0) for a in executed) == s.underruns


def test_the_client_modules_import_no_jax():
    code = ("import sys; import fasttok.policy.remote, fasttok.policy.serving, fasttok.policy.realtime; "
            "from fasttok.policy import PolicyOutput; "
            "assert not [m for m in sys.modules if m.split('.')[0] in ('jax', 'jaxlib', 'flax')], 'jax imported'")
    subprocess.run([sys.executable, "-c", code], check=True, cwd=ROOT)


def test_the_cli_serves_until_ctrl_c(run, run_cli, tmp_path):
    code, _, err = run_cli("serve", tmp_path / "missing")
    assert code == 2 and len(err.strip().splitlines()) == 1
    code, _, err = run_cli("serve", run, "--port", "70000")
    assert code == 2 and "--port must lie in 0-65535" in err
    env = {**os.environ, "NO_COLOR": "1", "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "cli")])}
    proc = subprocess.Popen([sys.executable, "-m", "fasttok_cli.app", "serve", str(run), "--port", "0", "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        lines = []
        timer = threading.Timer(240, proc.kill)  # a hung server fails the test instead of the suite
        timer.start()
        while not lines or lines[-1] != "}":
            line = proc.stdout.readline()
            assert line, proc.stderr.read()
            lines.append(line.rstrip("\n"))
        facts = json.loads("\n".join(lines))
        assert facts["format"] == 1 and facts["host"] == "127.0.0.1" and facts["port"] > 0
        assert (facts["horizon_steps"], facts["action_dim"], facts["state_dim"]) == (4, 2, 3)
        with RemotePolicy((facts["host"], facts["port"])) as remote:
            assert remote.infer(np.zeros(3), "reach").actions.shape == (4, 2)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=60) == 0
        timer.cancel()
        assert "stopped: 2 request(s) answered over 1 connection(s)" in proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
