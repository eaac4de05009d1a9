"""``fasttok policy-bench``: decode latency of a policy bundle, and the latency profile ``build-dp`` reads."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from fasttok_cli import console
from fasttok_cli.common import MODE_OPTION, SAMPLES_OPTION, TABLES_OPTION, TEMPERATURE_OPTION

_HELP = """Time a policy's decoding and write the latency profile that chooses B.

Measures, after compilation, end-to-end calls as Policy.infer makes them (prompt,
prefill, decode loop, copy back, detokenization; milliseconds) on the deployment
path (a prefix chunk given, one chunk decoded):

  prefill_ms[N]  the prompt's one prefill for N trajectories (median)
  chunk_ms[N]    a full B-token constrained decode, best-of-N sampling at τ > 0 (median);
                 beam search (τ = 0) and the unconstrained decode are timed separately

and the latency profile for the deployment decoding (by default the one Policy.load
and eval use, fasttok.deployment: beam search; --samples and --temperature
change it): per token count L = 1…B the MAXIMUM over --repeats forced L-token decodes, plus a stated margin (--margin, at least
--margin-ms). Write it with -o profile.json and choose B with
`fasttok build-dp --latency-profile profile.json --control-period 50ms ...`.
"""


def _parse_ns(text: str) -> tuple[int, ...]:
    from fasttok.errors import InputError

    try:
        ns = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise InputError(f"--n takes trajectory counts like 1,2,4, got '{text}'") from None
    if not ns or min(ns) < 1:
        raise InputError(f"--n takes trajectory counts ≥ 1 like 1,2,4, got '{text}'")
    return ns


def _parse_margin(text: str) -> float:
    from fasttok.errors import InputError

    t = text.strip()
    try:
        v = float(t[:-1]) / 100.0 if t.endswith("%") else float(t)
    except ValueError:
        raise InputError(f"--margin takes a share like 20% or 0.2, got '{text}'") from None
    if not 0.0 <= v <= 10.0:
        raise InputError(f"--margin must lie in [0 %, 1000 %], got '{text}'")
    return v


def register(app: typer.Typer) -> None:
    @app.command("policy-bench", help=_HELP)
    def policy_bench_cmd(
        run: Path = typer.Argument(..., help="A policy RUN directory (fasttok finetune -o RUN)."),
        output: Optional[Path] = typer.Option(None, "-o", "--output", "--out", help="Write the latency profile JSON here."),
        json_out: bool = typer.Option(False, "--json", help="One JSON object on stdout."),
        ns: str = typer.Option("1,2,4", "--n", help="Trajectory counts N to time, e.g. 1,2,4."),
        deploy_n: Optional[int] = typer.Option(None, "--deploy-n", help="N of the profile (default --samples)."),
        samples: int = SAMPLES_OPTION,
        temperature: float = TEMPERATURE_OPTION,
        mode: str = MODE_OPTION,
        tables: Optional[Path] = TABLES_OPTION,
        repeats: int = typer.Option(20, "--repeats", help="Decodes per measurement (median for N, max for the profile)."),
        margin: str = typer.Option("20%", "--margin", help="Profile margin over the measured maximum, e.g. 20%."),
        margin_ms: float = typer.Option(1.0, "--margin-ms", help="Smallest margin in ms."),
        no_beam: bool = typer.Option(False, "--no-beam", help="Skip timing beam search."),
        no_unconstrained: bool = typer.Option(False, "--no-unconstrained", help="Skip timing the unconstrained decode."),
    ) -> None:
        from fasttok.errors import InputError
        from fasttok.policy import Policy
        from fasttok.policy.bench import measure

        n_list = _parse_ns(ns)
        frac = _parse_margin(margin)
        if margin_ms < 0:
            raise InputError(f"--margin-ms must be ≥ 0, got {margin_ms:g}")
        policy = Policy.load(run, n_samples=samples, temperature=temperature, constraint_mode=mode, tables=tables)
        result = measure(policy, ns=n_list, deploy_n=deploy_n, repeats=repeats, margin_frac=frac, margin_ms=margin_ms,
                         beam=not no_beam, unconstrained=not no_unconstrained, on_progress=console.info)
        if output is not None:
            result.save_profile(output)
        d = result.to_dict()
        d["run"] = str(run)
        if output is not None:
            d["profile_path"] = str(output)
        if json_out:
            console.emit_json(d)
            return
        out = console.out.print
        out(f"{run}: B = {result.B} tokens, {result.mode} constraints, τ = {result.temperature:g} for best-of-N, "
            f"{result.device}; end-to-end ms, median of {result.repeats}")
        out("   N  prefill ms  chunk ms  per token ms  beam chunk ms  unconstrained chunk ms")
        for n in result.ns:
            beam = d["beam_chunk_ms"].get(str(n))
            free = d["unconstrained_chunk_ms"].get(str(n))
            out(f"{n:>4}  {d['prefill_ms'][str(n)]:>10.3f}  {d['chunk_ms'][str(n)]:>8.3f}  "
                f"{d['per_token_ms'][str(n)]:>12.4f}  {'-' if beam is None else f'{beam:.3f}':>13}  "
                f"{'-' if free is None else f'{free:.3f}':>22}")
        for k, v in d["chunk_ratio"].items():
            out(f"chunk time N = {k}: {v:.3f}x")
        p = result.profile.latency_ms
        out(f"profile (N = {result.deploy_n}, {result.deploy['decoding']}, max of {result.repeats} + "
            f"max({frac:.0%}, {margin_ms:g} ms)): "
            f"delta_1 = {p[1]:.3f} ms … delta_{result.B} = {p[result.B]:.3f} ms"
            + (f" -> {output}" if output is not None else " (write it with -o profile.json)"))
