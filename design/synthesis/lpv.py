"""The LPV model of eq 11, its partition into cells and a polytope per cell.

Eq 11 writes the closed loop with the load as ``x' = A(rho) x + B u + w`` with
``x = (q, q', tau_L)`` and ``A(rho) = [[0, I, 0], [0, 0, -H(q)^-1 F_L(q')],
[0, 0, 0]]``.  The scheduling variables are the configuration angles ``H``
depends on (``q_2 .. q_n``) and the joint velocities (``F_L``).  Cells are
boxes of those variables; speeds below the low-velocity band's enter speed are
excluded (the load is not observable there).  A cell may leave some joints in
the band (a *pattern* of observable joints): their loads are held, and the
observer estimates instead their unknown friction as a torque disturbance
``delta_j`` entering through ``H^-1 e_j`` -- so a joint breaking away from
standstill is not read as a load on the joints that move.  The coupling of
the estimated quantities is then always square,
``M = H^-1 diag(F_L,o, 1_b)`` (observable loads, band disturbances).

``H`` of a planar arm is affine in the cosines of sums of relative angles,
``H = H_0 + sum_m cos(psi_m) H_m`` (``psi = q2`` for two links; ``q2``,
``q3``, ``q2 + q3`` for three).  For each cell, polytopes of what the LMIs
need are built over the box of those cosines and of ``|F_L,i|``: the output
map ``diag(1/F~) H`` is multi-affine in them for any number of links.  For
two links a structure-preserving parametrisation covers the coupling and
the model-error input too (``c = cos q2``):

.. math::

    H^{-1} F_L = \\theta\\,\\mathrm{adj}(H_0 + c H_1)\\,\\mathrm{diag}(s_i f_i),
    \\qquad \\theta = 1/\\det H,

which is multi-affine in ``(theta, c, f_1, .., f_n)``; the box of those
parameters over the cell gives vertices that are all genuine, non-singular
coupling matrices (bounding the entries of ``H^-1`` one by one would not).
For three links and more ``adj(H)`` is quadratic in the cosines, and the
model-error input enters through a norm bound (:class:`CellPolytope`).

References
----------
.. [1] ICINCO 2011, "Detection of overload generated faults in robot
   manipulators with friction", eq 11 and section 3.1.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from design.errors import UsageError
from design.model.arm import ArmModel, ArmParameters, model_parameters
from design.spec import ConstantThreshold, DesignSpec
from design.synthesis.partition import Cell

__all__ = [
    "PARAMETRISATIONS",
    "CellPolytope",
    "LPVData",
    "build_lpv_data",
    "cell_polytope",
    "healthy_load_bound",
    "model_error_level",
    "model_terms_on_grid",
    "noise_gain_bound",
]


# ------------------------------------------------------------------ LPV data
@dataclass(frozen=True)
class LPVData:
    """Numeric pieces of the observers' model that the polytopes need.

    ``H(q) = H0 + sum_m cos(psi_m) H_m`` with ``psi_m`` the sum of the
    relative angles in ``cosine_spans[m]`` (:meth:`ArmModel.inertia_cosine_terms`);
    ``F_L,i(v) = (F_CL + F_SCL exp(-|v|/qs)) sgn v``.  Configurations are
    given as the angles ``(q_2 .. q_n)`` that ``H`` depends on.
    """

    n: int
    H0: np.ndarray
    H_terms: np.ndarray  # (M, n, n)
    cosine_spans: tuple[tuple[int, ...], ...]  # 0-based joints summed in psi_m
    F_CL: np.ndarray
    F_SCL: np.ndarray
    qs: np.ndarray
    params: ArmParameters
    model: ArmModel = field(repr=False)

    _grid_functions: dict[int, Any] = field(default_factory=dict, repr=False, compare=False)

    def terms_on_grid(self, Q: np.ndarray, V: np.ndarray) -> tuple[np.ndarray, ...]:
        """Model terms at many states in one call: ``(H, c, g, tau_FSS)``.

        ``Q``, ``V`` are ``n x N`` (one state per column); returns ``H`` as
        ``N x n x n`` and the vectors as ``N x n``.  One mapped CasADi call
        replaces ``N`` calls of about 0.1 ms each.
        """
        return model_terms_on_grid(self.model, self._grid_functions, Q, V)

    def angles(self, config: np.ndarray) -> np.ndarray:
        """``psi_m`` at configurations ``config`` (``(..., n-1)``, the angles ``q2..qn``)."""
        config = np.asarray(config, dtype=float)
        cols = [config[..., [j - 1 for j in span]].sum(axis=-1) for span in self.cosine_spans]
        return np.stack(cols, axis=-1) if cols else np.zeros(config.shape[:-1] + (0,))

    def cosine_names(self) -> list[str]:
        """``cos(q2)``, ``cos(q2+q3)``, ... in the order of :attr:`cosine_spans`."""
        return ["cos(" + "+".join(f"q{j + 1}" for j in span) + ")" for span in self.cosine_spans]

    def inertia_from_cosines(self, cosines: np.ndarray) -> np.ndarray:
        """``H0 + sum_m cosines_m H_m`` (``cosines``: ``(..., M)``)."""
        return self.H0 + np.tensordot(np.asarray(cosines, dtype=float), self.H_terms, axes=1)

    def inertia_at(self, config: np.ndarray) -> np.ndarray:
        """``H`` at configurations ``config`` (``(..., n-1)``)."""
        return self.inertia_from_cosines(np.cos(self.angles(config)))

    @property
    def schedule_floor(self) -> np.ndarray:
        """Speeds below which the torque coordinates stop following F_L: 5 qs.

        Above ``5 qs`` the Stribeck term has decayed to ``exp(-5) < 0.7 %``;
        following it below would turn the coordinates fast for a change of a
        few percent in F_L.
        """
        return 5.0 * self.qs

    def load_gain_magnitude(self, speed: np.ndarray) -> np.ndarray:
        """``|F_L,i|`` at speeds ``|v|``."""
        return self.F_CL + self.F_SCL * np.exp(-np.abs(speed) / self.qs)

    def scheduled_gain_magnitude(self, speed: np.ndarray) -> np.ndarray:
        """``|F_L,i|`` at ``max(|v|, 5 qs)``: the gain the torque coordinates use."""
        return self.load_gain_magnitude(np.maximum(np.abs(speed), self.schedule_floor))

    def coupling(
        self,
        config: np.ndarray,
        qd: np.ndarray,
        observable: tuple[int, ...] | None = None,
        *,
        scheduled: bool = False,
    ) -> np.ndarray:
        """``H(q)^-1 diag(F_L,o(q'), 1_b)`` (n x n): eq 11's coupling, band columns in torque.

        ``scheduled=True`` uses the scheduled gain (the observer's model and
        torque coordinates) instead of the true ``F_L``.
        """
        mag = self.scheduled_gain_magnitude(qd) if scheduled else self.load_gain_magnitude(qd)
        F = mag * np.sign(qd)
        if observable is not None:
            band = [j for j in range(self.n) if j not in observable]
            F[band] = 1.0
        return np.linalg.solve(self.inertia_at(config), np.diag(F))


def model_terms_on_grid(model: ArmModel, cache: dict[int, Any], Q: np.ndarray,
                        V: np.ndarray) -> tuple[np.ndarray, ...]:
    """``(H, c, g, tau_FSS)`` of the controller's model at the columns of ``Q``, ``V`` (``n x N``).

    ``H`` comes back ``N x n x n``, the vectors ``N x n``; the mapped CasADi
    function is kept in ``cache`` by ``N``.
    """
    N = Q.shape[1]
    fun = cache.get(N)
    if fun is None:
        fun = cache[N] = model.controller_terms_fun().map(N)
    H, c, g, fss, _, _ = fun(Q, V)
    n = model.n
    H = np.asarray(H).reshape(n, N, n).transpose(1, 0, 2)
    return H, np.asarray(c).T, np.asarray(g).T, np.asarray(fss).T


def model_error_level(spec: DesignSpec, params: ArmParameters, H: np.ndarray, c: np.ndarray,
                      g: np.ndarray, fss: np.ndarray) -> np.ndarray:
    """Eq 9's model-error level ``|d_r + tau_FD|`` (Nm) over the given states, before any margin.

    The inertial and Coriolis terms (at the largest accelerations), gravity
    and static friction, each by its relative error bound, at the worst
    state; then the load-coefficient error at the largest healthy load and
    the load noise.  A scheduled gain that lags ``F_L`` adds its own term.
    """
    assert spec.lmi is not None and spec.scheduling is not None
    b = spec.lmi.model_error_bounds
    eps_h = max(b.inertia, b.mass)
    a_max = np.array(spec.scheduling.max_acceleration_rad_s2)
    level = (
        eps_h * (np.einsum("kij,j->ki", np.abs(H), a_max) + np.abs(c))
        + b.mass * np.abs(g)
        + b.friction * np.abs(fss)
    )
    f_max = params.F_CL + params.F_SCL
    noise = np.array(spec.simulation.loads.noise_std_Nm)
    return level.max(axis=0) + b.load_friction * f_max * healthy_load_bound(spec) + f_max * noise


def build_lpv_data(spec: DesignSpec) -> LPVData:
    """The observers' (mismatched) model in the form the polytopes use.

    Raises
    ------
    UsageError
        For a URDF robot whose ``H`` is not affine in the cosines of sums of
        relative angles (a spatial arm): the cells' polytopes are built on that form.
    """
    params = model_parameters(spec)
    model = ArmModel(params)
    try:
        H0, terms = model.inertia_cosine_terms()
    except ValueError as exc:
        raise UsageError(
            f"{spec.name}: scheduling: {exc}; the cell-wise PI synthesis covers planar chains "
            "(a URDF whose joints all turn about parallel axes). For this robot, set "
            "scheduling.structure: workspace (one gain certified over every configuration), or "
            "leave out the 'scheduling' and 'lmi' sections to design the disturbance observer alone"
        ) from None
    return LPVData(spec.n_joints, H0, terms, model.cosine_terms(), params.F_CL, params.F_SCL,
                   params.qs, params, model)


def _adjugate2(H: np.ndarray) -> np.ndarray:
    return np.array([[H[1, 1], -H[0, 1]], [-H[1, 0], H[0, 0]]])


def _cos_range(lo: float, hi: float) -> tuple[float, float]:
    """Range of ``cos`` over ``[lo, hi]`` (its extremes are at the ends or at multiples of pi)."""
    values = [math.cos(lo), math.cos(hi)]
    for k in range(math.floor(lo / math.pi) - 1, math.ceil(hi / math.pi) + 2):
        if lo <= k * math.pi <= hi:
            values.append(math.cos(k * math.pi))
    return min(values), max(values)


def _config_box(cell: Cell, lpv: LPVData) -> list[tuple[float, float]]:
    """``(lo, hi)`` of every configuration angle ``q2..qn`` over the cell."""
    box = [(-math.pi, math.pi)] * (lpv.n - 1)
    for a, iv in enumerate(cell.config):
        box[a] = iv
    return box


def _cosine_box(cell: Cell, lpv: LPVData) -> list[tuple[float, float]]:
    """Range of each ``cos(psi_m)`` over the cell: a box that contains their joint image."""
    box = _config_box(cell, lpv)
    return [
        _cos_range(sum(box[j - 1][0] for j in span), sum(box[j - 1][1] for j in span))
        for span in lpv.cosine_spans
    ]


def _config_grid(box: list[tuple[float, float]], points: list[int]) -> np.ndarray:
    """Tensor grid of the configuration box, ``(N, n-1)``."""
    axes = [np.linspace(lo, hi, p) for (lo, hi), p in zip(box, points, strict=True)]
    if not axes:
        return np.zeros((1, 0))
    return np.stack([g.ravel() for g in np.meshgrid(*axes, indexing="ij")], axis=-1)


# ------------------------------------------------------------------ polytopes
PARAMETRISATIONS = ("adjugate", "norm_bounded")


@dataclass(frozen=True)
class CellPolytope:
    """Vertices of the cell's coupling matrices and disturbance inputs.

    Two parametrisations:

    ``adjugate`` (two links)
        ``H^-1 F_L = theta adj(H0 + c H1) diag(F_L)`` is multi-affine in
        ``(theta, c, f_1.., f_k)``: its vertices are genuine couplings, the
        noise input ``H^-1 diag(nu)`` and the output map likewise.
    ``norm_bounded`` (any number of links)
        ``adj(H)`` is quadratic in the cosines for three links or more, so
        the noise input enters through a norm bound instead:
        ``beta >= sup ||H^-1 diag(nu)||_2`` over the cell, and the LMIs use
        ``beta I``.  With the isotropic Lyapunov matrix ``P = p (x) I`` the
        ``n x n`` block ``B_v = H^-1 diag(nu)`` enters the performance LMI
        only through ``(p e_2)(p e_2)^T (x) B_v B_v^T <= (p e_2)(p e_2)^T (x)
        beta^2 I``, so this is sufficient; for ``mean_square``, whose other
        terms are isotropic (equal measurement noise on every joint), it loses
        nothing when ``beta`` is the supremum.  The output map
        ``diag(1/F~_s) H`` stays multi-affine in ``(cos psi_m, 1/f_s,i)``.

    Attributes
    ----------
    parametrisation:
        One of :data:`PARAMETRISATIONS`.
    theta:
        Range ``(lo, hi)`` of ``1/det H`` over the cell (for ``norm_bounded``
        its range on the grid of the noise bound, for the record only).
    cosines:
        Range ``(lo, hi)`` of each ``cos(psi_m)`` of :attr:`LPVData.cosine_spans`.
    load_gain:
        Per observable joint, ``(lo, hi)`` of ``|F_L,i|``.
    scheduled_gain:
        Per observable joint, ``(lo, hi)`` of the scheduled gain
        ``|F_L,i|(max(|v|, 5 qs))`` that the torque coordinates use.
    signs:
        Velocity sign per observable joint.
    parameter_names:
        Names of the entries of :attr:`vertex_params`.
    vertex_params:
        Parameters per vertex of the LMIs (``(theta, c, f..)`` or
        ``(cos psi.., 1/f_s..)``).
    output_params:
        ``(theta, c, 1/f_s..)`` or ``(cos psi.., 1/f_s..)`` per output vertex.
    coupling:
        ``H^-1 diag(F_L,o, 1_b)`` (n x n) at the vertices (``adjugate``) or at
        the cell's corner states (``norm_bounded``, where the LMIs do not use
        it: in torque coordinates the error chain is the same in every cell).
    noise_input:
        Per vertex (n x n): ``H^-1 diag(nu)`` (``adjugate``) or ``beta I``.
    output_map:
        ``diag(1/F~) H`` per vertex (n x n): from torque coordinates back to
        loads and disturbances.
    nu:
        Model-error bound per joint (Nm), the cell's state-dependent noise level.
    noise_gain:
        ``beta``, a bound on ``||H^-1 diag(nu)||_2`` over the cell (1/kg m^2 Nm).
    rate_bound:
        Bound on ``||d/dt(M) M^-1||`` over the cell (1/s), from the speed and
        acceleration bounds: how fast the torque coordinates turn.
    """

    cell: Cell
    parametrisation: str
    theta: tuple[float, float]
    cosines: tuple[tuple[float, float], ...]
    load_gain: tuple[tuple[float, float], ...]
    scheduled_gain: tuple[tuple[float, float], ...]
    signs: tuple[int, ...]
    parameter_names: tuple[str, ...]
    vertex_params: np.ndarray
    output_params: np.ndarray
    coupling: np.ndarray
    noise_input: np.ndarray
    output_map: np.ndarray
    nu: np.ndarray
    noise_gain: float
    rate_bound: float

    def contains(self, config: np.ndarray, qd: np.ndarray, lpv: LPVData) -> bool:
        """Whether the state's matrices lie in the polytopes the LMIs use.

        The parametrisations are multi-affine, so the multilinear
        interpolation weights of the state's parameters are a convex
        combination of the vertices that must reproduce the state's matrix;
        this checks both facts numerically, for the coupling and noise input
        (``adjugate``) or the noise bound (``norm_bounded``), and the output map.
        """
        obs = list(self.cell.observable)
        config = np.asarray(config, dtype=float)
        H = lpv.inertia_at(config)
        cosines = np.cos(lpv.angles(config))
        f = lpv.load_gain_magnitude(qd)[obs]
        fs = lpv.scheduled_gain_magnitude(qd)[obs]
        M_inv = np.linalg.inv(lpv.coupling(config, qd, self.cell.observable, scheduled=True))
        B = np.linalg.solve(H, np.diag(self.nu))
        inv_f = [(1 / g[1], 1 / g[0]) for g in self.scheduled_gain]
        if self.parametrisation == "adjugate":
            theta = 1.0 / np.linalg.det(H)
            box = [self.theta, *self.cosines, *self.load_gain]
            point = np.concatenate([[theta], cosines, f])
            out_box = [self.theta, *self.cosines, *inv_f]
            out_point = np.concatenate([[theta], cosines, 1.0 / fs])
            return (
                _in_polytope(point, box, self.vertex_params, self.coupling,
                             lpv.coupling(config, qd, self.cell.observable))
                and _in_polytope(point, box, self.vertex_params, self.noise_input, B)
                and _in_polytope(out_point, out_box, self.output_params, self.output_map, M_inv)
            )
        out_point = np.concatenate([cosines, 1.0 / fs])
        return bool(
            np.linalg.norm(B, 2) <= self.noise_gain * (1 + 1e-12)
            and _in_polytope(out_point, [*self.cosines, *inv_f], self.output_params,
                             self.output_map, M_inv)
        )


def _in_polytope(point: np.ndarray, box: list[tuple[float, float]], vertex_params: np.ndarray,
                 vertices: np.ndarray, actual: np.ndarray) -> bool:
    """Multilinear weights of ``point`` in ``box`` reproduce ``actual`` from the vertices."""
    lows = np.array([b[0] for b in box])
    highs = np.array([b[1] for b in box])
    span = np.where(highs > lows, highs - lows, 1.0)
    u = (point - lows) / span
    if np.any(u < -1e-9) or np.any(u > 1 + 1e-9):
        return False
    u = np.clip(u, 0.0, 1.0)
    # A flat axis (lo = hi) splits the weight evenly between its twin vertices.
    factors = np.where(highs > lows, np.where(vertex_params == highs, u, 1.0 - u), 0.5)
    weights = factors.prod(axis=1)
    weights /= weights.sum()
    combo = np.tensordot(weights, vertices, axes=1)
    return bool(np.allclose(combo, actual, rtol=1e-8, atol=1e-12 * max(1.0, np.abs(actual).max())))


def healthy_load_bound(spec: DesignSpec) -> np.ndarray:
    """The largest healthy load per joint (Nm): the detector's threshold base."""
    thr = spec.detector.threshold
    return np.array(thr.tau_Lmax_Nm if isinstance(thr, ConstantThreshold) else thr.base_Nm)


def cell_polytope(spec: DesignSpec, lpv: LPVData, cell: Cell, *, parametrisation: str | None = None) -> CellPolytope:
    """Polytope of ``H^-1 F_L`` and of the disturbance input over ``cell``.

    The model-error level ``nu_i`` (Nm) bounds ``|d_r + tau_FD|_i`` of eq 9
    over the cell from the spec's error bounds: inertial and Coriolis terms,
    gravity, static friction, the load-coefficient error at the largest healthy
    load and the load noise (a band joint's unknown friction is estimated as
    its disturbance state, not treated as noise).  It grows with the
    cell's speeds: this is how the paper's state-dependent noise enters.
    Maxima are taken over a grid of the cell (with ``q1`` free) and a 10 %
    margin; they are design weights, the certificate does not rest on them.

    ``parametrisation`` defaults to ``adjugate`` for two links and
    ``norm_bounded`` otherwise (see :class:`CellPolytope`).
    """
    n = lpv.n
    if parametrisation is None:
        parametrisation = "adjugate" if n == 2 else "norm_bounded"
    if parametrisation not in PARAMETRISATIONS or (parametrisation == "adjugate" and n != 2):
        raise ValueError(f"parametrisation {parametrisation!r}: expected 'norm_bounded'"
                         + (" or 'adjugate'" if n == 2 else " (adjugate needs two links)"))
    obs = list(cell.observable)
    cos_box = _cosine_box(cell, lpv)

    def f(j: int, speed: float) -> float:
        return float(lpv.F_CL[j] + lpv.F_SCL[j] * math.exp(-speed / lpv.qs[j]))

    floor = lpv.schedule_floor
    # |F_L| decreases with the speed: its range over [lo, hi] is [f(hi), f(lo)];
    # the scheduled gain is F_L at max(|v|, 5 qs).
    f_ranges = tuple((f(j, hi), f(j, lo)) for j, (_, lo, hi) in zip(obs, cell.speed, strict=True))
    fs_ranges = tuple(
        (f(j, max(hi, floor[j])), f(j, max(lo, floor[j])))
        for j, (_, lo, hi) in zip(obs, cell.speed, strict=True)
    )
    signs = tuple(s for s, _, _ in cell.speed)
    nu = _model_error_level(spec, lpv, cell)
    observable = all(lo > 0 for lo, _ in fs_ranges)
    build = _adjugate_vertices if parametrisation == "adjugate" else _norm_bounded_vertices
    theta, names, vparams, oparams, couplings, inputs, outputs, noise_gain = build(
        lpv, cell, cos_box, f_ranges, fs_ranges, signs, nu, observable
    )
    return CellPolytope(
        cell=cell,
        parametrisation=parametrisation,
        theta=theta,
        cosines=tuple(cos_box),
        load_gain=f_ranges,
        scheduled_gain=fs_ranges,
        signs=signs,
        parameter_names=names,
        vertex_params=np.array(vparams),
        output_params=np.array(oparams),
        coupling=np.array(couplings),
        noise_input=np.array(inputs),
        output_map=np.array(outputs),
        nu=nu,
        noise_gain=noise_gain,
        rate_bound=_rate_bound(spec, lpv, cell, fs_ranges) if observable else math.inf,
    )


def _adjugate_vertices(lpv: LPVData, cell: Cell, cos_box: list[tuple[float, float]],
                       f_ranges: tuple[tuple[float, float], ...],
                       fs_ranges: tuple[tuple[float, float], ...], signs: tuple[int, ...],
                       nu: np.ndarray, observable: bool) -> tuple[Any, ...]:
    """Two links: vertices of the multi-affine ``(theta, cos q2, f..)`` parametrisation."""
    n = lpv.n
    obs = list(cell.observable)
    c_lo, c_hi = cos_box[0]

    def det(c: float) -> float:
        return float(np.linalg.det(lpv.inertia_from_cosines([c])))

    # det(H0 + c H1) is quadratic in c: its extremes are at the ends or at its
    # vertex, found from three values (a grid would miss a vertex inside).
    c_mid = 0.5 * (c_lo + c_hi)
    d_lo, d_mid, d_hi = det(c_lo), det(c_mid), det(c_hi)
    dets = [d_lo, d_hi]
    if c_hi > c_lo:
        width = c_hi - c_lo
        second = 4.0 * (d_hi - 2.0 * d_mid + d_lo) / width**2  # d''
        if second != 0.0:
            vertex = c_mid - (d_hi - d_lo) / width / second  # where d' = 0
            if c_lo < vertex < c_hi:
                dets.append(det(vertex))
    theta = (1.0 / max(dets), 1.0 / min(dets))
    vparams, oparams, couplings, inputs, outputs = [], [], [], [], []
    axes = [theta, (c_lo, c_hi), *f_ranges]
    corners = itertools.product(*[(a, b) for a, b in axes])
    sched_corners = itertools.product(*[(a, b) for a, b in [theta, (c_lo, c_hi), *fs_ranges]])
    for combo, sched in zip(corners, sched_corners, strict=True):
        th, c, *f = combo
        H = lpv.inertia_from_cosines([c])
        adj = _adjugate2(H)
        F = np.ones(n)
        F[obs] = np.array(signs) * np.array(f)
        Fs = np.ones(n)
        Fs[obs] = np.array(signs) * np.array(sched[2:])
        couplings.append(th * adj @ np.diag(F))
        inputs.append(th * adj @ np.diag(nu))
        # The corners of an f-box are those of its 1/f-box: M_s^-1 =
        # diag(1/F~_s) H(c) is multi-affine in (c, 1/f) with these vertices.
        vparams.append(combo)
        if observable:
            outputs.append(np.diag(1.0 / Fs) @ H)
            oparams.append((th, c, *[1.0 / g for g in sched[2:]]))
        else:
            # F_L = 0 (no load dependence) leaves the map undefined; the
            # synthesis reports the cell unobservable before using it.
            outputs.append(np.full((n, n), np.nan))
            oparams.append((th, c, *[math.nan for _ in sched[2:]]))
    names = ("1/det H", *lpv.cosine_names(), *[f"|F_L,{j + 1}|" for j in obs])
    noise_gain = max(float(np.linalg.norm(B, 2)) for B in inputs)
    return theta, names, vparams, oparams, couplings, inputs, outputs, noise_gain


def _norm_bounded_vertices(lpv: LPVData, cell: Cell, cos_box: list[tuple[float, float]],
                           f_ranges: tuple[tuple[float, float], ...],
                           fs_ranges: tuple[tuple[float, float], ...], signs: tuple[int, ...],
                           nu: np.ndarray, observable: bool) -> tuple[Any, ...]:
    """Any number of links: ``beta I`` for the noise input, output map over ``(cos psi, 1/f_s)``."""
    n = lpv.n
    obs = list(cell.observable)
    noise_gain, theta = noise_gain_bound(lpv, _config_box(cell, lpv), nu)
    inv_f = [(1.0 / hi, 1.0 / lo) if lo > 0 else (math.nan, math.nan) for lo, hi in fs_ranges]
    vparams, outputs = [], []
    for combo in itertools.product(*[(a, b) for a, b in [*cos_box, *inv_f]]):
        cos_v, inv_v = combo[: len(cos_box)], combo[len(cos_box):]
        vparams.append(combo)
        if observable:
            scale = np.ones(n)
            scale[obs] = np.array(signs) * np.array(inv_v)
            outputs.append(scale[:, None] * lpv.inertia_from_cosines(np.array(cos_v)))
        else:
            outputs.append(np.full((n, n), np.nan))
    inputs = [noise_gain * np.eye(n)] * len(outputs)
    # Genuine couplings at the cell's corner states (the LMIs do not use them).
    couplings = []
    speed_corners = [(s * lo, s * hi) for s, lo, hi in cell.speed]
    for config in itertools.product(*_config_box(cell, lpv)):
        for speeds in itertools.product(*speed_corners):
            qd = np.zeros(n)
            qd[obs] = speeds
            couplings.append(lpv.coupling(np.array(config), qd, cell.observable))
    names = (*lpv.cosine_names(), *[f"1/|F_L,s,{j + 1}|" for j in obs])
    return theta, names, vparams, vparams, couplings, inputs, outputs, noise_gain


def noise_gain_bound(lpv: LPVData, config_box: list[tuple[float, float]],
                     nu: np.ndarray) -> tuple[float, tuple[float, float]]:
    """``beta``, bounding ``||H(q)^-1 diag(nu)||_2`` over the box, and the range of ``1/det H``.

    ``beta`` is 5 % above the maximum over a grid of 41 points per
    configuration angle (a 90 deg cell: 2.25 deg spacing; the norm varies by
    well under 1 % between grid points there).  Like the rate bound it is
    a design quantity checked again by the verification at random interior
    points; ``nu`` itself is a design weight (:func:`cell_polytope`), the
    stability and decay certificates do not involve it.
    """
    grid = _config_grid(config_box, [41] * len(config_box))
    H = lpv.inertia_at(grid)
    gains = np.linalg.norm(np.linalg.solve(H, np.diag(nu)[None]), 2, axis=(-2, -1))
    inv_det = 1.0 / np.linalg.det(H)
    return 1.05 * float(gains.max()), (float(inv_det.min()), float(inv_det.max()))


def _rate_bound(
    spec: DesignSpec,
    lpv: LPVData,
    cell: Cell,
    fs_ranges: tuple[tuple[float, float], ...],
) -> float:
    """Bound on ``||M' M^-1||`` over the cell, ``M = H^-1 diag(F~_s)``.

    ``M' M^-1 = -H^-1 H' + H^-1 diag(F~_s'/F~_s) H`` with
    ``H' = -sum_m sin(psi_m) psi_m' H_m`` and
    ``|f_s'/f_s| <= (F_SCL/qs) exp(-v_s/qs) |q''| / f_s`` at the cell's
    lowest scheduled speed ``v_s = max(lo, 5 qs)``.  The norm is convex in the
    diagonal and in the configuration speeds ``q2'..qn'``, so it is evaluated
    at their extreme values on a fine grid of the configuration over the
    cell, with a 10 % margin; the verification checks it again at random
    states and motions.
    """
    assert spec.scheduling is not None
    n = lpv.n
    obs = list(cell.observable)
    speed_max = np.array(spec.observers.band.exit_rad_s, dtype=float)
    for j, (_, _, hi) in zip(obs, cell.speed, strict=True):
        speed_max[j] = hi
    a_max = np.array(spec.scheduling.max_acceleration_rad_s2)
    rel = np.zeros(n)
    for j, (_, lo, _), (fs_lo, _) in zip(obs, cell.speed, fs_ranges, strict=True):
        v_s = max(lo, float(lpv.schedule_floor[j]))
        rel[j] = lpv.F_SCL[j] / lpv.qs[j] * math.exp(-v_s / lpv.qs[j]) * a_max[j] / fs_lo
    box = _config_box(cell, lpv)
    grid = _config_grid(box, [41 if len(box) == 1 else 21] * len(box))
    H = lpv.inertia_at(grid)
    H_inv = np.linalg.inv(H)
    sines = np.sin(lpv.angles(grid))
    # -H^-1 H' = sum_a q'_a K_a, K_a = H^-1 sum_{m: a in psi_m} sin(psi_m) H_m.
    turns = np.zeros((grid.shape[0], n - 1, n, n))
    for m, span in enumerate(lpv.cosine_spans):
        for j in span:
            turns[:, j - 1] += H_inv @ lpv.H_terms[m] * (sines[:, m] * speed_max[j])[:, None, None]
    # ||X|| = ||-X||: the sign patterns with a positive first entry suffice.
    signs = np.array([(1.0, *s) for s in itertools.product((-1.0, 1.0), repeat=2 * n - 2)])
    # Every (grid point, sign pattern) at once: batched 2-norms of n x n matrices.
    R = signs[:, :n] * rel  # diagonal entries, one row per sign pattern
    stretch = H_inv[:, None] @ (R[None, :, :, None] * H[:, None])
    turn = np.einsum("sa,gaij->gsij", signs[:, n:], turns)
    worst = float(np.linalg.norm(turn + stretch, 2, axis=(-2, -1)).max())
    return 1.1 * worst


def _model_error_level(spec: DesignSpec, lpv: LPVData, cell: Cell) -> np.ndarray:
    n = lpv.n
    p = lpv.params
    healthy = healthy_load_bound(spec)
    obs = list(cell.observable)
    config_sets = [np.linspace(lo, hi, 5) for lo, hi in _config_box(cell, lpv)]
    speed_sets = [np.zeros(1) for _ in range(n)]
    for j, (s, lo, hi) in zip(obs, cell.speed, strict=True):
        speed_sets[j] = s * np.array([lo, 0.5 * (lo + hi), hi])
    # q1 enters only through gravity: one value suffices in a horizontal plane.
    q1_values = np.linspace(-math.pi, math.pi, 13) if np.any(p.gravity_m_s2 != 0) else [0.0]
    grid = [
        ([q1, *config], list(v))
        for q1 in q1_values
        for config in itertools.product(*config_sets)
        for v in itertools.product(*speed_sets)
    ]
    Q = np.array([g[0] for g in grid]).T
    V = np.array([g[1] for g in grid]).T
    worst = model_error_level(spec, p, *lpv.terms_on_grid(Q, V))
    # Below 5 qs the scheduled gain lags the true F_L: (F_L - F_L,s) tau_L is a
    # model error of the observer like the others.
    for j, (_, lo, _) in zip(obs, cell.speed, strict=True):
        floor = float(lpv.schedule_floor[j])
        if lo < floor:
            worst[j] += p.F_SCL[j] * (math.exp(-lo / p.qs[j]) - math.exp(-floor / p.qs[j])) * healthy[j]
    return 1.1 * worst
