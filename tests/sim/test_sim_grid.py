"""``fasttok eval --grid`` and ``--workers`` / ``--engine ray``: checks before work, points equal single evals,
the same JSON for any worker count or engine (the planner's wall-time latencies aside)."""

from __future__ import annotations

import json

from fasttok.sim.grid import parse_grid

BASE = ("eval", "expert", "--tasks", "reach,drawer-close", "--episodes", "2", "--horizon", "4steps",
        "--max-steps", "120")
GRID = ("--grid", "protocol=sync,realfast", "--grid", "delay=0,3")


def one_error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("fasttok: error: "), err
    return lines[0]


def no_latency(doc):
    """The document without the planner's wall-time latencies (``latency_ms*``), which no two runs share."""
    if isinstance(doc, dict):
        return {k: no_latency(v) for k, v in doc.items() if not k.startswith("latency_ms")}
    if isinstance(doc, list):
        return [no_latency(v) for v in doc]
    return doc


def _json(run_cli, *args):
    code, out, err = run_cli(*args, "--json")
    assert code == 0, err
    return json.loads(out)


def test_grid_specs_parse_into_a_cross_product_in_the_order_given():
    g = parse_grid(["delay=0,2,measured", "protocol=sync,realfast", "horizon=4steps,100ms", "temperature=0,0.5"])
    assert g.describe() == {"delay": [0, 2, "measured"], "protocol": ["sync", "realfast"], "horizon": [4, 8],
                            "temperature": [0.0, 0.5]}  # 100 ms at 80 Hz: 8 steps
    assert len(g.points()) == 3 * 2 * 2 * 2
    points = parse_grid(["protocol=sync,realfast", "delay=0,4"]).points()
    assert points == [{"protocol": "sync", "delay": 0}, {"protocol": "sync", "delay": 4},
                      {"protocol": "realfast", "delay": 0}, {"protocol": "realfast", "delay": 4}]


def test_bad_grids_are_refused_in_one_line_before_any_work(run_cli, tmp_path):
    out = tmp_path / "o"
    cases = [
        (("--grid", "speed=1,2"), "unknown key 'speed'"),
        (("--grid", "delay=0,two"), "--grid delay: 'two' is not an integer"),
        (("--grid", "delay=-1"), "must be ≥ 0"),
        (("--grid", "protocol=sync,async"), "unknown protocol 'async'"),
        (("--grid", "delay=0,,2"), "empty value"),
        (("--grid", "horizon=4,50ms"), "a value is listed twice"),  # 50 ms at 80 Hz is 4 steps
        (("--grid", "delay=0", "--grid", "delay=2"), "--grid delay is given twice"),
        (("--grid", "delay"), "is not key=values"),
        (("--grid", "protocol=sync,restricted", "--grid", "delay=0,2"),
         "grid point protocol=restricted delay=0: restricted needs its inference period"),
        (("--grid", "samples=1,4"), "grid point samples=4: --constraints, --samples and --temperature apply to a "
                                    "policy run"),
        (("--grid", "protocol=realfast", "--grid", "execute=2"), "--execute does not apply to realfast"),
        (("--grid", "delay=0,2", "--delay-steps", "1"), "--delay-steps and --grid delay=... both set delay"),
        (("--grid", "protocol=sync", "--protocol", "realfast"), "--protocol and --grid protocol"),
        (("--grid", "delay=0", "--workers", "0"), "--workers must be ≥ 1"),
        (("--grid", "delay=0", "--address", "auto"), "--address applies to --engine ray only"),
        (("--workers", "2", "--video", tmp_path / "v"), "--video renders in this process only"),
    ]
    for extra, needle in cases:
        code, _, err = run_cli(*BASE, *extra, "-o", out)
        assert code == 2, (extra, err)
        assert needle in one_error_line(err), (extra, err)
    assert not out.exists() and not (tmp_path / "v").exists()


def test_each_grid_point_equals_a_single_eval_and_o_writes_results_and_the_figure(run_cli, tmp_path):
    reach = (*BASE[:3], "reach", *BASE[4:])
    code, table, err = run_cli(*reach, *GRID, "-o", tmp_path / "o")
    assert code == 0, err
    assert "protocol=realfast delay=3" in table and "success" in table
    doc = json.loads((tmp_path / "o" / "results.json").read_text())
    assert list(doc) == ["format", "kind", "grid", "points"]
    assert doc["format"] == 1 and doc["kind"] == "fasttok-eval-grid"
    assert doc["grid"] == {"protocol": ["sync", "realfast"], "delay": [0, 3]}
    assert [p["point"] for p in doc["points"]] == [{"protocol": p, "delay": d} for p in ("sync", "realfast")
                                                   for d in (0, 3)]
    assert (tmp_path / "o" / "success_vs_delay.png").read_bytes()[:4] == b"\x89PNG"
    for entry in doc["points"]:
        point = entry.pop("point")
        assert [r["seed"] for r in entry.pop("episodes_rows")] == [1000, 1001]
        assert entry.pop("queue_trace")["seed"] == 1000
        single = _json(run_cli, *reach, "--protocol", point["protocol"], "--delay-steps", str(point["delay"]))
        single.pop("format")
        single.pop("kind")
        assert no_latency(entry) == no_latency(single), point
    sync3, realfast3 = doc["points"][1], doc["points"][3]
    assert sync3["delay"]["fixed_steps"] == 3 and sync3["overall"]["pauses"] > 0  # sync holds the robot
    assert realfast3["overall"]["pauses"] == 0  # realfast at d = 3 ≤ m = 4 never pauses


def test_two_workers_give_the_one_process_json(run_cli, tmp_path):
    one = _json(run_cli, *BASE, *GRID, "--perturb", "progress:0.5")
    two = _json(run_cli, *BASE, *GRID, "--perturb", "progress:0.5", "--workers", "2")
    assert two.pop("engine") == {"name": "local", "workers": 2}
    assert no_latency(two) == no_latency(one)
    # without --grid: the same keys as a one-process eval (here the grid's last point), engine aside;
    # 2 tasks for 2 workers: each task's seeds are cut into blocks of one
    single = _json(run_cli, *BASE, "--protocol", "realfast", "--delay-steps", "3", "--perturb", "progress:0.5",
                   "--workers", "2")
    assert single.pop("engine") == {"name": "local", "workers": 2}
    expected = one["points"][3]
    assert expected.pop("point") == {"protocol": "realfast", "delay": 3}
    assert no_latency(single) == {"format": 1, "kind": "fasttok-eval-report", **no_latency(expected)}


def test_ray_gives_the_local_json_and_stops_its_instance(run_cli):
    import ray  # the ray extra: a missing one must fail, not skip

    args = (*BASE[:3], "reach", *BASE[4:], "--grid", "protocol=sync,naive-async", "--delay-steps", "2")
    local = _json(run_cli, *args)
    on_ray = _json(run_cli, *args, "--engine", "ray", "--workers", "2")
    assert not ray.is_initialized()
    assert on_ray.pop("engine") == {"name": "ray", "workers": 2}
    assert no_latency(on_ray) == no_latency(local)
