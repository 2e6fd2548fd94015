"""The C export (``loadwatch export-c``) and the compiled closed loop.

The exported observer is compiled with the system C compiler and stepped on
the same samples as the numpy runtime inside one closed-loop run; the
compiled closed loop is compared with the Python loop run by run.  Both are
second routes to quantities the numpy code computes, so the references are
independent of the code under test.
"""

from __future__ import annotations

import json
import shutil
import subprocess
from dataclasses import replace

import equivalence as eq  # tests/observers, on the test path (pyproject)
import numpy as np
import pytest

from design.assembly.monitors import build_monitors
from design.assembly.plant import build_compiled_loop, build_controller, build_numeric_models
from design.assembly.scenarios import build_scenario
from design.cli import main
from design.codegen.c_export import observer_sources
from design.model.native import compile_library
from design.spec import load_spec
from observers import ThresholdCells, load_gains, verify_gains
from observers.gains import MONITOR_NAMES
from observers.native import NativeMonitor
from sim.closed_loop import run_closed_loop
from sim.metrics import evaluate_monitor
from sim.trajectory import JointProfile, Phase, PhaseTrajectory

EXAMPLES = ["paper-2dof", "paper-2dof-vertical-mass"]

needs_cc = pytest.mark.skipif(shutil.which("cc") is None, reason="no system C compiler (cc)")


def _gains(cli_runs, example):
    syn, _, out, _ = cli_runs[example]
    assert syn == 0
    return load_gains(out / "gains.json")


def _scenario(spec, name):
    return build_scenario(spec, next(s for s in spec.simulation.scenarios if s.name == name))


@needs_cc
def test_exported_c_compiles_cleanly_with_strict_warnings(cli_runs, tmp_path):
    """observer.c is plain C99: -Wall -Wextra -pedantic -Werror compiles it."""
    _, _, out, _ = cli_runs["paper-2dof"]
    dest = tmp_path / "c"
    assert main(["export-c", str(out), "--out", str(dest)]) == 0
    assert sorted(p.name for p in dest.iterdir()) == ["observer.c", "observer.h"]
    proc = subprocess.run(
        ["cc", "-std=c99", "-Wall", "-Wextra", "-pedantic", "-Werror", "-c",
         str(dest / "observer.c"), "-o", str(tmp_path / "observer.o")],
        capture_output=True, text=True, check=False,
    )
    assert proc.returncode == 0, proc.stderr
    header = (dest / "observer.h").read_text()
    gains = load_gains(out / "gains.json")
    assert gains["spec_sha256"] in header
    assert f"#define LW_N_CELLS {len(gains['cells'])}" in header


def test_export_c_without_gains_is_a_usage_error(tmp_path, capsys):
    dest = tmp_path / "c"
    assert main(["export-c", str(tmp_path), "--out", str(dest)]) == 2
    err = capsys.readouterr().err
    assert "gains.json" in err and "loadwatch synthesize" in err
    assert "Traceback" not in err
    assert not dest.exists()


def test_export_c_refuses_a_corrupted_gains_file(cli_runs, tmp_path, capsys):
    _, _, out, _ = cli_runs["paper-2dof"]
    bad = json.loads((out / "gains.json").read_text())
    bad["schema_version"] = 999
    (tmp_path / "gains.json").write_text(json.dumps(bad))
    dest = tmp_path / "c"
    assert main(["export-c", str(tmp_path), "--out", str(dest)]) != 0
    err = capsys.readouterr().err
    assert "schema_version" in err and "Traceback" not in err
    assert not dest.exists()


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("spec_name", "arm */ int lw_injected; /* more"),
        ("spec_name", "arm\n#define lw_injected 1"),
        ("spec_name", ""),
        ("spec_sha256", 'abc"; int lw_injected; static const char *x = "'),
        ("spec_sha256", "A" * 64),
        ("spec_sha256", None),
    ],
)
def test_gains_file_text_never_becomes_c_code(cli_runs, tmp_path, capsys, field, value):
    _, _, out, _ = cli_runs["paper-2dof"]
    gains = json.loads((out / "gains.json").read_text())
    gains[field] = value
    (tmp_path / "gains.json").write_text(json.dumps(gains))
    dest = tmp_path / "c"
    assert main(["export-c", str(tmp_path), "--out", str(dest)]) == 2
    err = capsys.readouterr().err
    assert f"{field}: got " in err and "Traceback" not in err
    assert not dest.exists()


@needs_cc
def test_exported_c_defines_only_its_own_symbols(cli_runs, tmp_path):
    """Every external symbol of the compiled observer is one of the export's (``lw_`` names)."""
    _, _, out, _ = cli_runs["paper-2dof"]
    dest = tmp_path / "c"
    assert main(["export-c", str(out), "--out", str(dest)]) == 0
    obj = tmp_path / "observer.o"
    subprocess.run(["cc", "-std=c99", "-O2", "-c", str(dest / "observer.c"), "-o", str(obj)],
                   check=True, capture_output=True)
    nm = subprocess.run(["nm", "-g", "--defined-only", str(obj)], check=True, capture_output=True,
                        text=True).stdout
    symbols = [line.split()[-1] for line in nm.splitlines() if line.strip()]
    assert symbols and all(sym.startswith("lw_") for sym in symbols), symbols
    assert "lw_injected" not in symbols


@needs_cc
@pytest.mark.slow
@pytest.mark.parametrize("example", EXAMPLES)
def test_c_observer_reproduces_the_numpy_runtime(cli_runs, example):
    """DOB, PI, momentum and Kalman monitors in C stepped on the same samples as numpy ones.

    Both examples: paper-2dof uses constant thresholds, the vertical one the
    state-dependent envelope.  Estimates and thresholds agree to 1e-12 of
    their scale over the 15 s overload run; every alarm, status and incident
    is identical.
    """
    spec = load_spec(example=example)
    gains = _gains(cli_runs, example)
    lib = compile_library(observer_sources(gains), "lw_observer_test")
    models = build_numeric_models(spec)
    native = [NativeMonitor(str(lib), kind, spec.n_joints, name=f"c-{kind}")
              for kind in ("dob", "pi", "momentum", "kalman")]
    monitors = [*build_monitors(spec, gains), *native]
    kinds = ["dob", "pi", "momentum", "kalman"]
    assert [m.name for m in monitors] == kinds + [f"c-{k}" for k in kinds]
    res = run_closed_loop(models.plant, build_controller(spec, "pid", models.terms), monitors,
                          _scenario(spec, "paper-overloads"))
    for name in kinds:
        ref = res.monitors[name]
        _assert_same_monitor(ref, res.monitors[f"c-{name}"])
        # The run exercises what is being compared: alarms rise, the band
        # holds, and at times every joint is in it (the empty pattern's cells).
        assert ref.alarm.any() and (~ref.observable).any() and (~ref.observable.any(axis=1)).any()


def _with_learned_scales(gains, seed):
    """The gains file with learned scales drawn in [0.5, 2], one per threshold cell."""
    table = verify_gains(gains)
    cells = ThresholdCells(table.config_breakpoints, table.speed_breakpoints)
    rng = np.random.default_rng(seed)
    section = eq.learned_section([cells.count(j) for j in range(table.n)],
                                 lambda c: rng.uniform(0.5, 2.0, c).tolist())
    return {**gains, "learned_thresholds": section}


def _assert_same_monitor(ref, got):
    """A compiled monitor's log against numpy's: estimates and limits to 1e-12 of their
    scale, alarms, observability and incidents identical."""
    scale = max(1.0, float(np.abs(ref.estimate).max()))
    assert np.abs(got.estimate - ref.estimate).max() <= 1e-12 * scale
    assert np.abs(got.limit - ref.limit).max() <= 1e-12 * max(1.0, float(ref.limit.max()))
    assert np.array_equal(got.alarm, ref.alarm)
    assert np.array_equal(got.observable, ref.observable)
    assert np.array_equal(got.incident, ref.incident)


@needs_cc
@pytest.mark.slow
@pytest.mark.parametrize(("example", "controller"), [("paper-2dof", "pd"),
                                                     ("paper-2dof-vertical-mass", "pid")])
def test_learned_threshold_scales_run_alike_in_c_numpy_and_the_compiled_loop(cli_runs, tmp_path,
                                                                             example, controller):
    """A gains file with learned scales: the C monitors and the compiled loop reproduce numpy.

    The numpy monitors of the same file without the scales run beside them:
    the estimates are theirs, and every limit is theirs times the scale of
    the cell :class:`observers.ThresholdCells` puts the measured sample in
    (exactly: the same product).  The run crosses cells of every joint, so
    the limits differ from the rule's.
    """
    spec = load_spec(example=example)
    plain = _gains(cli_runs, example)
    gains = _with_learned_scales(plain, seed=29)
    table = verify_gains(gains)
    sources = observer_sources(gains)
    assert "#define LW_LEARNED 1" in sources["observer.c"]
    assert "#define LW_LEARNED 0" in observer_sources(plain)["observer.c"]
    for name, text in sources.items():
        (tmp_path / name).write_text(text)
    proc = subprocess.run(["cc", "-std=c99", "-Wall", "-Wextra", "-pedantic", "-Werror", "-c",
                           str(tmp_path / "observer.c"), "-o", str(tmp_path / "observer.o")],
                          capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr
    lib = compile_library(sources, "lw_observer_learned_test")
    models = build_numeric_models(spec)
    ctrl = build_controller(spec, controller, models.terms)
    scen = _scenario(spec, "paper-overloads")
    rule = build_monitors(spec, plain)
    for m in rule:
        m.name = f"rule-{m.name}"
    native = [NativeMonitor(str(lib), kind, spec.n_joints, name=f"c-{kind}")
              for kind in MONITOR_NAMES]
    assert all("q" in m.fields for m in native)
    ref = run_closed_loop(models.plant, ctrl, [*build_monitors(spec, gains), *native, *rule], scen)
    cells = ThresholdCells(table.config_breakpoints, table.speed_breakpoints).locate_all(
        ref.q + ref.signals["q_noise"], ref.qd + ref.signals["qd_noise"])
    for j in range(spec.n_joints):
        assert len(np.unique(cells[:, j])) > 1, j
    for name in MONITOR_NAMES:
        mine, base = ref.monitors[name], ref.monitors[f"rule-{name}"]
        _assert_same_monitor(mine, ref.monitors[f"c-{name}"])
        assert np.array_equal(mine.estimate, base.estimate)
        factors = np.array(table.learned_scales[name])  # (joints, cells)
        expected = np.take_along_axis(factors.T, cells, axis=0) * base.limit
        assert np.array_equal(mine.limit, expected)
        assert np.mean(mine.limit != base.limit) > 0.99
        assert mine.alarm.any()
    # The compiled closed loop, against the Python loop on the same file.
    loop = build_compiled_loop(spec, gains)
    assert loop is not None
    run = loop.run(scen, (ctrl.kp, ctrl.kd, ctrl.ki if controller == "pid" else None))
    assert np.abs(run.q - ref.q).max() <= 1e-10
    for name in MONITOR_NAMES:
        r, g = ref.monitors[name], run.monitors[name]
        assert np.abs(g.estimate - r.estimate).max() <= 1e-8
        assert np.abs(g.limit - r.limit).max() <= 1e-8 * max(1.0, float(r.limit.max()))
        assert np.array_equal(g.alarm, r.alarm)
        assert np.array_equal(g.incident, r.incident)
        assert np.array_equal(g.observable, r.observable)


@needs_cc
def test_native_monitor_refuses_a_library_for_another_arm(cli_runs):
    gains = _gains(cli_runs, "paper-2dof")
    lib = compile_library(observer_sources(gains), "lw_observer_test")
    with pytest.raises(ValueError, match="another number of joints"):
        NativeMonitor(str(lib), "pi", 3)
    with pytest.raises(ValueError, match="kind"):
        NativeMonitor(str(lib), "particle", 2)


@needs_cc
@pytest.mark.slow
@pytest.mark.parametrize(("example", "scenario", "controller"), [
    ("paper-2dof", "paper-overloads", "pd"),
    ("paper-2dof-vertical-mass", "paper-overloads", "pid"),
])
def test_compiled_loop_equals_the_python_loop(cli_runs, example, scenario, controller):
    """The one-call compiled loop against :func:`run_closed_loop` on the same scenario."""
    spec = load_spec(example=example)
    gains = _gains(cli_runs, example)
    models = build_numeric_models(spec)
    ctrl = build_controller(spec, controller, models.terms)
    scen = _scenario(spec, scenario)
    ref = run_closed_loop(models.plant, ctrl, build_monitors(spec, gains), scen)
    loop = build_compiled_loop(spec, gains)
    assert loop is not None
    got = loop.run(scen, (ctrl.kp, ctrl.kd, ctrl.ki if controller == "pid" else None))
    # Same arithmetic in the same order; only the C compiler's contraction and
    # libm may differ in the last bits, and the loop feeds them back.
    assert np.abs(got.q - ref.q).max() <= 1e-10
    assert np.abs(got.qd - ref.qd).max() <= 1e-9
    assert np.abs(got.tau_F - ref.tau_F).max() <= 1e-6
    for name in ("dob", "pi", "momentum", "kalman"):
        r, g = ref.monitors[name], got.monitors[name]
        assert np.abs(g.estimate - r.estimate).max() <= 1e-8
        assert np.array_equal(g.alarm, r.alarm)
        assert np.array_equal(g.incident, r.incident)
        assert np.array_equal(g.observable, r.observable)
        assert np.array_equal(g.rejected, r.rejected) and not r.rejected.any()
    for name in ("pi", "kalman"):
        assert np.array_equal(got.monitors[name].certified, ref.monitors[name].certified)
    assert ref.monitors["dob"].certified is None and got.monitors["dob"].certified is None
    # A perturbed plant through the parameter vector moves the result.
    perturbed = loop.run(scen, (ctrl.kp, ctrl.kd, ctrl.ki if controller == "pid" else None),
                         parameters=loop.default_parameters * 1.05)
    assert np.abs(perturbed.q - got.q).max() > 1e-6


def test_both_loops_log_when_the_pi_observer_leaves_its_certified_cells(cli_runs):
    """Joint 1 driven to 1.8 rad/s, over the last speed breakpoint (1.5 rad/s) of paper-2dof.

    Above 1.5 rad/s (plus the 2 % hysteresis of the last cell's width) no gain
    is certified; the share of samples logged uncertified must match the time
    the measured speed spends there, in the Python and the compiled loop alike.
    """
    spec = load_spec(example="paper-2dof")
    gains = _gains(cli_runs, "paper-2dof")
    models = build_numeric_models(spec)
    ctrl = build_controller(spec, "pd", models.terms)
    base = _scenario(spec, "healthy")
    fast = PhaseTrajectory([JointProfile(0.0, (Phase(0.5, 0.0), Phase(1.5, 1.8), Phase(2.0, 1.8),
                                               Phase(1.0, 0.0))),
                            JointProfile(0.5, (Phase(1.0, 0.6),))])
    scen = replace(base, trajectory=fast, duration_s=5.0)
    ref = run_closed_loop(models.plant, ctrl, build_monitors(spec, gains), scen)
    loop = build_compiled_loop(spec, gains)
    assert loop is not None
    got = loop.run(scen, (ctrl.kp, ctrl.kd, None))
    assert np.array_equal(got.monitors["pi"].certified, ref.monitors["pi"].certified)
    top = 1.5 + 0.02 * (1.5 - 0.5)  # the last cell [0.5, 1.5] widened by its hysteresis
    measured = np.abs(ref.qd[:, 0] + ref.signals["qd_noise"][:, 0])
    expected = float(np.mean(measured > top))
    fraction = evaluate_monitor(ref, "pi", recovery_s=0.5)["uncertified_fraction"]
    assert 0.2 < expected < 0.6
    # The cell lookup keeps its cell while inside the widened bounds: a few samples either way.
    assert fraction == pytest.approx(expected, abs=0.01)
    assert evaluate_monitor(ref, "dob", recovery_s=0.5)["uncertified_fraction"] is None


@needs_cc
def test_generated_code_a_compiler_rejects_is_an_error_not_a_fallback(tmp_path, monkeypatch):
    """A working compiler that rejects the generated sources is a defect of the
    generator (GeneratedCodeError, exit 4), never silently the slow loop; only a
    compiler that cannot build even an empty library means 'no compiler'."""
    from design.errors import CompilerUnavailable, GeneratedCodeError

    monkeypatch.setenv("LOADWATCH_CACHE_DIR", str(tmp_path / "cache"))
    broken = {"a.c": "static int f(void) { return 0; }\nstatic int f(void) { return 1; }\n"}
    with pytest.raises(GeneratedCodeError, match="redefinition of"):
        compile_library(broken, "lw_broken")
    monkeypatch.setenv("CC", "false")  # runs, and fails on everything
    with pytest.raises(CompilerUnavailable, match="cannot build a shared library"):
        compile_library(broken, "lw_broken")
