"""The layering is enforced here: observers <- sim <- design.

``observers`` ships to a robot: standard library and numpy only.  ``sim`` adds
``observers`` and never sees a symbolic model or a solver.  Checked twice: by
reading every import statement, and by importing the packages in a fresh
interpreter (which also catches imports done lazily inside functions that
run at import time).
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
ALLOWED = {
    "observers": {"numpy", "observers"},
    "sim": {"numpy", "observers", "sim"},
}
HEAVY = ["casadi", "cvxpy", "clarabel", "scipy", "yaml", "matplotlib", "design"]


def _imported_roots(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    roots: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            roots |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            roots.add(node.module.split(".")[0])
    return roots


@pytest.mark.parametrize("package", sorted(ALLOWED))
def test_static_imports_stay_inside_the_layer(package):
    offenders = {}
    files = sorted((ROOT / package).rglob("*.py"))
    assert files, f"no sources found for {package}"
    for path in files:
        extra = _imported_roots(path) - ALLOWED[package] - set(sys.stdlib_module_names)
        if extra:
            offenders[str(path.relative_to(ROOT))] = sorted(extra)
    assert offenders == {}


def test_runtime_import_pulls_in_no_heavy_package():
    code = (
        "import sys, observers, sim, sim.closed_loop, sim.metrics, sim.native, sim.recording,"
        " sim.trajectory;"
        f"heavy = [m for m in {HEAVY!r} if m in sys.modules];"
        "print(','.join(heavy))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True
    )
    assert out.stdout.strip() == ""
