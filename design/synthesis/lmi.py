"""LMIs of the PI observer for one cell, built once and re-solved (cvxpy, Clarabel).

The observer of eq 11 estimates ``x = (q, q', tau~)``, ``tau~`` the loads of
the observable joints and the torque disturbances of the joints in the band,
with ``x_hat' = A(rho) x_hat + B u + L(rho) (y - C x_hat)``.  Its corrections
act in torque coordinates, ``xi = T(rho) e = (e_q, e_v, M(rho) e_tau~)``,
``M = H^-1 diag(F_L,o, 1_b)`` evaluated at the measured state, with one gain
``L~`` per cell: ``L(rho) = T(rho)^-1 L~``.  The error dynamics are then

.. math::

    \\dot\\xi = (\\mathcal A - \\tilde L C + E \\Delta(t) E^T)\\,\\xi
              + B_w(\\rho) w - \\tilde L D n,
    \\qquad
    \\mathcal A = \\begin{bmatrix} 0 & I & 0\\\\ 0 & 0 & -I\\\\ 0 & 0 & 0\\end{bmatrix},

where ``Delta = M' M^-1`` (``||Delta|| <= delta``, the cell's rate bound)
comes from the coordinates turning as the state moves, ``w`` is the
normalised model error entering through ``B_w = [0; H^-1 diag(nu); 0]`` and
``n`` the normalised measurement noise.  The performance output is the load
error ``e_tau = [M^-1]_o xi_tau``.  ``B_w`` and ``M^-1`` vary over the cell:
their polytopes (adj/det parametrisation, :mod:`design.synthesis.lpv`) enter through
their vertices.  With ``Y = P L~`` every constraint is linear:

* pole disk, centre ``-r``, radius ``r`` (Chilali & Gahinet 1996):
  ``[[-r P, r P + P A_cl], [*, -r P]] <= -margin I``;
* robust decay ``alpha`` for ``||Delta|| <= delta`` (S-procedure, ``eps > 0``):
  ``[[He(P A_cl) + 2 alpha P + eps delta^2 E E^T, P E], [*, -eps I]] <= -margin I``;
* ``formulation: hinf`` -- bounded-real lemma at every vertex ``v``:
  ``[[He(P A_cl) + 2 alpha P, P B_w,v, -Y D, C_z,v^T], [*, -g I, 0, 0],
  [*, *, -g I, 0], [*, *, *, -g I]] <= -margin I``, minimise ``g``, the
  H-infinity gain from model error and measurement noise to ``e_tau``;
* ``formulation: mean_square`` -- the stationary mean-square error of the Ito
  system ``d xi = A_cl xi dt + [B_w, -L~ D] dbeta`` (white noise of the
  per-sample densities): ``[[He(P A_cl) + 2 alpha P, P B_w,v, -Y D], [*, -I, 0],
  [*, *, -I]] <= -margin I`` at the ``B_w`` vertices and
  ``[[W, C_z,v], [C_z,v^T, P]] >= 0`` at the ``C_z`` vertices bound
  ``E|e_tau|^2 <= trace W`` (``P^-1`` bounds the covariance); minimise
  ``trace W``.  With the isotropic ``P`` these are posed in the equivalent
  small form of :func:`isotropic_output_bound`.  The model error's intensity is state-multiplicative in the
  sense of Gershon, Shaked & Yaesh (2005, ch. 2) -- proportional to the
  speed; inside a cell the speed is bounded, so ``B_w`` carries the cell's
  largest intensity.

The gains are *isotropic*, ``P = p (x) I``, ``Y = y (x) I``: the same
correction per joint in torque coordinates, so a load step on one joint
leaves the other joints' estimates untouched (isolation by construction, up
to the slow turning ``Delta``).  Time is scaled by ``r`` and states by
``kappa diag(1, r, r^2)`` before solving.

References
----------
.. [1] M. Chilali, P. Gahinet, "H-infinity design with pole placement
   constraints: an LMI approach", IEEE TAC 41(3), 1996.
.. [2] E. Gershon, U. Shaked, I. Yaesh, *H-infinity Control and Estimation of
   State-multiplicative Linear Systems*, Springer 2005.
.. [3] S. Boyd, L. El Ghaoui, E. Feron, V. Balakrishnan, *Linear Matrix
   Inequalities in System and Control Theory*, SIAM 1994, sec. 5.1 and 6.3.
"""

from __future__ import annotations

import hashlib
import math
import time
import warnings
from dataclasses import dataclass, replace
from functools import cached_property
from typing import Any

import cvxpy as cp
import numpy as np

from design.synthesis.lmi_blocks import largest_eigenvalues, lmi_blocks

__all__ = [
    "GenericSolution",
    "LMIData",
    "LMISolution",
    "ObserverLMI",
    "chain_matrices",
    "disk_lmi",
    "hinf_lmi",
    "isotropic_output_bound",
    "kalman_bucy_load_variance",
    "mean_square_lmi",
    "mean_square_output",
    "minimum_variance_gain",
    "observer_lmi",
    "problem_for",
    "unobservable_modes",
]


def chain_matrices(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``A``, ``B`` (input u), ``C`` and ``E`` of the torque-coordinate chain."""
    A = np.zeros((3 * n, 3 * n))
    A[:n, n : 2 * n] = np.eye(n)
    A[n : 2 * n, 2 * n :] = -np.eye(n)
    B = np.zeros((3 * n, n))
    B[n : 2 * n] = np.eye(n)
    C = np.hstack([np.eye(2 * n), np.zeros((2 * n, n))])
    E = np.zeros((3 * n, n))
    E[2 * n :] = np.eye(n)
    return A, B, C, E


@dataclass(frozen=True)
class LMIData:
    """One cell's problem data in scaled coordinates.

    Attributes
    ----------
    noise_input:
        ``H^-1 diag(nu)`` block of ``B_w`` per vertex, ``(V, n, n)``.
    output:
        ``C_z`` acting on ``xi_tau`` per vertex, ``(V, k, n)``.
    measurement:
        Diagonal of ``D`` (position then velocity channels), ``(2n,)``.
    alpha:
        Scaled decay rate ``alpha / r``.
    rate:
        Scaled rate bound ``delta / r``.
    margin:
        Every strict inequality holds with this margin.
    pole_disk:
        Whether the pole-disk LMI and the robust decay under turning are
        posed (always, in a design).  Without them the mean-square problem is
        the steady-state Kalman-Bucy filter of the chain shifted by ``alpha``
        (the decay rate stays, in the mean-square LMI), a check of the LMIs
        against the Riccati equation.
    """

    noise_input: np.ndarray
    output: np.ndarray
    measurement: np.ndarray
    alpha: float
    rate: float
    margin: float
    pole_disk: bool = True

    @property
    def n(self) -> int:
        """Joints."""
        return int(self.noise_input.shape[1])

    @property
    def k(self) -> int:
        """Observable joints (rows of the performance output)."""
        return int(self.output.shape[1])

    @cached_property
    def unique_inputs(self) -> np.ndarray:
        """Distinct ``B_w`` vertices (they depend on fewer parameters)."""
        return _unique(self.noise_input)

    @cached_property
    def unique_outputs(self) -> np.ndarray:
        """Distinct ``C_z`` vertices."""
        return _unique(self.output)


def _unique(stack: np.ndarray) -> np.ndarray:
    """Distinct matrices of a stack, in order of first appearance (exact equality)."""
    keep: dict[bytes, np.ndarray] = {}
    for m in stack:
        keep.setdefault((m + 0.0).tobytes(), m)  # + 0.0: -0.0 and 0.0 are equal
    return np.array(list(keep.values()))


@dataclass(frozen=True)
class LMISolution:
    """Solver outcome for one cell (scaled coordinates)."""

    status: str
    P: np.ndarray | None
    Y: np.ndarray | None
    eps: float | None
    objective: float | None
    iterations: int | None
    solve_time_s: float
    wall_time_s: float
    gain_step: float = 0.0
    """How far :func:`minimum_variance_gain` moved ``Y`` (0: as solved, 1: all the way)."""
    Y_solved: np.ndarray | None = None
    """``Y`` as the solver returned it, before that step (None: not stepped)."""

    def as_solved(self) -> LMISolution:
        """This solution with ``Y`` as the solver returned it (itself if not stepped)."""
        if self.Y_solved is None:
            return self
        return replace(self, Y=self.Y_solved, gain_step=0.0, Y_solved=None)


def _sym(M: cp.Expression) -> cp.Expression:
    return 0.5 * (M + M.T)


def disk_lmi(P: cp.Expression, PA: cp.Expression, margin: Any) -> cp.Constraint:
    """Eigenvalues of ``A_cl`` in ``|s + 1| < 1`` (scaled): ``[[-P, P + PA], [*, -P]] < 0``."""
    nx = P.shape[0]
    disk = cp.bmat([[-P, P + PA], [P.T + PA.T, -P]])
    return _sym(disk) + margin * np.eye(2 * nx) << 0


def hinf_lmi(decay: cp.Expression, PB: Any, YD: cp.Expression, Cz: Any, g: cp.Expression,
             margin: Any) -> cp.Constraint:
    """Bounded-real lemma: H-infinity gain from ``[w; n]`` to ``z`` below ``g`` (with decay)."""
    nw, nn, nz = PB.shape[1], YD.shape[1], Cz.shape[0]
    z = np.zeros
    M = cp.bmat(
        [
            [decay, PB, -YD, Cz.T],
            [PB.T, -g * np.eye(nw), z((nw, nn)), z((nw, nz))],
            [-YD.T, z((nn, nw)), -g * np.eye(nn), z((nn, nz))],
            [Cz, z((nz, nw)), z((nz, nn)), -g * np.eye(nz)],
        ]
    )
    return _sym(M) + margin * np.eye(M.shape[0]) << 0


def mean_square_lmi(decay: cp.Expression, PB: Any, YD: cp.Expression, margin: Any) -> cp.Constraint:
    """``P^-1`` bounds the stationary covariance under unit white noise ``[w; n]``."""
    nw, nn = PB.shape[1], YD.shape[1]
    z = np.zeros
    M = cp.bmat(
        [
            [decay, PB, -YD],
            [PB.T, -np.eye(nw), z((nw, nn))],
            [-YD.T, z((nn, nw)), -np.eye(nn)],
        ]
    )
    return _sym(M) + margin * np.eye(M.shape[0]) << 0


def mean_square_output(W: cp.Expression, Cz: Any, P: cp.Expression) -> cp.Constraint:
    """``W >= C_z P^-1 C_z^T``, so ``E|z|^2 <= trace W``."""
    return _sym(cp.bmat([[W, Cz], [Cz.T, P]])) >> 0


def isotropic_output_bound(p: cp.Expression, t: cp.Expression, W: cp.Expression,
                           gramians: list[Any]) -> list[cp.Constraint]:
    """:func:`mean_square_output` for ``P = p (x) I`` and ``C_z = [0, 0, C_v]``, in small blocks.

    Then ``C_z P^-1 C_z^T = (p^-1)_33 C_v C_v^T``: with ``t >= (p^-1)_33``
    (Schur: ``[[p, e_3], [e_3^T, t]] >= 0``) the vertex constraints become
    ``W >= t C_v C_v^T`` -- linear in ``(W, t)``, ``k x k`` instead of
    ``(k + 3n) x (k + 3n)``, and equivalent (``C_v C_v^T >= 0``).
    """
    e3 = np.array([[0.0], [0.0], [1.0]])
    cons = [_sym(cp.bmat([[p, e3], [e3.T, cp.reshape(t, (1, 1), order="F")]])) >> 0]
    cons += [_sym(W - t * G) >> 0 for G in gramians]
    return cons


TIE_BREAK_WEIGHT = 1e-2
"""Weight of ``trace (p^-1)``, in the load's units (times the output's Gramian), beside ``trace W``.

Measured: it moves the certified bound by at most 6.2e-5 (relative) on
paper-2dof's cells and 8.7e-5 on planar-3dof's, and pins the whole ``P^-1``
to 1e-7..1e-6 where the Riccati equation gives it (up to 5.5e-5 without it);
the gain then follows from :func:`minimum_variance_gain`.
"""


def _symmetric(name: str, size: int) -> tuple[cp.Variable, cp.Expression, np.ndarray]:
    """A symmetric matrix expression over a plain vector of its upper triangle.

    A plain variable keeps its identity through cvxpy's reductions (a
    ``symmetric=True`` variable is replaced), so the solver's primal vector
    maps straight back to it; ``basis`` maps the vector to the column-major
    entries of the matrix.
    """
    rows, cols = np.triu_indices(size)
    basis = np.zeros((size * size, rows.size))
    for col, (i, j) in enumerate(zip(rows, cols, strict=True)):
        basis[i + size * j, col] = basis[j + size * i, col] = 1.0
    vec = cp.Variable(rows.size, name=name)
    return vec, cp.reshape(basis @ vec, (size, size), order="F"), basis


class _DataMap:
    """cvxpy's parameter-to-solver-data map of one compiled problem, applied directly."""

    def __init__(self, prog: Any, nvar: int, canon: Any, sparse: Any) -> None:
        self.prog, self.nvar, self.canon, self.sparse = prog, nvar, canon, sparse
        reduced = getattr(prog, "reduced_A", None)  # cvxpy's condensed map (1.4 and later)
        if reduced is not None:
            reduced.cache(False)
        self.fast = reduced is not None and getattr(reduced, "problem_data_index", None) is not None
        if self.fast:
            indices, indptr, shape = reduced.problem_data_index
            split = int(indptr[nvar])
            self.rows, self.split = int(shape[0]), split
            self.A_indices, self.A_indptr = indices[:split], indptr[: nvar + 1]
            self.b_rows = indices[split:]
            self.matrix = reduced.reduced_mat

    def _vector(self, values: dict[int, np.ndarray]) -> np.ndarray:
        p = self.prog
        return self.canon.get_parameter_vector(p.total_param_size, p.param_id_to_col,
                                               p.param_id_to_size, values.__getitem__)

    def apply(self, values: dict[int, np.ndarray]) -> tuple[np.ndarray, Any, np.ndarray]:
        """``(q, A, b)`` of Clarabel's ``A x + s = b`` form (cvxpy's sign convention)."""
        if not self.fast:
            q, _, A, b = self.prog.apply_parameters(values)
            return q, (-A).tocsc(), np.atleast_1d(b)
        vec = self._vector(values)
        flat = self.matrix @ vec
        A = self.sparse.csc_array((-flat[: self.split], self.A_indices, self.A_indptr),
                                  shape=(self.rows, self.nvar))
        b = np.zeros(self.rows)
        b[self.b_rows] = flat[self.split :]
        q = np.asarray(self.prog.q @ vec).ravel()[: self.nvar]
        return q, A, b

    def check(self, values: dict[int, np.ndarray], compiled: dict[str, Any]) -> None:
        """Fall back to ``apply_parameters`` unless the direct map reproduces cvxpy's data."""
        if not self.fast:
            return
        q, A, b = self.apply(values)
        same = (
            A.has_sorted_indices
            and np.array_equal(A.toarray(), compiled[cp.settings.A].toarray())
            and np.array_equal(b, compiled[cp.settings.B])
            and np.array_equal(q, compiled[cp.settings.C])
        )
        self.fast = bool(same)


class ObserverLMI:
    """The parametrised problem for cells of one structure.

    Built once per structure with ``cp.Parameter`` data (DPP), then re-solved
    per cell: each re-solve maps the parameters to the solver's data with
    cvxpy's compiled affine map (:meth:`solver_data`), calls Clarabel on
    exactly that data, as cvxpy's own interface does, and reads the primal
    solution back by the variables' columns -- the dual values, which
    :meth:`cvxpy.Problem.solve` would also recover for every LMI, are not
    needed.

    Parameters
    ----------
    n:
        Joints.
    k:
        Observable joints.
    n_inputs, n_outputs:
        Vertices of ``B_w`` and of ``C_z`` (for ``hinf``: of the pairs, equal).
    formulation:
        ``"hinf"`` or ``"mean_square"``.
    pole_disk:
        Pose the pole-disk LMI and the robust decay (see :class:`LMIData`).
    """

    def __init__(self, n: int, k: int, n_inputs: int, n_outputs: int, formulation: str,
                 pole_disk: bool = True) -> None:
        self.n, self.k, self.formulation = n, k, formulation
        self.n_inputs, self.n_outputs = n_inputs, n_outputs
        nx = 3 * n
        I_n = np.eye(n)
        A, _, C, E = chain_matrices(n)
        p_vec, p, self._p_basis = _symmetric("p", 3)
        y = cp.Variable((3, 2), name="y")
        eps = cp.Variable(name="eps")
        P = cp.kron(p, I_n)
        Y = cp.kron(y, I_n)
        self.p, self.y, self.eps, self.P, self.Y = p, y, eps, P, Y
        # One stacked parameter per kind: one validation per re-solve.
        self.Bw = cp.Parameter((n_inputs * n, n), name="Bw")
        out_rows = n if formulation == "hinf" else k
        # The mean-square bound needs C_z only through its Gramian C_v C_v^T.
        self.Cz = cp.Parameter((n_outputs * k, out_rows), name="Cz" if formulation == "hinf" else "G")
        self.d = cp.Parameter(2 * n, nonneg=True, name="d")
        self.alpha = cp.Parameter(nonneg=True, name="alpha")
        self.rate2 = cp.Parameter(nonneg=True, name="rate_squared")
        self.margin = cp.Parameter(nonneg=True, name="margin")
        D = cp.diag(self.d)
        m = self.margin
        PA = P @ A - Y @ C
        decay = PA + PA.T + 2 * self.alpha * P
        zeros = np.zeros
        cons: list[cp.Constraint] = [eps >= 0]
        # Pole disk (centre -1, radius 1 in scaled time); also makes P > margin I.
        if pole_disk:
            cons.append(disk_lmi(P, PA, m))
        else:
            cons.append(_sym(P) - m * np.eye(nx) >> 0)
        # Robust decay under the turning of the torque coordinates.
        PE = P @ E
        if pole_disk:
            robust = cp.bmat([[decay + self.rate2 * eps * (E @ E.T), PE], [PE.T, -eps * I_n]])
            cons.append(_sym(robust) + m * np.eye(nx + n) << 0)

        def bw(v: int) -> cp.Expression:
            return cp.vstack([zeros((n, n)), self.Bw[v * n : (v + 1) * n], zeros((n, n))])

        def cz(v: int) -> cp.Expression:
            return self.Cz[v * k : (v + 1) * k]

        self._vars: list[cp.Variable] = [p_vec, y, eps]  # p, y, eps, then gamma or (W, t)
        if formulation == "hinf":
            g = cp.Variable(name="gamma")
            self.gamma = g
            cons.append(g >= 0)
            for v in range(n_inputs):
                cons.append(hinf_lmi(decay, P @ bw(v), Y @ D,
                                     cp.hstack([zeros((k, 2 * n)), cz(v)]), g, m))
            objective: cp.Expression = g
            self._vars.append(g)
        else:
            w_vec, W, self._w_basis = _symmetric("W", k)
            self.W = W
            t = cp.Variable(name="t")
            cons.append(t >= 0)
            for v in range(n_inputs):
                cons.append(mean_square_lmi(decay, P @ bw(v), Y @ D, m))
            cons += isotropic_output_bound(p, t, W, [cz(v) for v in range(n_outputs)])
            # Clarabel judges its gap against max(1, |objective|): a bound of
            # order 1e-3 would be "solved" at an absolute gap of 1e-8 that is
            # still several per cent of it.  The scale brings it near 1.
            self.objective_scale = cp.Parameter(pos=True, name="objective_scale")
            self.tie_break = cp.Parameter(nonneg=True, name="tie_break")
            # trace W alone leaves the position and velocity blocks of P^-1
            # free (only the load block is priced): a valley of equal bounds,
            # whose gains differ by 1e-4.  A small price on the whole bound
            # picks its tightest member -- where nothing else binds, the
            # Kalman-Bucy filter, which is tightest in every direction.
            _, x, _ = _symmetric("x", 3)
            cons.append(_sym(cp.bmat([[x, np.eye(3)], [np.eye(3), p]])) >> 0)  # x >= p^-1
            objective = self.objective_scale * cp.trace(W) + self.tie_break * cp.trace(x)
            self._vars += [w_vec, t]
        self.constraints = cons
        self.problem = cp.Problem(cp.Minimize(objective), cons)
        self._static: tuple[Any, ...] | None = None

    def parameter_values(self, data: LMIData, scale: float | None = None) -> dict[cp.Parameter, np.ndarray]:
        """The value of every parameter for ``data``'s cell.

        :meth:`solver_data` applies these without cvxpy's validation of the
        parameters' attributes (``nonneg``); :func:`design.synthesis.cells.cell_lmi_data`
        builds them non-negative, and :meth:`set_parameters` validates.
        """
        if self.formulation == "hinf":
            inputs, outputs = data.noise_input, data.output
        else:
            inputs = data.unique_inputs
            outputs = np.einsum("vij,vlj->vil", data.unique_outputs, data.unique_outputs)
        values = {
            self.Bw: np.concatenate(list(inputs), axis=0),
            self.Cz: np.concatenate(list(outputs), axis=0),
            self.d: np.asarray(data.measurement, dtype=float),
            self.alpha: np.asarray(data.alpha, dtype=float),
            self.rate2: np.asarray(data.rate**2, dtype=float),
            self.margin: np.asarray(data.margin, dtype=float),
        }
        if self.formulation == "mean_square":
            # In the objective's units: the optimum (P, Y) does not depend on the load's unit.
            if scale is None:
                scale = 1.0 / kalman_bucy_load_variance(data)
            values[self.objective_scale] = np.asarray(scale)
            values[self.tie_break] = np.asarray(scale * TIE_BREAK_WEIGHT * _output_gram(data))
        return values

    def set_parameters(self, data: LMIData) -> None:
        """Assign ``data`` to the parameters (validated), e.g. for :meth:`cvxpy.Problem.solve`."""
        for param, value in self.parameter_values(data).items():
            param.value = value

    def solver_data(self, data: LMIData, scale: float | None = None) -> tuple[Any, ...]:
        """Clarabel's ``(P, q, A, b, cones, settings)`` for ``data``'s cell.

        The first call compiles the problem (cvxpy's reductions, DPP) and
        keeps cvxpy's condensed parameter-to-data map; later calls apply it
        to the parameter vector (one sparse product, as
        ``ParamConeProg.apply_parameters`` does) and cut ``A`` and ``b`` out
        of the result by the fixed column pointers.  The map is checked once
        against ``apply_parameters``; where it differs (another cvxpy
        layout) ``apply_parameters`` itself is used.
        """
        import clarabel
        from cvxpy.cvxcore.python import canonInterface
        from cvxpy.reductions.solvers.conic_solvers.clarabel_conif import dims_to_solver_cones
        from scipy import sparse

        values = {p.id: v for p, v in self.parameter_values(data, scale).items()}
        if self._static is None:
            self.set_parameters(data)
            compiled, _, _ = self.problem.get_problem_data(cp.CLARABEL)
            prog = compiled[cp.settings.PARAM_PROB]
            columns = {v.id: prog.var_id_to_col[v.id] for v in self._vars}
            nvar = compiled[cp.settings.C].size
            settings = clarabel.DefaultSettings()
            settings.verbose = False
            static = _DataMap(prog, nvar, canonInterface, sparse)
            self._static = (static, columns, sparse.csc_array((nvar, nvar)),
                            dims_to_solver_cones(compiled["dims"]), settings)
            static.check(values, compiled)
        static, _, quad, cones, settings = self._static
        q, A, b = static.apply(values)
        return quad, q, A, b, cones, settings

    def _solve_via_data(self, data: LMIData, scale: float | None = None
                        ) -> tuple[str, int | None, float, list[np.ndarray] | None]:
        """Clarabel on :meth:`solver_data`: status, iterations, solve time and the variables' values."""
        import clarabel
        from cvxpy.reductions.solvers.conic_solvers.clarabel_conif import CLARABEL

        problem_data = self.solver_data(data, scale)
        assert self._static is not None
        columns = self._static[1]
        raw = clarabel.DefaultSolver(*problem_data).solve()
        status = CLARABEL.STATUS_MAP.get(str(raw.status), "solver_error")
        values = None
        if status in ("optimal", "optimal_inaccurate"):
            x = np.asarray(raw.x)
            values = [x[columns[v.id] : columns[v.id] + v.size] for v in self._vars]
        return status, int(raw.iterations), float(raw.solve_time), values

    def _rescaled(self, data: LMIData, first: tuple[Any, ...], scale: float) -> tuple[Any, ...]:
        """Solve again, scaled by the bound found, when the estimate of its order was off.

        :func:`kalman_bucy_load_variance` tracks the optimum while the decay
        rate is not small; as it goes to zero the Kalman-Bucy load variance
        does too and the pole constraints, not the noise, set the optimum.
        Then (the scaled objective outside [0.1, 10], or the solve not
        optimal) the value found sets the scale of a second solve, kept if
        it ends no worse.
        """
        status, iterations, solve_time, values = first
        trace_w = float(np.trace((self._w_basis @ values[3]).reshape(self.k, self.k, order="F")))
        if status == "optimal" and 0.1 <= trace_w * scale <= 10.0:
            return first
        if not (math.isfinite(trace_w) and trace_w > 0.0):
            return first
        again = self._solve_via_data(data, 1.0 / trace_w)
        rank = {"optimal": 0, "optimal_inaccurate": 1}
        if again[3] is None or rank.get(again[0], 2) > rank.get(status, 2):
            return first
        return again[0], (iterations or 0) + (again[1] or 0), solve_time + again[2], again[3]

    def solve(self, data: LMIData) -> LMISolution:
        """Set the cell's data and solve with Clarabel (twice where :meth:`_rescaled` asks)."""
        t0 = time.perf_counter()
        try:
            with warnings.catch_warnings():
                # "optimal_inaccurate" is a status here, judged by the verification.
                warnings.simplefilter("ignore", UserWarning)
                scale = None if self.formulation == "hinf" else 1.0 / kalman_bucy_load_variance(data)
                first = self._solve_via_data(data, scale)
                status, iterations, solve_time, values = (
                    self._rescaled(data, first, scale) if scale is not None and first[3] is not None else first)
        except (cp.error.SolverError, ValueError, KeyError):
            status, iterations, solve_time, values = "solver_error", None, 0.0, None
        ok = status in ("optimal", "optimal_inaccurate") and values is not None
        P = Y = eps = objective = None
        if ok:
            assert values is not None
            p = (self._p_basis @ values[0]).reshape(3, 3, order="F")
            y = values[1].reshape(3, 2, order="F")
            # P = p (x) I_n, Y = y (x) I_n: formed from the small variables directly.
            P, Y, eps = np.kron(p, np.eye(self.n)), np.kron(y, np.eye(self.n)), float(values[2][0])
            if self.formulation == "hinf":
                objective = float(values[3][0])
            else:
                W = (self._w_basis @ values[3]).reshape(self.k, self.k, order="F")
                objective = float(np.sqrt(max(float(np.trace(W)), 0.0)))
        solution = LMISolution(
            status=status,
            P=P,
            Y=Y,
            eps=eps,
            objective=objective,
            iterations=iterations,
            solve_time_s=solve_time,
            wall_time_s=0.0,
        )
        if ok and self.formulation == "mean_square":
            solution = minimum_variance_gain(data, solution)
        return replace(solution, wall_time_s=time.perf_counter() - t0)


def _output_gram(data: LMIData) -> float:
    """Largest ``trace C_v C_v^T`` over the cell's output vertices."""
    return max(float(np.sum(c * c)) for c in data.unique_outputs)


def kalman_bucy_load_variance(data: LMIData) -> float:
    """Order of magnitude of the mean-square optimum ``trace W``, for scaling it.

    One joint's chain shifted by the decay rate, driven by the largest noise
    intensity of the cell's ``B_w`` vertices and measured with the largest
    noise of each channel: its steady-state Kalman-Bucy load variance (the
    Riccati equation, no pole constraint) times the largest ``trace C_v
    C_v^T``.  The constrained, robust optimum lies above it: 1.07 to 1.19
    times it on paper-2dof's cells.  As the decay rate goes to zero the
    Kalman-Bucy load variance does too (the load carries no process noise)
    while the pole constraints keep the optimum up; :meth:`ObserverLMI._rescaled`
    then re-solves at the scale of the value found.  1.0 where the Riccati
    equation has no stabilising solution (a noise-free channel, zero decay).
    """
    from scipy.linalg import solve_continuous_are

    n = data.n
    d = np.asarray(data.measurement, dtype=float)
    beta2 = max(float(np.linalg.eigvalsh(B @ B.T)[-1]) for B in data.unique_inputs)
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, -1.0], [0.0, 0.0, 0.0]]) + data.alpha * np.eye(3)
    C = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    gram = _output_gram(data)
    try:
        S = solve_continuous_are(A.T, C.T, np.diag([0.0, beta2, 0.0]),
                                 np.diag([d[:n].max() ** 2, d[n:].max() ** 2]))
        value = float(S[2, 2]) * gram
    except (np.linalg.LinAlgError, ValueError):
        return 1.0
    return value if math.isfinite(value) and value > 0.0 else 1.0


def minimum_variance_gain(data: LMIData, sol: LMISolution, steps: int = 20) -> LMISolution:
    """Among the gains that ``sol.P`` certifies, move toward the one of least Riccati residual.

    ``P`` alone fixes the mean-square bound (``E|e_tau|^2 <= trace C_z P^-1
    C_z^T``, :func:`design.synthesis.verify.rebuild_lmis`), and the bound is
    flat in ``Y``: an interior-point solver stops with ``Y`` anywhere in a
    shallow valley (its error costs the objective only to second order), so
    ``L = P^-1 Y`` is pinned to ~1e-4 while ``P`` is pinned to ~1e-6.  The
    mean-square LMI's Schur complement is ``He(P A) + 2 alpha P + margin I +
    (P B_w B_w^T P + Y D D^T Y^T) / (1 - margin) - Y C - C^T Y^T``,
    matrix-convex in ``Y`` with its least value at ``Y* = (1 - margin) C^T
    (D D^T)^-1``: ``L = P^-1 C^T R^-1``, the Kalman gain of the covariance
    bound.  Every LMI is affine in ``Y``, so the ``theta`` in ``[0, 1]`` for
    which ``Y + theta (Y* - Y)`` keeps each LMI's largest eigenvalue at or
    below ``-margin`` (or at its value as solved, where the solver left less
    slack) form an interval from 0; bisection finds its end to ``2^-steps``.
    The bound is unchanged and every LMI keeps at least the margin (a step
    may use up the slack above it).  Where no pole constraint binds (one
    vertex, no disk) the step is 1 and the gain is ``(1 - margin) P^-1 C^T
    R^-1``, the steady-state Kalman-Bucy filter's to the accuracy of ``P``;
    in the examples' cells the disk binds at the solver's point and the step
    is 0 (measured on paper-2dof's 48 and planar-3dof's problems), so their
    gains are the solver's.  The exported gain is verified as any other, and
    a cell whose stepped gain fails that verification is verified again
    with ``Y`` as solved (``Y_solved``).
    Skipped (step 0) for a noise-free channel or a measurement noise that
    differs between joints (``Y*`` would not be isotropic).
    """
    if sol.P is None or sol.Y is None or sol.eps is None:
        return sol
    n = data.n
    d = np.asarray(data.measurement, dtype=float)
    if np.any(d <= 0.0):  # a noise-free channel: no finite least-residual gain
        return sol
    if np.ptp(d[:n]) > 0.0 or np.ptp(d[n:]) > 0.0:  # Y* would not be isotropic, y (x) I
        return sol
    P, Y0, eps = sol.P, sol.Y, sol.eps
    _, _, C, _ = chain_matrices(n)
    step = (1.0 - data.margin) * C.T / (d * d)[None, :] - Y0
    posed = slice(0, 3) if data.pole_disk else slice(2, 3)  # without the disk, mean-square only
    # Affine in theta: M(theta) = M(0) + theta (M(1) - M(0)).
    start = lmi_blocks(data, P, Y0, eps)[posed]
    slope = [m1 - m0 for m0, m1 in zip(start, lmi_blocks(data, P, Y0 + step, eps)[posed], strict=True)]
    limits = [np.maximum(largest_eigenvalues(m), -data.margin) for m in start]

    def holds(theta: float) -> bool:
        return all(np.all(largest_eigenvalues(m0 + theta * dm) <= limit)
                   for m0, dm, limit in zip(start, slope, limits, strict=True))

    lo = 1.0 if holds(1.0) else 0.0
    if lo == 0.0:
        hi = 1.0
        for _ in range(steps):
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if holds(mid) else (lo, mid)
    return sol if lo == 0.0 else replace(sol, Y=Y0 + lo * step, gain_step=lo, Y_solved=Y0)


_CACHE: dict[tuple[int, int, int, int, str], ObserverLMI] = {}


def lmi_digest(data: LMIData, formulation: str) -> str:
    """Hash of a cell's LMI problem: equal digests have the same solution.

    ``C_z`` enters only through ``C_z^T C_z`` up to a congruence with
    ``diag(I, .., -I)``, so its sign is factored out: cells of opposite
    velocity signs share one solve.
    """
    h = hashlib.sha256(formulation.encode())
    cz = np.array([c.T @ c for c in data.output])
    for arr in (data.noise_input, cz, data.measurement):
        h.update(np.round(np.asarray(arr, dtype=float), 12).tobytes())
    h.update(np.array([data.alpha, data.rate, data.margin]).round(15).tobytes())
    if not data.pole_disk:  # (designs always pose it: their digests are as before)
        h.update(b"no pole disk")
    return h.hexdigest()[:20]


def problem_for(data: LMIData, formulation: str) -> ObserverLMI:
    """The process-wide cached problem for ``data``'s structure (built on first use)."""
    if formulation == "hinf":
        n_in = n_out = len(data.noise_input)
    else:
        n_in, n_out = len(data.unique_inputs), len(data.unique_outputs)
    key = (data.n, data.k, n_in, n_out, formulation, data.pole_disk)
    if key not in _CACHE:
        _CACHE[key] = ObserverLMI(data.n, data.k, n_in, n_out, formulation, data.pole_disk)
    return _CACHE[key]


# ------------------------------------------------------------------ any (A, C)
@dataclass(frozen=True)
class GenericSolution:
    """Outcome of :func:`observer_lmi`."""

    status: str
    L: np.ndarray | None
    P: np.ndarray | None
    objective: float | None
    diagnosis: str


def unobservable_modes(A: np.ndarray, C: np.ndarray, alpha: float, tol: float = 1e-9) -> list[complex]:
    """Eigenvalues of ``A`` with real part >= -alpha that ``C`` cannot see (PBH test)."""
    modes = []
    nx = A.shape[0]
    for lam in np.linalg.eigvals(A):
        if lam.real >= -alpha - tol:
            s = np.linalg.svd(np.vstack([A - lam * np.eye(nx), C]), compute_uv=False)
            if s.min() <= tol * max(1.0, float(s.max())):
                modes.append(complex(lam))
    return modes


def observer_lmi(
    A: np.ndarray,
    C: np.ndarray,
    *,
    Bw: np.ndarray,
    Cz: np.ndarray,
    D: np.ndarray,
    alpha: float,
    disk_radius: float,
    formulation: str = "hinf",
    margin: float = 1e-7,
) -> GenericSolution:
    """Observer gain ``L`` for one LTI model ``x' = A x + Bw w``, ``y = C x + D n``.

    The same constraints as the cells' problems (:func:`disk_lmi`,
    :func:`hinf_lmi`, :func:`mean_square_lmi`, :func:`mean_square_output`) with a
    free ``P``, time scaled by ``disk_radius``.  Infeasible is a status; the
    diagnosis names unobservable modes that the decay rate cannot move.
    """
    r = float(disk_radius)
    nx, ny = A.shape[0], C.shape[0]
    As, Bs = A / r, Bw / r
    P = cp.Variable((nx, nx), symmetric=True)
    Y = cp.Variable((nx, ny))
    PA = P @ As - Y @ C
    decay = PA + PA.T + 2 * (alpha / r) * P
    cons = [disk_lmi(P, PA, margin)]
    if formulation == "hinf":
        # L2 gains do not change with the time scale: w enters through Bw / r,
        # n through L_s D with L_s = L / r.
        g = cp.Variable(nonneg=True)
        cons.append(hinf_lmi(decay, P @ Bs, Y @ D, Cz, g, margin))
        objective: cp.Expression = g
    else:
        W = cp.Variable((Cz.shape[0], Cz.shape[0]), symmetric=True)
        # Unit-density white noise in t is density-r noise in tau = r t:
        # dx = (A_s - L_s C) x dtau + Bw/sqrt(r) dbeta_w - L_s D sqrt(r) dbeta_n.
        cons.append(mean_square_lmi(decay, P @ (Bw / np.sqrt(r)), Y @ (D * np.sqrt(r)), margin))
        cons.append(mean_square_output(W, Cz, P))
        objective = cp.trace(W)
    prob = cp.Problem(cp.Minimize(objective), cons)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        try:
            prob.solve(solver=cp.CLARABEL)
            status = prob.status
        except cp.error.SolverError:
            status = "solver_error"
    if status in ("optimal", "optimal_inaccurate") and P.value is not None:
        # Accept only what checks out in numpy: P > 0 and the closed-loop poles
        # in the region (an inaccurate solution may be neither).
        Pv = np.array(P.value)
        L = r * np.linalg.solve(Pv, Y.value)
        poles = np.linalg.eigvals(A - L @ C)
        if (
            np.linalg.eigvalsh(0.5 * (Pv + Pv.T)).min() > 0
            and np.all(poles.real < -alpha * (1 - 1e-9))
            and np.all(np.abs(poles + r) < r)
        ):
            value = float(g.value) if formulation == "hinf" else float(
                np.sqrt(max(np.trace(W.value), 0.0)))
            return GenericSolution(status, L, Pv, value, "")
        status = f"{status} (rejected: the returned P and L do not satisfy the constraints)"
    modes = unobservable_modes(A, C, alpha)
    diagnosis = (
        f"unobservable mode(s) {', '.join(f'{m.real:.4g}{m.imag:+.4g}j' for m in modes)} of (A, C) "
        f"cannot be moved left of -{alpha:g} rad/s"
        if modes
        else f"solver status {status}"
    )
    return GenericSolution(status, None, None, None, diagnosis)
