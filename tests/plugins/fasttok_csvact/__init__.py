"""A third-party reader plug-in, as a package outside fasttok would write it (used by tests/readers/test_readers_plugins.py).

Format ``.csvact`` (made up): one step per line, comma-separated numbers; a
blank line ends an episode; ``#`` lines are comments. ``.tsvact`` is the same
with tabs, registered through a factory instead of a ReaderSpec object.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fasttok.episodes import Episodes, from_arrays
from fasttok.errors import SourceError
from fasttok.readers import ReaderSpec, ReadOptions


def _read(path: Path, options: ReadOptions, sep: str, fmt: str) -> Episodes:
    episodes: list[list[list[float]]] = [[]]
    for n, line in enumerate(path.read_text().splitlines(), start=1):
        if line.startswith("#"):
            continue
        if not line.strip():
            if episodes[-1]:
                episodes.append([])
            continue
        try:
            episodes[-1].append([float(v) for v in line.split(sep)])
        except ValueError:
            raise SourceError(f"{path}:{n}: not numbers: {line!r}") from None
    arrays = [np.asarray(e, dtype=np.float64) for e in episodes if e]
    if options.dims is not None:
        arrays = [a[:, list(options.dims)] for a in arrays]
    return from_arrays(arrays, source=str(path), format=fmt)


SPEC = ReaderSpec("csvact", lambda p: p.is_file() and p.suffix == ".csvact",
                  lambda p, o: _read(p, o, ",", "csvact"), ".csvact (comma-separated steps, blank line between episodes)")


def tsv_spec() -> ReaderSpec:
    """A factory: the entry point may name a function returning the spec."""
    return ReaderSpec("tsvact", lambda p: p.is_file() and p.suffix == ".tsvact",
                      lambda p, o: _read(p, o, "\t", "tsvact"), ".tsvact (tab-separated steps)")


def not_a_spec() -> str:
    """A broken plug-in: its factory returns something else."""
    return "oops"
