"""The top-level ``fasttok`` namespace: lazy re-exports, a cheap ``import fasttok``, shape-annotated signatures."""

from __future__ import annotations

import importlib
import os
import subprocess
import sys
import typing
from pathlib import Path

import pytest

import fasttok

ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "cli")])}
# Nothing a bare `import fasttok` may load: every format library, scipy, plotting, the extras, the CLI.
HEAVY = ("pyarrow", "mcap", "rosbags", "scipy", "matplotlib", "jax", "flax", "optax", "orbax", "mujoco",
         "metaworld", "cv2", "typer", "tokenizers")


def _python(code: str, *flags: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, *flags, "-c", code], capture_output=True, text=True, env=ENV, cwd=ROOT,
                          timeout=120)


def _top_level(module_names: typing.Iterable[str]) -> set[str]:
    return {m.split(".")[0] for m in module_names}


def test_import_fasttok_pulls_no_heavy_library():
    """``python -X importtime -c "import fasttok"``: no format library, scipy, JAX, MuJoCo or typer is imported."""
    proc = _python("import fasttok", "-X", "importtime")
    assert proc.returncode == 0, proc.stderr
    imported = [line.rsplit("|", 1)[-1].strip() for line in proc.stderr.splitlines() if line.startswith("import time:")]
    assert "fasttok" in imported
    assert _top_level(imported) & set(HEAVY) == set()


def test_main_entry_points_import_no_extra():
    """The numpy core's entry points pull neither an extra (JAX, MuJoCo …) nor typer."""
    proc = _python(
        "import sys\n"
        "from fasttok import FastTokenizer, ConstraintTables, open_source, NormStats, Episodes, ReadOptions, parse_horizon\n"
        "print(' '.join(sorted({m.split('.')[0] for m in sys.modules})))"
    )
    assert proc.returncode == 0, proc.stderr
    loaded = set(proc.stdout.split())
    assert loaded & {"jax", "flax", "optax", "orbax", "mujoco", "metaworld", "cv2", "typer"} == set()


@pytest.mark.parametrize("name", [n for n in fasttok.__all__ if n in fasttok._LAZY])
def test_lazy_names_are_their_modules_objects(name: str):
    home = importlib.import_module(fasttok._LAZY[name])
    assert getattr(fasttok, name) is getattr(home, name)


def test_all_lists_exactly_the_public_names():
    eager = {"FasttokError", "InputError", "MissingExtraError", "__version__"}
    assert set(fasttok.__all__) == eager | set(fasttok._LAZY)
    assert len(fasttok.__all__) == len(set(fasttok.__all__))
    assert set(dir(fasttok)) == set(fasttok.__all__)


def test_unknown_name_is_an_attribute_error():
    with pytest.raises(AttributeError, match="no attribute 'Tokenizer'"):
        fasttok.Tokenizer  # noqa: B018
    with pytest.raises(ImportError):
        exec("from fasttok import Tokenizer", {})


def test_fasttok_ships_py_typed():
    assert (ROOT / "fasttok" / "py.typed").is_file()
    import tomllib

    data = tomllib.loads((ROOT / "pyproject.toml").read_text())
    assert "py.typed" in data["tool"]["setuptools"]["package-data"]["fasttok"]


def test_public_signatures_carry_shapes():
    """The main API is annotated with the shape aliases of :mod:`fasttok.typing`, which keep their shapes."""
    from fasttok.chunks import episode_windows
    from fasttok.constraints import ConstraintTables
    from fasttok.normalize import NormStats
    from fasttok.tokenizer import FastTokenizer
    from fasttok.typing import Chunks, shape_of

    def hints(f):
        return typing.get_type_hints(f, include_extras=True)

    assert shape_of(Chunks) == "N H d"
    assert hints(FastTokenizer.encode)["chunks"] is Chunks
    assert shape_of(hints(FastTokenizer.encode_with_report)["chunks"]) == "N H d"
    assert shape_of(hints(ConstraintTables.masked_logits)["logits"]) == "n V"
    assert shape_of(hints(ConstraintTables.advance)["token_ids"]) == "n"
    assert shape_of(hints(ConstraintTables.is_complete)["return"]) == "n"
    assert shape_of(hints(NormStats.normalize)["x"]) == "... d"
    assert shape_of(hints(NormStats.denormalize)["return"]) == "... d"
    assert shape_of(hints(episode_windows)["actions"]) == "T d"
    assert shape_of(hints(episode_windows)["return"]) == "N H d"
    with pytest.raises(ValueError, match="no shape"):
        shape_of(int)
