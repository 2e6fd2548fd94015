r"""The scheduled steady-state Kalman filter: the baseline a hand designer would build.

For every cell the workbench designs a PI gain for, a steady-state discrete
Kalman gain of the same torque-coordinate chain (:func:`chain_matrices`) is
computed with ``control.dlqe`` from the mean-square design's noise model
(eq 11 with the model error of eq 9 as process noise), frozen at the cell's
centre:

* process noise: the normalised model error ``w`` (one unit RMS per sample,
  so density ``T``) entering the velocities through ``B_w = [0;
  c_w ||H(q_c)^-1 diag(nu)||_2 I; 0]``, ``c_w`` the spec's
  ``process_noise_weight``, ``nu`` the cell's model-error level, ``q_c`` the
  centre of the cell's configuration box (of the position box, for a
  workspace design).  The coupled input ``H^-1 diag(nu)`` is bounded in every
  direction by its largest singular value, so that the gain is the same on
  every joint (``l kron I``) and a torque change on one joint moves no other
  joint's load estimate -- isolation, which the PI gains have by their
  structure.  With the coupled input the gain's cross terms put a joint's
  friction reversal into another joint's estimate (on planar-3dof, 4.8 Nm on
  joint 1 per Nm on joint 3, and false alarms);
* measurement noise: the simulated per-sample RMS of positions and
  velocities, ``R = diag(sigma_q^2, sigma_v^2)``;
* the design's decay rate ``alpha``: the chain is shifted by ``alpha`` (the
  filter with a prescribed degree of stability, Anderson & Moore 1979,
  sec. 6.5), ``A_alpha = e^{alpha T} A_d`` and ``Q_d`` the exact
  discretisation of the shifted chain's noise (Van Loan 1978); the runtime
  gain is ``L_d = e^{-alpha T} L_alpha``, so every pole of ``A_d - L_d C`` lies
  inside ``|z| < e^{-alpha T}``.  Without the shift the loads, which carry no
  process noise, would get no gain at all: it is what makes them estimated.

It is the LMI design of :mod:`design.synthesis.lmi` without the pole disk,
the robustness to the coordinates turning and the cell's polytope, for the
isotropic noise input (the mean-square LMIs at one point without the disk
are the Kalman-Bucy filter of the shifted chain: the tests check it against
``control.lqe``).  Its stationary error (``KalmanCell.load_rms_Nm``) is
computed under the coupled input, the cell's own model error.  The gain is
exported in the table the PI runtime executes (``[A_d, B_d, L_d]``) and put
through the discrete checks every PI gain passes (:func:`discrete_checks`:
a stable error transition, and contraction over one sample of the
coordinates turning at the cell's rate bound).  A Kalman gain has no
certificate over the cell: a cell where those checks fail is exported with
status ``failed_verification``; the runtime runs its gain and marks the
estimate uncertified there (``PIObserver.certified`` False).

References
----------
.. [1] B. D. O. Anderson, J. B. Moore, *Optimal Filtering*, Prentice-Hall
   1979, sec. 6.5 (a prescribed degree of stability).
.. [2] C. F. Van Loan, "Computing integrals involving the matrix
   exponential", IEEE TAC 23(3), 1978.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import control
import numpy as np
from scipy.linalg import expm, solve_discrete_lyapunov

from design.spec import DesignSpec
from design.synthesis.cells import CellDesign, discretise_chain
from design.synthesis.lmi import chain_matrices
from design.synthesis.verify import discrete_checks

__all__ = ["KalmanCell", "cell_centre_inertia", "kalman_cells", "kalman_gain"]


@dataclass
class KalmanCell:
    """One cell's Kalman gain and what the checks found.

    Attributes
    ----------
    design:
        The PI design of the same cell (its polytope, scales, rate bound).
    status:
        ``"verified"`` (the checks pass), ``"failed_verification"`` (exported
        all the same: the runtime runs the gain, its estimate marked
        uncertified) or ``"not_designed"`` (no PI design to share: the
        runtime holds its loads there).
    discrete:
        ``A_d``, ``B_d``, ``L_d`` and ``transition = A_d - L_d C``.
    load_rms_Nm:
        The filter's stationary RMS load-estimate error per joint at the
        centre's configuration and the cell's smallest load gain, under the
        cell's coupled model error (a Lyapunov solution with the gain; a
        value at one state, not a bound over the cell).
    """

    design: CellDesign
    status: str
    discrete: dict[str, np.ndarray] = field(default_factory=dict)
    centre_config_rad: list[float] = field(default_factory=list)
    load_rms_Nm: list[float] = field(default_factory=list)
    verification: dict[str, Any] = field(default_factory=dict)


def _van_loan(A: np.ndarray, Q: np.ndarray, ts: float) -> tuple[np.ndarray, np.ndarray]:
    """``(e^{AT}, int_0^T e^{As} Q e^{A^T s} ds)`` (Van Loan 1978)."""
    nx = A.shape[0]
    M = np.zeros((2 * nx, 2 * nx))
    M[:nx, :nx] = -A
    M[:nx, nx:] = Q
    M[nx:, nx:] = A.T
    F = expm(M * ts)
    A_d = F[nx:, nx:].T
    return A_d, A_d @ F[:nx, nx:]


def kalman_gain(n: int, sample_time_s: float, noise_input: np.ndarray, position_std_rad: float,
                velocity_std_rad_s: float, decay_rate_rad_s: float,
                true_noise_input: np.ndarray | None = None
                ) -> tuple[np.ndarray, np.ndarray]:
    """The runtime gain ``L_d`` and the stationary prediction covariance of one frozen chain.

    Parameters
    ----------
    n:
        Joints.
    sample_time_s:
        The controller's sample time ``T``.
    noise_input:
        The filter's model of how one unit of normalised model error per
        sample drives the velocities (``n x n``; eq 11 with eq 9's error):
        :func:`kalman_cells` gives ``c_w ||H^-1 diag(nu)||_2 I``.
    position_std_rad, velocity_std_rad_s:
        Per-sample RMS of the measurement noise.
    decay_rate_rad_s:
        The prescribed degree of stability ``alpha``.
    true_noise_input:
        The input the covariance ``S`` is computed under (default
        ``noise_input``): :func:`kalman_cells` gives the coupled
        ``c_w H^-1 diag(nu)``, so that ``S`` is the error the gain leaves
        under the cell's own model error, not under the bound it was designed for.

    Returns
    -------
    L_d : (3n, 2n) array
        The predictor gain of ``xi+ = A_d xi + B_d u + L_d (y - C xi)``.
    S : (3n, 3n) array
        The stationary covariance of the prediction error of the (unshifted)
        chain with that gain, driven through ``true_noise_input``.
    """
    A, _, C, _ = chain_matrices(n)
    nx = 3 * n
    Bw = np.zeros((nx, n))
    Bw[n : 2 * n] = noise_input
    shifted = A + decay_rate_rad_s * np.eye(nx)
    # One unit RMS per sample is white noise of density T.
    A_alpha, Q_d = _van_loan(shifted, sample_time_s * (Bw @ Bw.T), sample_time_s)
    Q_d = 0.5 * (Q_d + Q_d.T)
    R = np.diag(np.concatenate([np.full(n, position_std_rad**2), np.full(n, velocity_std_rad_s**2)]))
    L_alpha, _, _ = control.dlqe(A_alpha, np.eye(nx), C, Q_d, R)
    L_d = math.exp(-decay_rate_rad_s * sample_time_s) * np.asarray(L_alpha)
    Bw_true = Bw.copy()
    if true_noise_input is not None:
        Bw_true[n : 2 * n] = true_noise_input
    A_d, Q_true = _van_loan(A, sample_time_s * (Bw_true @ Bw_true.T), sample_time_s)
    Phi = A_d - L_d @ C
    # The Kronecker ('direct') method is ill-conditioned here (loads without
    # process noise, poles near 1); the bilinear transformation is not.
    S = solve_discrete_lyapunov(Phi, 0.5 * (Q_true + Q_true.T) + L_d @ R @ L_d.T, method="bilinear")
    return L_d, 0.5 * (S + S.T)


def cell_centre_inertia(d: CellDesign, lpv: Any) -> tuple[list[float], np.ndarray]:
    """The configuration at the centre of ``d``'s box and ``H`` there.

    A cell's box covers ``q2 .. qn`` (an axis it does not split spans a full
    turn: its centre is 0); a workspace design's covers every joint's range.
    """
    if d.polytope.parametrisation == "workspace":
        centre = 0.5 * (lpv.position_lower_rad + lpv.position_upper_rad)
        H, _ = lpv.inertia_and_turning(centre[None, :])
        return centre.tolist(), H[0]
    box = [(-math.pi, math.pi)] * (lpv.n - 1)
    box[: len(d.cell.config)] = list(d.cell.config)
    config = np.array([0.5 * (lo + hi) for lo, hi in box])
    return config.tolist(), lpv.inertia_at(config)


def kalman_cells(spec: DesignSpec, designs: list[CellDesign], lpv: Any) -> list[KalmanCell]:
    """The Kalman gain of every cell of ``designs``, checked as the PI gains are.

    Cells share a gain where their noise model is equal (mirror images, signs).
    """
    assert spec.lmi is not None
    n, ts = spec.n_joints, spec.controller.sample_time_s
    noise = spec.simulation.measurement_noise
    weight = spec.lmi.process_noise_weight
    _, _, C, _ = chain_matrices(n)
    base = discretise_chain(n, np.zeros((3 * n, 2 * n)), ts)  # A_d, B_d of the chain
    solved: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}
    out = []
    for d in designs:
        if d.lmi is None or not math.isfinite(d.polytope.rate_bound):
            out.append(KalmanCell(d, "not_designed"))
            continue
        config, H = cell_centre_inertia(d, lpv)
        # The model error's input H^-1 diag(nu) bounded in every direction by
        # its largest singular value: the chain is then the same on every
        # joint, and so is the gain (l kron I), as the PI design's is by its
        # structure.  The coupled input gives cross terms that move one
        # joint's load estimate for a torque change on another (a friction
        # reversal): no isolation.  A filter designed for more noise than
        # there is stays consistent: its covariance bounds the error's.
        coupled = weight * np.linalg.solve(H, np.diag(d.polytope.nu))
        noise_input = np.linalg.norm(coupled, 2) * np.eye(n)
        key = np.round(coupled, 12).tobytes()
        if key not in solved:
            solved[key] = kalman_gain(n, ts, noise_input, noise.position_std_rad,
                                      noise.velocity_std_rad_s, spec.lmi.decay_rate_rad_s,
                                      true_noise_input=coupled)
        L_d, S = solved[key]
        disc = {"A_d": base["A_d"], "B_d": base["B_d"], "L_d": L_d,
                "transition": base["A_d"] - L_d @ C}
        failures: list[str] = []
        radius, contraction = discrete_checks(replace(d, discrete=disc), failures)
        # The load estimate tau~ = diag(F~)^-1 H xi_tau at the centre, at the
        # cell's smallest scheduled gain (its highest speed): the largest error.
        obs = list(d.cell.observable)
        f = np.ones(n)
        for i, j in enumerate(obs):
            f[j] = min(d.polytope.scheduled_gain[i])
        back = np.linalg.solve(np.diag(f), H)
        S_tau = back @ S[2 * n :, 2 * n :] @ back.T
        rms = [float(math.sqrt(max(S_tau[j, j], 0.0))) for j in obs]
        verification = {"passed": not failures, "failures": failures, "spectral_radius": radius,
                        "contraction_with_rate": contraction, "certificate": None}
        # An unstable error transition is not run even uncertified: the runtime holds there.
        runnable = radius < 1.0 and math.isfinite(contraction)
        out.append(KalmanCell(d, "verified" if not failures else "failed_verification",
                              disc if runnable else {}, config, rms if runnable else [],
                              verification))
    return out
