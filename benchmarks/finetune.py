"""Benchmark ``fasttok finetune``: wall time of a ``small`` run on ~150 Meta-World-like episodes, and prefix noise.

Run: ``.venv/bin/python benchmarks/finetune.py [--episodes 150] [--steps N] [--config small]``

1. Builds a demonstration set of ``--episodes`` episodes from the committed
   Meta-World LeRobot fixture (30 expert episodes, 3 tasks, 39-D state, 4-D
   action at 80 Hz): each copy adds small noise to actions and states, so the
   set has the fixture's lengths and statistics.
2. Runs the training ``main`` (realfast, m = 8, table build included) for the
   preset's default steps (or ``--steps``) and prints wall time, the CPU time
   of this process, the phases (setup, first step = compilation, steady
   steps, tables + bundle) and the projected wall time of the default steps,
   which must stay under 600 s on the 2-core CPU, and the process CPU time
   projected the same way (wall time on an idle machine is at most that: XLA
   spreads a step over both cores; under load the wall time is inflated).
3. With ``--noise-ab``: the prefix-robustness check without a simulator: the
   same model trained with and without prefix perturbation, then the
   teacher-forced loss on the ``Next Action:`` chunk given a clean prefix and
   given a perturbed one (ratio perturbed/clean: lower is more robust).
4. With ``--chunk-ab``: the cost of the auxiliary chunk regression per
   training step: the jitted ``train_step`` with ``--chunk-loss 1`` (the
   default) and ``0`` on the same batches, compiled first, then timed in
   alternating rounds; prints the medians and their ratio (process CPU and
   wall time per step).
5. With ``--malloc-ab``: ``fasttok finetune`` (``--steps``, default 300) as a
   subprocess with the allocator setting of ``fasttok.allocator`` and without
   it (``FASTTOK_MALLOC_TUNE=0``), alternating; prints each arm's process CPU
   (user + sys), minor page faults, peak RSS and final loss, and the CPU ratio.
"""

from __future__ import annotations

import argparse
import os
import resource
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from fasttok.readers import open_source  # noqa: E402

FIXTURE = ROOT / "tests" / "fixtures" / "metaworld-lerobot-v3"


def demo_set(n_episodes: int, path: Path, seed: int = 0) -> Path:
    """An npz of ``n_episodes`` noisy copies of the fixture's episodes (actions, states, tasks, fps)."""
    rng = np.random.default_rng(seed)
    recs = list(open_source(FIXTURE).iter_records())
    acts, states, tasks, ends, total = [], [], [], [], 0
    for i in range(n_episodes):
        r = recs[i % len(recs)]
        acts.append(r.actions + rng.normal(0, 0.02, r.actions.shape))
        states.append(r.states + rng.normal(0, 0.002, r.states.shape))
        tasks.append(r.task)
        total += len(r.actions)
        ends.append(total)
    np.savez(path, actions=np.concatenate(acts), states=np.concatenate(states), episode_ends=np.array(ends),
             tasks=np.array(tasks), fps=np.float64(80.0))
    return path


def cpu_s() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def time_run(args) -> None:
    from fasttok.policy.config import train_config
    from fasttok.policy.train import main

    tmp = Path(tempfile.mkdtemp(prefix="fasttok-bench-"))
    data = demo_set(args.episodes, tmp / "demo.npz")
    cfg = train_config(args.config, data=str(data), out=str(tmp / "run"), horizon="8steps", steps=args.steps)
    marks: dict[str, float] = {}
    t0, c0 = time.perf_counter(), cpu_s()

    def on_progress(p):
        if p.stage == "warning":  # not a training step
            print(f"warning: {p.note}", file=sys.stderr)
            return
        now = time.perf_counter()
        marks.setdefault("first_log", now)
        marks.setdefault("first_log_cpu", cpu_s())
        if p.stage == "tables":
            marks["train_end"] = now
            marks["train_end_cpu"] = cpu_s()

    res = main(cfg, on_progress=on_progress)
    wall, cpu = time.perf_counter() - t0, cpu_s() - c0
    steps = res.steps
    setup_and_compile = res.metrics[0]["elapsed_s"] if res.metrics else float("nan")
    steady = (marks["train_end"] - marks["first_log"]) / max(steps - res.metrics[0]["step"], 1)
    tail = wall - (marks["train_end"] - t0)
    default = cfg.default_steps
    projected = setup_and_compile + steady * (default - res.metrics[0]["step"]) + tail
    steady_cpu = (marks["train_end_cpu"] - marks["first_log_cpu"]) / max(steps - res.metrics[0]["step"], 1)
    other_cpu = cpu - steady_cpu * (steps - res.metrics[0]["step"])
    projected_cpu = other_cpu + steady_cpu * (default - res.metrics[0]["step"])
    print(f"config {cfg.name}: {res.n_params:,} parameters, {res.n_windows} windows from {args.episodes} episodes, "
          f"batch {cfg.batch_size}, B = {res.B}")
    print(f"{steps} steps: wall {wall:.1f} s (process CPU {cpu:.1f} s on {os.cpu_count()} cores), "
          f"final loss {res.final_loss:.4f}, {res.tokens_per_s:,.0f} tokens/s")
    print(f"phases: setup + compile + first {res.metrics[0]['step']} steps {setup_and_compile:.1f} s, "
          f"{steady * 1e3:.1f} ms/step after, tables + bundle {tail:.1f} s")
    print(f"projected wall time of the default {default} steps: {projected:.0f} s "
          f"(ratio to the 600 s budget: {projected / 600:.2f}; inflated when other processes share the CPU)")
    print(f"steady {steady_cpu:.3f} CPU-s/step; the default {default} steps take {projected_cpu:.0f} CPU-s "
          f"in all (an upper bound of the wall time on an idle machine; ratio to 600 s: {projected_cpu / 600:.2f})")


def noise_ab(args) -> None:
    import jax
    import jax.numpy as jnp

    from fasttok.policy.checkpoints import load_bundle
    from fasttok.policy.config import train_config
    from fasttok.policy.data import PrefixNoise
    from fasttok.policy.train import loss_fn, main, prepare

    tmp = Path(tempfile.mkdtemp(prefix="fasttok-bench-"))
    data = demo_set(args.episodes, tmp / "demo.npz")
    results = {}
    for mode in ("none", "dct"):
        cfg = train_config(args.config, data=str(data), out=str(tmp / mode), horizon="8steps", steps=args.steps,
                           noise_mode=mode)
        main(cfg)
        b = load_bundle(tmp / mode)
        prep = prepare(cfg)
        td = prep.data
        idx = np.random.default_rng(1).integers(0, td.n_windows, 256)
        clean = td.batch(idx)
        td.noise = PrefixNoise(prob=1.0, std=args.eval_std)
        noisy = td.batch(idx, np.random.default_rng(2))
        params = jax.tree_util.tree_map(jnp.asarray, b.params)
        out = []
        for batch in (clean, noisy):
            seqs = batch.seqs
            mask = seqs.loss_mask & (np.cumsum(seqs.tokens == td.vocab.next_action_id, axis=1) > 0)
            arrays = {"tokens": seqs.tokens, "ar_mask": seqs.ar_mask, "valid": seqs.valid, "loss_mask": mask,
                      "state": batch.states}
            loss, _ = loss_fn(params, b.model_config, {k: jnp.asarray(v) for k, v in arrays.items()})
            out.append(float(loss))
        results[mode] = out
        print(f"prefix noise {mode:>4}: next-chunk loss with a clean prefix {out[0]:.4f}, "
              f"with a perturbed prefix (std {args.eval_std}) {out[1]:.4f}, ratio {out[1] / out[0]:.2f}")


def chunk_ab(args, rounds: int = 15, per_round: int = 10) -> None:
    import jax

    from fasttok.policy.config import train_config
    from fasttok.policy.train import _compiled, batch_arrays, data_mesh, init_state, prepare, shard_batch

    tmp = Path(tempfile.mkdtemp(prefix="fasttok-bench-"))
    data = demo_set(args.episodes, tmp / "demo.npz")
    mesh = data_mesh()
    arms = {}
    for weight in (1.0, 0.0):
        cfg = train_config(args.config, data=str(data), out=str(tmp / "unused"), horizon="8steps", chunk_loss=weight)
        prep = prepare(cfg)
        opt, step = _compiled(prep.model_config, cfg.learning_rate, cfg.total_steps, cfg.weight_decay, cfg.warmup_frac,
                              cfg.clip_norm, cfg.ema, prep.data.first_target(), float(weight))
        batches = [shard_batch(batch_arrays(prep.data.sample(i, cfg.batch_size, cfg.seed)), mesh) for i in range(per_round)]
        state = init_state(prep.params, opt, mesh)
        for b in batches:  # compile every length bucket drawn
            state, m = step(state, b)
        jax.block_until_ready(m["loss"])
        arms[weight] = [step, batches, state]
    times: dict[float, list[tuple[float, float]]] = {1.0: [], 0.0: []}
    for _ in range(rounds):
        for weight, arm in arms.items():
            step, batches, state = arm
            t0, c0 = time.perf_counter(), cpu_s()
            for b in batches:
                state, m = step(state, b)
            jax.block_until_ready(m["loss"])
            times[weight].append(((time.perf_counter() - t0) / len(batches), (cpu_s() - c0) / len(batches)))
            arm[2] = state
    med = {w: (float(np.median([t for t, _ in v])), float(np.median([c for _, c in v]))) for w, v in times.items()}
    print(f"train step, {args.config}, batch {cfg.batch_size}, {rounds} alternating rounds of {per_round} steps:")
    print(f"  chunk loss 1 (default): {med[1.0][0] * 1e3:.1f} ms wall, {med[1.0][1] * 1e3:.1f} ms CPU per step")
    print(f"  chunk loss 0 (off):     {med[0.0][0] * 1e3:.1f} ms wall, {med[0.0][1] * 1e3:.1f} ms CPU per step")
    print(f"  ratio on/off: wall {med[1.0][0] / med[0.0][0]:.3f}, CPU {med[1.0][1] / med[0.0][1]:.3f}")


def malloc_ab(args, rounds: int = 2) -> None:
    import json
    import os
    import subprocess
    import sys

    tmp = Path(tempfile.mkdtemp(prefix="fasttok-bench-"))
    data = demo_set(args.episodes, tmp / "demo.npz")
    exe = Path(sys.executable).with_name("fasttok")
    steps = args.steps or 300
    arms: dict[str, list[tuple[float, float, int, int, float]]] = {"tuned": [], "glibc defaults": []}
    for _ in range(rounds):
        for arm in arms:
            env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
            env["FASTTOK_MALLOC_TUNE"] = "1" if arm == "tuned" else "0"
            out = tmp / "run"
            proc = subprocess.Popen([str(exe), "finetune", str(data), "--config", args.config, "--steps", str(steps),
                                     "-o", str(out), "--json", "-q"], env=env, stdout=subprocess.PIPE)
            t0 = time.perf_counter()
            stdout = proc.stdout.read() if proc.stdout else b""
            _, status, ru = os.wait4(proc.pid, 0)
            proc.returncode = os.waitstatus_to_exitcode(status)
            if proc.returncode:
                raise SystemExit(f"fasttok finetune exited {proc.returncode}")
            loss = json.loads(stdout)["final_loss"]
            arms[arm].append((time.perf_counter() - t0, ru.ru_utime + ru.ru_stime, ru.ru_minflt, ru.ru_maxrss, loss))
    print(f"fasttok finetune, {args.config}, {steps} steps, {rounds} alternating rounds (medians):")
    med = {}
    for arm, rows in arms.items():
        wall, cpu, flt, rss = (float(np.median([r[i] for r in rows])) for i in range(4))
        med[arm] = cpu
        print(f"  {arm:15s} wall {wall:6.1f} s  CPU {cpu:6.1f} s  minor faults {flt / 1e6:5.2f}M  "
              f"peak RSS {rss / 2**20:5.2f} GiB  final loss {rows[0][4]:.6f}")
    print(f"  CPU ratio tuned / defaults: {med['tuned'] / med['glibc defaults']:.3f}")


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--episodes", type=int, default=150)
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--config", default="small")
    ap.add_argument("--noise-ab", action="store_true")
    ap.add_argument("--eval-std", type=float, default=0.1)
    ap.add_argument("--chunk-ab", action="store_true")
    ap.add_argument("--malloc-ab", action="store_true")
    a = ap.parse_args()
    if a.malloc_ab:
        malloc_ab(a)
    elif a.chunk_ab:
        chunk_ab(a)
    else:
        noise_ab(a) if a.noise_ab else time_run(a)
