"""``fasttok serve``: a policy run answering ``RemotePolicy`` clients over TCP until Ctrl-C."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from fasttok_cli import console
from fasttok_cli.common import MODE_OPTION, SAMPLES_OPTION, TABLES_OPTION, TEMPERATURE_OPTION

_HELP = """Serve a policy RUN to robot code on another machine (or process).

Loads RUN as Policy.load does, binds --host:--port, compiles both decode
paths, then answers fasttok.policy.remote.RemotePolicy clients, one
decode at a time, until Ctrl-C (exit 0). The robot side needs fasttok's numpy
core only, no JAX:

    from fasttok.policy.remote import RemotePolicy
    from fasttok.policy.realtime import RealtimeRunner
    policy = RemotePolicy("gpu-box:8765")
    runner = RealtimeRunner(policy, "pick up the puck", hold=...)

Binds 127.0.0.1 by default; there is no authentication, so use --host 0.0.0.0
only on a network you trust. --port 0 picks a free port; with --json one
object with the address and the policy's facts (m, d, state dimension, fps, B,
decoding, tokenizer sha256) is printed once the server listens.
"""


def register(app: typer.Typer) -> None:
    @app.command("serve", help=_HELP)
    def serve_cmd(
        run: Path = typer.Argument(..., help="A policy RUN directory (fasttok finetune -o RUN)."),
        host: str = typer.Option("127.0.0.1", "--host",
                                 help="Interface to listen on (0.0.0.0: every one; ::1 or :: for IPv6)."),
        port: int = typer.Option(8765, "--port", help="TCP port (0: a free one, printed)."),
        samples: int = SAMPLES_OPTION,
        temperature: float = TEMPERATURE_OPTION,
        mode: str = MODE_OPTION,
        tables: Optional[Path] = TABLES_OPTION,
        seed: int = typer.Option(0, "--seed", help="Sampling seed (τ > 0)."),
        json_out: bool = typer.Option(False, "--json", help="Print the address and facts as one JSON object."),
    ) -> None:
        from fasttok.errors import InputError
        from fasttok.policy import Policy
        from fasttok.policy.serving import PolicyServer

        if not 0 <= port < 65536:
            raise InputError(f"--port must lie in 0-65535, got {port}")
        policy = Policy.load(run, n_samples=samples, temperature=temperature, constraint_mode=mode, tables=tables,
                             seed=seed)
        server = PolicyServer(policy, host, port, run=str(run), on_event=console.debug)  # a port in use fails now
        console.info("compiling the decoders …")
        policy.warmup()
        h, p = server.address
        facts = dict(server.info, host=h, port=p)
        if json_out:
            console.emit_json(facts)
        else:
            console.out.print(f"serving {run} ({facts['template']}, m = {facts['horizon_steps']}, "
                              f"d = {facts['action_dim']}, state {facts['state_dim']}, B = {facts['B']}, "
                              f"{facts['decoding']['decoding']}) on {h}:{p}; Ctrl-C stops")
        try:
            server.serve_forever()
        except KeyboardInterrupt:
            pass
        s = server.stats
        console.info(f"stopped: {s.requests} request(s) answered over {s.connections} connection(s), "
                     f"{s.errors} error reply(ies), {s.bad_frames} malformed frame(s)")
