"""Benchmark ``fasttok serve``: what does decoding over TCP add to an in-process ``Policy.infer``?

Run: ``.venv/bin/python benchmarks/serving.py [--run RUN] [--repeats 300]``

One policy (without ``--run``: a random-weight ``small``, FAST+, m = 8, d = 4,
39-d state, as in ``policy_decode.py``; beam search over 4 beams, exact
constraints) is loaded twice: once served by a
:class:`fasttok.policy.serving.PolicyServer` on 127.0.0.1 in a child process
(as ``fasttok serve`` runs it), once in this process. Calls on the deployment
path (a prefix given) are interleaved, the same state and prefix for both,
after compilation. Prints:

* the median (and p90) end-to-end latency of ``Policy.infer`` and of
  ``RemotePolicy.infer`` (the client's round trip), their ratio, and the
  median overhead in ms (the robot's deadline sees the round trip);
* the server's own part of the remote call (``server_ms``), so the transport
  (frames, loopback TCP, the server thread's wake-up) is the rest;
* that both returned the same actions on every call (the served policy is
  the same decoding).

Over a real network add the link's round trip; the frames are a few hundred
bytes (a 39-d state, an 8 × 4 prefix) each way.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from policy_decode import synthetic_policy  # noqa: E402
from timing import load_line  # noqa: E402

from fasttok.policy.policy import Policy  # noqa: E402
from fasttok.policy.remote import RemotePolicy  # noqa: E402
from fasttok.policy.serving import PolicyServer  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--run", type=Path, help="a trained RUN (default: a random-weight small policy built here)")
    ap.add_argument("--repeats", type=int, default=300, help="calls of each kind, interleaved")
    ap.add_argument("--B", type=int, default=24, help="token budget of the synthetic policy")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)  # the server process
    args = ap.parse_args()

    def load() -> Policy:
        policy = Policy.load(args.run) if args.run is not None else synthetic_policy("small", args.B, n=4,
                                                                                      temperature=0.0)
        policy.warmup()
        return policy

    if args.child:
        server = PolicyServer(load(), "127.0.0.1", 0)
        print(server.address[1], flush=True)
        server.serve_forever()
        return
    child = subprocess.Popen([sys.executable, __file__, "--child", "--B", str(args.B),
                              *(["--run", str(args.run)] if args.run is not None else [])], stdout=subprocess.PIPE,
                             text=True)
    try:
        port = int(child.stdout.readline())  # type: ignore[union-attr]
        _compare(load(), port, args.repeats)
    finally:
        child.terminate()
        child.wait(timeout=30)


def _compare(local: Policy, port: int, repeats: int) -> None:
    st = local.bundle.state_stats
    rng = np.random.default_rng(0)
    print(load_line())
    with RemotePolicy(("127.0.0.1", port)) as remote:
        first = local.infer(st.denormalize(np.zeros(st.dim))[: local.state_dim], "pick the puck")
        prefix = first.actions
        t_local, t_remote, t_server, same = [], [], [], 0
        for _ in range(repeats):
            state = st.denormalize(rng.uniform(-1, 1, st.dim))[: local.state_dim]
            t0 = time.perf_counter()
            a = local.infer(state, "pick the puck", prefix)
            t_local.append((time.perf_counter() - t0) * 1e3)
            t0 = time.perf_counter()
            b = remote.infer(state, "pick the puck", prefix)
            t_remote.append((time.perf_counter() - t0) * 1e3)
            t_server.append(b.server_ms)
            same += int(np.array_equal(a.actions, b.actions) and a.valid == b.valid)
    lo, re, sv = (np.asarray(x) for x in (t_local, t_remote, t_server))
    med = {k: float(np.median(v)) for k, v in (("local", lo), ("remote", re), ("server", sv))}
    print(f"{repeats} calls each on the deployment path ({local.decoding['decoding']}, B = {local.B}), "
          f"interleaved, after compilation")
    print(f"  in process   Policy.infer        median {med['local']:7.3f} ms   p90 {np.percentile(lo, 90):7.3f} ms")
    print(f"  over TCP     RemotePolicy.infer  median {med['remote']:7.3f} ms   p90 {np.percentile(re, 90):7.3f} ms"
          f"   (server's part {med['server']:.3f} ms)")
    print(f"  remote / local: {med['remote'] / med['local']:.3f}x, overhead {med['remote'] - med['local']:+.3f} ms "
          f"(transport {med['remote'] - med['server']:.3f} ms); same actions on {same} of {repeats} calls")


if __name__ == "__main__":
    main()
