"""The stages of ``design`` import only the stages below them, and nothing imports in a circle.

``design`` is cut into one subpackage per pipeline stage (see its package
docstring).  The table :data:`ALLOWED` is the architecture: which stages,
runtime packages and third-party libraries each stage may import.  Every
import statement of every module counts -- at module level, inside functions
and under ``TYPE_CHECKING`` alike -- because each one is a dependency a
reader has to follow.  The checker is run on the project and, to show that
it can fail, on copies of the tree with a deliberately wrong import.
"""

from __future__ import annotations

import ast
import graphlib
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PROJECT = ("design", "observers", "sim")

# Stages of ``design`` (top-level modules stand for themselves), bottom up.
FOUNDATION = {"design", "design.errors", "design.records", "design.workers"}
STAGES = ("foundation", "spec", "model", "codegen", "assembly", "synthesis", "report", "logs",
          "identification", "validation", "pipeline", "cli")
# What each stage may import besides itself and the standard library.
ALLOWED: dict[str, set[str]] = {
    "foundation": {"numpy", "distributed"},  # design.workers: the optional Dask client
    "spec": {"foundation", "yaml", "pydantic", "pydantic_core", "annotated_types", "numpy"},
    "model": {"foundation", "spec", "sim", "numpy", "casadi", "adam"},
    "codegen": {"foundation", "observers", "numpy", "jinja2"},
    "assembly": {"foundation", "spec", "model", "codegen", "observers", "sim", "numpy"},
    "synthesis": {"foundation", "spec", "model", "assembly", "observers", "numpy", "scipy",
                  "cvxpy", "clarabel", "threadpoolctl", "control"},
    "report": {"foundation", "numpy", "matplotlib", "jinja2", "markupsafe"},
    "logs": {"foundation", "sim", "numpy", "pyarrow", "rosbags"},
    "identification": {"foundation", "spec", "model", "logs", "report", "numpy", "scipy", "casadi",
                       "yaml"},
    "validation": {"foundation", "spec", "model", "assembly", "report", "logs", "observers", "sim",
                   "numpy", "threadpoolctl", "distributed", "tqdm"},
    "pipeline": {"foundation", "spec", "synthesis", "identification", "validation", "report",
                 "observers", "tqdm"},
    "cli": {"foundation", "spec", "codegen", "report", "pipeline", "observers"},
}


@dataclass(frozen=True)
class Import:
    """One import statement: who imports what, where."""

    module: str
    target: str  # a project module, or the top-level name of another package
    line: int


def module_name(root: Path, path: Path) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def project_modules(root: Path) -> dict[str, Path]:
    return {module_name(root, p): p for pkg in PROJECT for p in sorted((root / pkg).rglob("*.py"))}


def imports(root: Path) -> list[Import]:
    """Every import of every project module, resolved to project modules where it names one."""
    modules = project_modules(root)
    found: list[Import] = []
    for name, path in modules.items():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        package = name if path.name == "__init__.py" else name.rpartition(".")[0]
        for node in ast.walk(tree):
            targets: list[str] = []
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                    base = ".".join(anchor + ([base] if base else []))
                # ``from pkg import mod`` depends on the submodule itself.
                subs = [f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in modules]
                targets = subs if len(subs) == len(node.names) else [base, *subs]
            for target in targets:
                while target not in modules and "." in target:
                    target = target.rpartition(".")[0]
                if target in modules or target.split(".")[0] not in PROJECT:
                    found.append(Import(name, target, node.lineno))
    return found


def stage_of(module: str) -> str:
    """The stage (or runtime package, or third-party root) a module belongs to."""
    if module in FOUNDATION:
        return "foundation"
    parts = module.split(".")
    if parts[0] != "design":
        return parts[0]
    return parts[1]


def violations(root: Path) -> list[str]:
    """Wrong-direction imports and import cycles, as readable lines (empty when all is well)."""
    problems: list[str] = []
    modules = project_modules(root)
    for name in modules:
        if name.startswith("design") and stage_of(name) not in ALLOWED:
            problems.append(f"{name}: not in a known stage; add it to the table in this test")
    graph: dict[str, set[str]] = {name: set() for name in modules}
    stage_graph: dict[str, set[str]] = {}
    for imp in imports(root):
        if imp.target.split(".")[0] in sys.stdlib_module_names:
            continue
        if imp.target in modules and imp.target != imp.module:
            # A package's own submodules are its parts, not its dependencies.
            if not imp.module.startswith(imp.target + "."):
                graph[imp.module].add(imp.target)
        if not imp.module.startswith("design"):
            continue
        src, dst = stage_of(imp.module), stage_of(imp.target)
        if src == dst:
            continue
        stage_graph.setdefault(src, set()).add(dst)
        if dst not in ALLOWED.get(src, set()):
            problems.append(f"{imp.module} (line {imp.line}) imports {imp.target}: "
                            f"stage {src!r} may not import {dst!r}")
    for graph_, what in ((graph, "modules"), (stage_graph, "stages")):
        try:
            graphlib.TopologicalSorter(graph_).prepare()
        except graphlib.CycleError as exc:
            problems.append(f"import cycle between {what}: {' -> '.join(exc.args[1])}")
    return problems


# ------------------------------------------------------------------ the project
def test_the_table_lists_every_stage_and_is_acyclic():
    assert set(ALLOWED) == set(STAGES)
    on_stages = {s: ALLOWED[s] & set(STAGES) for s in STAGES}
    order = list(graphlib.TopologicalSorter(on_stages).static_order())
    assert order.index("spec") < order.index("synthesis") < order.index("pipeline")
    # Each stage may import only stages listed before it in STAGES (bottom up).
    for s in STAGES:
        assert all(STAGES.index(d) < STAGES.index(s) for d in on_stages[s]), s


def test_every_design_module_is_in_a_stage_package():
    names = [n for n in project_modules(ROOT) if n.startswith("design")]
    assert len(names) > 20
    top = sorted(n for n in names if n.count(".") == 1 and stage_of(n) not in
                 ("pipeline", "cli", "foundation"))
    packages = sorted(n for n in names
                      if n.count(".") == 1 and (ROOT / n.replace(".", "/")).is_dir())
    assert top == packages, "a module directly in design/ that is no stage"
    for pkg in packages:
        init = ROOT / pkg.replace(".", "/") / "__init__.py"
        doc = ast.get_docstring(ast.parse(init.read_text()))
        assert doc and "May import:" in doc, f"{pkg}/__init__.py says what it owns and may import"


def test_design_imports_follow_the_stages_and_have_no_cycles():
    assert violations(ROOT) == []


def test_imports_are_found_inside_functions_and_under_type_checking():
    found = {(i.module, i.target) for i in imports(ROOT)}
    # verify.py imports its annotation types only under TYPE_CHECKING.
    assert ("design.synthesis.verify", "design.synthesis.cells") in found
    # the CLI imports the pipeline inside its command functions.
    assert ("design.cli", "design.pipeline") in found
    assert ("design.assembly.plant", "design.codegen.c_export") in found


# ------------------------------------------------- the checker can fail
def _tree_copy(tmp_path: Path) -> Path:
    for pkg in PROJECT:
        shutil.copytree(ROOT / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    return tmp_path


def _append(path: Path, text: str) -> None:
    path.write_text(path.read_text(encoding="utf-8") + "\n" + text + "\n", encoding="utf-8")


@pytest.mark.parametrize(
    ("module", "statement", "expected"),
    [
        pytest.param("design/spec/loading.py", "from design.validation import campaign",
                     "stage 'spec' may not import 'validation'", id="spec-imports-validation"),
        pytest.param("design/model/arm.py", "import cvxpy",
                     "stage 'model' may not import 'cvxpy'", id="solver-in-the-model"),
        pytest.param("design/report/render.py",
                     "def _late():\n    from design.synthesis.lmi import LMIData",
                     "stage 'report' may not import 'synthesis'", id="lazy-import-in-a-function"),
        pytest.param("design/synthesis/lpv.py",
                     "if TYPE_CHECKING:\n    from design.pipeline import run_all",
                     "stage 'synthesis' may not import 'pipeline'", id="type-checking-import"),
        pytest.param("design/codegen/c_export.py", "from design.spec import load_spec",
                     "stage 'codegen' may not import 'spec'", id="codegen-reads-the-spec"),
    ],
)
def test_a_wrong_direction_import_is_reported(tmp_path, module, statement, expected):
    root = _tree_copy(tmp_path)
    assert violations(root) == []
    _append(root / module, statement)
    found = violations(root)
    assert any(expected in line for line in found), found


def test_a_cycle_inside_a_stage_is_reported(tmp_path):
    root = _tree_copy(tmp_path)
    # lpv imports partition; partition importing lpv closes a circle within synthesis.
    _append(root / "design/synthesis/partition.py", "from design.synthesis.lpv import LPVData")
    found = violations(root)
    assert any(line.startswith("import cycle between modules:") and "design.synthesis.lpv" in line
               and "design.synthesis.partition" in line for line in found), found


def test_a_module_outside_the_stages_is_reported(tmp_path):
    root = _tree_copy(tmp_path)
    (root / "design" / "helpers.py").write_text("import numpy\n")
    expected = "design.helpers: not in a known stage; add it to the table in this test"
    assert expected in violations(root)


# ------------------------------------------------- what importing loads
def _loaded(module: str, candidates: list[str]) -> list[str]:
    code = (f"import sys, {module}; print(','.join(m for m in {candidates!r} if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT,
                         check=True)
    return [m for m in out.stdout.strip().split(",") if m]


@pytest.mark.parametrize(
    ("module", "absent"),
    [
        # ``loadwatch check`` reads a spec without loading a solver, CAS or plotting.
        ("design.spec", ["casadi", "cvxpy", "clarabel", "matplotlib", "scipy"]),
        # The verification is independent of the solver that found the gains.
        ("design.synthesis.verify", ["cvxpy", "clarabel", "casadi"]),
        # The report renders records; it needs no model and no solver.
        ("design.report.render", ["casadi", "cvxpy", "clarabel"]),
    ],
)
def test_importing_a_stage_loads_only_what_it_needs(module, absent):
    pytest.importorskip("casadi")  # the runtime-only job has none of the design stack
    assert _loaded(module, absent) == []
