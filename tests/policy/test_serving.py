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


def test_frames_round_trip_numbers_and_refuse_what_does_not_travel():
    a, b = socket.socketpair()
    with a, b:
        arrays = {"x": np.arange(6.0).reshape(2, 3), "i": np.array([1, -2], np.int32), "m": np.array([True, False]),
                  "e": np.zeros((0, 4))}
        wire.send(a, {"op": "infer", "task": "pick ✓", "v": float("nan")}, arrays)
        header, got = wire.recv(b)
        assert header["op"] == "infer" and header["task"] == "pick ✓" and np.isnan(header["v"])
        assert set(got) == set(arrays)
        for k, v in arrays.items():
            assert got[k].dtype == v.dtype and got[k].shape == v.shape and np.array_equal(got[k], v)
        with pytest.raises(ServeError, match="does not travel"):
            wire.pack({}, {"o": np.array([object()])})
        a.sendall(b"GET / HTTP/1.1\r\n\r\n")  # not a frame
        with pytest.raises(ServeError, match="FTOK magic"):
            wire.recv(b)
    a, b = socket.socketpair()
    with b:
        a.sendall(wire.pack({"op": "hello"})[:-3])  # cut inside the header
        a.close()
        with pytest.raises(ServeError, match="inside a frame"):
            wire.recv(b)
    a, b = socket.socketpair()
    with b:
        a.sendall(b"FTOK" + (wire.WIRE_FORMAT).to_bytes(2, "big") + (wire.MAX_HEADER_BYTES + 1).to_bytes(4, "big"))
        with pytest.raises(ServeError, match="over the limit"):
            wire.recv(b)
        a.sendall(wire.pack({"op": "hello"}))
        a.close()  # what is left: the header, then nothing more (closed between frames)
        b.recv(10)
    a, b = socket.socketpair()
    with b:
        a.close()
        assert wire.recv(b) is None
    assert parse_address("gpu:9000") == ("gpu", 9000) and parse_address(":9000") == ("127.0.0.1", 9000)
    assert parse_address("[::1]:81") == ("::1", 81) and parse_address("box") == ("box", wire.DEFAULT_PORT)
    with pytest.raises(InputError, match="no port number"):
        parse_address("box:http")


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
