"""``fasttok build-dp``: constrained-decoding tables (exact automaton + the paper's T_DP) for one (m, d, B)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer
from rich.markup import escape

from fasttok.outputs import check_output
from fasttok.constraints.tables import CONSTRAINTS_DIR
from fasttok_cli import console
from fasttok_cli.common import (
    DIMS_OPTION,
    FIELD_OPTION,
    KEY_OPTION,
    TOPIC_OPTION,
    horizon_to_steps,
    check_fps,
)

_HELP = """Build constraint tables so every decode ends within B tokens with a valid chunk.

Builds the tables that make every decode finish within B tokens and detokenize
into an (m, d) chunk, and writes DIR/constraints.npz + DIR/manifest.json atomically.

B comes from exactly one of --B N, --auto-B P (the smallest B covering a share P of
the real chunks of --coverage SOURCE), or --latency-profile FILE.json (token count →
worst end-to-end decode latency in ms, prefill and detokenization included). With a
profile, B is the largest token count whose chunk arrives in time:

    delay = ceil((delta_B + eps) / dt) <= m

(dt = --control-period, default 1/fps; eps = --external-latency). The paper writes
delay = floor((delta + eps)/dt) <= m, but the queue's head is already executing when the
prefix is taken, so a chunk arriving at or after tick t+m leaves that tick without an
action: the ceil rule is the one that keeps the queue non-empty.

--mode exact (default) admits only sequences that decode to exactly m·d in-range
coefficients (a UTF-8 × coefficient-range automaton combined with capacity);
--mode capacity is the paper's rule (C_v and T_DP only), which can reach the count
and still fail to detokenize. Both modes' tables are always written; --mode sets
the default the policy loads.
"""


def register(app: typer.Typer) -> None:
    @app.command("build-dp", help=_HELP)
    def build_dp_cmd(
        output: Path = typer.Option(..., "-o", "--output", "--out", help="Output directory (replaced atomically)."),
        B: Optional[int] = typer.Option(None, "--B", help="Token budget B (max tokens per chunk)."),
        auto_B: Optional[float] = typer.Option(
            None, "--auto-B", help="Pick the smallest B covering this share of real chunks (needs --coverage), e.g. 0.99."
        ),
        latency_profile: Optional[Path] = typer.Option(
            None, "--latency-profile", help="JSON: token count → worst end-to-end decode latency (ms)."
        ),
        tokenizer: str = typer.Option("fast-plus", "--tokenizer", help="'fast-plus' or a tokenizer directory."),
        horizon: Optional[str] = typer.Option(
            None, "--horizon", help="Chunk length m: 400ms, 0.4s, 6steps (default: the tokenizer's time_horizon)."
        ),
        steps: Optional[int] = typer.Option(None, "--steps", help="Chunk length m in steps (same as --horizon Nsteps)."),
        fps: Optional[float] = typer.Option(None, "--fps", help="Control rate in Hz (for seconds horizons and the default period)."),
        action_dim: Optional[int] = typer.Option(
            None, "--action-dim", help="Action dimension d (default: the tokenizer's action_dim, else the source's)."
        ),
        mode: str = typer.Option("exact", "--mode", help="Default decoding mode: exact or capacity."),
        coverage: Optional[Path] = typer.Option(
            None, "--coverage", help="Data source: report the share of real chunks encoded in ≤ B tokens."
        ),
        key: str = KEY_OPTION,
        dims: Optional[str] = DIMS_OPTION,
        topic: Optional[str] = TOPIC_OPTION,
        field: Optional[str] = FIELD_OPTION,
        stride: int = typer.Option(1, "--stride", help="Window stride for coverage chunks (steps)."),
        control_period: Optional[str] = typer.Option(
            None, "--control-period", help="Control period Δt, e.g. 66.7ms (default 1/fps)."
        ),
        external_latency: str = typer.Option("0ms", "--external-latency", help="External latency ε (network, sensors), e.g. 9ms."),
        json_out: bool = typer.Option(False, "--json", help="One JSON object on stdout (fields: docs/json.md)."),
    ) -> None:
        from fasttok.constraints import build_tables
        from fasttok.constraints.coverage import check_admitted, token_lengths
        from fasttok.constraints.latency import LatencyProfile, choose_B, parse_duration
        from fasttok.errors import InputError
        from fasttok.horizon import parse_horizon
        from fasttok.tokenizer import FastTokenizer

        if mode not in ("exact", "capacity"):
            raise InputError(f"unknown --mode '{mode}'", hint="use exact or capacity")
        check_output(output, "-o", directory=CONSTRAINTS_DIR)  # before any work
        check_fps(fps)
        if coverage is not None:
            from fasttok_cli.source_options import check_sources

            check_sources([coverage], key=key, dims=dims, topic=topic, field=field, fps=fps)
        chosen = [name for name, v in (("--B", B), ("--auto-B", auto_B), ("--latency-profile", latency_profile)) if v is not None]
        if len(chosen) != 1:
            raise InputError(
                "give exactly one of --B, --auto-B, --latency-profile" + (f" (got {', '.join(chosen)})" if chosen else ""),
                hint="e.g. --B 20, or --auto-B 0.99 --coverage DATA",
            )
        if auto_B is not None and not 0.0 < auto_B <= 1.0:
            raise InputError(f"--auto-B is a share of chunks in (0, 1], got {auto_B:g}", hint="e.g. --auto-B 0.99")
        if stride < 1:
            raise InputError(f"--stride must be ≥ 1, got {stride}")
        if auto_B is not None and coverage is None:
            raise InputError("--auto-B needs --coverage SOURCE (the real chunks whose lengths it covers)")
        if stride <= 0:
            raise InputError(f"--stride must be positive, got {stride}")
        tok = FastTokenizer.load(tokenizer)
        profile = LatencyProfile.load(latency_profile) if latency_profile is not None else None  # before reading data

        episodes = None
        if coverage is not None:
            from fasttok_cli.source_options import open_cli_source

            episodes = open_cli_source(coverage, key=key, dims=dims, topic=topic, field=field, fps=fps)
        rate = fps if fps is not None else (episodes.fps if episodes is not None else None)

        # horizon m
        if steps is not None and steps <= 0:
            raise InputError(f"--steps must be positive, got {steps}")
        if steps is not None and horizon is not None:
            h_from = parse_horizon(horizon).to_steps(rate)
            if h_from != steps:
                raise InputError(f"--steps {steps} and --horizon {horizon} ({h_from} steps) disagree", hint="give one")
        if steps is not None:
            m, horizon_text = int(steps), horizon or f"{int(steps)}steps"
        elif horizon is not None:
            m, horizon_text = horizon_to_steps(parse_horizon(horizon), rate), horizon
        elif tok.time_horizon is not None:
            m = int(tok.time_horizon)
            horizon_text = f"{m}steps"
            tok_fps = (tok.config.get("fasttok") or {}).get("fps")
            if tok_fps and rate and abs(float(tok_fps) - float(rate)) > 1e-6 * float(tok_fps):
                console.warn(
                    f"the tokenizer's horizon of {m} steps was set at {float(tok_fps):g} Hz "
                    f"({m / float(tok_fps) * 1000:g} ms), but the source runs at {float(rate):g} Hz, "
                    f"where {m} steps are {m / float(rate) * 1000:g} ms; pass --horizon to choose"
                )
        else:
            raise InputError("the chunk length is unknown", hint="pass --horizon 400ms --fps 15 or --steps 6")
        # action dim d
        if action_dim is not None:
            d = int(action_dim)
        elif tok.action_dim is not None:
            d = int(tok.action_dim)
        elif episodes is not None:
            d = int(episodes.action_dim)
        else:
            raise InputError("the action dimension is unknown", hint="pass --action-dim D")
        if d <= 0:
            raise InputError(f"--action-dim must be positive, got {d}")

        report = None
        if episodes is not None:
            console.info(f"encoding {m}-step chunks of the source for coverage …")
            report = token_lengths(tok, episodes, m, action_dim=d, stride=stride, keep_sequences=True)
            if report.n_chunks == 0:
                raise InputError(f"the source has no episode of at least {m} steps", hint="use a shorter horizon")
            if report.capacity_mismatches:
                console.warn(f"{report.capacity_mismatches} encoding(s) whose C_v sum is not m·d = {m * d}")

        extra: dict = {}
        latency_choice = None
        if B is not None:
            if B <= 0:
                raise InputError(f"--B must be positive, got {B}")
            budget, how = int(B), "--B"
        elif auto_B is not None:
            assert report is not None
            budget, how = report.smallest_B(float(auto_B)), f"--auto-B {auto_B:g}"
        else:
            assert latency_profile is not None and profile is not None
            if control_period is not None:
                period_s = parse_duration(control_period, "--control-period")
            elif rate is not None:
                period_s = 1.0 / float(rate)
            elif (tok.config.get("fasttok") or {}).get("fps"):
                period_s = 1.0 / float(tok.config["fasttok"]["fps"])
                console.info(f"control period 1/{float(tok.config['fasttok']['fps']):g} Hz, the rate recorded in the tokenizer")
            else:
                raise InputError("--latency-profile needs the control period", hint="pass --control-period 66.7ms or --fps 15")
            eps_s = parse_duration(external_latency, "--external-latency")
            latency_choice = choose_B(profile, period_s, eps_s, m)
            budget, how = latency_choice.B, f"--latency-profile {latency_profile.name}"
            extra["latency"] = {**latency_choice.to_dict(), "profile": str(latency_profile), "device": profile.device}
        extra["B_source"] = how

        tables = build_tables(tok, B=budget, horizon_steps=m, action_dim=d, mode=mode, manifest_extra=extra)
        if report is not None:
            refused = check_admitted(report, tables.with_mode("exact"))
            if refused:  # impossible by construction; say so loudly if it ever happens
                console.warn(f"{refused} real encoding(s) of ≤ B tokens are refused by the exact constraint")
            tables.manifest["coverage"] = {"source": str(coverage), **report.to_dict(budget)}
            share = report.share(budget)
            if share < 0.99 and auto_B is None:
                which = "latency-chosen" if latency_choice is not None else "given"
                console.warn(
                    f"the {which} B = {budget} covers only {share:.2%} of the real chunks (< 99 %): "
                    f"{report.smallest_B(0.99)} tokens would cover 99 %; the rest must be decoded shorter "
                    "than their canonical encoding"
                )
        tables.save(output)

        man = tables.manifest
        result = {
            "output": str(output),
            "B": budget,
            "B_source": how,
            "C": tables.C,
            "horizon": horizon_text,
            "horizon_steps": m,
            "action_dim": d,
            "mode": mode,
            "vocab_size": tables.vocab_size,
            "tokenizer_sha256": tok.sha256,
            "coef_range": man["coef_range"],
            "min_B": man["min_B"],
            "automaton_states": tables.n_states,
            "build_time_s": man["build_time_s"]["total"],
        }
        if "coverage" in man:
            result["coverage"] = man["coverage"]
        if latency_choice is not None:
            result["latency"] = {k: extra["latency"][k] for k in ("deadline_ms", "chain")}
        if json_out:
            console.emit_json(result)
            return
        out = console.out
        if latency_choice is not None:
            for line in latency_choice.chain():
                out.print(escape(line))
        out.print(f"constraint tables → {escape(str(output))}")
        out.print(
            f"  tokenizer {escape(tokenizer)} (sha256 {tok.sha256[:12]}…), scale {tok.scale:g}, "
            f"min_token {tok.min_token}, coefficient range {man['coef_range']}"
        )
        out.print(f"  m = {m} steps, d = {d}, C = {tables.C} coefficients, B = {budget} tokens (from {escape(how)})")
        mb = man["min_B"]
        out.print(
            f"  default mode {mode}; automaton {tables.n_states} states; smallest feasible B: "
            f"exact {mb['exact']}, capacity {mb['capacity']} (the shortest sequence of m·d coefficients at all)"
        )
        if report is not None:
            out.print(
                f"  coverage: {report.share(budget):.2%} of {report.n_chunks} real chunks encode in ≤ {budget} tokens "
                f"(99 % needs {report.smallest_B(0.99)}, all need {report.smallest_B(1.0)})"
            )
        if report is None:
            out.print("  coverage: unknown; real chunks usually need far more tokens than the smallest feasible B "
                      "(pass --coverage SOURCE to see the share that fits)")
        out.print(f"  built in {man['build_time_s']['total']:.3f} s")
