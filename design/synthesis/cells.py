"""One cell's design: its LMI data in scaled coordinates, gain and discretisation.

A :class:`CellDesign` carries everything known about a cell from its
polytope (:mod:`design.synthesis.lpv`) through the solve
(:mod:`design.synthesis.lmi`) to the independent verification
(:mod:`design.synthesis.verify`); :class:`SynthesisResult` holds all cells of a
run.  The scalings here map the observer of eq 11 to and from the solver's
well-conditioned coordinates, and the gain to the sampled observer the
runtime executes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy.linalg import expm

from design.spec import DesignSpec
from design.synthesis.lmi import LMIData, LMISolution, chain_matrices, problem_for
from design.synthesis.lpv import CellPolytope, LPVData
from design.synthesis.partition import Cell, Partition
from observers.gains import MIN_LOAD_GAIN

__all__ = [
    "CellDesign",
    "SynthesisResult",
    "cell_lmi_data",
    "diagnose_infeasible",
    "discretise_chain",
    "scale_gain",
    "unobservable_diagnosis",
    "unscale_gain",
]


@dataclass
class CellDesign:
    """Everything known about one cell after synthesis and verification."""

    cell: Cell
    polytope: CellPolytope
    status: str  # "verified", "infeasible", "failed_verification", "solver_error", "pending"
    lmi: LMIData | None  # None where the cell is unobservable
    scaling: dict[str, Any]
    solution: LMISolution | None = None
    gain: np.ndarray | None = None  # L~ in torque coordinates (3n x 2n)
    discrete: dict[str, np.ndarray] = field(default_factory=dict)
    objective: float | None = None  # gamma or RMS bound, Nm
    verification: dict[str, Any] = field(default_factory=dict)
    diagnosis: str = ""
    shared_with: int | None = None  # the cell whose solve this one reuses

    @property
    def exported(self) -> bool:
        """Only verified cells leave the design."""
        return self.status == "verified"


@dataclass
class SynthesisResult:
    """All cells, with the options and timings of the run."""

    spec: DesignSpec
    partition: Partition
    lpv: LPVData
    cells: list[CellDesign]
    wall_time_s: float
    unique_problems: int
    workers: int
    cluster: str | None = None  # the Dask scheduler's address, when one ran the tasks
    # The scheduled Kalman filter of the same cells (design.synthesis.kalman.KalmanCell).
    kalman: list[Any] = field(default_factory=list)

    @property
    def feasible(self) -> bool:
        """Every cell verified."""
        return all(c.exported for c in self.cells)


# ------------------------------------------------------------------ scaling
def _scales(spec: DesignSpec) -> tuple[float, float]:
    assert spec.lmi is not None
    w0 = spec.lmi.pole_disk_radius_rad_s
    noise = spec.simulation.measurement_noise
    kappa = max(noise.position_std_rad, noise.velocity_std_rad_s / w0)
    return w0, (kappa if kappa > 0 else 1e-6)


def cell_lmi_data(spec: DesignSpec, poly: CellPolytope) -> tuple[LMIData, dict[str, Any]]:
    """Scaled LMI data of one cell and the scales to undo.

    Time is scaled by ``w0 = r`` (the pole disk's radius) and the error states
    by ``kappa diag(1, w0, w0^2)`` with ``kappa`` the larger of the position
    noise and the velocity noise over ``w0``, so the noise weights are O(1);
    the load error is reported in units of ``z0`` Nm (``z0`` the largest entry
    of the scaled output map), so the objective is O(1) in every cell.
    """
    lmi = spec.lmi
    assert lmi is not None
    obs = list(poly.cell.observable)
    n = poly.noise_input.shape[1]
    w0, kappa = _scales(spec)
    ts = spec.controller.sample_time_s
    noise = spec.simulation.measurement_noise
    noise_scale = lmi.process_noise_weight / (kappa * w0**2)
    meas = np.concatenate(
        [np.full(n, noise.position_std_rad / kappa),
         np.full(n, noise.velocity_std_rad_s / (kappa * w0))]
    )
    if lmi.formulation == "mean_square":
        # White noise of per-sample RMS sigma has density sigma^2 T; time scaled by w0.
        density = math.sqrt(ts * w0)
        meas = meas * density
        noise_scale *= density
    # The loads' estimation error is the objective; where every joint is in
    # the band, the disturbances' (the output map is then H).
    output = poly.output_map[:, obs or list(range(n)), :] * (kappa * w0**2)
    z0 = float(np.abs(output).max())
    data = LMIData(
        noise_input=poly.noise_input * noise_scale,
        output=output / z0,
        measurement=meas,
        alpha=lmi.decay_rate_rad_s / w0,
        rate=poly.rate_bound / w0,
        margin=lmi.margin,
    )
    assert spec.scheduling is not None
    scales = {"time_scale_rad_s": w0, "state_scale": kappa, "output_scale_Nm": z0,
              "formulation": lmi.formulation, "sample_time_s": ts,
              "max_acceleration_rad_s2": list(spec.scheduling.max_acceleration_rad_s2),
              "band_exit_rad_s": list(spec.observers.band.exit_rad_s)}
    return data, scales


def unscale_gain(Y: np.ndarray, P: np.ndarray, n: int, scaling: dict[str, Any]) -> np.ndarray:
    """``L~`` in (unscaled) torque coordinates from the solver's ``Y = P L_s``."""
    w0, kappa = scaling["time_scale_rad_s"], scaling["state_scale"]
    L_s = np.linalg.solve(P, Y)
    D = kappa * np.concatenate([np.ones(n), np.full(n, w0), np.full(n, w0**2)])
    Sy = kappa * np.concatenate([np.ones(n), np.full(n, w0)])
    return w0 * (D[:, None] * L_s) / Sy[None, :]


def scale_gain(L: np.ndarray, n: int, scaling: dict[str, Any]) -> np.ndarray:
    """Inverse of :func:`unscale_gain` (the solver's ``L_s`` from ``L~``)."""
    w0, kappa = scaling["time_scale_rad_s"], scaling["state_scale"]
    D = kappa * np.concatenate([np.ones(n), np.full(n, w0), np.full(n, w0**2)])
    Sy = kappa * np.concatenate([np.ones(n), np.full(n, w0)])
    return (L * Sy[None, :]) / (w0 * D[:, None])


def discretise_chain(n: int, L: np.ndarray, ts: float) -> dict[str, np.ndarray]:
    """Discrete predictor observer in torque coordinates at sample time ``ts``.

    With ``A_d = exp(A T)`` and ``Gamma = int_0^T exp(A s) ds`` (Van Loan) of the
    chain, ``xi+ = A_d xi + Gamma B u + Gamma L (y - C xi)``: its error
    dynamics on the sampled chain are exactly ``A_d - Gamma L C``.
    """
    A, B, C, _ = chain_matrices(n)
    nx = 3 * n
    aug = np.zeros((2 * nx, 2 * nx))
    aug[:nx, :nx] = A
    aug[:nx, nx:] = np.eye(nx)
    ex = expm(aug * ts)
    A_d, Gamma = ex[:nx, :nx], ex[:nx, nx:]
    L_d = Gamma @ L
    return {"transition": A_d - L_d @ C, "A_d": A_d, "B_d": Gamma @ B, "L_d": L_d}


def unobservable_diagnosis(poly: CellPolytope) -> str:
    """Why a cell cannot be observed at all, or ``""``.

    Outside the band ``|F_L,i| >= F_CL,i``; if ``F_CL`` and the Stribeck
    excess both vanish over the cell, joint i's load has no effect on the
    motion (eq 8) and no observer can estimate it.  ``F_L`` is taken at the
    cell's top speed, which the partition widens by the lookup hysteresis
    (the highest speed the runtime keeps the cell for): the rule the gains
    reader applies (:func:`observers.gains.widened_interval`).
    """
    reasons = []
    for j, (f_lo, _) in zip(poly.cell.observable, poly.load_gain, strict=True):
        if not f_lo > MIN_LOAD_GAIN:
            reasons.append(
                f"joint {j + 1}: F_L = {f_lo:.3g} at the cell's top speed (with the lookup "
                "hysteresis) -- its load has no effect on the motion there (eq 8), so (A, C) is "
                "not observable"
            )
    return "; ".join(reasons)


def diagnose_infeasible(spec: DesignSpec, d: CellDesign) -> str:
    """Which constraint makes the cell infeasible.

    The pole disk and the robust decay do not depend on the vertices (the
    chain is the same in every cell): they are tried alone first.  If they
    are feasible, each performance vertex is tried alone; a vertex that fails
    alone is named with its parameters.  Otherwise the vertices together are
    what fails.
    """
    assert spec.lmi is not None
    formulation = spec.lmi.formulation
    data = d.lmi
    status = d.solution.status if d.solution is not None else "not solved"
    # Decay and disk alone: zero noise and output.
    bare = replace(
        data,
        noise_input=np.zeros_like(data.noise_input[:1]),
        output=np.zeros_like(data.output[:1]),
    )
    sol = problem_for(bare, formulation).solve(bare)
    if sol.status not in ("optimal", "optimal_inaccurate"):
        return (
            f"pole disk |s + r| < r and decay rate {spec.lmi.decay_rate_rad_s:g} rad/s cannot "
            f"hold together with the cell's rate bound {d.polytope.rate_bound:.3g} 1/s "
            f"(solver: {sol.status}); widen the disk or lower the decay rate"
        )
    bad = []
    for v in range(len(data.noise_input)):
        single = replace(data, noise_input=data.noise_input[v : v + 1], output=data.output[v : v + 1])
        sv = problem_for(single, formulation).solve(single)
        if sv.status not in ("optimal", "optimal_inaccurate"):
            params = ", ".join(f"{name} {x:.4g}" for name, x in
                               zip(d.polytope.parameter_names, d.polytope.vertex_params[v], strict=True))
            bad.append(f"vertex {v} ({params}): {sv.status}")
    if bad:
        return "performance LMI infeasible at " + "; ".join(bad[:4]) + (
            f" (+{len(bad) - 4} more)" if len(bad) > 4 else ""
        )
    if status == "solver_error":
        return (
            "the solver broke down numerically on the full cell although the pole region and "
            "every vertex alone are feasible: the cell is near the edge of feasibility -- "
            "widen the pole region or split the cell"
        )
    return (
        f"the pole region and every vertex alone are feasible, but no common Lyapunov matrix "
        f"covers all {len(data.noise_input)} vertices (solver: {status}): split the cell"
    )
