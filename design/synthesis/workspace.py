"""Workspace design of the PI observer: one gain in torque coordinates for every configuration.

The cell-wise synthesis (:mod:`design.synthesis.lpv`) partitions
``(q_2..q_n, q'_1..q'_n)`` into boxes, so its cost grows exponentially with
the number of joints.  In torque coordinates ``xi = (e_q, e_v, M e_tau~)``,
``M = H(q)^-1 diag(F_L,s, 1_band)``, the error chain of eq 11 is the same at
every state: configuration and speed enter only through three bounds, which
are taken here over the whole workspace at once (``scheduling.structure:
workspace``):

* the noise input, ``beta >= ||H(q)^-1 diag(nu)||`` (``nu`` the model-error
  level of eq 9, as in the cells);
* the turning rate of the coordinates, ``delta >= ||M' M^-1||``.  The
  scheduled load gain is frozen at its value at the top speed
  (``F_L,s = F_L(max(|q'|, v_top))``, the schedule floor at ``v_top``), so
  inside the covered set ``M' M^-1 = -H^-1 H'`` and
  ``||H^-1 H'|| <= sum_a v_top,a ||H^-1 dH/dq_a||`` -- a bound that needs
  no acceleration and ``n`` matrices per configuration;
* the output map, ``||H(q)|| <= lambda``, for the certified error bound.

Each bound is the largest value over a scrambled Sobol sample of the joints'
position box times 1.1, and the verification checks every bound again, by a
second route (finite differences of ``M`` along random motions), at fresh
random states.  The bounds are sampled, not proven: the report says so.
(A norm bound from the chain's geometry alone, a theorem for every
configuration, was measured on the Panda at 983 1/s for the turning rate at
1 rad/s against 30 1/s for this sampled sum, which no pole region absorbs.)  The gain is the isotropic
``L~ = l (x) I`` of :mod:`design.synthesis.lmi`, with the same LMIs, solver
and numpy verification as a cell; the runtime applies it to every pattern of
observable joints and every sign, and is in range exactly inside the covered
set (the gains file carries the position box and the top speeds).

Cost: one LMI problem of ``3n`` states, and ``H`` with its ``n``
derivatives at each sample: polynomial in ``n``.

References
----------
.. [1] ICINCO 2011, "Detection of overload generated faults in robot
   manipulators with friction", eq 9, 11 and section 3.1.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.stats import qmc

from design.model.arm import ArmModel, ArmParameters, model_parameters
from design.model.urdf import joint_position_limits
from design.spec import DesignSpec
from design.synthesis.cells import (
    CellDesign,
    SynthesisResult,
    cell_lmi_data,
    diagnose_infeasible,
    discretise_chain,
    unscale_gain,
)
from design.synthesis.lmi import problem_for
from design.synthesis.lpv import (
    CellPolytope,
    healthy_load_bound,
    model_error_level,
    model_terms_on_grid,
)
from design.synthesis.partition import Cell, Partition
from design.synthesis.verify import (
    RADIUS_LIMIT,
    certificate_checks,
    discrete_checks,
    spectral_radius,
    verification_record,
)

__all__ = [
    "BOUND_MARGIN",
    "DESIGN_SAMPLES",
    "VERIFY_SAMPLES",
    "WorkspaceData",
    "build_workspace_data",
    "synthesize_workspace",
    "verify_workspace_cell",
    "workspace_partition",
    "workspace_polytope",
]

DESIGN_SAMPLES = 4096  # Sobol points of the position box for the bounds
VERIFY_SAMPLES = 512  # fresh random states for the verification
BOUND_MARGIN = 1.1


@dataclass
class WorkspaceData:
    """The observers' model and the covered set of a workspace design.

    Stands where :class:`~design.synthesis.lpv.LPVData` stands for cells
    (``n``, the load gain, the schedule floor).
    """

    n: int
    F_CL: np.ndarray
    F_SCL: np.ndarray
    qs: np.ndarray
    params: ArmParameters
    model: ArmModel = field(repr=False)
    position_lower_rad: np.ndarray
    position_upper_rad: np.ndarray
    top_speed_rad_s: np.ndarray
    enter_speed_rad_s: np.ndarray
    exit_speed_rad_s: np.ndarray
    _functions: dict[int, Any] = field(default_factory=dict, repr=False)  # H and dH/dq, by N
    _terms: dict[int, Any] = field(default_factory=dict, repr=False)  # model_terms_on_grid's

    @property
    def schedule_floor(self) -> np.ndarray:
        """The scheduled gain is ``F_L`` at ``max(|v|, v_top)``: constant inside the covered set."""
        return self.top_speed_rad_s

    def cosine_names(self) -> list[str]:
        """No cosine parameters: configuration enters through the bounds."""
        return []

    def load_gain_magnitude(self, speed: np.ndarray) -> np.ndarray:
        """``|F_L,i|`` at speeds ``|v|``."""
        return self.F_CL + self.F_SCL * np.exp(-np.abs(speed) / self.qs)

    def scheduled_gain_magnitude(self) -> np.ndarray:
        """``|F_L,s,i|``, the same at every state of the covered set."""
        return self.load_gain_magnitude(self.top_speed_rad_s)

    def inertia_and_turning(self, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``H`` (``N x n x n``) and ``K_a = H^-1 dH/dq_a`` (``N x n x n x n``) at ``Q`` (``N x n``)."""
        N, n = Q.shape
        if N not in self._functions:
            self._functions[N] = self.model.inertia_derivative_fun().map(N)
        H, dH = self._functions[N](Q.T)
        H = np.asarray(H).reshape(n, N, n).transpose(1, 0, 2)
        # d vec(H) / dq: column-major vec, so entry (i + n j, a) is dH_ij/dq_a.
        dH = np.asarray(dH).reshape(n * n, N, n).transpose(1, 2, 0).reshape(N, n, n, n)
        dH = dH.transpose(0, 1, 3, 2)  # (N, a, i, j)
        return H, np.linalg.solve(H[:, None], dH)

    def model_terms(self, Q: np.ndarray, V: np.ndarray) -> tuple[np.ndarray, ...]:
        """``(H, c, g, tau_FSS)`` at states ``Q``, ``V`` (``N x n``; :func:`model_terms_on_grid`)."""
        return model_terms_on_grid(self.model, self._terms, Q.T, V.T)

    def position_samples(self, count: int, seed: int) -> np.ndarray:
        """A scrambled Sobol sample of the position box, ``count x n``."""
        sobol = qmc.Sobol(d=self.n, scramble=True, seed=seed)
        unit = sobol.random(count)
        return self.position_lower_rad + unit * (self.position_upper_rad - self.position_lower_rad)

    def covered_set(self) -> dict[str, Any]:
        """The states the certificate speaks of, in the design record's words."""
        return {
            "positions_rad": [[float(a), float(b)] for a, b in
                              zip(self.position_lower_rad, self.position_upper_rad, strict=True)],
            "speeds_rad_s": [float(v) for v in self.top_speed_rad_s],
            "accelerations": "any (the frozen scheduled gain makes the turning rate "
                             "independent of q'')",
            "patterns": "every set of observable joints, every velocity sign",
        }


def build_workspace_data(spec: DesignSpec) -> WorkspaceData:
    """The observers' (mismatched) model and the covered set of ``spec``'s workspace design."""
    sch = spec.scheduling
    assert sch is not None
    params = model_parameters(spec)
    model = ArmModel(params)
    n = spec.n_joints
    if params.body is not None:
        lower, upper = joint_position_limits(params.body)
    else:
        lower, upper = np.full(n, -math.pi), np.full(n, math.pi)
    band = spec.observers.band
    return WorkspaceData(
        n=n, F_CL=params.F_CL, F_SCL=params.F_SCL, qs=params.qs, params=params, model=model,
        position_lower_rad=lower, position_upper_rad=upper,
        top_speed_rad_s=np.array([a.breakpoints_rad_s[-1] for a in sch.speed]),
        enter_speed_rad_s=np.array(band.enter_rad_s, dtype=float),
        exit_speed_rad_s=np.array(band.exit_rad_s, dtype=float),
    )


def workspace_partition(spec: DesignSpec, ws: WorkspaceData) -> Partition:
    """The one cell: every joint observable from its enter speed to its top speed."""
    assert spec.scheduling is not None
    n = ws.n
    speed = tuple((1, float(ws.enter_speed_rad_s[j]), float(ws.top_speed_rad_s[j])) for j in range(n))
    cell = Cell(index=0, observable=tuple(range(n)), config=(), config_index=(), speed=speed,
                speed_index=(0,) * n)
    return Partition(n, (), tuple((lo, hi) for _, lo, hi in speed), spec.scheduling.hysteresis,
                     (cell,))


def _model_error_level(spec: DesignSpec, ws: WorkspaceData, Q: np.ndarray,
                       rng: np.random.Generator) -> np.ndarray:
    """``nu`` (Nm) over the workspace: the cells' level (:func:`model_error_level`) at sampled states.

    Speeds are at the top speed with random signs (the Coriolis and friction
    terms grow with speed); the lag of the frozen scheduled gain behind ``F_L``
    between the enter and the top speed is a model error of the observer at the
    largest healthy load.  A design weight, as in the cells.
    """
    p = ws.params
    V = ws.top_speed_rad_s * rng.choice([-1.0, 1.0], size=Q.shape)
    terms = ws.model_terms(Q, V)
    lag = p.F_SCL * (np.exp(-ws.enter_speed_rad_s / p.qs) - np.exp(-ws.top_speed_rad_s / p.qs))
    return BOUND_MARGIN * (model_error_level(spec, p, *terms) + lag * healthy_load_bound(spec))


def workspace_polytope(spec: DesignSpec, ws: WorkspaceData, cell: Cell, *,
                       samples: int = DESIGN_SAMPLES, seed: int = 0) -> tuple[CellPolytope, dict[str, Any]]:
    """The bounds of the module docstring as a one-vertex polytope, and what they were taken over."""
    rng = np.random.default_rng(seed)
    Q = ws.position_samples(samples, seed)
    nu = _model_error_level(spec, ws, Q, rng)
    H, K = ws.inertia_and_turning(Q)
    noise = np.linalg.norm(np.linalg.solve(H, np.diag(nu)[None]), 2, axis=(-2, -1))
    turning = np.einsum("a,ka->k", ws.top_speed_rad_s, np.linalg.norm(K, 2, axis=(-2, -1)))
    inertia = np.linalg.norm(H, 2, axis=(-2, -1))
    beta = BOUND_MARGIN * float(noise.max())
    delta = BOUND_MARGIN * float(turning.max())
    lam = BOUND_MARGIN * float(inertia.max())
    smallest = np.linalg.eigvalsh(H)[:, 0]  # lambda_min(H) per sample
    fs = ws.scheduled_gain_magnitude()
    n = ws.n
    f_top, f_enter = ws.load_gain_magnitude(ws.top_speed_rad_s), ws.load_gain_magnitude(
        ws.enter_speed_rad_s)
    f_range = tuple((float(f_top[j]), float(f_enter[j])) for j in range(n))
    poly = CellPolytope(
        cell=cell,
        parametrisation="workspace",
        theta=(1.0 / lam, float(np.max(1.0 / smallest))),
        cosines=(),
        load_gain=f_range,
        scheduled_gain=tuple((float(f), float(f)) for f in fs),
        signs=(1,) * n,
        parameter_names=(),
        vertex_params=np.zeros((1, 0)),
        output_params=np.zeros((1, 0)),
        coupling=np.zeros((0, n, n)),
        noise_input=(beta * np.eye(n))[None],
        # ||row_j(diag(1/F_s) H)|| <= lambda / F_s,j: E|e_tau|^2 <= t trace of its square.
        output_map=np.diag(lam / fs)[None],
        nu=nu,
        noise_gain=beta,
        rate_bound=delta,
    )
    record = {
        "samples": samples,
        "sampling": f"scrambled Sobol points of the position box (seed {seed}); the largest "
                    f"value times {BOUND_MARGIN:g}",
        "noise_gain_bound": beta,
        "turning_rate_bound_1_s": delta,
        "inertia_norm_bound_kg_m2": lam,
        "inertia_min_eigenvalue_sampled_kg_m2": float(smallest.min()),
        "covered_set": ws.covered_set(),
    }
    return poly, record


def verify_workspace_cell(d: CellDesign, ws: WorkspaceData, *, formulation: str, seed: int,
                          samples: int = VERIFY_SAMPLES) -> dict[str, Any]:
    """The checks of :func:`design.synthesis.verify.verify_cell` for the workspace gain.

    The LMIs are rebuilt and the sampled chain checked as for a cell; then, at
    ``samples`` fresh random states of the covered set (each joint observable
    with probability 3/4, its speed uniform between its enter and top speed or
    within the band), the noise input, the inertia norm and the turning rate
    -- the last by finite differences of ``M`` along a random admissible
    motion, not by the formula the bound used -- stay below their bounds, and
    the error transition in the observer's coordinates is stable.
    """
    failures: list[str] = []
    if d.gain is None or not np.all(np.isfinite(d.gain)):
        return {"passed": False, "failures": ["gain is missing or not finite"]}
    lmis = certificate_checks(d, formulation, failures)
    radius, contraction = discrete_checks(d, failures)
    poly = d.polytope
    n = ws.n
    rng = np.random.default_rng(seed)
    lo, hi = ws.position_lower_rad, ws.position_upper_rad
    Q = rng.uniform(lo, hi, size=(samples, n))
    observable = rng.random((samples, n)) < 0.75
    speed = np.where(observable, rng.uniform(ws.enter_speed_rad_s, ws.top_speed_rad_s, (samples, n)),
                     rng.uniform(0.0, ws.exit_speed_rad_s, (samples, n)))
    V = speed * rng.choice([-1.0, 1.0], size=(samples, n))
    h = 1e-7
    H, _ = ws.inertia_and_turning(Q)
    Hb, _ = ws.inertia_and_turning(Q + h * V)
    fs = ws.scheduled_gain_magnitude()
    Phi = d.discrete["transition"]
    noise_over = inertia_over = rate_over = 0
    radii = []
    worst_rate = 0.0
    for k in range(samples):
        F = np.where(observable[k], fs * np.sign(V[k]), 1.0)
        M = np.linalg.solve(H[k], np.diag(F))
        Mb = np.linalg.solve(Hb[k], np.diag(F))
        rate = float(np.linalg.norm((Mb - M) / h @ np.linalg.inv(M), 2))
        worst_rate = max(worst_rate, rate)
        rate_over += rate > poly.rate_bound
        noise_over += np.linalg.norm(np.linalg.solve(H[k], np.diag(poly.nu)), 2) > poly.noise_gain
        inertia_over += np.linalg.norm(H[k], 2) > 1.0 / poly.theta[0]
        T = np.eye(3 * n)
        T[2 * n :, 2 * n :] = M
        radii.append(spectral_radius(np.linalg.solve(T, Phi @ T)))
    for count, what in ((noise_over, "noise input ||H^-1 diag(nu)||"),
                        (inertia_over, "inertia norm ||H||"),
                        (rate_over, "turning rate ||M' M^-1||")):
        if count:
            failures.append(f"{count} of {samples} random states exceed the {what} bound")
    if max(radii) >= RADIUS_LIMIT:
        failures.append("error dynamics in the observer's coordinates unstable at a random state")
    # A workspace design has no vertices: its one transition is the radius at every state.
    return verification_record(failures, lmis, radius, contraction, radius, max(radii), samples,
                               d.lmi.margin, turning_rate_sampled_max_1_s=worst_rate)


def synthesize_workspace(spec: DesignSpec, *,
                         progress: Callable[[int, int], None] | None = None) -> SynthesisResult:
    """Bounds, one LMI solve, discretisation and verification (``scheduling.structure: workspace``)."""
    assert spec.lmi is not None
    start = time.perf_counter()
    ws = build_workspace_data(spec)
    partition = workspace_partition(spec, ws)
    cell = partition.cells[0]
    poly, record = workspace_polytope(spec, ws, cell)
    if progress:
        progress(1, 3)
    data, scales = cell_lmi_data(spec, poly)
    scales["workspace"] = record
    d = CellDesign(cell, poly, "pending", data, scales)
    formulation = spec.lmi.formulation
    d.solution = problem_for(data, formulation).solve(data)
    if progress:
        progress(2, 3)
    sol = d.solution
    if sol.status not in ("optimal", "optimal_inaccurate") or sol.P is None:
        d.status = "solver_error" if sol.status == "solver_error" else "infeasible"
        d.diagnosis = diagnose_infeasible(spec, d)
    else:
        n = spec.n_joints
        # The least-residual step judged the LMIs only: a stepped gain the
        # checks reject gives way to the solver's own.
        for candidate in (sol, sol.as_solved()):
            d.solution = candidate
            d.gain = unscale_gain(candidate.Y, candidate.P, n, d.scaling)
            d.discrete = discretise_chain(n, d.gain, spec.controller.sample_time_s)
            d.verification = verify_workspace_cell(d, ws, formulation=formulation, seed=1)
            if d.verification["passed"] or candidate.Y_solved is None:
                break
        certified = d.verification.get("certified_objective")
        d.objective = None if certified is None else certified * d.scaling["output_scale_Nm"]
        d.status = "verified" if d.verification["passed"] else "failed_verification"
        if not d.verification["passed"]:
            d.diagnosis = "; ".join(d.verification["failures"])
    if progress:
        progress(3, 3)
    return SynthesisResult(spec=spec, partition=partition, lpv=ws,  # type: ignore[arg-type]
                           cells=[d], wall_time_s=time.perf_counter() - start, unique_problems=1,
                           workers=1)
