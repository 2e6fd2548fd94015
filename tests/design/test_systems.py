"""The cells as python-control systems, against the design record and the runtime.

Three routes to the same dynamics: the poles python-control gives for each
exported cell against ``design.json``'s (numpy's eigenvalues of the
transition); the DOB's filter against its closed-form frequency response;
and the PI observer's load-to-estimate response against the runtime
``observers.PIObserver`` run on a chain whose coordinates stay frozen.
"""

from __future__ import annotations

import json
import math

import control
import numpy as np
import pytest
from specs import workspace_mapping

from design.spec import spec_from_mapping
from design.synthesis.export import gains_record
from design.synthesis.solve import synthesize
from design.synthesis.systems import (
    bandwidth_rad_s,
    cell_error_system,
    dob_load_to_estimate,
    load_to_estimate,
    momentum_load_to_estimate,
)
from observers import ControllerSample, PIObserver


@pytest.mark.slow
def test_python_control_gives_every_exported_cells_poles(cli_runs):
    _, _, out, _ = cli_runs["paper-2dof"]
    gains = json.loads((out / "gains.json").read_text())
    record = json.loads((out / "design.json").read_text())
    poles = {c["key"]: np.array([complex(*z) for z in c["poles_discrete"]])
             for c in record["cells"] if c["status"] == "verified"}
    n, ts = gains["n_joints"], gains["sample_time_s"]
    rng = np.random.default_rng(4)
    assert len(gains["cells"]) == len(poles) > 100
    for cell in gains["cells"]:
        A = rng.normal(size=(n, n))
        # Any frozen state: the poles are the cell's whatever the coordinates.
        sys = cell_error_system(cell["step_matrix"], n, ts, A @ A.T + n * np.eye(n),
                                rng.uniform(0.1, 0.3, n) * rng.choice([-1, 1], n))
        got, ref = np.asarray(control.poles(sys)), poles[cell["key"]]
        # Every pole repeats once per joint (one gain per joint), and repeated
        # eigenvalues move by ~sqrt(eps) under a change of coordinates: compare
        # the characteristic polynomials (well conditioned; design.json keeps
        # 10 significant digits, which the coefficients amplify tenfold) tightly,
        # the poles one to one more loosely.
        np.testing.assert_allclose(np.poly(got).real, np.poly(ref).real, rtol=1e-7, atol=1e-9)
        left = list(ref)
        for z in got:
            k = int(np.argmin([abs(z - r) for r in left]))
            assert abs(z - left.pop(k)) <= 1e-6
        assert sys.isdtime(strict=True) and sys.dt == ts
    # The record's bandwidth range, recomputed from the exported step matrices
    # (each distinct gain once, the cells that estimate loads: not the empty
    # pattern's); design.json keeps 8 significant digits.
    fr = record["frequency_responses"]
    gains_by_matrix = {json.dumps(c["step_matrix"]): c["step_matrix"] for c in gains["cells"]
                       if c["observable"]}
    assert len(gains_by_matrix) < len({json.dumps(c["step_matrix"]) for c in gains["cells"]})
    widths = [bandwidth_rad_s(load_to_estimate(cell_error_system(G, n, ts, np.eye(n), np.ones(n))))
              for G in gains_by_matrix.values()]
    assert fr["bandwidth_rad_s_range"] == pytest.approx([min(widths), max(widths)], rel=1e-7)
    assert [p["bandwidth_rad_s"] for p in fr["pi"]] == sorted(p["bandwidth_rad_s"] for p in fr["pi"])
    assert fr["pi"][0]["bandwidth_rad_s"] == pytest.approx(min(widths), rel=1e-7)


def test_the_baselines_filters_have_their_closed_form_responses():
    ts = 1e-3
    for k in (10.0, 25.0, 80.0):
        dob, mo = dob_load_to_estimate(k, ts), momentum_load_to_estimate(k, ts)
        alpha = 1.0 - math.exp(-k * ts)
        w = np.array([1.0, k, 5 * k, 0.9 * math.pi / ts])
        z = np.exp(1j * w * ts)
        ref_dob = np.abs(alpha * z / (z - (1 - alpha)))
        ref_mo = np.abs(alpha / (z - (1 - alpha)))
        np.testing.assert_allclose(control.frequency_response(dob, w).magnitude.ravel(), ref_dob,
                                   rtol=1e-12)
        np.testing.assert_allclose(control.frequency_response(mo, w).magnitude.ravel(), ref_mo,
                                   rtol=1e-12)
        # First order at k: -3 dB at k, to the discretisation's k T.
        assert bandwidth_rad_s(dob) == pytest.approx(k, rel=k * ts)
        assert control.dcgain(dob) == pytest.approx(1.0) and control.dcgain(mo) == pytest.approx(1.0)


def _planar_workspace_spec():
    return spec_from_mapping(workspace_mapping("paper-2dof"))


def test_the_load_to_estimate_system_predicts_the_runtime_estimate():
    """A chain whose torque coordinates stay frozen (constant H and speeds) makes
    the runtime PI observer linear and time-invariant: its estimates after a
    load step on joint 1 are python-control's forced response of
    load_to_estimate, sample for sample."""
    spec = _planar_workspace_spec()
    result = synthesize(spec)
    assert result.feasible
    gains = json.loads(json.dumps(gains_record(result)))
    n, ts = spec.n_joints, spec.controller.sample_time_s
    pi = PIObserver(gains)
    lg = gains["observer"]["load_gain"]
    v = np.array([0.8, -0.6])  # both above the schedule floor: F~ = F_L(v)
    F = (np.array(lg["F_CL"]) + np.array(lg["F_SCL"]) * np.exp(-np.abs(v) / np.array(lg["qs_rad_s"]))
         ) * np.sign(v)
    H = np.array([[4.0, 1.2], [1.2, 2.0]])
    M = np.linalg.solve(H, np.diag(F))
    N, onset = 1000, 700  # 0.7 s to settle: the error decays as exp(-50 t) or faster
    load = np.tile([6.0, 4.0], (N, 1))
    load[onset:, 0] = 12.0
    # The chain: q' = v, v' = u - M tau_L; the command u = M tau_L keeps v constant.
    s = ControllerSample(n)
    s.inertia = H
    q = np.array([0.3, -1.0])
    estimates = []
    for k in range(N):
        s.q, s.qdot, s.u = q, v, M @ load[k]
        estimates.append(pi.step(s).copy())
        q = q + ts * v
    estimates = np.array(estimates)
    sys = load_to_estimate(cell_error_system(gains["cells"][0]["step_matrix"], n, ts, H, F))
    # The observer starts from zero load; from a settled estimate on, the step
    # response is the model's: compare the change from just before the onset.
    settled = estimates[onset - 1]
    assert np.abs(settled - load[0]).max() <= 1e-6 * np.abs(load[0]).max()
    t = ts * np.arange(N - onset + 1)
    step = control.forced_response(sys, T=t, U=(load[onset - 1 :] - load[0]).T).outputs.T
    got = estimates[onset - 1 :] - settled
    assert np.abs(got - step).max() <= 1e-9 * 6.0
    assert got[-1, 0] == pytest.approx(6.0, rel=1e-6) and abs(got[-1, 1]) <= 1e-9


@pytest.mark.parametrize(("beta", "d_q", "d_v", "alpha"), [
    (0.3, 0.1, 0.1, 0.3), (0.6, 0.05, 0.2, 0.1), (1.0, 0.3, 0.2, 0.05)])
def test_the_mean_square_lmi_without_pole_constraints_is_the_kalman_bucy_filter(beta, d_q, d_v, alpha):
    """A cell whose polytope is one point (one noise input, no turning) and no
    pole disk: the mean-square LMIs are the steady-state Kalman-Bucy filter of
    the chain shifted by the decay rate, whose gain and covariance
    python-control's lqe gives from the Riccati equation.  The LMIs are posed
    in continuous time (the exported gain is their exact discretisation), so
    the continuous filter is the reference.

    The covariance bound P^-1 -- what the LMIs optimise -- and the gain
    L = P^-1 Y agree to 1e-5 (measured: 2e-6 and below).  The gain sits on a
    flat optimum (its error costs the objective only to second order): the
    solver alone pins it to ~1e-4, the tie-break and the least-residual step
    (:func:`design.synthesis.lmi.minimum_variance_gain`) to the Riccati
    equation's.
    """
    from design.synthesis.lmi import LMIData, chain_matrices, problem_for

    n = 2
    A, _, C, _ = chain_matrices(n)
    data = LMIData(noise_input=beta * np.eye(n)[None], output=np.eye(n)[None],
                   measurement=np.array([d_q] * n + [d_v] * n), alpha=alpha, rate=0.0,
                   margin=1e-12, pole_disk=False)
    sol = problem_for(data, "mean_square").solve(data)
    assert sol.status == "optimal"
    Bw = np.vstack([np.zeros((n, n)), beta * np.eye(n), np.zeros((n, n))])
    D = np.diag(data.measurement)
    L_ref, S_ref, _ = control.lqe(A + alpha * np.eye(3 * n), np.eye(3 * n), C, Bw @ Bw.T, D @ D.T)
    S = np.linalg.inv(sol.P)
    L = S @ sol.Y
    load = slice(2 * n, 3 * n)
    assert np.abs(S - S_ref).max() <= 1e-5 * np.abs(S_ref).max()
    assert sol.gain_step == 1.0  # nothing binds: all the way to the least residual
    assert np.abs(L - L_ref).max() <= 1e-5 * np.abs(L_ref).max()
    # And the LMI's gain performs as the Kalman gain: its true stationary load
    # covariance (a Lyapunov equation) exceeds the optimum by at most 1e-5.
    from scipy.linalg import solve_continuous_lyapunov

    A_cl = A - L @ C + alpha * np.eye(3 * n)
    S_true = solve_continuous_lyapunov(A_cl, -(Bw @ Bw.T + L @ D @ D.T @ L.T))
    assert np.trace(S_ref[load, load]) <= np.trace(S_true[load, load]) * (1 + 1e-9)
    assert np.trace(S_true[load, load]) <= np.trace(S_ref[load, load]) * (1 + 1e-5)
