"""--engine ray: the same shards and the same merge as the local engine, on a local Ray instance."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import LEROBOT_V3

from fasttok.errors import HorizonError
from fasttok.horizon import parse_horizon
from fasttok.parallel import Engine, run_tasks
from fasttok.testing.data import sine_episodes


@pytest.fixture()
def npz(tmp_path):
    eps = sine_episodes(np.random.default_rng(4), 17, 5, lo=5, hi=80)
    path = tmp_path / "a.npz"
    np.savez(path, actions=np.concatenate(eps), episode_ends=np.cumsum([len(e) for e in eps]), fps=np.array(10.0))
    return path


def _run(run_cli, *args):
    code, out, err = run_cli("stats", *args, "--horizon", "400ms", "--robot-units", "--json")
    assert code == 0, err
    return json.loads(out)


def test_ray_gives_the_local_numbers(run_cli, npz):
    import ray

    local = _run(run_cli, npz, LEROBOT_V3)
    ray.init(num_cpus=2, include_dashboard=False, _node_ip_address="127.0.0.1", log_to_driver=False,
             configure_logging=False)
    try:
        on_ray = _run(run_cli, npz, LEROBOT_V3, "--engine", "ray", "--workers", "3")
        assert ray.is_initialized()  # the test's instance is left running
        with pytest.raises(HorizonError) as got:  # a task's error comes back as the same one-line error
            run_tasks([(parse_horizon, ("400ms",)), (parse_horizon, ("four",))], Engine("ray", 2))
        with pytest.raises(HorizonError) as direct:
            parse_horizon("four")
        assert str(got.value) == str(direct.value)
    finally:
        ray.shutdown()
    assert on_ray.pop("engine") == {"name": "ray", "workers": 3}
    assert on_ray == local


def test_without_an_address_the_run_starts_and_stops_its_own_instance(run_cli, npz):
    import ray

    assert not ray.is_initialized()
    res = _run(run_cli, npz, "--engine", "ray", "--workers", "2")
    assert not ray.is_initialized()
    res.pop("engine")
    assert res == _run(run_cli, npz)


_ERRORS_UNDER_LOAD = """
import ray
from fasttok.errors import HorizonError
from fasttok.horizon import parse_horizon
from fasttok.parallel import Engine, run_tasks

ray.init(num_cpus=2, include_dashboard=False, _node_ip_address="127.0.0.1", log_to_driver=False,
         configure_logging=False)
errors = 0
for _ in range(40):
    tasks = [(parse_horizon, ("400ms",))] * 3 + [(parse_horizon, ("four",))] + [(parse_horizon, ("1s",))] * 6
    try:
        run_tasks(tasks, Engine("ray", 2))
    except HorizonError:
        errors += 1
ray.shutdown()
print("errors", errors)
"""


def test_a_task_error_with_tasks_in_flight_never_aborts_the_driver():
    # Cancelling the in-flight tasks after an error raced with their completion inside Ray (a failed RAY_CHECK
    # that ends the process with status 1): with ray.cancel this loop died within a few rounds, every time.
    # It runs in a subprocess so that such an abort is reported here instead of ending pytest.
    import subprocess
    import sys

    proc = subprocess.run([sys.executable, "-c", _ERRORS_UNDER_LOAD], capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert proc.stdout.split()[-2:] == ["errors", "40"]
