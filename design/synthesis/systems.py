r"""Each verified cell as a discrete python-control system, and the baselines' filters.

The PI observer of eq 11 runs in torque coordinates ``xi = (q, q', xi_tau)``
with ``xi_tau = M tau~``, ``M = H(q)^-1 diag(F~)``; a cell's step matrix
``[A_d, B_d, L_d]`` (``gains.json``) gives the error transition ``Phi = A_d -
L_d C``.  With the coordinates frozen at a state of the cell (``H`` and the
scheduled gain ``F~`` there), the error ``e = xi - xi_hat`` obeys

.. math::

    e_{k+1} = \Phi e_k + \Phi E M \delta_k - L_d n_k, \qquad
    z_k = \tau_{L,k} - \hat\tau_{L,k} = C_\tau e_{k+1},

where ``delta_k`` is the load's change at sample ``k`` (Nm), ``n_k = (n_q,
n_v)`` the measurement noise (rad, rad/s), ``E`` selects ``xi_tau`` and
``C_tau = diag(F~)^-1 H E^T`` maps it back to joint loads (the estimate the
runtime reports at sample ``k`` is its prediction for ``k + 1``).
:func:`cell_error_system` builds that system; :func:`load_to_estimate` turns
it into the transfer from the load (not its change) to the estimate,
``I - Z(z) (1 - z^-1)``, with python-control's algebra.

The baselines are first-order filters of the signal they reconstruct the
load from: the DOB (eq 14) ``alpha z / (z - (1 - alpha))`` with ``alpha = 1
- e^{-k_d T}``, the momentum observer ``(1 - a) / (z - a)`` with ``a =
e^{-K_O T}`` (its residual sees a change one sample later, through the
momentum difference).  They are the load-to-estimate responses only if that
signal were the load itself -- for the DOB, eq 12's assumption ``q'' =
q''_d``; in the closed loop the tracking error's dynamics sit in between and
slow them.  The PI observer's system is the whole observer.
"""

from __future__ import annotations

from typing import Any

import control
import numpy as np

from design.synthesis.lmi import chain_matrices

__all__ = [
    "bandwidth_rad_s",
    "cell_error_system",
    "dob_load_to_estimate",
    "load_to_estimate",
    "momentum_load_to_estimate",
]


def _inputs(n: int) -> list[str]:
    return ([f"load_change[{j}]" for j in range(n)] + [f"q_noise[{j}]" for j in range(n)]
            + [f"qd_noise[{j}]" for j in range(n)])


def cell_error_system(step_matrix: Any, n: int, sample_time_s: float, inertia: Any,
                      scheduled_gain: Any) -> control.StateSpace:
    """The load-estimate error of one cell as a discrete ``control.StateSpace``.

    Parameters
    ----------
    step_matrix:
        The cell's ``[A_d, B_d, L_d]`` (``3n x 6n``), as in ``gains.json``.
    n:
        Number of joints.
    sample_time_s:
        The controller's sample time (the system's ``dt``).
    inertia:
        ``H(q)`` at the state the coordinates are frozen at, ``n x n``.
    scheduled_gain:
        ``F~`` there (the load gain at the scheduled speed, with its sign), ``(n,)``.

    Returns
    -------
    control.StateSpace
        Inputs: the load changes (Nm), the position and velocity noise (rad,
        rad/s); outputs: the load-estimate errors ``tau_L - tauhat_L`` (Nm).
        Its poles are the cell's discrete error poles, whatever the state.

    Raises
    ------
    ValueError
        On a step matrix, inertia or gain of the wrong shape, or a gain with a zero entry.
    """
    G = np.asarray(step_matrix, dtype=float)
    H = np.asarray(inertia, dtype=float)
    F = np.asarray(scheduled_gain, dtype=float)
    if G.shape != (3 * n, 6 * n):
        raise ValueError(f"step_matrix: expected shape {(3 * n, 6 * n)}, got {G.shape}")
    if H.shape != (n, n) or F.shape != (n,):
        raise ValueError(f"inertia, scheduled_gain: expected shapes {(n, n)} and {(n,)}, "
                         f"got {H.shape} and {F.shape}")
    if not np.all(np.abs(F) > 0):
        raise ValueError(f"scheduled_gain: expected non-zero entries, got {F.tolist()}")
    _, _, C, E = chain_matrices(n)
    L_d = G[:, 4 * n :]
    Phi = G[:, : 3 * n] - L_d @ C
    M = np.linalg.solve(H, np.diag(F))  # xi_tau = M tau~
    C_tau = np.linalg.solve(np.diag(F), H) @ E.T  # tau~ = diag(F~)^-1 H xi_tau
    B = np.hstack([Phi @ E @ M, -L_d])
    return control.ss(Phi, B, C_tau @ Phi, C_tau @ B, sample_time_s, inputs=_inputs(n),
                      outputs=[f"load_error[{j}]" for j in range(n)], name="pi_error")


def load_to_estimate(error_system: control.StateSpace) -> control.StateSpace:
    """``tauhat_L(z) = (I - Z_delta(z) (1 - z^-1)) tau_L(z)``: from the load to its estimate.

    ``error_system`` is :func:`cell_error_system`'s; its first ``n`` inputs
    are the load changes ``delta_k = tau_{L,k} - tau_{L,k-1}``.
    """
    n = error_system.noutputs
    dt = error_system.dt
    change = control.ss(control.tf([1.0, -1.0], [1.0, 0.0], dt)) * np.eye(n)  # 1 - z^-1
    to_error = error_system[:, :n] * change
    identity = control.ss([], [], [], np.eye(n), dt)
    out = control.ss(identity - to_error)
    return control.ss(out.A, out.B, out.C, out.D, dt, name="pi_load_to_estimate",
                      inputs=[f"load[{j}]" for j in range(n)],
                      outputs=[f"estimate[{j}]" for j in range(n)])


def dob_load_to_estimate(kd_rad_s: float, sample_time_s: float) -> control.TransferFunction:
    """The DOB's filter (eq 14, discretised exactly) from the load it reconstructs to its estimate."""
    alpha = 1.0 - np.exp(-kd_rad_s * sample_time_s)
    return control.tf([alpha, 0.0], [1.0, -(1.0 - alpha)], sample_time_s, name="dob")


def momentum_load_to_estimate(ko_rad_s: float, sample_time_s: float) -> control.TransferFunction:
    """The momentum observer's residual filter, from the unexplained torque to the residual."""
    a = np.exp(-ko_rad_s * sample_time_s)
    return control.tf([1.0 - a], [1.0, -a], sample_time_s, name="momentum")


def bandwidth_rad_s(system: Any, joint: int = 0) -> float | None:
    """Where ``|load -> estimate|`` of ``joint`` first falls 3 dB below its DC gain (rad/s).

    None if it stays above that up to the Nyquist frequency.
    """
    sub = system if system.ninputs == 1 else system[joint, joint]
    nyquist = np.pi / sub.dt
    w = np.logspace(-2, np.log10(nyquist), 2000, endpoint=False)
    mag = np.asarray(control.frequency_response(sub, w).magnitude).reshape(-1)
    dc = abs(complex(np.asarray(control.dcgain(sub)).reshape(-1)[0]))
    level = dc / np.sqrt(2.0)
    below = np.flatnonzero(mag < level)
    if not below.size:
        return None
    k = int(below[0])
    if k == 0:
        return float(w[0])
    # Between the two grid points that bracket the crossing, linear in log frequency.
    frac = (mag[k - 1] - level) / (mag[k - 1] - mag[k])
    return float(np.exp(np.log(w[k - 1]) + frac * (np.log(w[k]) - np.log(w[k - 1]))))
