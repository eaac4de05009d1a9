"""Where heavy imports may live, read off every module's AST (nested, function-local imports included).

JAX/flax/optax/orbax only under ``fasttok/policy/`` (and a later ``fasttok/runtime/``), MuJoCo/metaworld/
gymnasium/opencv only under ``fasttok/sim/``, typer/click only in ``cli/``; the numpy core imports neither
extra package of fasttok. So a missing extra fails in one place, with one clear message, which the
subprocess tests below check with a meta-path blocker standing in for an uninstalled package.
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), str(ROOT / "cli")]), "NO_COLOR": "1"}

# top-level package → the folders (relative to the repository root) whose modules may import it
ALLOWED = {
    **{p: ("fasttok/policy/", "fasttok/runtime/") for p in ("jax", "jaxlib", "flax", "optax", "orbax")},
    **{p: ("fasttok/sim/",) for p in ("mujoco", "metaworld", "gymnasium", "cv2")},
    **{p: ("cli/",) for p in ("typer", "click")},
}
# fasttok's own extras: the numpy core (and the other extra) must not reach into them
INTERNAL = {
    "fasttok.policy": ("fasttok/policy/", "fasttok/runtime/", "cli/"),
    "fasttok.runtime": ("fasttok/runtime/", "cli/"),
    "fasttok.sim": ("fasttok/sim/", "cli/"),
    "fasttok_cli": ("cli/",),
}
# Processor code copied into tokenizer directories runs without fasttok; it is not part of the package.
SKIP = ("fasttok/resources/",)


def _modules() -> list[Path]:
    files = sorted([*(ROOT / "fasttok").rglob("*.py"), *(ROOT / "cli" / "fasttok_cli").rglob("*.py")])
    return [f for f in files if not f.relative_to(ROOT).as_posix().startswith(SKIP)]


def _imported(tree: ast.AST) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import statement, at any depth."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.append((node.lineno, node.module))
            if node.module == "fasttok":  # `from fasttok import policy` imports a subpackage
                out += [(node.lineno, f"fasttok.{a.name}") for a in node.names]
    return out


def _violations() -> list[str]:
    bad = []
    for path in _modules():
        rel = path.relative_to(ROOT).as_posix()
        for line, name in _imported(ast.parse(path.read_text(encoding="utf-8"), filename=rel)):
            top = name.split(".")[0]
            allowed = ALLOWED.get(top)
            for prefix, where in INTERNAL.items():
                if name == prefix or name.startswith(prefix + "."):
                    allowed = where
            if allowed is not None and not rel.startswith(allowed):
                bad.append(f"{rel}:{line} imports {name} (allowed only under {', '.join(allowed)})")
    return sorted(set(bad))


def test_modules_are_found():
    rels = {p.relative_to(ROOT).as_posix() for p in _modules()}
    assert {"fasttok/__init__.py", "fasttok/policy/model.py", "fasttok/sim/env.py", "cli/fasttok_cli/app.py"} <= rels


def test_heavy_imports_live_only_where_their_extra_does():
    assert _violations() == []


def test_the_check_sees_nested_imports(tmp_path, monkeypatch):
    """A function-local ``import jax`` in a core module is caught (the check is not limited to the top level)."""
    fake = tmp_path / "fasttok" / "core_mod.py"
    fake.parent.mkdir()
    fake.write_text("def f():\n    if True:\n        import jax.numpy as jnp\n    from typer import Option\n"
                    "    from fasttok.sim.env import SimTask\n    from fasttok import policy\n")
    monkeypatch.setitem(globals(), "ROOT", tmp_path)
    (tmp_path / "cli" / "fasttok_cli").mkdir(parents=True)
    assert _violations() == [
        "fasttok/core_mod.py:3 imports jax.numpy (allowed only under fasttok/policy/, fasttok/runtime/)",
        "fasttok/core_mod.py:4 imports typer (allowed only under cli/)",
        "fasttok/core_mod.py:5 imports fasttok.sim.env (allowed only under fasttok/sim/, cli/)",
        "fasttok/core_mod.py:6 imports fasttok.policy (allowed only under fasttok/policy/, fasttok/runtime/, cli/)",
    ]


# A package that is "not installed": every import of it (or a submodule) fails as a missing module would.
BLOCKER = """
import sys
class _Blocked:
    def __init__(self, names): self.names = names
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in self.names:
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None
sys.meta_path.insert(0, _Blocked({names!r}))
"""


def _run_blocked(names: set[str], code: str) -> subprocess.CompletedProcess:
    script = BLOCKER.replace("{names!r}", repr(sorted(names))) + code
    return subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=ENV, cwd=ROOT,
                          timeout=180)


CHECK_MISSING = """
from fasttok.errors import MissingExtraError
try:
    {stmt}
except MissingExtraError as exc:
    print("MISSING:", exc, "|", exc.hint)
else:
    print("IMPORTED")
"""


@pytest.mark.parametrize("stmt", [
    "from fasttok.policy import Policy",
    "import fasttok.policy.model",
    "import fasttok.policy.decode",
    "import fasttok.policy.train",
    "import fasttok.policy.constraints_jax",
])
def test_policy_without_jax_is_one_missing_extra_error(stmt: str):
    proc = _run_blocked({"jax", "jaxlib", "flax", "optax", "orbax"},
                        "import fasttok.policy\n" + CHECK_MISSING.replace("{stmt}", stmt))
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().startswith("MISSING: this needs the 'policy' extra ("), proc.stdout
    assert "pip install 'fasttok[policy]'" in proc.stdout


def test_sim_without_mujoco_is_one_missing_extra_error():
    proc = _run_blocked({"mujoco", "metaworld"},
                        "import fasttok.sim.env\n" + CHECK_MISSING.replace("{stmt}", "fasttok.sim.env.SimTask('reach')"))
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip().startswith("MISSING: this needs the 'sim' extra ("), proc.stdout
    assert "pip install 'fasttok[sim]'" in proc.stdout


def test_cli_eval_without_mujoco_is_one_line_exit_2():
    """``fasttok eval`` without the sim extra: exit 2 and one ``fasttok: error:`` line, no traceback."""
    proc = _run_blocked({"mujoco", "metaworld"}, "import sys\nfrom fasttok_cli.app import main\n"
                        "sys.exit(main(['eval', 'expert', '--tasks', 'reach', '--episodes', '1']))\n")
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert any(ln.startswith("fasttok: error: this needs the 'sim' extra") for ln in lines), proc.stderr
    assert "Traceback" not in proc.stderr
