"""The workspace design (``scheduling.structure: workspace``): one gain for every state.

The bounds it certifies against (noise input, turning rate of the torque
coordinates, inertia norm) are checked here against Pinocchio's mass matrix
at random states -- a second rigid-body code, with the turning rate by finite
differences along random admissible motions rather than the formula the
design used; the gain's isotropic structure and its LMI certificate are
re-checked from the exported numbers; the gains file is refused when it
claims more than a workspace design has.
"""

from __future__ import annotations

import copy
import importlib.metadata
import json
import shutil
import subprocess

import numpy as np
import pytest
from robot_data import HAVE_ROBOTS, needs_robots
from specs import workspace_mapping

from design.cli import main
from design.codegen.c_export import observer_sources
from design.errors import SpecError
from design.spec import load_spec, spec_from_mapping
from design.synthesis.export import write_design
from design.synthesis.lmi import chain_matrices
from design.synthesis.solve import synthesize
from observers import ArtifactError, load_gains, verify_gains

needs_cc = pytest.mark.skipif(shutil.which("cc") is None, reason="no system C compiler (cc)")


@pytest.fixture(scope="module")
def panda():
    if not HAVE_ROBOTS:
        pytest.skip("example-robot-data is not installed")
    spec = load_spec(example="panda")
    return spec, synthesize(spec)


@needs_robots
def test_the_panda_gain_is_one_verified_isotropic_gain(panda):
    spec, result = panda
    assert len(result.cells) == 1 and result.unique_problems == 1
    d = result.cells[0]
    assert d.status == "verified", d.diagnosis
    n = spec.n_joints
    # L~ = l (x) I_n: the same correction per joint in torque coordinates.
    l_small = d.gain[::n, ::n]
    assert l_small.shape == (3, 2)
    assert np.allclose(d.gain, np.kron(l_small, np.eye(n)), rtol=0, atol=1e-9 * np.abs(d.gain).max())
    # The error poles of the continuous chain lie in the spec's region.
    A, _, C, _ = chain_matrices(n)
    poles = np.linalg.eigvals(A - d.gain @ C)
    assert np.all(poles.real <= -spec.lmi.decay_rate_rad_s * (1 - 1e-6))
    r = spec.lmi.pole_disk_radius_rad_s
    assert np.all(np.abs(poles + r) < r)
    v = d.verification
    assert all(x <= -0.5 * spec.lmi.margin for x in v["lmi_max_eig"].values())
    assert v["contraction_with_rate"] < 1.0 and v["spectral_radius_interior_max"] < 1.0
    # The sampled turning rate stays under the bound, which is not vacuous.
    assert 0.2 * d.polytope.rate_bound < v["turning_rate_sampled_max_1_s"] < d.polytope.rate_bound


@needs_robots
def test_workspace_bounds_hold_at_pinocchio_states(panda):
    """Noise input, inertia norm and turning rate at 300 random states, from Pinocchio's CRBA."""
    pin = pytest.importorskip("pinocchio")
    spec, result = panda
    d = result.cells[0]
    poly, ws = d.polytope, result.lpv
    n = spec.n_joints
    reduced, _ = spec.robot.reduced()
    model = pin.buildModelFromXML(reduced.text)
    # The observers' model: rotational inertias 5 % low (controller.mismatch), masses exact.
    scale = 1 + spec.controller.mismatch.inertia
    for i in range(1, model.njoints):
        body = model.inertias[i]
        model.inertias[i] = pin.Inertia(body.mass, body.lever, body.inertia * scale)
    data = model.createData()
    armature = np.diag(spec.robot.armature_kg_m2)

    def inertia(q):
        H = pin.crba(model, data, q).copy()
        return np.triu(H) + np.triu(H, 1).T + armature

    rng = np.random.default_rng(12)
    top = ws.top_speed_rad_s
    worst = {"noise": 0.0, "inertia": 0.0, "rate": 0.0}
    h = 1e-7
    for _ in range(300):
        q = rng.uniform(ws.position_lower_rad, ws.position_upper_rad)
        v = rng.uniform(-1.0, 1.0, n) * top
        H = inertia(q)
        F = ws.scheduled_gain_magnitude() * np.sign(v)
        M = np.linalg.solve(H, np.diag(F))
        M_next = np.linalg.solve(inertia(q + h * v), np.diag(F))
        worst["rate"] = max(worst["rate"], np.linalg.norm((M_next - M) / h @ np.linalg.inv(M), 2))
        worst["noise"] = max(worst["noise"], np.linalg.norm(np.linalg.solve(H, np.diag(poly.nu)), 2))
        worst["inertia"] = max(worst["inertia"], np.linalg.norm(H, 2))
    bounds = {"noise": poly.noise_gain, "inertia": 1.0 / poly.theta[0], "rate": poly.rate_bound}
    for key, bound in bounds.items():
        assert worst[key] <= bound, key
        # Sampled maxima times 1.1 (the noise and inertia norms) are tight; the rate
        # bound sums the joints' turning terms and sits within 3x of random motions.
        assert worst[key] >= bound / (3.0 if key == "rate" else 1.25), (key, worst[key], bound)


@needs_robots
def test_the_workspace_gains_file_verifies_and_refuses_what_it_cannot_be(panda, tmp_path):
    spec, result = panda
    write_design(result, tmp_path)
    gains = load_gains(tmp_path / "gains.json")
    table = verify_gains(gains)
    assert table.structure == "workspace" and len(table.cells) == 1 and table.config_breakpoints == ()
    record = json.loads((tmp_path / "design.json").read_text())
    covered = record["workspace"]["covered_set"]
    assert len(covered["positions_rad"]) == spec.n_joints
    assert covered["speeds_rad_s"] == [a.breakpoints_rad_s[-1] for a in spec.scheduling.speed]

    def refused(edit, match):
        bad = copy.deepcopy(gains)
        edit(bad)
        with pytest.raises(ArtifactError, match=match):
            verify_gains(bad)

    refused(lambda g: g["partition"]["configuration"].append(
        {"joint": 2, "breakpoints_rad": [-1.0, 1.0]}), "partition.configuration")
    refused(lambda g: g["partition"]["speed"][0]["breakpoints_rad_s"].append(0.9),
            r"partition.speed\[0\].breakpoints_rad_s")
    refused(lambda g: g["cells"][0]["speed"][2].update(sign=-1), "one cell of a workspace design")
    refused(lambda g: g["partition"].update(structure="anywhere"), "partition.structure")
    # The position box the runtime's in_range checks is the covered set's, and only a real box.
    assert [list(r) for r in table.position_ranges] == covered["positions_rad"]
    refused(lambda g: g["partition"].pop("positions_rad"), "partition.positions_rad: missing")
    refused(lambda g: g["partition"]["positions_rad"].pop(), "partition.positions_rad")
    refused(lambda g: g["partition"]["positions_rad"][3].reverse(), r"partition.positions_rad\[3\]")
    refused(lambda g: g["partition"]["positions_rad"][0].__setitem__(1, 7.0),
            r"partition.positions_rad\[0\].*at most a full turn")


@needs_robots
@needs_cc
def test_the_c_observer_runs_the_workspace_gain_like_numpy(panda, tmp_path):
    """observer.c compiles with strict warnings and steps like the numpy PI monitor."""
    from design.assembly.monitors import build_monitors
    from design.model.native import compile_library
    from observers import ControllerSample
    from observers.native import NativeMonitor

    spec, result = panda
    write_design(result, tmp_path)
    gains = load_gains(tmp_path / "gains.json")
    sources = observer_sources(gains)
    (tmp_path / "observer.c").write_text(sources["observer.c"])
    (tmp_path / "observer.h").write_text(sources["observer.h"])
    proc = subprocess.run(["cc", "-std=c99", "-Wall", "-Wextra", "-pedantic", "-Werror", "-c",
                           str(tmp_path / "observer.c"), "-o", str(tmp_path / "observer.o")],
                          capture_output=True, text=True, check=False)
    assert proc.returncode == 0, proc.stderr
    native = NativeMonitor(str(compile_library(sources, "lw_workspace_test")), "pi", spec.n_joints)
    numpy_pi = build_monitors(spec, gains)[1]
    ws = result.lpv
    n = spec.n_joints
    rng = np.random.default_rng(3)
    steps = 600
    # Speeds cross the band, stay inside, then exceed the top speed.  Joint 4
    # leaves its position range for samples 300-349; joint 1 is a full turn
    # ahead for samples 350-399 (the same configuration: in range).
    V = 0.3 * np.sin(0.02 * np.arange(steps)[:, None] + np.arange(n)) + 0.5 * (
        np.arange(steps)[:, None] > 450)
    Q = 0.5 * (ws.position_lower_rad + ws.position_upper_rad) + 1e-3 * np.cumsum(V, axis=0)
    Q[300:350, 3] = ws.position_upper_rad[3] + 0.3
    Q[350:400, 0] += 2 * np.pi
    H, _ = ws.inertia_and_turning(Q)
    sample = ControllerSample(n)
    in_range = []
    for k in range(steps):
        sample.q = Q[k]
        sample.qdot = V[k] + 1e-3 * rng.standard_normal(n)
        sample.u = rng.standard_normal(n)
        sample.inertia = H[k]
        numpy_pi.step(sample)
        native.step(sample)
        ref = numpy_pi.estimator.estimate
        assert np.allclose(native.estimator.estimate, ref, rtol=0,
                           atol=1e-12 * max(1.0, float(np.abs(ref).max())))
        assert bool(native.state.obs.in_range) == numpy_pi.estimator.in_range
        in_range.append(numpy_pi.estimator.in_range)
    assert np.abs(numpy_pi.estimator.estimate).max() > 0  # the stream moved the estimates
    # The sample check on 7 joints: matrices of known LDL^T pivots and of
    # measured asymmetry (tests/observers/test_hostile_samples.py) get numpy's verdicts.
    from test_hostile_samples import inertia_cases

    well, floor = inertia_cases(n, seed=n)
    cases = well + floor
    for M, expected in cases:
        sample.inertia = M
        numpy_pi.step(sample)
        native.step(sample)
        assert int(native.sample_fault) == int(numpy_pi.sample_fault) == int(expected)
    # Inside the covered set, out of joint 4's range, a full turn on, then above the top speeds.
    assert in_range[299] and not in_range[320] and in_range[370] and in_range[440]
    assert not in_range[-1]


def _panda_mapping():
    return load_spec(example="panda").to_mapping()


@needs_robots
@pytest.mark.parametrize(("edit", "path"), [
    (lambda m: m["scheduling"].pop("structure"), "scheduling.configuration"),
    (lambda m: m["scheduling"]["configuration"].append({"joint": 2, "breakpoints_rad": [-1.0, 1.0]}),
     "scheduling.configuration"),
    (lambda m: m["scheduling"]["speed"][3].update(breakpoints_rad_s=[0.05, 0.3, 0.6]),
     "scheduling.speed[3].breakpoints_rad_s"),
    (lambda m: m["scheduling"]["speed"][1].update(breakpoints_rad_s=[0.05, 0.08]),
     "scheduling.speed[1].breakpoints_rad_s[1]"),
    (lambda m: m["robot"].update(armature_kg_m2=[0.1, 0.1]), "robot.armature_kg_m2"),
    (lambda m: m["scheduling"].update(structure="everywhere"), "scheduling.structure"),
])
def test_workspace_spec_rules_name_the_field(edit, path):
    m = _panda_mapping()
    edit(m)
    with pytest.raises(SpecError) as exc:
        spec_from_mapping(m)
    assert path in [p.path for p in exc.value.problems], exc.value.problems


def test_a_planar_arm_designed_over_its_workspace_is_verified():
    """structure: workspace needs no cosine form: the 3-link planar arm in one gain."""
    spec = spec_from_mapping(workspace_mapping("planar-3dof"))
    result = synthesize(spec)
    assert [d.status for d in result.cells] == ["verified"], result.cells[0].diagnosis
    # The planar arm has no joint limits: the covered set is every angle.
    assert np.allclose(result.lpv.position_lower_rad, -np.pi)
    assert np.allclose(result.lpv.position_upper_rad, np.pi)


@needs_robots
def test_loadwatch_synthesize_writes_the_workspace_design(tmp_path, capsys):
    assert main(["synthesize", "--example", "ur5", "--out", str(tmp_path), "--quiet"]) == 0
    table = verify_gains(load_gains(tmp_path / "gains.json"))
    assert table.structure == "workspace" and table.n == 6


@pytest.mark.parametrize("example", ["panda", "ur5"])
def test_the_robot_examples_say_what_to_install_without_example_robot_data(example, monkeypatch,
                                                                           capsys):
    real = importlib.metadata.distribution

    def missing(name):
        if name == "example-robot-data":
            raise importlib.metadata.PackageNotFoundError(name)
        return real(name)

    monkeypatch.setattr(importlib.metadata, "distribution", missing)
    assert main(["check", "--example", example]) == 2
    err = capsys.readouterr().err
    assert "robot.urdf" in err and "pip install 'loadwatch[robots]'" in err
    assert "Traceback" not in err
