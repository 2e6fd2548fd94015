"""One Lyapunov matrix for a group of cells (``lmi.lyapunov: common``).

Within a group -- cells with the same observable joints and velocity signs --
the torque coordinates ``xi = (e_q, e_v, M_s(rho) e_tau~)`` are continuous
across cell borders, so a Lyapunov function ``V = xi^T P xi`` shared by every
cell's closed loop (each with its own gain ``Y_c = P L~_c``) certifies
stability under arbitrary switching between them.  The constraints are those
of :mod:`design.synthesis.lmi` for every cell of the group with ``P`` common; the
objective is the sum of the cells' objectives.  Groups are not shared across a
velocity reversal: ``F_L`` changes sign there, through the band.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable

import cvxpy as cp
import numpy as np

from design.spec import DesignSpec
from design.synthesis.cells import CellDesign
from design.synthesis.lmi import (
    LMIData,
    LMISolution,
    chain_matrices,
    isotropic_output_bound,
    kalman_bucy_load_variance,
    lmi_digest,
)

__all__ = ["group_key", "solve_groups"]


def group_key(d: CellDesign) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """``(observable joints, velocity signs)`` of a cell."""
    return d.cell.observable, tuple(s for s, _, _ in d.cell.speed)


def _sym(M: cp.Expression) -> cp.Expression:
    return 0.5 * (M + M.T)


def _solve_group(members: list[LMIData], formulation: str) -> list[LMISolution]:
    t0 = time.perf_counter()
    n, k = members[0].n, members[0].k
    nx = 3 * n
    I_n = np.eye(n)
    A, _, C, E = chain_matrices(n)
    p = cp.Variable((3, 3), symmetric=True)
    P = cp.kron(p, I_n)
    cons: list[cp.Constraint] = []
    ys, epss, objs, aux = [], [], [], []
    z = np.zeros
    for data in members:
        y = cp.Variable((3, 2))
        eps = cp.Variable(nonneg=True)
        Y = cp.kron(y, I_n)
        m = data.margin
        PA = P @ A - Y @ C
        decay = PA + PA.T + 2 * data.alpha * P
        D = np.diag(data.measurement)
        disk = cp.bmat([[-P, P + PA], [P.T + PA.T, -P]])
        cons.append(_sym(disk) + m * np.eye(2 * nx) << 0)
        PE = P @ E
        robust = cp.bmat([[decay + data.rate**2 * eps * (E @ E.T), PE], [PE.T, -eps * I_n]])
        cons.append(_sym(robust) + m * np.eye(nx + n) << 0)
        if formulation == "hinf":
            g = cp.Variable(nonneg=True)
            for Bv, Cv in zip(data.noise_input, data.output, strict=True):
                Bw = np.vstack([z((n, n)), Bv, z((n, n))])
                Cz = np.hstack([z((k, 2 * n)), Cv])
                PB = P @ Bw
                M = cp.bmat(
                    [
                        [decay, PB, -Y @ D, Cz.T],
                        [PB.T, -g * I_n, z((n, 2 * n)), z((n, k))],
                        [(-Y @ D).T, z((2 * n, n)), -g * np.eye(2 * n), z((2 * n, k))],
                        [Cz, z((k, n)), z((k, 2 * n)), -g * np.eye(k)],
                    ]
                )
                cons.append(_sym(M) + m * np.eye(M.shape[0]) << 0)
            objs.append(g)
            aux.append(g)
        else:
            W = cp.Variable((k, k), symmetric=True)
            for Bv in data.unique_inputs:
                Bw = np.vstack([z((n, n)), Bv, z((n, n))])
                PB = P @ Bw
                M = cp.bmat(
                    [
                        [decay, PB, -Y @ D],
                        [PB.T, -I_n, z((n, 2 * n))],
                        [(-Y @ D).T, z((2 * n, n)), -np.eye(2 * n)],
                    ]
                )
                cons.append(_sym(M) + m * np.eye(M.shape[0]) << 0)
            t = cp.Variable(nonneg=True)
            cons += isotropic_output_bound(p, t, W, [Cv @ Cv.T for Cv in data.unique_outputs])
            objs.append(cp.trace(W))
            aux.append(W)
        ys.append(Y)
        epss.append(eps)
    total = cp.sum(cp.hstack(objs))
    if formulation == "mean_square":
        # One factor for the whole sum, so its optimum is the same: of order 1,
        # for Clarabel judges its gap against max(1, |objective|) (see
        # design.synthesis.lmi.kalman_bucy_load_variance).
        total = total / sum(kalman_bucy_load_variance(data) for data in members)
    problem = cp.Problem(cp.Minimize(total), cons)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)
            problem.solve(solver=cp.CLARABEL)
        status = problem.status
    except cp.error.SolverError:
        status = "solver_error"
    stats = problem.solver_stats
    ok = status in ("optimal", "optimal_inaccurate") and p.value is not None
    wall = time.perf_counter() - t0
    out = []
    for Y, eps, a in zip(ys, epss, aux, strict=True):
        objective = None
        if ok:
            objective = float(a.value) if formulation == "hinf" else float(
                np.sqrt(max(float(np.trace(a.value)), 0.0)))
        out.append(
            LMISolution(
                status=status,
                P=np.array(P.value) if ok else None,
                Y=np.array(Y.value) if ok else None,
                eps=float(eps.value) if ok else None,
                objective=objective,
                iterations=None if stats is None else stats.num_iters,
                solve_time_s=float(stats.solve_time) if stats is not None and stats.solve_time else 0.0,
                wall_time_s=wall,
            )
        )
    return out


def solve_groups(
    spec: DesignSpec,
    designs: list[CellDesign],
    progress: Callable[[int, int], None] | None = None,
) -> int:
    """Solve every group with a common Lyapunov matrix; fills each cell's solution.

    Identical cells of a group enter once.  Returns the number of group
    problems solved.
    """

    assert spec.lmi is not None
    formulation = spec.lmi.formulation
    groups: dict[tuple[tuple[int, ...], tuple[int, ...]], list[CellDesign]] = {}
    for d in designs:
        groups.setdefault(group_key(d), []).append(d)
    for i, members in enumerate(groups.values()):
        unique: dict[str, int] = {}
        datas: list[LMIData] = []
        for d in members:
            key = lmi_digest(d.lmi, formulation)
            if key not in unique:
                unique[key] = len(datas)
                datas.append(d.lmi)
        solutions = _solve_group(datas, formulation)
        first: dict[str, int] = {}
        for d in members:
            key = lmi_digest(d.lmi, formulation)
            d.solution = solutions[unique[key]]
            if key in first:
                d.shared_with = first[key]
            else:
                first[key] = d.cell.index
        if progress:
            progress(i + 1, len(groups))
    return len(groups)
