"""--engine ray: the same shards and the same merge as the local engine, on a local Ray instance."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import LEROBOT_V3

from fasttok.testing.data import sine_episodes
from fasttok.errors import HorizonError
from fasttok.horizon import parse_horizon
from fasttok.parallel import Engine, run_tasks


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
