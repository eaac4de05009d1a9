"""A log decoded once per run: later opens (passes, workers) memory-map the cached topic, with the same episodes."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from test_readers_mcap import expected_actions, make_log

from fasttok.readers import ReadOptions, open_source
from fasttok.readers.decoded import ENV, _entry, load, run_cache
from fasttok.testing.mcap_writer import write_mcap_ros2


def test_a_second_open_in_a_run_reads_the_cached_topic(tmp_path: Path, monkeypatch):
    monkeypatch.delenv(ENV, raising=False)
    path = write_mcap_ros2(tmp_path / "a.mcap", make_log())
    with run_cache() as root:
        assert os.environ[ENV] == str(root)
        first = list(open_source(path))
        cached = load(path, ReadOptions(), "/robot/cmd")
        assert cached is not None  # stored by the first open
        values, _log_ns, _header, _extra = cached
        assert isinstance(values, np.memmap) and len(values) == sum(len(a) for a in expected_actions())
        # doubled values in the cache entry: a second open shows the cache is what it reads (no decode)
        entry = _entry(path, ReadOptions(), "/robot/cmd")
        assert entry is not None
        np.save(entry / "values.npy", np.asarray(values) * 2)
        again = list(open_source(path))
        assert len(again) == len(first) and all(np.allclose(b, 2 * a) for a, b in zip(first, again))
    assert ENV not in os.environ and not root.exists()  # the run's cache is gone


def test_no_cache_outside_a_run_and_a_changed_file_is_decoded_again(tmp_path: Path, monkeypatch):
    monkeypatch.delenv(ENV, raising=False)
    path = write_mcap_ros2(tmp_path / "a.mcap", make_log())
    open_source(path)
    assert load(path, ReadOptions(), "/robot/cmd") is None
    with run_cache():
        open_source(path)
        write_mcap_ros2(tmp_path / "b.mcap", make_log(n_eps=2))
        os.replace(tmp_path / "b.mcap", path)  # other size and mtime
        assert load(path, ReadOptions(), "/robot/cmd") is None
        assert open_source(path).count() == 2


def test_a_killed_run_leaves_no_empty_folder_and_stale_folders_are_removed(tmp_path: Path, monkeypatch):
    """The run's cache folder appears with its first entry; one left by a killed run goes at the next run."""
    import signal
    import subprocess
    import sys

    from fasttok.readers.decoded import PREFIX, store, sweep_stale

    monkeypatch.delenv(ENV, raising=False)
    monkeypatch.setenv("TMPDIR", str(tmp_path))
    monkeypatch.setattr("tempfile.tempdir", None)  # gettempdir() reads TMPDIR again
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in sys.path if p)}
    code = ("import sys, time\nfrom fasttok.readers.decoded import run_cache\n"
            "with run_cache() as r:\n    print(r, flush=True)\n    time.sleep(60)\n")
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True, env=env)
    assert proc.stdout is not None
    root = Path(proc.stdout.readline().strip())
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    assert root.parent == tmp_path and not root.exists()  # nothing decoded, nothing left
    stale = tmp_path / f"{PREFIX}{proc.pid}-abc"  # as left by a run killed after its first store
    stale.mkdir()
    mine = tmp_path / f"{PREFIX}{os.getpid()}-abc"  # a live run's folder is kept
    mine.mkdir()
    assert sweep_stale() == [stale] and not stale.exists() and mine.exists()
    path = write_mcap_ros2(tmp_path / "a.mcap", make_log())
    with run_cache() as root:
        assert not root.exists()
        store(path, ReadOptions(), "/robot/cmd", np.zeros((3, 2)), np.arange(3), None, {})
        assert root.exists() and root.name.startswith(f"{PREFIX}{os.getpid()}-")
    assert not root.exists()


def test_a_log_is_probed_once_per_process_and_again_when_it_changes(tmp_path: Path, monkeypatch):
    """Later opens of a log (passes) reuse the topic choice instead of decoding a chunk to probe it again."""
    from fasttok.readers import mcap_reader

    monkeypatch.setattr(mcap_reader, "_PLANS", {})
    calls: list[str] = []
    choose = mcap_reader.choose_topic

    def counted(*args, **kwargs):
        calls.append(str(args[3]))
        return choose(*args, **kwargs)

    monkeypatch.setattr(mcap_reader, "choose_topic", counted)
    path = write_mcap_ros2(tmp_path / "a.mcap", make_log())
    first = [list(open_source(path)) for _ in range(3)]
    assert len(calls) == 1 and all(len(f) == len(first[0]) for f in first)
    list(open_source(path, ReadOptions(topic="/robot/cmd")))  # other options: probed for them
    assert len(calls) == 2
    other = write_mcap_ros2(tmp_path / "b.mcap", make_log(n_eps=2))
    os.replace(other, path)  # rewritten: another size, probed again
    assert len(list(open_source(path))) == 2 and len(calls) == 3
