"""The scheduled Kalman filter (the baseline): its gain against independent routes.

``design.synthesis.kalman`` takes its gain from ``control.dlqe``; here the
same gain comes from the Kalman filter's own recursion run to convergence in
numpy, its poles are checked against the textbook property of a filter with
a prescribed degree of stability, and its stationary covariance against a
seeded Monte-Carlo run of the error recursion.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.linalg import expm

from design.synthesis.kalman import kalman_gain
from design.synthesis.lmi import chain_matrices


def _noise_input(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    M = rng.normal(size=(n, n))
    H = M @ M.T + n * np.eye(n)  # a positive definite inertia
    return 0.02 * np.linalg.solve(H, np.diag(rng.uniform(0.5, 3.0, n)))


def _discretised(n: int, ts: float, noise_input: np.ndarray, shift: float):
    """``e^{(A + shift) T}`` and its noise covariance by quadrature (not Van Loan)."""
    A, _, C, _ = chain_matrices(n)
    A = A + shift * np.eye(3 * n)
    Bw = np.zeros((3 * n, n))
    Bw[n : 2 * n] = noise_input
    Qc = ts * Bw @ Bw.T
    s = np.linspace(0.0, ts, 2001)
    F = [expm(A * t) for t in s]
    vals = np.array([f @ Qc @ f.T for f in F])
    Q = np.trapezoid(vals, s, axis=0) if hasattr(np, "trapezoid") else np.trapz(vals, s, axis=0)
    return expm(A * ts), Q, C


@pytest.mark.parametrize(("n", "seed", "alpha"), [(2, 1, 40.0), (3, 2, 25.0)])
def test_the_gain_is_the_converged_kalman_recursion(n, seed, alpha):
    """The predictor recursion P+ = A P A^T + Q - A P C^T (C P C^T + R)^-1 C P A^T
    on the shifted chain, iterated to its fixed point, gives dlqe's gain."""
    ts, sq, sv = 1e-3, 2e-5, 2e-3
    B = _noise_input(n, seed)
    L_d, _ = kalman_gain(n, ts, B, sq, sv, alpha)
    A_alpha, Q, C = _discretised(n, ts, B, alpha)
    R = np.diag([sq**2] * n + [sv**2] * n)
    P = np.eye(3 * n)
    for _ in range(4000):
        S = C @ P @ C.T + R
        K = A_alpha @ P @ C.T @ np.linalg.inv(S)
        P = A_alpha @ P @ A_alpha.T + Q - K @ S @ K.T
        P = 0.5 * (P + P.T)
    K = A_alpha @ P @ C.T @ np.linalg.inv(C @ P @ C.T + R)
    ref = math.exp(-alpha * ts) * K
    # The quadrature of Q is good to ~1e-7 relative; the gain depends on it smoothly.
    assert np.abs(L_d - ref).max() <= 1e-5 * np.abs(ref).max()


@pytest.mark.parametrize(("n", "alpha"), [(2, 40.0), (3, 10.0)])
def test_every_pole_is_inside_the_prescribed_radius_and_the_loads_are_mirrored(n, alpha):
    """A filter with a prescribed degree of stability alpha (Anderson & Moore
    sec. 6.5): every pole of A_d - L_d C inside |z| < e^{-alpha T}; the loads,
    which no noise excites, sit at the mirror image of their shifted pole,
    e^{-2 alpha T}, whatever the noise."""
    ts = 1e-3
    _, _, C, _ = chain_matrices(n)
    for sq, sv in ((2e-5, 2e-3), (1e-4, 1e-2)):
        L_d, _ = kalman_gain(n, ts, _noise_input(n, 3), sq, sv, alpha)
        A_d = expm(chain_matrices(n)[0] * ts)
        z = np.linalg.eigvals(A_d - L_d @ C)
        assert np.abs(z).max() < math.exp(-alpha * ts)
        mirrored = np.sort(np.abs(z - math.exp(-2 * alpha * ts)))[:n]
        assert mirrored.max() <= 1e-6


@pytest.mark.parametrize("designed_for", ["the same input", "its isotropic bound"])
def test_the_stationary_covariance_matches_a_monte_carlo_run(designed_for):
    """The error recursion e+ = (A_d - L_d C) e + w - L_d v driven by seeded
    noise of the true covariances: its sample covariance of the load states
    is kalman_gain's to within its sampling error (4 sigma) -- also when the
    gain was designed for the isotropic bound ||B||_2 I of the true input B,
    as kalman_cells designs it.  The model error is ten times the other
    tests' so that it, not the sensor noise, sets the load error: the
    covariance of the bound instead of the true input would then read joint
    2's variance 1.75 times too high."""
    n, ts, sq, sv, alpha = 2, 1e-3, 2e-5, 2e-3, 40.0
    B = 10.0 * _noise_input(n, 4)
    design = B if designed_for == "the same input" else np.linalg.norm(B, 2) * np.eye(n)
    L_d, S = kalman_gain(n, ts, design, sq, sv, alpha, true_noise_input=B)
    A_d, Q, C = _discretised(n, ts, B, 0.0)
    Phi = A_d - L_d @ C
    rng = np.random.default_rng(7)
    steps = 200_000
    w = rng.multivariate_normal(np.zeros(3 * n), Q, steps, method="eigh")
    v = rng.normal(size=(steps, 2 * n)) * np.array([sq] * n + [sv] * n)
    e = np.zeros(3 * n)
    load = np.empty((steps, n))
    for k in range(steps):
        e = Phi @ e + w[k] - L_d @ v[k]
        load[k] = e[2 * n :]
    var = load[1000:].var(axis=0)
    expected = np.diag(S)[2 * n :]
    # Correlated samples: the load error's pole 0.92 leaves ~N/13 independent ones.
    sigma = math.sqrt(2 * 13 / steps)
    assert np.all(np.abs(var / expected - 1.0) <= 4 * sigma), (var, expected)


def test_a_torque_step_on_one_joint_moves_no_other_joints_load_estimate(cli_runs):
    """Isolation, on every Kalman cell of paper-2dof's design.

    A true load change on joint k jumps the chain's ``xi_tau = H^-1 tau`` by
    ``H^-1 e_k`` (H any inertia: a seeded positive definite one here) and the
    error then follows the cell's transition ``A_d - L_d C``; the load error
    ``H e_xi`` of the other joint stays at zero to rounding over 200 samples
    while joint k's is of order one.  A gain with cross terms between joints
    (the Kalman filter of the coupled noise input ``H(q_c)^-1 diag(nu)``) fails
    this by orders of magnitude.
    """
    import json

    gains = json.loads((cli_runs["paper-2dof"][2] / "gains.json").read_text())
    n = gains["n_joints"]
    rng = np.random.default_rng(3)
    M = rng.normal(size=(n, n))
    H = M @ M.T + n * np.eye(n)
    C = np.hstack([np.eye(2 * n), np.zeros((2 * n, n))])
    cells = gains["kalman"]["cells"]
    assert len(cells) > 100
    for cell in cells:
        G = np.array(cell["step_matrix"])
        Phi = G[:, : 3 * n] - G[:, 4 * n :] @ C
        for k in range(n):
            e = np.zeros(3 * n)
            e[2 * n :] = np.linalg.solve(H, np.eye(n)[k])
            own, other = 0.0, 0.0
            for _ in range(200):
                e = Phi @ e
                load_error = H @ e[2 * n :]
                own = max(own, abs(load_error[k]))
                other = max(other, float(np.abs(np.delete(load_error, k)).max()))
            # The error starts at 1 Nm on joint k and decays over tens of
            # samples (poles inside e^-alpha T, not at 0): its peak is near 1.
            assert own > 0.5 and other <= 1e-12 * own, (cell["index"], k, own, other)
