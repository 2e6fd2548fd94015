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

For each cell a polytope containing ``A(rho)`` over the whole cell is built
from a structure-preserving parametrisation: with ``H = H_0 + c H_1``,
``c = cos q2`` (two links),

.. math::

    H^{-1} F_L = \\theta\\,\\mathrm{adj}(H_0 + c H_1)\\,\\mathrm{diag}(s_i f_i),
    \\qquad \\theta = 1/\\det H,

which is multi-affine in ``(theta, c, f_1, .., f_n)``; the box of those
parameters over the cell gives vertices that are all genuine, non-singular
coupling matrices (bounding the entries of ``H^-1`` one by one would not).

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

from design.model import ArmModel, ArmParameters, model_parameters
from design.spec import ConstantThreshold, DesignSpec

__all__ = ["Cell", "CellPolytope", "LPVData", "Partition", "build_lpv_data", "build_partition", "cell_polytope"]


# ------------------------------------------------------------------ partition
@dataclass(frozen=True)
class Cell:
    """One box of the scheduling space.

    Attributes
    ----------
    index:
        Position in :attr:`Partition.cells`.
    observable:
        0-based joints whose loads this cell estimates; the others are in the
        band and held.
    config:
        Per configuration joint (2..n): ``(lo, hi)`` of the wrapped angle, rad.
    config_index:
        Interval index per configuration joint.
    speed:
        Per observable joint: ``(sign, lo, hi)`` of the velocity, rad/s.
    speed_index:
        Interval index (of the magnitude) per observable joint.
    """

    index: int
    observable: tuple[int, ...]
    config: tuple[tuple[float, float], ...]
    config_index: tuple[int, ...]
    speed: tuple[tuple[int, float, float], ...]
    speed_index: tuple[int, ...]

    def key(self) -> str:
        """Readable identifier, e.g. ``J12 q2[0] v1+[1] v2-[0]``."""
        joints = "".join(str(j + 1) for j in self.observable)
        parts = [f"J{joints}"]
        parts += [f"q{j + 2}[{i}]" for j, i in enumerate(self.config_index)]
        for j, (s, _, _), i in zip(self.observable, self.speed, self.speed_index, strict=True):
            parts.append(f"v{j + 1}{'+' if s > 0 else '-'}[{i}]")
        return " ".join(parts)


@dataclass(frozen=True)
class Partition:
    """Breakpoints and the resulting cells."""

    n: int
    config_breakpoints: tuple[tuple[float, ...], ...]
    speed_breakpoints: tuple[tuple[float, ...], ...]
    hysteresis: float
    cells: tuple[Cell, ...]

    def patterns(self) -> list[tuple[int, ...]]:
        """Observable-joint patterns, full pattern first."""
        return sorted({c.observable for c in self.cells}, key=lambda p: (-len(p), p))


def build_partition(spec: DesignSpec) -> Partition:
    """All cells of ``spec.scheduling``, for every pattern of observable joints."""
    sch = spec.scheduling
    if sch is None:
        raise ValueError("spec has no scheduling section")
    n = spec.n_joints
    config_bp = tuple(tuple(a.breakpoints_rad) for a in sch.configuration)
    speed_bp = tuple(tuple(a.breakpoints_rad_s) for a in sch.speed)
    config_cells = list(
        itertools.product(*[range(len(bp) - 1) for bp in config_bp])
    ) or [()]
    cells: list[Cell] = []
    for k in range(n, 0, -1):
        for observable in itertools.combinations(range(n), k):
            speed_choices = [
                [(s, i) for s in (1, -1) for i in range(len(speed_bp[j]) - 1)] for j in observable
            ]
            for ci in config_cells:
                for sc in itertools.product(*speed_choices):
                    cells.append(
                        Cell(
                            index=len(cells),
                            observable=observable,
                            config=tuple(
                                (config_bp[a][i], config_bp[a][i + 1]) for a, i in enumerate(ci)
                            ),
                            config_index=tuple(ci),
                            speed=tuple(
                                (s, speed_bp[j][i], speed_bp[j][i + 1])
                                for j, (s, i) in zip(observable, sc, strict=True)
                            ),
                            speed_index=tuple(i for _, i in sc),
                        )
                    )
    return Partition(n, config_bp, speed_bp, sch.hysteresis, tuple(cells))


# ------------------------------------------------------------------ LPV data
@dataclass(frozen=True)
class LPVData:
    """Numeric pieces of the observers' model that the polytopes need.

    ``H(q) = H0 + cos(q2) H1``; ``F_L,i(v) = (F_CL + F_SCL exp(-|v|/qs)) sgn v``.
    """

    n: int
    H0: np.ndarray
    H1: np.ndarray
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
        N = Q.shape[1]
        fun = self._grid_functions.get(N)
        if fun is None:
            fun = self.model.controller_terms_fun().map(N)
            self._grid_functions[N] = fun
        H, c, g, fss, _ = fun(Q, V)
        n = self.n
        H = np.asarray(H).reshape(n, N, n).transpose(1, 0, 2)
        return H, np.asarray(c).T, np.asarray(g).T, np.asarray(fss).T

    def inertia(self, c: float) -> np.ndarray:
        """``H`` at ``cos q2 = c``."""
        return self.H0 + c * self.H1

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
        q2: float,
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
        return np.linalg.solve(self.inertia(math.cos(q2)), np.diag(F))


def build_lpv_data(spec: DesignSpec) -> LPVData:
    """The observers' (mismatched) model in the form the polytopes use."""
    params = model_parameters(spec)
    model = ArmModel(params)
    H0, (H1,) = model.inertia_affine_terms()
    return LPVData(spec.n_joints, H0, H1, params.F_CL, params.F_SCL, params.qs, params, model)


def _adjugate2(H: np.ndarray) -> np.ndarray:
    return np.array([[H[1, 1], -H[0, 1]], [-H[1, 0], H[0, 0]]])


def _cos_range(lo: float, hi: float) -> tuple[float, float]:
    values = [math.cos(lo), math.cos(hi)]
    for extreme in (0.0, math.pi, -math.pi):
        if lo <= extreme <= hi:
            values.append(math.cos(extreme))
    return min(values), max(values)


# ------------------------------------------------------------------ polytopes
@dataclass(frozen=True)
class CellPolytope:
    """Vertices of the cell's coupling matrices and disturbance inputs.

    Attributes
    ----------
    theta, cos_q2:
        Ranges ``(lo, hi)`` of ``1/det H`` and ``cos q2`` over the cell.
    load_gain:
        Per observable joint, ``(lo, hi)`` of ``|F_L,i|``.
    scheduled_gain:
        Per observable joint, ``(lo, hi)`` of the scheduled gain
        ``|F_L,i|(max(|v|, 5 qs))`` that the torque coordinates use.
    signs:
        Velocity sign per observable joint.
    vertex_params:
        ``(theta, c, f_1.., f_k)`` per vertex.
    output_params:
        ``(theta, c, 1/f_s,1.., 1/f_s,k)`` per vertex (scheduled gains).
    coupling:
        ``H^-1 diag(F_L,o, 1_b)`` per vertex (n x n): observable loads and
        band-joint torque disturbances.
    noise_input:
        ``H^-1 diag(nu)`` per vertex (n x n): the acceleration disturbance
        per unit of normalised model error (multi-affine in ``theta, c``).
    output_map:
        ``diag(1/F~) H`` per vertex (n x n): from torque coordinates back to
        loads and disturbances (multi-affine in ``c, 1/f_i``).
    reference:
        The coupling at the cell's centre (genuine, consistent ``theta``).
    nu:
        Model-error bound per joint (Nm), the cell's state-dependent noise level.
    rate_bound:
        Bound on ``||d/dt(M) M^-1||`` over the cell (1/s), from the speed and
        acceleration bounds: how fast the torque coordinates turn.
    """

    cell: Cell
    theta: tuple[float, float]
    cos_q2: tuple[float, float]
    load_gain: tuple[tuple[float, float], ...]
    scheduled_gain: tuple[tuple[float, float], ...]
    signs: tuple[int, ...]
    vertex_params: np.ndarray
    output_params: np.ndarray
    coupling: np.ndarray
    noise_input: np.ndarray
    output_map: np.ndarray
    reference: np.ndarray
    nu: np.ndarray
    rate_bound: float

    def contains(self, q2: float, qd: np.ndarray, lpv: LPVData, tol: float = 1e-9) -> bool:
        """Whether the state's coupling is in the convex hull of the vertices.

        The parametrisation is multi-affine, so the multilinear interpolation
        weights of the state's parameters are a convex combination that
        reproduces its coupling; this checks both facts numerically.
        """
        obs = list(self.cell.observable)
        c = math.cos(q2)
        H = lpv.inertia(c)
        theta = 1.0 / np.linalg.det(H)
        f = lpv.load_gain_magnitude(qd)[obs]
        point = np.concatenate([[theta, c], f])
        lows = np.array([self.theta[0], self.cos_q2[0], *[g[0] for g in self.load_gain]])
        highs = np.array([self.theta[1], self.cos_q2[1], *[g[1] for g in self.load_gain]])
        span = np.where(highs > lows, highs - lows, 1.0)
        u = (point - lows) / span
        if np.any(u < -tol) or np.any(u > 1 + tol):
            return False
        u = np.clip(u, 0.0, 1.0)
        weights = np.ones(len(self.vertex_params))
        for v, params in enumerate(self.vertex_params):
            for d in range(point.size):
                at_high = params[d] == highs[d] and highs[d] > lows[d]
                weights[v] *= u[d] if at_high else (1.0 - u[d] if highs[d] > lows[d] else 0.5)
        weights /= weights.sum()
        combo = np.tensordot(weights, self.coupling, axes=1)
        actual = lpv.coupling(q2, qd, self.cell.observable)
        return bool(np.allclose(combo, actual, rtol=1e-9, atol=1e-12))


def _healthy_load_bound(spec: DesignSpec) -> np.ndarray:
    thr = spec.detector.threshold
    return np.array(thr.tau_Lmax_Nm if isinstance(thr, ConstantThreshold) else thr.base_Nm)


def cell_polytope(spec: DesignSpec, lpv: LPVData, cell: Cell) -> CellPolytope:
    """Polytope of ``H^-1 F_L`` and of the disturbance input over ``cell``.

    The model-error level ``nu_i`` (Nm) bounds ``|d_r + tau_FD|_i`` of eq 9
    over the cell from the spec's error bounds: inertial and Coriolis terms,
    gravity, static friction, the load-coefficient error at the largest healthy
    load and the load noise (a band joint's unknown friction is estimated as
    its disturbance state, not treated as noise).  It grows with the
    cell's speeds: this is how the paper's state-dependent noise enters.
    Maxima are taken over a grid of the cell (with ``q1`` free) and a 10 %
    margin; they are design weights, the certificate does not rest on them.
    """
    n = lpv.n
    obs = list(cell.observable)
    lo_q2, hi_q2 = cell.config[0] if cell.config else (-math.pi, math.pi)
    c_lo, c_hi = _cos_range(lo_q2, hi_q2)
    cs = np.linspace(c_lo, c_hi, 41)
    dets = np.array([np.linalg.det(lpv.inertia(c)) for c in cs])
    # det(H0 + c H1) is quadratic in c: its extremes are at the ends or the vertex.
    theta = (1.0 / dets.max(), 1.0 / dets.min())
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
    vparams, oparams, couplings, inputs, outputs = [], [], [], [], []
    axes = [theta, (c_lo, c_hi), *f_ranges]
    corners = itertools.product(*[(a, b) for a, b in axes])
    sched_corners = itertools.product(*[(a, b) for a, b in [theta, (c_lo, c_hi), *fs_ranges]])
    for combo, sched in zip(corners, sched_corners, strict=True):
        th, c, *f = combo
        adj = _adjugate2(lpv.inertia(c))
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
            outputs.append(np.diag(1.0 / Fs) @ lpv.inertia(c))
            oparams.append((th, c, *[1.0 / g for g in sched[2:]]))
        else:
            # F_L = 0 (no load dependence) leaves the map undefined; the
            # synthesis reports the cell unobservable before using it.
            outputs.append(np.full((n, n), np.nan))
            oparams.append((th, c, *[math.nan for _ in sched[2:]]))
    c_mid = 0.5 * (c_lo + c_hi)
    f_mid = np.ones(n)
    f_mid[obs] = np.array(signs) * np.array([0.5 * (a + b) for a, b in fs_ranges])
    reference = np.linalg.solve(lpv.inertia(c_mid), np.diag(f_mid))
    return CellPolytope(
        cell=cell,
        theta=theta,
        cos_q2=(c_lo, c_hi),
        load_gain=f_ranges,
        scheduled_gain=fs_ranges,
        signs=signs,
        vertex_params=np.array(vparams),
        output_params=np.array(oparams),
        coupling=np.array(couplings),
        noise_input=np.array(inputs),
        output_map=np.array(outputs),
        reference=reference,
        nu=nu,
        rate_bound=_rate_bound(spec, lpv, cell, (c_lo, c_hi), fs_ranges) if observable else math.inf,
    )


def _rate_bound(
    spec: DesignSpec,
    lpv: LPVData,
    cell: Cell,
    cos_range: tuple[float, float],
    fs_ranges: tuple[tuple[float, float], ...],
) -> float:
    """Bound on ``||M' M^-1||`` over the cell, ``M = H^-1 diag(F~_s)``.

    ``M' M^-1 = -H^-1 H' + H^-1 diag(F~_s'/F~_s) H`` with ``H' = -sin(q2) q2' H1``
    and ``|f_s'/f_s| <= (F_SCL/qs) exp(-v_s/qs) |q''| / f_s`` at the cell's
    lowest scheduled speed ``v_s = max(lo, 5 qs)``.  The norm is convex in the
    diagonal and in ``q2'``, so it is evaluated at their extreme values on a
    fine grid of ``q2`` over the cell, with a 10 % margin; the verification
    checks it again at random states and motions.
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
    lo_q2, hi_q2 = cell.config[0] if cell.config else (-math.pi, math.pi)
    q2 = np.linspace(lo_q2, hi_q2, 41)
    H = lpv.H0[None] + np.cos(q2)[:, None, None] * lpv.H1[None]
    H_inv = np.linalg.inv(H)
    turn_H = H_inv @ lpv.H1 * (np.sin(q2) * speed_max[1] if n > 1 else 0.0 * q2)[:, None, None]
    signs = np.array(list(itertools.product((-1.0, 1.0), repeat=n + 1)))
    # Every (grid point, sign pattern) at once: batched 2-norms of n x n matrices.
    R = signs[:, :n] * rel  # diagonal entries, one row per sign pattern
    stretch = H_inv[:, None] @ (R[None, :, :, None] * H[:, None])
    total = signs[None, :, n, None, None] * turn_H[:, None] + stretch
    worst = float(np.linalg.norm(total, 2, axis=(-2, -1)).max())
    return 1.1 * worst


def _model_error_level(spec: DesignSpec, lpv: LPVData, cell: Cell) -> np.ndarray:
    assert spec.lmi is not None and spec.scheduling is not None
    b = spec.lmi.model_error_bounds
    n = lpv.n
    p = lpv.params
    eps_h = max(b.inertia, b.mass)
    a_max = np.array(spec.scheduling.max_acceleration_rad_s2)
    healthy = _healthy_load_bound(spec)
    noise = np.array(spec.simulation.loads.noise_std_Nm)
    obs = list(cell.observable)
    lo_q2, hi_q2 = cell.config[0] if cell.config else (-math.pi, math.pi)
    speed_sets = [np.zeros(1) for _ in range(n)]
    for j, (s, lo, hi) in zip(obs, cell.speed, strict=True):
        speed_sets[j] = s * np.array([lo, 0.5 * (lo + hi), hi])
    grid = [
        ([q1, q2], list(v))
        for q1 in np.linspace(-math.pi, math.pi, 13)
        for q2 in np.linspace(lo_q2, hi_q2, 5)
        for v in itertools.product(*speed_sets)
    ]
    Q = np.array([g[0] for g in grid]).T
    V = np.array([g[1] for g in grid]).T
    H, c, g, fss = lpv.terms_on_grid(Q, V)
    level = (
        eps_h * (np.einsum("kij,j->ki", np.abs(H), a_max) + np.abs(c))
        + b.mass * np.abs(g)
        + b.friction * np.abs(fss)
    )
    worst = level.max(axis=0)
    f_max = p.F_CL + p.F_SCL
    worst = worst + b.load_friction * f_max * healthy + f_max * noise
    # Below 5 qs the scheduled gain lags the true F_L: (F_L - F_L,s) tau_L is a
    # model error of the observer like the others.
    for j, (_, lo, _) in zip(obs, cell.speed, strict=True):
        floor = float(lpv.schedule_floor[j])
        if lo < floor:
            worst[j] += p.F_SCL[j] * (math.exp(-lo / p.qs[j]) - math.exp(-floor / p.qs[j])) * healthy[j]
    return 1.1 * worst
