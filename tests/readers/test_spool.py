"""Readers stay in bounded memory: topic columns spill to a memory-mapped file past a limit."""

from pathlib import Path

import numpy as np

from fasttok.readers import open_source
from fasttok.readers.spool import Spool

SAMPLE = Path(__file__).parents[2] / "datasets" / "samples" / "mcap-ros2" / "pick-place-v3.mcap"


def test_spool_in_memory_and_spilled_agree():
    rng = np.random.default_rng(0)
    blocks = [rng.normal(size=(n, 3)) for n in (5, 100, 0, 37)]
    small, big = Spool((3,), np.float64, spill_bytes=1 << 30), Spool((3,), np.float64, spill_bytes=64)
    for b in blocks:
        small.append(b)
        big.append(b)
    a, m = small.finish(), big.finish()
    assert not small.spilled and isinstance(m, np.memmap)
    np.testing.assert_array_equal(a, np.concatenate(blocks))
    np.testing.assert_array_equal(m, a)


def test_reader_results_identical_when_spilled(monkeypatch):
    ref = [e.copy() for e in open_source(SAMPLE)]
    monkeypatch.setattr("fasttok.readers.spool.DEFAULT_SPILL_BYTES", 256)
    spilled_eps = open_source(SAMPLE)
    got = list(spilled_eps)
    assert len(got) == len(ref) == 4
    assert any(isinstance(e.base, np.memmap) or isinstance(e, np.memmap) for e in got)
    for a, b in zip(ref, got):
        np.testing.assert_array_equal(a, b)


def test_take_rows_in_blocks_matches_fancy_indexing(tmp_path):
    from fasttok.readers.spool import take_rows

    rng = np.random.default_rng(1)
    a = rng.normal(size=(103, 3))
    index = np.concatenate([rng.permutation(103), [5, 5, 0]])
    small = take_rows(a, index)  # small in-memory source: plain fancy indexing
    assert not isinstance(small, np.memmap)
    np.testing.assert_array_equal(small, a[index])
    path = tmp_path / "a.bin"
    a.tofile(path)
    mm = np.memmap(path, dtype=np.float64, mode="r", shape=a.shape)
    for spill in (64, 1 << 30):
        got = take_rows(mm, index, block_rows=7, spill_bytes=spill)
        np.testing.assert_array_equal(got, a[index])
        assert isinstance(got, np.memmap) == (spill == 64)
    # an in-memory source whose result exceeds the limit is spooled too
    assert isinstance(take_rows(a, index, block_rows=10, spill_bytes=64), np.memmap)
    assert take_rows(mm, index[:0]).shape == (0, 3)
