"""Independent verification of every exported gain (numpy and SciPy's linear algebra, no solver).

For a cell's exported gain ``L~`` (torque coordinates) the checks are
re-derived from the gain and the certificate, not taken from the solver:

1. the LMIs of :mod:`design.synthesis.lmi` rebuilt in numpy from ``P``, ``eps`` and the
   *exported* gain (rescaled, ``Y = P L_s``) hold with at least half the
   margin at every vertex; the certified objective is recomputed from ``P``;
2. the discretised error dynamics of the runtime at the sample time have
   spectral radius < 1; in the observer's own coordinates, at every vertex
   and at random interior points of the cell, ``T(rho)^-1 Phi T(rho)`` is
   rebuilt from the coupling there and checked as well;
3. one sample of the coordinates turning at the cell's rate bound keeps the
   error contracting: with ``P_d`` the discrete Lyapunov matrix of
   ``Phi / g`` (``g = (1 + rho(Phi)) / 2``, scaled states), for which
   ``||Phi||_Pd < g``, require ``||Phi||_Pd + delta T ||E E^T Phi||_Pd < 1``;
4. random interior points of the cell lie in the polytopes the LMIs used
   (coupling, noise input or its norm bound, output map:
   :meth:`design.synthesis.lpv.CellPolytope.contains`), and their rate ``||M' M^-1||``
   under random admissible motion stays below the bound.

A cell that fails any check is reported with the reason and never exported.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.linalg import solve_discrete_lyapunov

from design.synthesis.lmi_blocks import chain as _chain
from design.synthesis.lmi_blocks import largest_eigenvalues, lmi_blocks

if TYPE_CHECKING:  # annotations only: this module imports no solver or CAS
    from design.synthesis.cells import CellDesign
    from design.synthesis.lpv import LPVData

__all__ = ["certificate_checks", "discrete_checks", "p_norm", "rebuild_lmis", "spectral_radius",
           "verification_record", "verify_cell"]

RADIUS_LIMIT = 1.0 - 1e-9


def spectral_radius(M: np.ndarray) -> float:
    """Largest eigenvalue magnitude."""
    return float(np.max(np.abs(np.linalg.eigvals(M))))


def p_norm(M: np.ndarray, P: np.ndarray) -> float:
    """Induced norm ``||P^1/2 M P^-1/2||_2``."""
    w, V = np.linalg.eigh(P)
    root = (V * np.sqrt(w)) @ V.T
    inv_root = (V / np.sqrt(w)) @ V.T
    return float(np.linalg.norm(root @ M @ inv_root, 2))


def _scaled_gain(d: CellDesign) -> np.ndarray:
    n = d.lmi.n
    w0, kappa = d.scaling["time_scale_rad_s"], d.scaling["state_scale"]
    D = kappa * np.concatenate([np.ones(n), np.full(n, w0), np.full(n, w0**2)])
    Sy = kappa * np.concatenate([np.ones(n), np.full(n, w0)])
    return (d.gain * Sy[None, :]) / (w0 * D[:, None])


def rebuild_lmis(d: CellDesign, formulation: str) -> dict[str, float]:
    """Largest eigenvalue of every rebuilt LMI family (all must be <= -margin/2)."""
    data = d.lmi
    P, eps = d.solution.P, d.solution.eps
    n, k = data.n, data.k
    nx = 3 * n
    Y = P @ _scaled_gain(d)
    disk, robust, mean_square = lmi_blocks(data, P, Y, eps)
    out: dict[str, float] = {"pole_disk": float(largest_eigenvalues(disk)[0]),
                             "robust_decay": float(largest_eigenvalues(robust)[0])}
    if formulation == "mean_square":
        # Its performance LMI involves B_w alone: each distinct vertex once.
        out["performance"] = float(largest_eigenvalues(mean_square).max())
    else:
        A, C, _ = _chain(n)
        PA = P @ A - Y @ C
        decay = PA + PA.T + 2 * data.alpha * P
        D = np.diag(data.measurement)
        g = d.solution.objective
        perf = -math.inf
        for v in range(len(data.noise_input)):
            Bw = np.zeros((nx, n))
            Bw[n : 2 * n] = data.noise_input[v]
            Cz = np.hstack([np.zeros((k, 2 * n)), data.output[v]])
            PB = P @ Bw
            M = np.block(
                [
                    [decay, PB, -Y @ D, Cz.T],
                    [PB.T, -g * np.eye(n), np.zeros((n, 2 * n)), np.zeros((n, k))],
                    [(-Y @ D).T, np.zeros((2 * n, n)), -g * np.eye(2 * n), np.zeros((2 * n, k))],
                    [Cz, np.zeros((k, n)), np.zeros((k, 2 * n)), -g * np.eye(k)],
                ]
            )
            perf = max(perf, float(np.linalg.eigvalsh(0.5 * (M + M.T)).max()))
        out["performance"] = perf
    out["P_min_eig"] = float(np.linalg.eigvalsh(P).min())
    if formulation == "mean_square":
        # E|e_tau|^2 <= max_v trace(C_z,v P^-1 C_z,v^T): the bound P itself certifies.
        bound = max(
            float(np.trace(np.hstack([np.zeros((k, 2 * n)), Cz]) @ np.linalg.solve(
                P, np.hstack([np.zeros((k, 2 * n)), Cz]).T)))
            for Cz in data.output
        )
        out["certified_objective"] = math.sqrt(max(bound, 0.0))
    else:
        out["certified_objective"] = float(d.solution.objective)
    return out


def certificate_checks(d: CellDesign, formulation: str, failures: list[str]) -> dict[str, float]:
    """Check 1 of the module docstring: the rebuilt LMIs; appends to ``failures``."""
    margin = d.lmi.margin
    lmis = rebuild_lmis(d, formulation)
    for name in ("pole_disk", "robust_decay", "performance"):
        if lmis[name] > -0.5 * margin:
            failures.append(f"{name} LMI: largest eigenvalue {lmis[name]:.3e} > -margin/2")
    if lmis["P_min_eig"] < 0.5 * margin:
        failures.append(f"P not positive definite with margin (min eig {lmis['P_min_eig']:.3e})")
    return lmis


def discrete_checks(d: CellDesign, failures: list[str]) -> tuple[float, float]:
    """Checks 2 and 3 on the sampled chain: ``(spectral radius, contraction)``; appends to ``failures``."""
    n = d.lmi.n
    ts = d.scaling["sample_time_s"]
    Phi = d.discrete["transition"]
    radius = spectral_radius(Phi)
    if radius >= RADIUS_LIMIT:
        failures.append(f"discrete error dynamics unstable (radius {radius:.12f})")
    # Contraction with one sample of turning coordinates, in a Lyapunov norm
    # of Phi itself (scaled states; the continuous certificate's norm is not
    # Phi's): ||Phi||_Pd < g by construction, the turning must fit in 1 - g.
    _, _, E = _chain(n)
    contraction = math.inf
    if radius < RADIUS_LIMIT:
        w0 = d.scaling["time_scale_rad_s"]
        D = np.concatenate([np.ones(n), np.full(n, w0), np.full(n, w0**2)])
        Phi_s = Phi * D[None, :] / D[:, None]
        G = Phi_s / (0.5 * (1.0 + radius))
        P_d = solve_discrete_lyapunov(G.T, np.eye(G.shape[0]))  # G^T P G - P = -I
        contraction = p_norm(Phi_s, P_d) + d.polytope.rate_bound * ts * p_norm(E @ E.T @ Phi_s, P_d)
    if contraction >= 1.0:
        failures.append(f"one sample of turning coordinates is not contracting ({contraction:.9f})")
    return radius, contraction


def verify_cell(
    d: CellDesign, lpv: LPVData, *, formulation: str, seed: int, samples: int = 32
) -> dict[str, Any]:
    """All checks for one cell; ``passed`` and the ``failures`` found.

    Parameters
    ----------
    d:
        The cell with its exported gain, discrete matrices and certificate.
    lpv:
        The observers' model (couplings at interior points).
    formulation:
        ``"hinf"`` or ``"mean_square"``: which performance LMI to rebuild.
    seed:
        Seed of the interior sample points.
    samples:
        Number of interior points.
    """
    margin = d.lmi.margin
    failures: list[str] = []
    if d.gain is None or not np.all(np.isfinite(d.gain)):
        return {"passed": False, "failures": ["gain is missing or not finite"]}
    lmis = certificate_checks(d, formulation, failures)
    n = lpv.n
    Phi = d.discrete["transition"]
    radius, contraction = discrete_checks(d, failures)
    cell = d.cell
    obs = list(cell.observable)
    poly = d.polytope
    rng = np.random.default_rng(seed)
    radii, outside, too_fast = [], 0, 0
    vertex_radii = []
    for Mv in poly.coupling:
        T = np.eye(3 * n)
        T[2 * n :, 2 * n :] = Mv
        vertex_radii.append(spectral_radius(np.linalg.solve(T, Phi @ T)))
    a_max = np.asarray(d.scaling["max_acceleration_rad_s2"], dtype=float)
    band_exit = np.asarray(d.scaling["band_exit_rad_s"], dtype=float)
    box = [(-math.pi, math.pi)] * (n - 1)
    box[: len(cell.config)] = list(cell.config)
    for _ in range(samples):
        config = np.array([rng.uniform(lo, hi) for lo, hi in box])
        qd = np.zeros(n)
        for j, (s, lo, hi) in zip(obs, cell.speed, strict=True):
            qd[j] = s * rng.uniform(lo, hi)
        M = lpv.coupling(config, qd, cell.observable, scheduled=True)
        outside += not poly.contains(config, qd, lpv)
        T = np.eye(3 * n)
        T[2 * n :, 2 * n :] = M
        radii.append(spectral_radius(np.linalg.solve(T, Phi @ T)))
        # Rate of the coordinates under a random admissible motion: the
        # configuration moves at the joint speeds (a band joint at most at its
        # exit speed), q'' is bounded by the spec's accelerations.
        speed = qd.copy()
        for j in range(n):
            if j not in obs:
                speed[j] = rng.uniform(-1, 1) * band_exit[j]
        a_dir = rng.uniform(-1, 1, n) * a_max
        h = 1e-7
        config_b = config + h * speed[1:]
        qdb = qd + h * np.where(np.isin(np.arange(n), obs), a_dir, 0.0)
        Mb = lpv.coupling(config_b, qdb, cell.observable, scheduled=True)
        rate = np.linalg.norm((Mb - M) / h @ np.linalg.inv(M), 2)
        too_fast += rate > poly.rate_bound
    if outside:
        failures.append(f"{outside} of {samples} interior points fall outside the cell's polytopes")
    if too_fast:
        failures.append(f"{too_fast} of {samples} interior motions turn faster than the rate bound")
    if max(radii + vertex_radii) >= RADIUS_LIMIT:
        failures.append("error dynamics in the observer's coordinates unstable at a vertex or inside")
    return verification_record(failures, lmis, radius, contraction, max(vertex_radii), max(radii),
                               samples, margin)


def verification_record(failures: list[str], lmis: dict[str, float], radius: float,
                        contraction: float, vertex_radius: float, interior_radius: float,
                        samples: int, margin: float, **extra: Any) -> dict[str, Any]:
    """What a verification found, as the design record keeps it (``extra``: further figures)."""
    return {
        "passed": not failures,
        "failures": failures,
        "lmi_max_eig": {k: lmis[k] for k in ("pole_disk", "robust_decay", "performance")},
        "P_min_eig": lmis["P_min_eig"],
        "spectral_radius": radius,
        "spectral_radius_vertices_max": vertex_radius,
        "spectral_radius_interior_max": interior_radius,
        "contraction_with_rate": contraction,
        "interior_samples": samples,
        "margin": margin,
        "certified_objective": lmis["certified_objective"],
        **extra,
    }
