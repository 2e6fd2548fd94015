"""LMI synthesis of the PI observer: optima, diagnoses, polytopes, certificates, export."""

from __future__ import annotations

import copy
import json
import math

import numpy as np
import pytest
from scipy.linalg import expm

from design.spec import load_spec, spec_from_mapping
from design.synthesis.cells import discretise_chain
from design.synthesis.export import gains_record
from design.synthesis.lmi import observer_lmi
from design.synthesis.lpv import build_lpv_data, cell_polytope
from design.synthesis.partition import build_partition
from design.synthesis.solve import synthesize
from design.synthesis.verify import verify_cell
from observers import ArtifactError, ControllerSample, PIObserver, load_gains, verify_gains

# ------------------------------------------------------------ analytic optima
R, B, C_OUT = 50.0, 2.0, 3.0


def test_hinf_scalar_observer_reaches_its_analytic_optimum():
    """e' = -l e + b w, z = c e: ||T||_inf = |bc| / l on the alpha-shifted system.

    With the decay alpha inside the bounded-real block the LMI bounds the
    gain of the shifted system, |bc| / (l - alpha); the pole disk |s + r| < r
    caps l at 2r, so the optimum is |bc| / (2r - alpha).  Clarabel tol 1e-8
    and margin 1e-7 -> rtol 1e-5.
    """
    for alpha in (0.0, 1.0, 10.0):
        sol = observer_lmi(np.zeros((1, 1)), np.eye(1), Bw=np.array([[B]]), Cz=np.array([[C_OUT]]),
                           D=np.zeros((1, 1)), alpha=alpha, disk_radius=R, formulation="hinf")
        assert sol.status == "optimal"
        assert sol.objective == pytest.approx(B * C_OUT / (2 * R - alpha), rel=1e-5)
        assert sol.L[0, 0] == pytest.approx(2 * R, rel=1e-5)


def test_mean_square_scalar_observer_reaches_its_analytic_optimum():
    """e' = -l e + b w - l sigma n (unit white noises), with decay alpha in the bound.

    The covariance bound of the alpha-shifted system is
    J(l) = (b^2 + l^2 sigma^2) / (2 (l - alpha)), minimised at
    l* = alpha + sqrt(alpha^2 + b^2 / sigma^2) (the Kalman gain b/sigma at
    alpha = 0, where J* = b sigma).
    """
    b, sigma = 4.0, 0.5
    for alpha in (0.0, 0.1, 1.0):
        sol = observer_lmi(np.zeros((1, 1)), np.eye(1), Bw=np.array([[b]]), Cz=np.eye(1),
                           D=np.array([[sigma]]), alpha=alpha, disk_radius=R,
                           formulation="mean_square")
        l_opt = alpha + math.sqrt(alpha**2 + b**2 / sigma**2)
        J_opt = (b**2 + l_opt**2 * sigma**2) / (2 * (l_opt - alpha))
        assert sol.status == "optimal"
        assert sol.L[0, 0] == pytest.approx(l_opt, rel=1e-4)
        assert sol.objective**2 == pytest.approx(J_opt, rel=1e-5)


def test_unobservable_pair_is_infeasible_with_a_diagnosis():
    # Two integrators, only the first measured: the second mode stays at 0.
    sol = observer_lmi(np.zeros((2, 2)), np.array([[1.0, 0.0]]), Bw=np.eye(2), Cz=np.eye(2),
                       D=np.zeros((1, 1)), alpha=1.0, disk_radius=R)
    assert sol.L is None and sol.objective is None
    assert not sol.status.startswith("optimal") or "rejected" in sol.status
    assert "unobservable mode(s) 0+0j" in sol.diagnosis
    # The observable half alone is fine: the diagnosis is about the pair.
    ok = observer_lmi(np.zeros((1, 1)), np.eye(1), Bw=np.eye(1), Cz=np.eye(1),
                      D=np.zeros((1, 1)), alpha=1.0, disk_radius=R)
    assert ok.L is not None and ok.diagnosis == ""


def _spec_with(mutate) -> object:
    m = copy.deepcopy(load_spec(example="paper-2dof").to_mapping())
    mutate(m)
    return spec_from_mapping(m)


def test_joint_without_load_dependence_is_diagnosed_unobservable(tmp_path):
    """F_CL = F_SCL = 0 on joint 2: its load never reaches the motion (eq 8)."""
    from design.cli import main

    def no_load_friction(m):
        m["friction"]["joints"][1]["F_CL"] = 0.0
        m["friction"]["joints"][1]["F_SCL"] = 0.0

    spec = _spec_with(no_load_friction)
    result = synthesize(spec, workers=1)
    with_joint2 = [c for c in result.cells if 1 in c.cell.observable]
    without = [c for c in result.cells if 1 not in c.cell.observable]
    assert with_joint2 and all(c.status == "infeasible" for c in with_joint2)
    assert all("joint 2" in c.diagnosis and "not observable" in c.diagnosis for c in with_joint2)
    assert all(c.status == "verified" for c in without)
    path = tmp_path / "spec.yaml"
    import yaml

    path.write_text(yaml.safe_dump(spec.to_mapping()))
    assert main(["synthesize", str(path), "--out", str(tmp_path / "out"), "--quiet", "--workers", "1"]) == 3
    record = json.loads((tmp_path / "out" / "design.json").read_text())
    assert record["summary"]["statuses"]["infeasible"] == len(with_joint2)
    gains = json.loads((tmp_path / "out" / "gains.json").read_text())
    assert len(gains["cells"]) == len(without)  # infeasible cells are never exported


def test_the_synthesis_refuses_what_the_reader_would_refuse_at_the_widened_top_speed():
    """Joint 2's load through its Stribeck excess alone, with |F_L| 1.1e-12 at
    its top breakpoint (1.5 rad/s) and below 1e-12 at the highest speed the
    lookup keeps that interval for (1.5 + hysteresis x width): the cells
    reach that speed, the synthesis diagnoses the top interval's cells
    unobservable (and gives the lower interval's a gain), so it never writes
    a file the gains reader refuses."""
    from design.synthesis.cells import unobservable_diagnosis
    from observers.gains import MIN_LOAD_GAIN, widened_interval

    base = load_spec(example="paper-2dof")
    h = base.scheduling.hysteresis
    _, top = widened_interval(0.5, 1.5, h)
    F_SCL = base.friction.joints[1].F_SCL
    qs = 1.5 / math.log(F_SCL / 1.1e-12)
    assert F_SCL * math.exp(-top / qs) <= MIN_LOAD_GAIN < F_SCL * math.exp(-1.5 / qs)

    def stribeck_only(m):
        m["friction"]["joints"][1].update({"F_CL": 0.0, "qs_rad_s": qs})

    spec = _spec_with(stribeck_only)
    lpv = build_lpv_data(spec)
    partition = build_partition(spec)
    seen = set()
    for cell in partition.cells:
        speeds = dict(zip(cell.observable, cell.speed, strict=True))
        if 1 not in speeds:
            continue
        hi = speeds[1][2]
        seen.add(hi)
        reason = unobservable_diagnosis(cell_polytope(spec, lpv, cell))
        assert ("joint 2" in reason) == (hi == top), (cell, reason)
    assert seen == {widened_interval(0.05, 0.5, h)[1], top}


def test_the_inverse_determinant_range_holds_its_extreme_inside_the_cell():
    """A cell whose cos q2 range holds 0 inside (q2 = -pi/2 within its widened
    box): det H is largest there, so theta = 1/det H is smallest there -- the
    polytope's theta range must reach 1/det(H(q2 = -pi/2)), to 1e-12, which a
    grid of cosines misses."""
    spec = load_spec(example="paper-2dof")
    lpv = build_lpv_data(spec)
    partition = build_partition(spec)
    inside = [c for c in partition.cells if c.observable == (0, 1)
              and c.config[0][0] < -math.pi / 2 < c.config[0][1]]
    assert inside
    at_vertex = 1.0 / np.linalg.det(lpv.inertia_at(np.array([-math.pi / 2])))
    for cell in inside[:4]:
        poly = cell_polytope(spec, lpv, cell)
        assert poly.theta[0] == pytest.approx(at_vertex, rel=1e-12)
        samples = np.linspace(*cell.config[0], 2001)
        thetas = [1.0 / np.linalg.det(lpv.inertia_at(np.array([q]))) for q in samples]
        assert poly.theta[0] <= min(thetas) * (1 + 1e-12) and max(thetas) <= poly.theta[1] * (1 + 1e-12)


def test_cells_cover_every_state_the_lookup_keeps_them_for():
    """Each cell's box is its interval widened by the hysteresis on both sides:
    the runtime's lookup (observers.pi) keeps a cell anywhere inside it, and
    never outside it."""
    from observers.pi import _Axis

    spec = load_spec(example="paper-2dof")
    partition = build_partition(spec)
    h = spec.scheduling.hysteresis
    config_axis = _Axis(list(partition.config_breakpoints[0]), h, periodic=True)
    speed_axis = _Axis(list(partition.speed_breakpoints[0]), h, periodic=False)
    rng = np.random.default_rng(5)

    def keeps(axis, angle, i):
        """Whether the PI runtime's lookup keeps interval ``i`` at ``angle``
        (wrapped to [-pi, pi) as PIObserver._find_cell wraps it)."""
        value = (angle + math.pi) % (2 * math.pi) - math.pi
        lo, hi = axis.bounds[i]
        return lo <= value <= hi or axis.locate(value, i) == (i, True)

    for cell in rng.choice(np.array(partition.cells, dtype=object), 40, replace=False):
        for (lo, hi), i in zip(cell.config, cell.config_index, strict=True):
            assert all(keeps(config_axis, float(v), i) for v in rng.uniform(lo, hi, 50))
            assert keeps(config_axis, lo + 1e-9, i) and keeps(config_axis, hi - 1e-9, i)
            for v in (lo - 1e-9, hi + 1e-9):  # just outside: the lookup moves on
                assert not keeps(config_axis, v, i)
        for j, ((_, lo, hi), i) in zip(cell.observable, zip(cell.speed, cell.speed_index,
                                                             strict=True), strict=True):
            if j != 0:
                continue
            assert all(speed_axis.locate(float(v), i) == (i, True)
                       for v in rng.uniform(lo, hi, 50))
            assert speed_axis.locate(hi + 1e-9, i)[0] != i or not speed_axis.locate(hi + 1e-9, i)[1]


# ------------------------------------------------------------ polytopes
def test_polytopes_contain_every_state_of_their_cell():
    """Dense sampling: the coupling H^-1 F_L (eq 11), the noise input and the
    output map at random states lie in the convex hull of the cell's vertices
    (the multilinear weights reproduce them), in every cell of paper-2dof."""
    spec = load_spec(example="paper-2dof")
    lpv = build_lpv_data(spec)
    rng = np.random.default_rng(11)
    for cell in build_partition(spec).cells:
        poly = cell_polytope(spec, lpv, cell)
        for _ in range(40):
            q2 = rng.uniform(*cell.config[0])
            qd = np.zeros(2)
            for j, (s, lo, hi) in zip(cell.observable, cell.speed, strict=True):
                qd[j] = s * rng.uniform(lo, hi)
            assert poly.contains([q2], qd, lpv), cell.key()
    # Entry-wise interval bounds on H^-1 would admit singular matrices; the
    # adj/det vertices are all genuine couplings: non-singular, sign-definite.
    for cell in build_partition(spec).cells[:16]:
        poly = cell_polytope(spec, lpv, cell)
        dets = [np.linalg.det(M) for M in poly.coupling]
        assert min(abs(d) for d in dets) > 1e-4
        assert len({np.sign(d) for d in dets}) == 1


def test_cells_start_where_the_band_ends():
    spec = load_spec(example="paper-2dof")
    part = build_partition(spec)
    assert len(part.cells) == 200  # 8 q2 cells x (16 + 4 + 4 + 1) speed cells (1: all in the band)
    lows = {lo for c in part.cells for _, lo, _ in c.speed}
    assert min(lows) == spec.observers.band.enter_rad_s[0]


# ------------------------------------------------------------ certificates
def test_the_mean_square_bound_is_in_proportion_to_its_output_units(paper_design):
    """The cell's optimal bound scales exactly with the unit of the load error.

    A solver that judges its gap in absolute terms stops early on a bound of
    order 1e-3: before the objective was scaled, paper-2dof's cells stopped
    up to 8 % above their optimum, reported as optimal, and measured in half
    or twice the unit their bounds spread by 25 %.  Now the spread is the
    solver's accuracy: at most 9e-4 over the 48 distinct problems (measured;
    eight of them are checked here).  The scale follows the unit, so this
    checks that the scaled problems are the same problem.
    """
    from dataclasses import replace

    from design.synthesis.lmi import lmi_digest, problem_for

    distinct = {lmi_digest(d.lmi, "mean_square"): d for d in paper_design.cells}
    for d in list(distinct.values())[:8]:
        bounds = []
        for factor in (0.5, 1.0, 2.0):
            data = replace(d.lmi, output=d.lmi.output * factor)
            sol = problem_for(data, "mean_square").solve(data)
            assert sol.status in ("optimal", "optimal_inaccurate")
            bounds.append(sol.objective / factor)
        assert max(bounds) - min(bounds) <= 2e-3 * bounds[1]


def test_a_common_lyapunov_group_bound_is_in_proportion_to_its_output_units(paper_design):
    """The same for ``lyapunov: common``: four cells sharing one P.  Before the
    sum was scaled its optimum moved by 19 % between half and twice the unit
    (measured); now 3e-4."""
    from dataclasses import replace

    from design.synthesis.groups import _solve_group
    from design.synthesis.lmi import lmi_digest

    members = list({lmi_digest(d.lmi, "mean_square"): d.lmi for d in paper_design.cells}.values())[:4]
    totals = []
    for factor in (0.5, 1.0, 2.0):
        sols = _solve_group([replace(m, output=m.output * factor) for m in members], "mean_square")
        assert all(s.status in ("optimal", "optimal_inaccurate") for s in sols)
        totals.append(sum((s.objective / factor) ** 2 for s in sols))
    assert max(totals) - min(totals) <= 1e-3 * totals[1]


def _lmi_largest_eigenvalues(data, P, Y, eps):
    """Pole disk, robust decay and mean-square LMI, written out from design.synthesis.lmi's docstring."""
    n = data.n
    A = np.zeros((3 * n, 3 * n))
    A[:n, n : 2 * n], A[n : 2 * n, 2 * n :] = np.eye(n), -np.eye(n)
    C = np.eye(2 * n, 3 * n)
    E = np.vstack([np.zeros((2 * n, n)), np.eye(n)])
    PA = P @ (A - np.linalg.solve(P, Y) @ C)
    He = PA + PA.T + 2 * data.alpha * P
    YD = Y @ np.diag(data.measurement)
    out = [np.block([[-P, P + PA], [(P + PA).T, -P]]),
           np.block([[He + data.rate**2 * eps * E @ E.T, P @ E], [(P @ E).T, -eps * np.eye(n)]])]
    for Bv in data.noise_input:
        PB = P @ np.vstack([np.zeros((n, n)), Bv, np.zeros((n, n))])
        out.append(np.block([[He, PB, -YD], [PB.T, -np.eye(n), np.zeros((n, 2 * n))],
                             [-YD.T, np.zeros((2 * n, n)), -np.eye(2 * n)]]))
    return np.array([np.linalg.eigvalsh(0.5 * (M + M.T)).max() for M in out])


def test_the_least_residual_step_keeps_the_bound_and_every_lmi_and_goes_as_far_as_they_allow():
    """A solution with 3e-2 of slack, stepped for a 1e-6 margin: it may use the slack, no more.

    P (hence the certified bound) is untouched; every LMI holds with the
    margin at the step taken, and one bisection interval further the first
    LMI to bind is broken.
    """
    from dataclasses import replace

    from design.synthesis.lmi import LMIData, minimum_variance_gain, problem_for

    n = 2
    loose = LMIData(noise_input=0.3 * np.eye(n)[None], output=np.eye(n)[None],
                    measurement=np.array([0.1] * 2 * n), alpha=0.3, rate=0.02, margin=3e-2)
    solved = problem_for(loose, "mean_square").solve(loose)
    tight = replace(loose, margin=1e-6)
    before = _lmi_largest_eigenvalues(tight, solved.P, solved.Y, solved.eps)
    assert before.max() <= -3e-2 * (1 - 1e-6)
    stepped = minimum_variance_gain(tight, replace(solved, gain_step=0.0), steps=20)
    assert 1e-3 < stepped.gain_step < 1.0  # a partial step (measured 4.2e-3), far above the 2^-20 resolution
    np.testing.assert_array_equal(stepped.P, solved.P)
    after = _lmi_largest_eigenvalues(tight, stepped.P, stepped.Y, stepped.eps)
    assert after.max() <= -1e-6
    Y_star = np.eye(3 * n, 2 * n) * (1 - 1e-6) / 0.1**2
    further = solved.Y + (stepped.gain_step + 2.0**-20) * (Y_star - solved.Y)
    assert _lmi_largest_eigenvalues(tight, solved.P, further, solved.eps).max() > -1e-6
    np.testing.assert_allclose(stepped.Y, solved.Y + stepped.gain_step * (Y_star - solved.Y),
                               rtol=0, atol=1e-12 * np.abs(Y_star).max())


def test_a_stepped_gain_that_fails_verification_falls_back_to_the_solvers(paper_design, monkeypatch):
    """The least-residual step judges the LMIs only; a gain it moved that a
    discrete check rejects is replaced by the solver's own and verified again."""
    import copy
    from dataclasses import replace

    import design.synthesis.solve as solve_module
    from design.spec import load_spec

    spec = load_spec(example="paper-2dof")
    d = copy.deepcopy(paper_design.cells[0])
    solved = d.solution
    stepped = replace(solved, Y=solved.Y * 1.01, gain_step=0.5, Y_solved=solved.Y)
    d.solution = stepped
    real = solve_module.verify_cell
    seen = []

    def verify(cell, lpv, **kw):
        seen.append(cell.solution.gain_step)
        if cell.solution.gain_step > 0:
            return {**real(cell, lpv, **kw), "passed": False, "failures": ["a discrete check, by construction"]}
        return real(cell, lpv, **kw)

    monkeypatch.setattr(solve_module, "verify_cell", verify)
    solve_module.finish_cell(spec, paper_design.lpv, d)
    assert seen == [0.5, 0.0]
    assert d.status == "verified" and d.solution.gain_step == 0.0 and d.solution.Y_solved is None
    np.testing.assert_array_equal(d.solution.Y, solved.Y)
    np.testing.assert_array_equal(d.gain, paper_design.cells[0].gain)


def test_every_paper_cell_is_verified(paper_design):
    assert paper_design.feasible
    assert len(paper_design.cells) == 200
    # Symmetries: mirror in q2 and velocity signs leave 48 distinct problems,
    # and 4 of the empty pattern (its 8 q2 cells, by the mirror).
    assert paper_design.unique_problems == 52
    for d in paper_design.cells:
        v = d.verification
        assert v["spectral_radius"] < 1.0
        assert max(v["lmi_max_eig"].values()) <= -0.5 * d.lmi.margin
        assert v["contraction_with_rate"] < 1.0


def test_verification_catches_a_corrupted_gain(paper_design):
    d = copy.copy(paper_design.cells[0])
    lpv = paper_design.lpv
    assert verify_cell(d, lpv, formulation="mean_square", seed=0)["passed"]
    # A 30 % error in one velocity-to-load gain: the rebuilt LMIs must fail.
    corrupted = d.gain.copy()
    corrupted[4, 2] *= 1.3
    d.gain = corrupted
    d.discrete = discretise_chain(2, corrupted, 1e-3)
    report = verify_cell(d, lpv, formulation="mean_square", seed=0)
    assert not report["passed"]
    assert any("LMI" in f for f in report["failures"])
    # A gain that destabilises the discrete loop is caught by the radius check.
    d.gain = paper_design.cells[0].gain * -1.0
    d.discrete = discretise_chain(2, d.gain, 1e-3)
    report = verify_cell(d, lpv, formulation="mean_square", seed=0)
    assert not report["passed"]
    assert any("unstable" in f for f in report["failures"])


# ------------------------------------------------------------ export and runtime
def test_gains_json_round_trip_is_bit_exact(paper_design, tmp_path):
    from design.synthesis.export import write_design

    write_design(paper_design, tmp_path)
    text = (tmp_path / "gains.json").read_text()
    loaded = load_gains(tmp_path / "gains.json")
    record = gains_record(paper_design)
    assert json.dumps(loaded, sort_keys=True, indent=1) + "\n" == text
    for a, b in zip(loaded["cells"], record["cells"], strict=True):
        assert np.array_equal(np.array(a["step_matrix"]), np.array(b["step_matrix"]))
        assert np.array(a["step_matrix"]).dtype == np.float64


def test_gains_alone_reproduce_the_design_time_error_dynamics(paper_design, tmp_path):
    """From gains.json only: the step matrix [A_d, B_d, L_d] rebuilt from the
    exported continuous gain (exact chain exponential, independent of the
    design code), and the error dynamics A_d - L_d C it implies equal the
    design-time matrices bit for bit."""
    from design.synthesis.export import write_design

    write_design(paper_design, tmp_path)
    gains = load_gains(tmp_path / "gains.json")
    n, ts = gains["n_joints"], gains["sample_time_s"]
    I, Z = np.eye(n), np.zeros((n, n))
    A = np.block([[Z, I, Z], [Z, Z, -I], [Z, Z, Z]])
    Bu = np.vstack([Z, I, Z])
    C = np.hstack([np.eye(2 * n), np.zeros((2 * n, n))])
    design = {d.cell.index: d for d in paper_design.cells}
    for rec in gains["cells"]:
        L = np.array(rec["gain_torque_coordinates"])
        G = np.array(rec["step_matrix"])
        # Exact for the nilpotent chain: exp(A T) = I + A T + A^2 T^2 / 2.
        A_d = np.eye(3 * n) + A * ts + A @ A * ts**2 / 2
        Gamma = np.eye(3 * n) * ts + A * ts**2 / 2 + A @ A * ts**3 / 6
        np.testing.assert_allclose(G[:, : 3 * n], A_d, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(G[:, 3 * n : 4 * n], Gamma @ Bu, rtol=1e-12, atol=1e-18)
        np.testing.assert_allclose(G[:, 4 * n :], Gamma @ L, rtol=1e-12, atol=1e-15)
        d = design[rec["index"]]
        # The runtime's error dynamics on the sampled chain: A_d - L_d C.
        transition = G[:, : 3 * n] - G[:, 4 * n :] @ C
        assert np.array_equal(transition, d.discrete["transition"])
        assert np.max(np.abs(np.linalg.eigvals(transition))) < 1.0
    np.testing.assert_allclose(expm(A * ts), A_d, rtol=1e-15, atol=1e-18)


def _sample(q, qd, u, H) -> ControllerSample:
    s = ControllerSample(2)
    s.q[:], s.qdot[:], s.u[:], s.inertia[:] = q, qd, u, H
    return s


def _chain_plant(gains, q0, qd, tau, steps, jump=None):
    """A plant that is exactly the observers' model: constant speeds, H(q2)
    from the runtime's own lpv data, loads tau (a step on joint 1 at `jump`)."""
    spec = load_spec(example="paper-2dof")
    lpv = build_lpv_data(spec)
    obs = PIObserver(gains, expected_spec_sha256=spec.sha256, sample_time_s=1e-3)
    q = np.array(q0, float)
    v = np.array(qd, float)
    tau = np.array(tau, float)
    out = []
    for k in range(steps):
        if jump is not None and k == jump:
            tau = tau + np.array([20.0, 0.0])
        H = lpv.inertia_at(q[1:])
        M = np.linalg.solve(H, np.diag(lpv.scheduled_gain_magnitude(v) * np.sign(v)))
        u = M @ tau  # commanded acceleration that keeps the speeds constant
        out.append(obs.step(_sample(q, v, u, H)).copy())
        q = q + 1e-3 * v
    return np.array(out), obs


def test_pi_observer_converges_on_its_own_model(paper_design):
    gains = gains_record(paper_design)
    est, obs = _chain_plant(gains, [0.0, 0.3], [0.8, 0.6], [20.0, 10.0], 1500)
    np.testing.assert_allclose(est[-1], [20.0, 10.0], rtol=1e-6)
    assert obs.valid and obs.in_range and obs.has_gain


def test_load_step_on_joint_1_leaves_joint_2_estimate_alone(paper_design):
    """Isolation by construction: in torque coordinates the error of a load
    step on joint 1 evolves on joint 1's channel only.  What leaks is due to
    the coordinates turning while q2 moves (H(q2) changes), so it shrinks with
    the joint-2 speed."""
    gains = gains_record(paper_design)
    leaks = []
    for v2 in (0.6, 0.15):
        est, _ = _chain_plant(gains, [0.0, 0.3], [0.8, v2], [20.0, 10.0], 2500, jump=1500)
        assert est[-1, 0] == pytest.approx(40.0, rel=1e-6)
        leaks.append(np.abs(est[1500:, 1] - 10.0).max())
    # A 20 Nm step on joint 1 moves joint 2 by < 0.25 % of it (threshold margin: 5 Nm).
    assert leaks[0] < 0.05
    assert leaks[1] < 0.5 * leaks[0]


def test_pi_runtime_refuses_mismatched_gains(paper_design):
    gains = gains_record(paper_design)
    spec = load_spec(example="paper-2dof")
    with pytest.raises(ArtifactError, match="designed for spec"):
        PIObserver(gains, expected_spec_sha256="0" * 64)
    with pytest.raises(ArtifactError, match="sample time"):
        PIObserver(gains, expected_spec_sha256=spec.sha256, sample_time_s=2e-3)
    bad = dict(gains, schema_version=1)
    with pytest.raises(ArtifactError, match="schema_version: got 1"):
        PIObserver(bad)
    broken = copy.deepcopy(gains)
    broken["cells"][0]["step_matrix"][0][0] = float("nan")
    with pytest.raises(ArtifactError, match=r"cells\[0\]\.step_matrix\[0\]\[0\]: got nan"):
        PIObserver(broken)


def test_an_exported_gains_file_passes_the_runtime_verification(paper_design):
    """What synthesis exports is what the runtime accepts: every cell covered
    once, every claimed radius and contraction reproduced in numpy."""
    gains = gains_record(paper_design)
    table = verify_gains(gains)
    assert len(table.cells) + len(table.uncertified) == len(paper_design.cells)
    for cell, d in zip(table.cells, (d for d in paper_design.cells if d.exported), strict=True):
        assert cell.index == d.cell.index
        assert cell.spectral_radius == pytest.approx(d.verification["spectral_radius"], abs=1e-12)


def test_pi_runtime_flags_bad_inputs_and_out_of_partition_states(paper_design):
    gains = gains_record(paper_design)
    obs = PIObserver(gains)
    H = np.array([[10.0, 3.0], [3.0, 2.2]])
    for _ in range(30):
        obs.step(_sample([0.0, 0.3], [0.8, 0.6], [0.0, 0.0], H))
    held = obs.estimate.copy()
    obs.step(_sample([0.0, np.nan], [0.8, 0.6], [0.0, 0.0], H))
    assert not obs.valid
    np.testing.assert_array_equal(obs.estimate, held)
    obs.step(_sample([0.0, 0.3], [3.0, 0.6], [0.0, 0.0], H))  # 3 rad/s > 1.5 rad/s
    assert obs.valid and not obs.in_range


def test_cell_lookup_has_hysteresis(paper_design):
    """q2 dithering across a breakpoint by less than the hysteresis keeps the cell."""
    gains = gains_record(paper_design)
    obs = PIObserver(gains)
    H = np.array([[10.0, 3.0], [3.0, 2.2]])
    bp = math.pi / 4
    width = math.pi / 4
    for _ in range(30):
        obs.step(_sample([0.0, bp - 0.1], [0.8, 0.6], [0.0, 0.0], H))
    first = obs.cell
    cells = set()
    for k in range(200):
        q2 = bp + (0.5 if k % 2 else -0.5) * 0.02 * width  # +-1 % of the width
        obs.step(_sample([0.0, q2], [0.8, 0.6], [0.0, 0.0], H))
        cells.add(obs.cell)
    assert cells == {first}
    obs.step(_sample([0.0, bp + 0.05 * width], [0.8, 0.6], [0.0, 0.0], H))
    assert obs.cell != first
