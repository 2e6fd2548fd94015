"""The three-link arm (9 observer states): cosine terms, norm-bounded polytopes, export.

For three links ``adj(H)`` is quadratic in the cosines, so the cells' noise
input enters through a norm bound (:func:`design.synthesis.lpv.noise_gain_bound`).
References here: Spong's closed-form planar inertia for the cosine terms, a
dense grid for the norm bound, the adjugate polytope of the two-link arm as
a second route to the same bound, cvxpy's own ``Problem.solve`` for the
direct-data re-solve, and the numpy runtime for the C export.  A reduced
partition (108 cells) keeps the synthesis to a few seconds.
"""

from __future__ import annotations

import itertools
import math
import shutil

import cvxpy as cp
import numpy as np
import pytest

from design.assembly.monitors import build_monitors
from design.assembly.plant import build_compiled_loop, build_controller, build_numeric_models
from design.assembly.scenarios import build_scenario
from design.codegen.c_export import observer_sources
from design.model.arm import ArmModel, model_parameters
from design.model.native import compile_library
from design.spec import load_spec, spec_from_mapping
from design.synthesis.export import gains_record
from design.synthesis.lmi import isotropic_output_bound, problem_for
from design.synthesis.lpv import build_lpv_data, cell_polytope
from design.synthesis.partition import build_partition
from design.synthesis.solve import _cell_design, synthesize
from observers.native import NativeMonitor
from sim.closed_loop import run_closed_loop

needs_cc = pytest.mark.skipif(shutil.which("cc") is None, reason="no system C compiler (cc)")


def _reduced_spec():
    """planar-3dof with two configuration intervals per joint and one speed range."""
    m = load_spec(example="planar-3dof").to_mapping()
    for axis in m["scheduling"]["configuration"]:
        axis["breakpoints_rad"] = [-math.pi, 0.0, math.pi]
    for axis in m["scheduling"]["speed"]:
        axis["breakpoints_rad_s"] = [0.05, 1.5]
    return spec_from_mapping(m)


@pytest.fixture(scope="module")
def reduced_design():
    return synthesize(_reduced_spec(), workers=2)


# ------------------------------------------------------------ model terms
def test_cosine_terms_reproduce_the_closed_form_planar_inertia():
    """H = H0 + cos q2 H_2 + cos q3 H_3 + cos(q2+q3) H_23 against the textbook
    three-link planar inertia (point masses at lc, link inertias I; Spong et
    al. 2006, sec. 7.4 extended to three links), at random configurations."""
    spec = load_spec(example="planar-3dof")
    params = model_parameters(spec)
    model = ArmModel(params)
    assert model.cosine_terms() == ((1,), (2,), (1, 2))
    H0, terms = model.inertia_cosine_terms()
    l1, l2, _ = params.length_m
    c1, c2, c3 = params.com_m
    m1, m2, m3 = params.mass_kg
    i1, i2, i3 = params.inertia_kg_m2
    rng = np.random.default_rng(5)
    for q in rng.uniform(-math.pi, math.pi, size=(6, 3)):
        k2, k3, k23 = math.cos(q[1]), math.cos(q[2]), math.cos(q[1] + q[2])
        h33 = m3 * c3**2 + i3
        h23 = h33 + m3 * l2 * c3 * k3
        h22 = m2 * c2**2 + i2 + m3 * (l2**2 + c3**2 + 2 * l2 * c3 * k3) + i3
        h13 = h23 + m3 * l1 * c3 * k23
        h12 = h22 + m2 * l1 * c2 * k2 + m3 * (l1 * l2 * k2 + l1 * c3 * k23)
        h11 = (m1 * c1**2 + i1 + m2 * (l1**2 + c2**2 + 2 * l1 * c2 * k2) + i2
               + m3 * (l1**2 + l2**2 + c3**2 + 2 * l1 * l2 * k2 + 2 * l2 * c3 * k3
                       + 2 * l1 * c3 * k23) + i3)
        textbook = np.array([[h11, h12, h13], [h12, h22, h23], [h13, h23, h33]])
        fit = H0 + np.tensordot([k2, k3, k23], terms, axes=1)
        np.testing.assert_allclose(fit, textbook, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(np.array(model.inertia_fun()(q)), textbook, rtol=1e-12, atol=1e-12)


def test_two_link_cosine_terms_are_the_elbow_decomposition():
    """For two links the decomposition is H0 = H(q2 = pi/2), H1 = H(0) - H0, bit for bit."""
    model = ArmModel(model_parameters(load_spec(example="paper-2dof")))
    H0, terms = model.inertia_cosine_terms()
    H = model.inertia_fun()
    assert np.array_equal(H0, np.array(H([0.0, math.pi / 2])))
    assert np.array_equal(terms[0], np.array(H([0.0, 0.0])) - H0)


# ------------------------------------------------------------ polytopes
def test_norm_bound_covers_a_dense_grid_and_is_tight():
    """beta >= max ||H^-1 diag(nu)|| over a 161 x 161 grid of the cell, and
    within 6 % of it (5 % margin on a 41 x 41 grid)."""
    spec = load_spec(example="planar-3dof")
    lpv = build_lpv_data(spec)
    cells = build_partition(spec).cells
    for cell in cells[:: len(cells) // 12]:
        poly = cell_polytope(spec, lpv, cell)
        axes = [np.linspace(lo, hi, 161) for lo, hi in cell.config]
        grid = np.array(list(itertools.product(*axes)))
        dense = np.linalg.norm(np.linalg.solve(lpv.inertia_at(grid), np.diag(poly.nu)[None]), 2,
                               axis=(-2, -1)).max()
        assert dense <= poly.noise_gain <= 1.06 * dense, cell.key()


def test_norm_bound_agrees_with_the_two_link_adjugate_polytope():
    """Second route on two links: the adjugate vertices contain every noise
    input of the cell, so their largest norm bounds the true supremum from
    above; the norm bound is the supremum within its 5 % margin."""
    spec = load_spec(example="paper-2dof")
    lpv = build_lpv_data(spec)
    for cell in build_partition(spec).cells[::23]:
        adj = cell_polytope(spec, lpv, cell)
        nb = cell_polytope(spec, lpv, cell, parametrisation="norm_bounded")
        vertex_max = max(np.linalg.norm(B, 2) for B in adj.noise_input)
        grid = np.linspace(*cell.config[0], 401)[:, None]
        dense = np.linalg.norm(np.linalg.solve(lpv.inertia_at(grid), np.diag(adj.nu)[None]), 2,
                               axis=(-2, -1)).max()
        assert dense <= vertex_max * (1 + 1e-12)
        assert dense <= nb.noise_gain <= 1.05 * dense * (1 + 1e-9)
        assert nb.noise_gain <= 1.05 * vertex_max * (1 + 1e-9)


def test_three_link_polytopes_contain_random_states():
    """Output map in the convex hull of its (cos psi, 1/f_s) vertices and the
    noise input within its norm bound, at random states of sampled cells."""
    spec = load_spec(example="planar-3dof")
    lpv = build_lpv_data(spec)
    rng = np.random.default_rng(21)
    cells = build_partition(spec).cells
    for cell in cells[:: len(cells) // 40]:
        poly = cell_polytope(spec, lpv, cell)
        assert poly.parametrisation == "norm_bounded"
        assert len(poly.output_map) == 2 ** (3 + len(cell.observable))
        for _ in range(10):
            config = np.array([rng.uniform(lo, hi) for lo, hi in cell.config])
            qd = np.zeros(3)
            for j, (s, lo, hi) in zip(cell.observable, cell.speed, strict=True):
                qd[j] = s * rng.uniform(lo, hi)
            assert poly.contains(config, qd, lpv), cell.key()
    # A state of another cell is refused (the check can fail).
    poly = cell_polytope(spec, lpv, cells[0])
    lo, hi = cells[0].config[0]
    outside = np.array([hi + 0.5, 0.5 * sum(cells[0].config[1])])
    qd = np.array([s * 0.5 * (a + b) for s, a, b in cells[0].speed])
    assert not poly.contains(outside, qd, lpv)


def test_adjugate_parametrisation_needs_two_links():
    spec = load_spec(example="planar-3dof")
    lpv = build_lpv_data(spec)
    with pytest.raises(ValueError, match="adjugate needs two links"):
        cell_polytope(spec, lpv, build_partition(spec).cells[0], parametrisation="adjugate")


# ------------------------------------------------------------ LMIs
def test_isotropic_output_bound_equals_the_schur_form():
    """min trace W under W >= C_z P^-1 C_z^T (Schur, full size) and under the
    small form of isotropic_output_bound agree with trace(C_z P^-1 C_z^T)."""
    rng = np.random.default_rng(3)
    n, k = 3, 2
    R = rng.normal(size=(3, 3))
    p = R @ R.T + 0.5 * np.eye(3)
    P = np.kron(p, np.eye(n))
    Cs = [rng.normal(size=(k, n)) for _ in range(3)]
    Cz = [np.hstack([np.zeros((k, 2 * n)), C]) for C in Cs]
    closed = max(np.trace(C @ np.linalg.solve(P, C.T)) for C in Cz)
    W1 = cp.Variable((k, k), symmetric=True)
    schur = cp.Problem(cp.Minimize(cp.trace(W1)),
                       [cp.bmat([[W1, C], [C.T, P]]) >> 0 for C in Cz])
    schur.solve(solver=cp.CLARABEL)
    W2 = cp.Variable((k, k), symmetric=True)
    t = cp.Variable()
    small = cp.Problem(cp.Minimize(cp.trace(W2)),
                       isotropic_output_bound(cp.Constant(p), t, W2, [C @ C.T for C in Cs]))
    small.solve(solver=cp.CLARABEL)
    # Clarabel stops at a relative gap of 1e-8; 1e-6 leaves room for its accuracy.
    assert small.value == pytest.approx(schur.value, rel=1e-6)
    assert small.value >= closed * (1 - 1e-6)
    assert float(t.value) == pytest.approx(np.linalg.inv(p)[2, 2], rel=1e-6)
    # Jointly with p (trace p <= 3, p >= 0.1 I): the two forms share the optimum.
    results = []
    for small_form in (False, True):
        pv = cp.Variable((3, 3), symmetric=True)
        W = cp.Variable((k, k), symmetric=True)
        cons = [cp.trace(pv) <= 3, pv >> 0.1 * np.eye(3)]
        if small_form:
            cons += isotropic_output_bound(pv, cp.Variable(), W, [C @ C.T for C in Cs])
        else:
            cons += [cp.bmat([[W, C], [C.T, cp.kron(pv, np.eye(n))]]) >> 0 for C in Cz]
        prob = cp.Problem(cp.Minimize(cp.trace(W)), cons)
        prob.solve(solver=cp.CLARABEL)
        assert prob.status == "optimal"
        results.append(prob.value)
    assert results[1] == pytest.approx(results[0], rel=1e-5)


def test_direct_data_resolve_matches_cvxpy_solve():
    """The re-solve through get_problem_data + Clarabel gives cvxpy's own
    Problem.solve optimum and variables (a second route through cvxpy)."""
    spec = load_spec(example="planar-3dof")
    lpv = build_lpv_data(spec)
    d = _cell_design(spec, lpv, build_partition(spec).cells[5])
    prob = problem_for(d.lmi, "mean_square")
    direct = prob.solve(d.lmi)
    assert direct.status == "optimal"
    assert prob._static[0].fast  # the compiled map reproduced cvxpy's own data
    prob.set_parameters(d.lmi)
    prob.problem.solve(solver=cp.CLARABEL)
    assert prob.problem.status == "optimal"
    # Same data (the map was checked equal to cvxpy's) into the same
    # deterministic solver: the two routes differ only in how the primal
    # vector is unpacked, so they agree to rounding.
    # The problem's value is the scaled objective with its tie-break; the
    # bound is sqrt(trace W).  Y is not compared: the direct route's is
    # stepped by lmi.minimum_variance_gain (P, the certificate, is not).
    assert math.sqrt(np.trace(prob.W.value)) == pytest.approx(direct.objective, rel=1e-12)
    np.testing.assert_allclose(np.kron(prob.p.value, np.eye(3)), direct.P, rtol=1e-12, atol=0)


# ------------------------------------------------------------ synthesis and export
def test_reduced_three_link_synthesis_verifies_every_cell(reduced_design):
    res = reduced_design
    assert len(res.cells) == 108  # 4 configuration boxes x (8 + 12 + 6 + 1) speed cells, 1: all in the band
    assert res.feasible, [d.diagnosis for d in res.cells if not d.exported][:3]
    for d in res.cells:
        v = d.verification
        assert max(v["lmi_max_eig"].values()) <= -0.5 * v["margin"]
        assert v["spectral_radius"] < 1
        assert v["contraction_with_rate"] < 1
        # Isotropic gains: the same 3 x 2 block on every joint (isolation).
        L = d.gain
        for a, b in itertools.product(range(3), range(2)):
            block = L[3 * a : 3 * a + 3, 3 * b : 3 * b + 3]
            np.testing.assert_allclose(block, block[0, 0] * np.eye(3), atol=1e-9 * np.abs(L).max())
    record = gains_record(res)
    assert record["n_joints"] == 3 and len(record["cells"]) == 108


def test_pipelined_pool_reproduces_the_serial_synthesis(reduced_design):
    """Two workers (one stream of polytope, solve and verification tasks)
    against one process (phase by phase): the same owners, gains,
    certificates and verification records; only wall times differ."""
    serial = synthesize(reduced_design.spec, workers=1)

    def strip(record):
        cells = []
        for c in record["cells"]:
            c = dict(c)
            c["solver"] = {k: v for k, v in c["solver"].items() if "time" not in k}
            cells.append(c)
        return cells

    assert serial.unique_problems == reduced_design.unique_problems
    assert [d.shared_with for d in serial.cells] == [d.shared_with for d in reduced_design.cells]
    assert strip(gains_record(serial)) == strip(gains_record(reduced_design))
    for a, b in zip(serial.cells, reduced_design.cells, strict=True):
        assert a.verification == b.verification


def _cells_without_timings(result):
    cells = []
    for c in gains_record(result)["cells"]:
        c = dict(c)
        c["solver"] = {k: v for k, v in c["solver"].items() if "time" not in k}
        cells.append(c)
    return cells


def test_synthesis_on_a_dask_local_cluster_equals_the_local_pool(reduced_design):
    """The same tasks on a two-process Dask cluster: the same owners, gains,
    certificates and verification records as the local pool; the design
    record names the cluster."""
    distributed = pytest.importorskip("distributed")
    from design.synthesis.export import design_record

    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        remote = synthesize(reduced_design.spec, dask_scheduler=cluster.scheduler_address)
        address = cluster.scheduler_address
    assert remote.unique_problems == reduced_design.unique_problems
    assert [d.status for d in remote.cells] == [d.status for d in reduced_design.cells]
    assert [d.shared_with for d in remote.cells] == [d.shared_with for d in reduced_design.cells]
    assert _cells_without_timings(remote) == _cells_without_timings(reduced_design)
    for a, b in zip(remote.cells, reduced_design.cells, strict=True):
        assert a.verification == b.verification
    footer = design_record(remote, "")["footer"]
    assert footer["cluster"] == address and footer["workers"] == 2


def test_synthesis_without_a_reachable_cluster_is_a_clear_error(tmp_path, capsys):
    """An address nobody listens on: exit 2 and one line naming it, no design files."""
    dask = pytest.importorskip("dask")
    pytest.importorskip("distributed")
    from design.cli import main

    out = tmp_path / "out"
    with dask.config.set({"distributed.comm.timeouts.connect": "2s"}):
        code = main(["synthesize", "--example", "planar-3dof", "--quiet", "--out", str(out),
                     "--dask-scheduler", "tcp://127.0.0.1:9"])
    err = capsys.readouterr().err
    assert code == 2
    assert "--dask-scheduler" in err and "127.0.0.1:9" in err and "Traceback" not in err
    assert not (out / "gains.json").exists() and not (out / "design.json").exists()


@needs_cc
@pytest.mark.slow
def test_three_link_c_observer_and_compiled_loop_match_numpy(reduced_design):
    """The C export and the compiled loop for 3 joints against the numpy runtime."""
    spec = reduced_design.spec
    gains = gains_record(reduced_design)
    lib = compile_library(observer_sources(gains), "lw_observer_3link_test")
    models = build_numeric_models(spec)
    native = [NativeMonitor(str(lib), "dob", 3, name="c-dob"),
              NativeMonitor(str(lib), "pi", 3, name="c-pi")]
    ctrl = build_controller(spec, "pd", models.terms)
    scen = build_scenario(spec, spec.simulation.scenarios[0])
    ref = run_closed_loop(models.plant, ctrl, [*build_monitors(spec, gains), *native], scen)
    for name in ("dob", "pi"):
        r, g = ref.monitors[name], ref.monitors[f"c-{name}"]
        assert np.abs(g.estimate - r.estimate).max() <= 1e-12 * max(1.0, float(np.abs(r.estimate).max()))
        assert np.array_equal(g.alarm, r.alarm) and np.array_equal(g.observable, r.observable)
        assert r.alarm.any() and (~r.observable).any()
    loop = build_compiled_loop(spec, gains)
    assert loop is not None
    got = loop.run(scen, (ctrl.kp, ctrl.kd, None))
    assert np.abs(got.q - ref.q).max() <= 1e-10
    for name in ("dob", "pi"):
        assert np.abs(got.monitors[name].estimate - ref.monitors[name].estimate).max() <= 1e-8
        assert np.array_equal(got.monitors[name].alarm, ref.monitors[name].alarm)
