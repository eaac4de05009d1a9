"""Bounded memory for .npz/.npy (issue 11): mapped stored members, streamed deflated ones, shards that read
only their rows, long episodes in blocks; the numbers stay those of the whole-array path."""

from __future__ import annotations

import json
import zipfile

import numpy as np
import pytest

import fasttok.lengths as lengths
from fasttok.episodes import from_arrays
from fasttok.errors import SourceError
from fasttok.normalize import compute_norm_stats
from fasttok.readers import ReadOptions, open_source, open_subset
from fasttok.readers.rowfile import npz_arrays
from fasttok.stats import token_stats


def _eps(n=6, d=3, seed=0, lo=20, hi=60):
    rng = np.random.default_rng(seed)
    return [np.cumsum(rng.standard_normal((int(rng.integers(lo, hi)), d)) * 0.1, axis=0) for _ in range(n)]


def _save(path, eps, compressed=False, **extra):
    save = np.savez_compressed if compressed else np.savez
    save(path, actions=np.concatenate(eps), episode_ends=np.cumsum([len(e) for e in eps]), fps=np.array(10.0),
         **extra)
    return path


def test_stored_npz_members_are_memory_mapped_not_loaded(tmp_path):
    eps = _eps()
    path = _save(tmp_path / "s.npz", eps)
    arrays = npz_arrays(path)
    assert arrays["actions"].mapped and arrays["episode_ends"].mapped
    got = open_source(path)
    first = next(iter(got))
    assert isinstance(first, np.memmap) and not first.flags.writeable  # a view of the file, no copy
    for a, b in zip(eps, got, strict=True):
        np.testing.assert_array_equal(a, b)
    # the data offset really is the member's: bytes written there show up in the episodes
    raw = bytearray(path.read_bytes())
    off = arrays["actions"].offset
    raw[off : off + 8] = np.float64(1234.5).tobytes()
    path.write_bytes(bytes(raw))
    assert next(iter(open_source(path)))[0, 0] == 1234.5


def test_deflated_npz_streams_the_same_numbers_as_stored(tmp_path, monkeypatch):
    import fasttok.readers.npz as npz

    monkeypatch.setattr(npz, "NPZ_CACHE_BYTES", 64)  # stream, never keep
    monkeypatch.setattr("fasttok.readers.rowfile.WINDOW_BYTES", 200)  # several windows per pass
    eps = _eps(n=9, seed=1)
    states = np.arange(sum(len(e) for e in eps) * 2, dtype=np.float32).reshape(-1, 2)
    tasks = np.array([f"t{i}" for i in range(9)])
    stored = open_source(_save(tmp_path / "s.npz", eps, states=states, tasks=tasks), ReadOptions(dims=(2, 0)))
    packed = open_source(_save(tmp_path / "c.npz", eps, True, states=states, tasks=tasks), ReadOptions(dims=(2, 0)))
    assert not npz_arrays(tmp_path / "c.npz")["actions"].mapped
    for _ in range(2):  # every pass streams again
        for a, b, e in zip(stored, packed, eps, strict=True):
            np.testing.assert_array_equal(a, b)
            np.testing.assert_array_equal(b, e[:, [2, 0]])
    recs = list(packed.iter_records())
    np.testing.assert_array_equal(np.concatenate([r.states for r in recs]), states)
    assert [r.task for r in recs] == list(tasks)
    # a shard of the deflated file: the same rows as the whole file's subset
    part = open_subset(tmp_path / "c.npz", ReadOptions(), [4, 7])
    assert [len(a) for a in part] == [len(eps[4]), len(eps[7])] and part.tasks == ("t4", "t7")
    np.testing.assert_array_equal(next(iter(part)), eps[4])


def test_a_small_npy_is_read_whole_a_large_one_mapped_and_a_cut_file_is_one_line(tmp_path, run_cli, monkeypatch):
    a = _eps(n=1, lo=50, hi=51)[0]
    path = tmp_path / "a.npy"
    np.save(path, a)
    ep = next(iter(open_source(path)))
    assert not isinstance(ep, np.memmap) and not ep.flags.writeable  # one read(), a read-only view of its bytes
    np.testing.assert_array_equal(ep, a)
    monkeypatch.setattr("fasttok.readers.npy.SMALL_FILE_BYTES", path.stat().st_size - 1)
    ep = next(iter(open_source(path)))
    assert isinstance(ep, np.memmap)  # larger than the limit: memory-mapped
    np.testing.assert_array_equal(ep, a)
    monkeypatch.undo()
    raw = path.read_bytes()
    for name, data in (("cut.npy", raw[: len(raw) - 40]), ("head.npy", raw[:60]), ("magic.npy", raw[:5]),
                       ("empty.npy", b"")):
        cut = tmp_path / name
        cut.write_bytes(data)
        with pytest.raises(SourceError, match="cut short"):
            open_source(cut)
    code, out, err = run_cli("stats", tmp_path / "cut.npy", "--fps", "10", "--horizon", "5steps")
    assert code == 2 and out == "" and err.strip().splitlines()[-1].startswith("fasttok: error:")
    assert "cut short" in err and "Traceback" not in err


@pytest.mark.parametrize("arr", [
    np.arange(24.0).reshape(6, 4), np.arange(24, dtype=np.float32).reshape(6, 4),
    np.asfortranarray(np.arange(24.0).reshape(6, 4)), np.arange(12, dtype=">i4").reshape(3, 4),
    np.ones((5, 3), dtype=bool)])
def test_a_small_npy_reads_like_numpy_for_every_layout(tmp_path, arr):
    """The precompiled header pattern and numpy's parser (the fallback) give np.load's array."""
    from fasttok.readers.npy import read_small_npy

    path = tmp_path / "a.npy"
    np.save(path, arr)
    got = read_small_npy(path, path.read_bytes())
    assert got.dtype == arr.dtype and got.shape == arr.shape
    np.testing.assert_array_equal(got, np.load(path))
    np.testing.assert_array_equal(next(iter(open_source(path))), arr.astype(np.float64))
    with open(tmp_path / "v2.npy", "wb") as fh:  # a version 2.0 header
        np.lib.format.write_array(fh, arr, version=(2, 0))
    np.testing.assert_array_equal(read_small_npy(path, (tmp_path / "v2.npy").read_bytes()), arr)
    odd = tmp_path / "odd.npy"  # a header in another form (no trailing comma): numpy's parser
    head = "{'descr': '%s', 'shape': %r, 'fortran_order': %s}" % (
        np.lib.format.dtype_to_descr(arr.dtype), arr.shape, arr.flags.f_contiguous and not arr.flags.c_contiguous)
    head = head.ljust(118) + "\n"
    data = arr.tobytes(order="F" if "True" in head else "C")
    odd.write_bytes(b"\x93NUMPY\x01\x00" + len(head).to_bytes(2, "little") + head.encode() + data)
    np.testing.assert_array_equal(read_small_npy(odd, odd.read_bytes()), arr)


def test_a_cut_npz_member_is_one_line(tmp_path, run_cli):
    path = _save(tmp_path / "s.npz", _eps())
    raw = path.read_bytes()
    off = npz_arrays(path)["actions"].offset
    # keep the central directory but claim a member longer than the file holds: rewrite as a cut copy
    cut = tmp_path / "cut.npz"
    cut.write_bytes(raw[: off + 100])
    for bad in (cut,):
        with pytest.raises(SourceError):
            open_source(bad)
        code, out, err = run_cli("stats", bad, "--horizon", "5steps")
        assert code == 2 and out == "" and "fasttok: error:" in err and "Traceback" not in err


def test_a_shard_reads_only_its_episodes(tmp_path):
    eps = _eps(n=8, seed=2)
    eps[0][3, 1] = np.nan  # outside the shard: opening the shard never sees it
    path = _save(tmp_path / "s.npz", eps)
    whole = open_source(path)
    assert whole.counts.nonfinite_values == 1
    shard = open_subset(path, ReadOptions(), [5, 2, 3])
    assert shard.counts.nonfinite_values == 0 and not shard.warnings  # only rows of episodes 2, 3, 5 were read
    ref = whole.subset([5, 2, 3], "shard")
    assert shard.episode_ids == ref.episode_ids == (2, 3, 5) and shard.n_episodes == 3
    for a, b in zip(shard, ref, strict=True):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(SourceError, match="one episode"):
        np.save(tmp_path / "a.npy", eps[1])
        open_subset(tmp_path / "a.npy", ReadOptions(), [1])


def test_long_episodes_in_blocks_give_the_whole_array_numbers(tmp_path, monkeypatch, fast_plus):
    """A long .npy episode is normalized and windowed a block at a time; stats equal the in-memory path."""
    monkeypatch.setattr(lengths, "BLOCK_ROWS", 8)  # blocks of 4·H rows: many window boundaries
    monkeypatch.setattr("fasttok.readers.rowfile.WINDOW_BYTES", 256)
    a = _eps(n=1, d=4, seed=3, lo=700, hi=701)[0]
    a[101, 2] = np.inf  # NaN/inf windows dropped across a block boundary
    a[250:253] *= 40  # clipped values
    path = tmp_path / "long.npy"
    np.save(path, a)
    src = open_source(path, ReadOptions(fps=10.0))
    blocks = list(src.iter_blocks(37))
    assert len(blocks) == 19 and {n for n, _ in blocks} == {0}
    np.testing.assert_array_equal(np.concatenate([b for _, b in blocks]), a)
    mem = from_arrays([a])  # no block_factory: the whole episode at once
    norm = compute_norm_stats(mem)
    assert json.dumps(compute_norm_stats(src).to_dict()) == json.dumps(norm.to_dict())
    for h, stride in ((5, 1), (6, 4), (3, 11)):
        got = token_stats(fast_plus, src, h, norm=norm, stride=stride, robot_units=True, batch_chunks=50)
        ref = token_stats(fast_plus, mem, h, norm=norm, stride=stride, robot_units=True)
        assert got.n_chunks == len(range(0, 700 - h + 1, stride)) - got.nonfinite_chunks_dropped
        assert got.nonfinite_chunks_dropped > 0 and got.clipped["normalization"] > 0
        assert json.dumps(got.to_dict()) == json.dumps(ref.to_dict())


def test_workers_json_equal_on_npz_and_npy(tmp_path, run_cli):
    eps = _eps(n=30, d=5, seed=4, lo=10, hi=90)
    eps[6][4, 0] = np.nan
    npz_path = _save(tmp_path / "d.npz", eps)
    npy_path = tmp_path / "d.npy"
    np.save(npy_path, np.concatenate(eps))
    outs = {}
    for w in (1, 2):
        code, out, err = run_cli("stats", npz_path, npy_path, "--fps", "10", "--horizon", "600ms", "--json",
                                 "--workers", w)
        assert code == 0, err
        outs[w] = json.loads(out)
        outs[w].pop("engine", None)
    assert [r["n_chunks"] > 0 for r in outs[1]["results"]] == [True, True]
    assert outs[1] == outs[2]


def test_stored_offset_follows_the_local_header_extra_field(tmp_path):
    """A member whose local header carries an extra field (as zip64 writers add) is still found."""
    a = np.arange(24, dtype=np.float64).reshape(12, 2)
    path = tmp_path / "x.npz"
    with zipfile.ZipFile(path, "w", zipfile.ZIP_STORED) as zf:
        info = zipfile.ZipInfo("actions.npy")
        info.extra = b"\xfe\xca\x04\x00abcd"  # an unknown extra block of 4 bytes
        with zf.open(info, "w") as fh:
            np.lib.format.write_array(fh, a)
    arrays = npz_arrays(path)
    assert arrays["actions"].mapped
    np.testing.assert_array_equal(next(iter(open_source(path))), a)


def test_one_array_per_episode_stored_and_deflated(tmp_path):
    eps = _eps(n=5, seed=6)
    np.savez(tmp_path / "s.npz", **{f"ep{i}": e for i, e in enumerate(eps)})
    np.savez_compressed(tmp_path / "c.npz", **{f"ep{i}": e for i, e in enumerate(eps)})
    stored, packed = open_source(tmp_path / "s.npz"), open_source(tmp_path / "c.npz")
    assert isinstance(next(iter(stored)), np.memmap) and not isinstance(next(iter(packed)), np.memmap)
    for a, b, e in zip(stored, packed, eps, strict=True):
        np.testing.assert_array_equal(a, e)
        np.testing.assert_array_equal(b, e)
    shard = open_subset(tmp_path / "c.npz", ReadOptions(), [3, 1])
    assert shard.episode_labels == ("ep1", "ep3") and shard.episode_ids == (1, 3)
    np.testing.assert_array_equal(list(shard)[1], eps[3])
