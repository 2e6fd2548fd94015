"""Session fixtures shared by the test modules.

Heavy packages are imported inside the fixtures: the runtime-only CI job runs
tests/observers, tests/sim and tests/architecture with numpy alone.
"""

from __future__ import annotations

import json
import os

import pytest


@pytest.fixture(scope="session", autouse=True)
def _private_cache(tmp_path_factory):
    """Compiled model libraries go to a per-session directory unless one is set."""
    if "LOADWATCH_CACHE_DIR" not in os.environ:
        os.environ["LOADWATCH_CACHE_DIR"] = str(tmp_path_factory.mktemp("model-cache"))
    yield


@pytest.fixture(scope="session")
def paper_design():
    """The paper-2dof synthesis result (Python API)."""
    from design.spec import load_spec
    from design.synthesis.solve import synthesize

    return synthesize(load_spec(example="paper-2dof"), workers=2)


@pytest.fixture(scope="session")
def cli_runs(tmp_path_factory):
    """``loadwatch synthesize`` then ``loadwatch validate`` per example, as a user runs them.

    Returns ``{example: (synthesize exit code, validate exit code, out dir, sim.json)}``.
    """
    from design.cli import main

    runs = {}
    for name in ("paper-2dof", "paper-2dof-vertical-mass"):
        out = tmp_path_factory.mktemp(name)
        syn = main(["synthesize", "--example", name, "--out", str(out), "--quiet", "--workers", "2"])
        val = main(["validate", "--example", name, "--out", str(out), "--quiet"])
        runs[name] = (syn, val, out, json.loads((out / "sim.json").read_text()))
    return runs
