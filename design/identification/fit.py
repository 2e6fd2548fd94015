"""Friction identification from logs: constant-speed segments, an IPOPT fit, its uncertainty.

At constant speed the bristles of eq 4 sit at their steady state and the
torque balance of eq 1 reads, per joint ``i``,

    tau_i - h_i(q, q') - [H(q) q'']_i = tau_F,i(q'_i, tau_L,i)
        = sgn(v) (Fc + F_CL tau_L + (Fs - Fc + F_SCL tau_L) exp(-|v|/qs)) + Fv v

(eqs 6-8; ``q''`` is the segment's small residual acceleration).  Each
segment where every joint holds its speed gives, per moving joint, one
point ``(v, tau_L, y)``: the speed from the slope of the measured angle,
the payload from the log's ``load`` column, and ``y`` the segment mean of
the left-hand side, with the model's ``h`` and ``H`` (the spec's robot) and
the measured torque (``tau_motor`` when the log has it, else the commanded
``tau``).

The six parameters per joint are the nonlinear least-squares fit of those
points, solved by IPOPT through CasADi from a start found by variable
projection (for fixed ``qs`` the law is linear in the other five), weighted
by a noise model fitted to the residuals (:func:`fit_joint`).  Their
covariance is the Gauss-Newton one, ``s^2 (J^T W J)^-1`` with ``s^2`` the
weighted residual variance; the 95 % intervals use Student's t with
``m`` less the free parameters as degrees of freedom (a parameter on its
bound is not free).  A per-segment error estimate from the samples
themselves (batch means) would see the acceleration's noise, which cancels
in the whole segment's mean: it overstates the error about 3x, unevenly, so
the weights come from the scatter of the points instead.

What the static law leaves out shows at the slowest speeds.  There the
bristles relax in a few milliseconds (rate ``sigma0 |v| / g``), slower than
a load that changes every sample, and they follow its harmonic mean, which
is below its mean: with ``paper-2dof``'s white load noise the friction
magnitude is 0.003-0.01 Nm below the law up to about 3 ``qs`` (measured over
50 seeds), and ``Fs`` and ``F_SCL`` come out biased by about half a standard
error.  The bristle parameters ``sigma0`` and ``sigma1`` act only in
presliding (micro-radians around a reversal), which a joint log at the
servo rate does not resolve: they are kept from the spec and marked so.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import yaml
from scipy import stats
from scipy.signal import savgol_filter

from design.errors import UsageError
from design.logs import LogData, read_log
from design.model.arm import ArmModel, true_parameters
from design.records import SAFE_NAME_MAX
from design.spec import DesignSpec, load_spec_text

__all__ = ["FRICTION_PARAMETERS", "FrictionFit", "JointFit", "Segment", "find_segments",
           "fit_friction", "fragment_text", "identify_logs"]

#: The identified parameters per joint, by their spec names, with units.
FRICTION_PARAMETERS: dict[str, str] = {
    "Fc_Nm": "Nm", "Fs_Nm": "Nm", "Fv_Nms_rad": "Nm s/rad", "qs_rad_s": "rad/s",
    "F_CL": "Nm/Nm", "F_SCL": "Nm/Nm",
}
CONFIDENCE = 0.95


@dataclass(frozen=True)
class Segment:
    """Rows of one log where every joint holds a constant speed under a constant load.

    Attributes
    ----------
    velocity_rad_s, acceleration_rad_s2:
        Per joint: slope of the measured angle, and of the measured velocity.
    load_Nm:
        Per joint: the log's known load.
    torque_Nm:
        Per joint: the segment mean of ``tau - h(q, q') - H(q) q''``.
    moving:
        Per joint: holds one direction at a speed the fit can use.
    """

    log: str
    first_row: int  # 1-based data rows, inclusive
    last_row: int
    t_start_s: float
    t_stop_s: float
    velocity_rad_s: np.ndarray
    acceleration_rad_s2: np.ndarray
    load_Nm: np.ndarray
    torque_Nm: np.ndarray
    moving: np.ndarray

    def as_dict(self) -> dict[str, Any]:
        """JSON form."""
        return {"log": self.log, "first_row": self.first_row, "last_row": self.last_row,
                "t_start_s": self.t_start_s, "t_stop_s": self.t_stop_s,
                "velocity_rad_s": self.velocity_rad_s.tolist(),
                "acceleration_rad_s2": self.acceleration_rad_s2.tolist(),
                "load_Nm": self.load_Nm.tolist(), "torque_Nm": self.torque_Nm.tolist(),
                "moving": self.moving.tolist()}


@dataclass
class JointFit:
    """The fit of one joint's static friction law (eqs 6-8)."""

    joint: int  # 1-based
    estimate: dict[str, float]
    standard_error: dict[str, float]
    interval: dict[str, tuple[float, float]]
    at_bound: dict[str, bool]
    correlation: np.ndarray
    points: int
    degrees_of_freedom: int  # points - free parameters
    noise_exponent: float  # b of the noise model var ~ |v|^b (fit_joint)
    residual_rms_Nm: float
    data: dict[str, np.ndarray]  # v, load, y, fitted, residual, fitted noise std per point

    def model_error(self) -> dict[str, dict[str, float]]:
        """The relative error of each model-error group's torque the intervals leave, at its worst.

        The design scales each group as a whole (``lmi.model_error_bounds``):
        ``friction`` the static curve ``tau_FSS(v) = Fc + (Fs - Fc) e + Fv |v|``
        (``e = exp(-|v|/qs)``), ``load_friction`` the load gain
        ``F_L(v) = F_CL + F_SCL e`` (eq 8).  With every parameter anywhere in
        its interval (to first order; ``qs`` through ``e``), each group's
        torque is off by at most ``sum_i h_i |d/dtheta_i|``, ``h_i`` the
        intervals' half-widths; over the points' speeds its largest ratio to
        the torque is the group's error, ``{"friction": {"relative": .., "at_speed_rad_s": ..}}``.
        """
        est, iv = self.estimate, self.interval
        h = {k: max(iv[k][1] - est[k], est[k] - iv[k][0]) for k in FRICTION_PARAMETERS}
        a = np.abs(self.data["velocity_rad_s"])
        qs = est["qs_rad_s"]
        e = np.exp(-a / qs)
        de = e * a / qs**2  # d e / d qs
        curve = est["Fc_Nm"] * (1 - e) + est["Fs_Nm"] * e + est["Fv_Nms_rad"] * a
        curve_err = (h["Fc_Nm"] * (1 - e) + h["Fs_Nm"] * e + h["Fv_Nms_rad"] * a
                     + h["qs_rad_s"] * abs(est["Fs_Nm"] - est["Fc_Nm"]) * de)
        gain = est["F_CL"] + est["F_SCL"] * e
        gain_err = h["F_CL"] + h["F_SCL"] * e + h["qs_rad_s"] * est["F_SCL"] * de
        out = {}
        for group, err, ref in (("friction", curve_err, curve), ("load_friction", gain_err, gain)):
            with np.errstate(divide="ignore", invalid="ignore"):
                rel = np.where(ref > 0, err / ref, np.inf)
            k = int(np.argmax(rel))
            out[group] = {"relative": float(rel[k]), "at_speed_rad_s": float(a[k])}
        return out

    def as_dict(self) -> dict[str, Any]:
        """JSON form (units in the parameter names)."""
        return {
            "joint": self.joint, "points": self.points, "confidence": CONFIDENCE,
            "degrees_of_freedom": self.degrees_of_freedom, "model_error": self.model_error(),
            "estimate": self.estimate, "standard_error": self.standard_error,
            "interval": {k: list(v) for k, v in self.interval.items()},
            "at_bound": self.at_bound,
            "correlation": {"parameters": list(FRICTION_PARAMETERS), "matrix": self.correlation.tolist()},
            "noise_exponent": self.noise_exponent, "residual_rms_Nm": self.residual_rms_Nm,
            "points_data": {k: v.tolist() for k, v in self.data.items()},
        }


@dataclass
class FrictionFit:
    """Every joint's fit, the segments it used, and what the logs said."""

    spec_name: str
    spec_sha256: str
    torque: str  # "tau_motor" or "tau"
    logs: list[dict[str, Any]]
    segments: list[Segment]
    joints: list[JointFit]
    kept: dict[str, list[float]] = field(default_factory=dict)  # sigma0, sigma1 from the spec

    def model_error_bounds(self) -> dict[str, float]:
        """Per model-error group, the worst joint's :meth:`JointFit.model_error` (rounded up at 3 digits)."""
        out: dict[str, float] = {}
        for jf in self.joints:
            for group, err in jf.model_error().items():
                out[group] = max(out.get(group, 0.0), err["relative"])
        return {g: _round_up(v) for g, v in out.items()}

    def as_dict(self) -> dict[str, Any]:
        """The identification record (``identification.json``)."""
        return {"kind": "loadwatch-identification", "schema_version": 1,
                "spec_name": self.spec_name, "spec_sha256": self.spec_sha256,
                "torque_column": self.torque, "logs": self.logs,
                "model_error_bounds": self.model_error_bounds(),
                "kept_from_spec": self.kept,
                "joints": [j.as_dict() for j in self.joints],
                "segments": [s.as_dict() for s in self.segments]}


def _round_up(x: float, digits: int = 3) -> float:
    if not math.isfinite(x) or x <= 0:
        return x
    scale = 10 ** (digits - 1 - math.floor(math.log10(x)))
    return math.ceil(x * scale) / scale


# ------------------------------------------------------------------ segments
def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """``[start, stop)`` of the runs of True in ``mask``."""
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist(), strict=True))


def _load_pieces(load: np.ndarray, start: int, stop: int, tolerance: float) -> list[tuple[int, int]]:
    """``[start, stop)`` cut where a joint's load leaves ``tolerance`` of the piece's first value."""
    pieces = []
    while start < stop:
        ref = load[start]
        off = np.any(np.abs(load[start:stop] - ref) > tolerance * np.maximum(np.abs(ref), 1.0), axis=1)
        end = start + int(np.argmax(off)) if off.any() else stop
        pieces.append((start, end))
        start = end
    return pieces


def _slope(t: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Least-squares slope of each column of ``y`` against ``t``."""
    tc = t - t.mean()
    return (tc @ (y - y.mean(axis=0))) / (tc @ tc)


def find_segments(
    log: LogData,
    model: ArmModel,
    *,
    torque: str,
    settle_s: float = 0.3,
    min_duration_s: float = 0.3,
    acceleration_tol_rad_s2: float = 0.05,
    min_speed_rad_s: float = 1e-4,
    load_tolerance: float = 0.02,
) -> list[Segment]:
    """The constant-speed, constant-load segments of ``log``.

    A row belongs to one when every joint's velocity, smoothed over 0.1 s
    (Savitzky-Golay, quadratic), changes by less than
    ``acceleration_tol_rad_s2``, every joint's load stays within
    ``load_tolerance`` (relative, of at least 1 Nm) of where the segment
    began -- a measured load may be noisy --, and every value the fit reads
    is finite; the first ``settle_s`` of each run are dropped (the closed
    loop settles after a ramp or a load change), and what is left must last
    ``min_duration_s``.  A joint counts as moving in a segment when its
    smoothed velocity keeps one sign above ``min_speed_rad_s`` throughout.
    """
    T = log.sample_time_s
    cols = log.columns
    q, qd, tau, load = cols["q"], cols["qd"], cols[torque], cols["load"]
    window = max(5, int(round(0.1 / T)) | 1)
    h_fun, H_fun = model.bias_fun(), model.inertia_fun()
    out: list[Segment] = []
    for start, stop in log.segments:
        rows = np.arange(start, stop)
        if rows.size < window + 2:
            continue
        finite = np.all(np.isfinite(np.hstack([q[rows], qd[rows], tau[rows], load[rows]])), axis=1)
        for a, b in _runs(finite):
            if b - a < window + 2:
                continue
            sl = slice(start + a, start + b)
            v_s = savgol_filter(qd[sl], window, 2, axis=0)
            acc_s = savgol_filter(qd[sl], window, 2, deriv=1, delta=T, axis=0)
            steady = np.all(np.abs(acc_s) <= acceleration_tol_rad_s2, axis=1)
            steady[: window // 2] = False  # the filter's edges are extrapolated
            steady[-(window // 2):] = False
            for c, d in _runs(steady):
                for e, f in _load_pieces(load[sl], c, d, load_tolerance):
                    e2 = e + int(round(settle_s / T))
                    if (f - e2) * T < min_duration_s or f - e2 < 3:
                        continue
                    i0, i1 = start + a + e2, start + a + f
                    seg = _segment(log, i0, i1, v_s[e2:f], q, qd, tau, load, h_fun, H_fun,
                                   min_speed_rad_s)
                    out.append(seg)
    if not out:
        raise UsageError(f"log {log.path.name}: no constant-speed segment of at least "
                         f"{settle_s + min_duration_s:g} s with every joint's acceleration under "
                         f"{acceleration_tol_rad_s2:g} rad/s^2 and its load within "
                         f"{100 * load_tolerance:g} %: expected the sweeps of "
                         "`loadwatch experiment` (README: Friction identification)")
    return out


def _segment(log: LogData, i0: int, i1: int, v_smooth: np.ndarray, q: np.ndarray, qd: np.ndarray,
             tau: np.ndarray, load: np.ndarray, h_fun: ca.Function, H_fun: ca.Function,
             min_speed: float) -> Segment:
    t = log.t_s[i0:i1]
    qs, qds = q[i0:i1], qd[i0:i1]
    N, n = qs.shape
    velocity = _slope(t, qs)
    acceleration = _slope(t, qds)
    # The torque logged at t_k acts over the period that follows it: balance it
    # with the model at the period's middle.  (At the sample itself, h's change
    # over half a period -- odd in the direction of motion -- reads as friction:
    # measured -0.45 % on joint 2's Fv of paper-2dof, 3 standard errors.)
    mid = qs + 0.5 * log.sample_time_s * qds
    h = np.asarray(h_fun.map(N)(mid.T, qds.T)).T  # (N, n)
    H = np.asarray(H_fun.map(N)(mid.T)).reshape(n, N, n)  # [i, k, j] = H_k[i, j]
    y = tau[i0:i1] - h - np.einsum("ikj,j->ki", H, acceleration)
    mean = y.mean(axis=0)
    sign = np.sign(velocity)
    moving = (np.abs(velocity) >= min_speed) & np.all(np.sign(v_smooth) == sign, axis=0) & (sign != 0)
    return Segment(log.path.name, i0 + 1, i1, float(t[0]), float(t[-1]), velocity, acceleration,
                   load[i0:i1].mean(axis=0), mean, moving)


# ----------------------------------------------------------------------- fit
def _law(theta: Any, v: Any, load: Any, exp: Any, fabs: Any, sign: Any) -> Any:
    """Eqs 6-8 at constant speed: ``tau_F(v, tau_L)``."""
    Fc, Fs, Fv, qs, F_CL, F_SCL = (theta[i] for i in range(6))
    stribeck = exp(-fabs(v) / qs)
    return sign(v) * (Fc + F_CL * load + (Fs - Fc + F_SCL * load) * stribeck) + Fv * v


def _linear_start(v: np.ndarray, load: np.ndarray, y: np.ndarray, w: np.ndarray
                  ) -> tuple[np.ndarray, float]:
    """Variable projection: the best ``qs`` on a grid, the other five by weighted linear least squares."""
    s, a = np.sign(v), np.abs(v)
    sw = np.sqrt(w)
    best: tuple[float, np.ndarray | None] = (math.inf, None)
    for qs in np.geomspace(max(a.min() / 10, 1e-6), max(a.max(), 2e-6), 200):
        e = np.exp(-a / qs)
        # Columns: Fc, Fs, Fv, F_CL, F_SCL.
        X = np.column_stack([s * (1 - e), s * e, v, s * load, s * load * e])
        coef, *_ = np.linalg.lstsq(X * sw[:, None], y * sw, rcond=None)
        cost = float(np.sum(w * (y - X @ coef) ** 2))
        if cost < best[0]:
            best = (cost, np.array([coef[0], coef[1], coef[2], qs, coef[3], coef[4]]))
    assert best[1] is not None
    return best[1], best[0]


def _diagnose(joint: int, v: np.ndarray, load: np.ndarray, prior_qs: float) -> str | None:
    """Why the points of one joint cannot fix all six parameters, if they cannot."""
    if v.size < len(FRICTION_PARAMETERS) + 2:
        return f"{v.size} constant-speed points: expected at least {len(FRICTION_PARAMETERS) + 2}"
    if not ((v > 0).any() and (v < 0).any()):
        return "segments in one direction only: expected both (sgn(v) separates Fc from Fv)"
    if np.ptp(load) <= 1e-9 + 1e-3 * np.abs(load).max():
        return (f"every segment carries the same load ({load.mean():.4g} Nm): expected at least two "
                "payloads (F_CL, F_SCL multiply the load)")
    a = np.abs(v)
    if len(np.unique(np.round(np.log(a), 1))) < 4:
        return "fewer than four distinct speeds: expected a sweep (qs needs speeds below and above it)"
    if a.min() > 2 * prior_qs:
        return (f"slowest segment {a.min():.3g} rad/s: expected some below twice the Stribeck velocity "
                f"the spec believes ({prior_qs:.3g} rad/s), where Fs and F_SCL act")
    return None


_LOWER = np.array([0.0, 0.0, 0.0, 1e-6, 0.0, 0.0])  # physical signs (eqs 4, 7); no upper bounds
#: The noise model's exponent is kept within this: a wider spread of weights
#: than |v|^4 over a sweep would let a handful of points decide the fit.
NOISE_EXPONENT_LIMIT = 4.0


def _least_squares(joint: int, v: np.ndarray, load: np.ndarray, y: np.ndarray, w: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    """Weighted least squares of eqs 6-8 (IPOPT): ``(estimate, Jacobian, fitted, status)``."""
    m, p = v.size, len(FRICTION_PARAMETERS)
    start, start_cost = _linear_start(v, load, y, w)
    theta = ca.SX.sym("theta", p)
    V, L, Y, W = (ca.DM(x) for x in (v, load, y, w))
    f = _law(theta, V, L, ca.exp, ca.fabs, ca.sign)
    # In units of the start's residual variance, the objective is about m / 2 at
    # the optimum: well above the interior point's first barrier weight, which
    # would otherwise pull a fit with small torques towards the middle of its bounds.
    scale = max(start_cost / (m - p), 1e-24 * max(1.0, float(np.mean(w * y**2))))
    objective = 0.5 * ca.sum1(W * (Y - f) ** 2) / scale
    nlp = {"x": theta, "f": objective, "g": theta[1] - theta[0]}  # Fs >= Fc (eq 4)
    solver = ca.nlpsol("friction_fit", "ipopt", nlp, {
        "ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
        "ipopt.tol": 1e-9, "ipopt.max_iter": 1000})
    x0 = np.maximum(start, _LOWER + 1e-9)
    x0[1] = max(x0[1], x0[0])
    sol = solver(x0=x0, lbx=_LOWER, ubx=[ca.inf] * p, lbg=0.0, ubg=ca.inf)
    status = solver.stats()["return_status"]
    # "Search direction too small": IPOPT stands still at machine precision;
    # whether that is the optimum is checked by the caller, as for any status.
    if status not in ("Solve_Succeeded", "Solved_To_Acceptable_Level", "Search_Direction_Becomes_Too_Small"):
        raise UsageError(f"joint {joint}: the friction fit did not converge (IPOPT: {status})")
    est = np.asarray(sol["x"]).ravel()
    J, fitted = (np.asarray(x) for x in ca.Function("J", [theta], [ca.jacobian(f, theta), f])(est))
    return est, J, fitted.ravel(), status


def _noise_exponent(v: np.ndarray, resid: np.ndarray) -> float:
    """``b`` of the noise model ``var(y) ~ |v|^b``: log squared residuals regressed on log speed."""
    floor = 1e-12 * max(1e-300, float(np.max(np.abs(resid))))  # noise-free points: no trend
    X = np.column_stack([np.ones(v.size), np.log(np.abs(v))])
    coef, *_ = np.linalg.lstsq(X, np.log(resid**2 + floor**2), rcond=None)
    return float(np.clip(coef[1], -NOISE_EXPONENT_LIMIT, NOISE_EXPONENT_LIMIT))


def fit_joint(joint: int, v: np.ndarray, load: np.ndarray, y: np.ndarray, prior_qs: float) -> JointFit:
    """Two-stage weighted least squares of eqs 6-8 for one joint, with its covariance.

    ``v`` (rad/s), ``load`` (Nm) and ``y`` (Nm): one point per segment;
    ``prior_qs`` (rad/s): the Stribeck velocity the spec believes, for the
    check that slow enough points exist.

    The points' noise is not alike at every speed: slow segments scatter more
    (on ``paper-2dof`` about twice as much at 0.01 as at 1.4 rad/s), and a
    pooled variance then makes the Stribeck parameters' intervals too
    narrow and Fv's too wide.  So the fit is the feasible weighted least
    squares of Carroll and Ruppert (1988): an unweighted fit, the variance
    modelled as ``|v|^b`` from its residuals (:func:`_noise_exponent`), and
    the fit again with weights ``|v|^-b``; the covariance is
    ``s^2 (J^T W J)^-1`` with ``s^2`` the weighted residual variance.

    Raises
    ------
    UsageError
        If the points cannot identify the six parameters (named reason), or
        the fit does not reach the optimum.
    """
    reason = _diagnose(joint, v, load, prior_qs)
    if reason is not None:
        raise UsageError(f"joint {joint}: cannot identify its friction: {reason}")
    m, p = v.size, len(FRICTION_PARAMETERS)
    _, _, fitted, _ = _least_squares(joint, v, load, y, np.ones(m))
    exponent = _noise_exponent(v, y - fitted)
    w = np.abs(v) ** -exponent
    w /= w.mean()
    est, J, fitted, status = _least_squares(joint, v, load, y, w)
    resid = y - fitted
    names = list(FRICTION_PARAMETERS)
    info = J.T @ (w[:, None] * J)
    try:
        local = np.linalg.inv(info)  # as if no bound were active
    except np.linalg.LinAlgError:
        raise UsageError(f"joint {joint}: the friction parameters are not identifiable from these "
                         "segments (singular information matrix)") from None
    # A parameter on its bound (a joint without load dependence has F_SCL = 0),
    # or Fs on Fc (eq 4), is not free: the fit, its degrees of freedom and its
    # optimality are those of the free parameters, through P (free -> all).
    rough = np.sqrt(np.clip(np.diag(local), 0, None) * float(np.sum(w * resid**2) / (m - p)))
    on_bound = est - _LOWER <= np.maximum(1e-8, 1e-3 * rough)
    fs_on_fc = not on_bound[1] and est[1] - est[0] <= max(1e-8, 1e-3 * rough[1])
    P = np.eye(p)
    if fs_on_fc:
        P[1, 0] = 1.0  # Fs moves with Fc
    fixed = on_bound.copy()
    fixed[1] |= fs_on_fc
    P = P[:, ~fixed]
    dof = m - P.shape[1]
    s2 = float(np.sum(w * resid**2) / dof)
    Jf = J @ P
    info_free = Jf.T @ (w[:, None] * Jf)
    cov = s2 * (P @ np.linalg.inv(info_free) @ P.T)
    # Optimality, independently of the solver: a Gauss-Newton step from the
    # estimate moves no free parameter by more than 1e-3 of its standard error.
    step = np.linalg.solve(info_free, Jf.T @ (w * resid))
    sd_free = np.sqrt(np.diag(s2 * np.linalg.inv(info_free)))
    if np.any(np.abs(step) > 1e-3 * sd_free + 1e-12):
        raise UsageError(f"joint {joint}: the friction fit stopped short of the optimum (IPOPT: "
                         f"{status}; a Gauss-Newton step would still move it by "
                         f"{float(np.max(np.abs(step) / np.maximum(sd_free, 1e-300))):.3g} "
                         "standard errors)")
    sd = np.sqrt(np.clip(np.diag(cov), 0, None))
    # A parameter on its bound has no spread of its own in the constrained fit;
    # its interval runs from the bound to where the unconstrained one would end.
    sd_local = np.sqrt(np.clip(np.diag(local) * s2, 0, None))
    tq = float(stats.t.ppf(0.5 + CONFIDENCE / 2, dof))
    interval = {}
    for i, nm in enumerate(names):
        if fixed[i]:
            lower = _LOWER[i] if on_bound[i] else est[0] - tq * sd[0]
            interval[nm] = (float(max(lower, _LOWER[i])), float(est[i] + tq * sd_local[i]))
        else:
            interval[nm] = (float(max(est[i] - tq * sd[i], _LOWER[i])), float(est[i] + tq * sd[i]))
    corr_cov = s2 * local
    sc = np.sqrt(np.clip(np.diag(corr_cov), 1e-300, None))
    return JointFit(
        joint=joint,
        estimate={nm: float(est[i]) for i, nm in enumerate(names)},
        standard_error={nm: float(sd_local[i] if fixed[i] else sd[i]) for i, nm in enumerate(names)},
        interval=interval,
        at_bound={nm: bool(fixed[i]) for i, nm in enumerate(names)},
        correlation=corr_cov / np.outer(sc, sc),
        points=m,
        degrees_of_freedom=dof,
        noise_exponent=exponent,
        residual_rms_Nm=float(np.sqrt(np.mean(resid**2))),
        data={"velocity_rad_s": v, "load_Nm": load, "torque_Nm": y, "fitted_Nm": fitted,
              "residual_Nm": resid, "noise_std_Nm": np.sqrt(s2 / w)},
    )


def fit_friction(spec: DesignSpec, segments: list[Segment], torque: str,
                 logs: list[dict[str, Any]]) -> FrictionFit:
    """Fit every joint on the points its segments give (:func:`fit_joint`)."""
    n = spec.n_joints
    joints = []
    for j in range(n):
        use = [s for s in segments if s.moving[j]]
        v = np.array([s.velocity_rad_s[j] for s in use])
        load = np.array([s.load_Nm[j] for s in use])
        y = np.array([s.torque_Nm[j] for s in use])
        joints.append(fit_joint(j + 1, v, load, y, spec.friction.joints[j].qs_rad_s))
    kept = {"sigma0_Nm_rad": [jf.sigma0_Nm_rad for jf in spec.friction.joints],
            "sigma1_Nms_rad": [jf.sigma1_Nms_rad for jf in spec.friction.joints]}
    return FrictionFit(spec.name, spec.sha256, torque, logs, segments, joints, kept)


def identify_logs(spec: DesignSpec, paths: list[Path], *, rename: dict[str, str] | None = None,
                  scale: dict[str, float] | None = None, torque: str | None = None,
                  topics: dict[str, str] | None = None, joint_names: list[str] | None = None,
                  settle_s: float = 0.3) -> FrictionFit:
    """Read every log, find its segments, fit the friction law of every joint.

    ``torque`` is ``"tau_motor"`` or ``"tau"``; None takes the measured motor
    torque where every log has it, else the commanded torque.

    Raises
    ------
    UsageError
        For a log that cannot be read or lacks a column the fit needs, a
        joint count other than the spec's, or points that cannot identify
        the parameters.
    """
    model = ArmModel(true_parameters(spec))
    logs = [read_log(p, n_joints=spec.n_joints, sample_time_s=spec.controller.sample_time_s,
                     rename=rename, scale=scale, topics=topics, joint_names=joint_names)
            for p in paths]
    if torque is None:
        torque = "tau_motor" if all("tau_motor" in log.columns for log in logs) else "tau"
    for log in logs:
        if "load" not in log.columns:
            raise UsageError(f"log {log.path.name}: no column load1_Nm: expected the known joint "
                             "load of each sample (Nm; a log written by `loadwatch simulate` has it; "
                             "name another column with --map load1_Nm=NAME)")
        if torque not in log.columns:
            raise UsageError(f"log {log.path.name}: no column {torque}1_Nm: expected the "
                             f"{'measured motor' if torque == 'tau_motor' else 'commanded'} joint "
                             "torque (Nm) in every log")
    segments: list[Segment] = []
    for log in logs:
        segments += find_segments(log, model, torque=torque, settle_s=settle_s)
    info = [{"file": log.path.name, "rows": int(log.t_s.size), "flags": [f.as_dict() for f in log.flags],
             "segments": sum(s.log == log.path.name for s in segments),
             "spec_sha256": log.metadata.get("spec_sha256"), "scenario": log.metadata.get("scenario")}
            for log in logs]
    return fit_friction(spec, segments, torque, info)


def fragment_text(fit: FrictionFit, spec: DesignSpec, extends: str, out: str | Path) -> str:
    """The identified spec: ``extends`` the robot's, with the fitted friction and its bounds.

    The controller and observers use the identified values (friction
    mismatch 0); ``lmi.model_error_bounds`` and ``campaign.plant_error_bounds``
    of the friction groups are the worst relative errors of the groups'
    torques with every parameter anywhere in its 95 % interval
    (:meth:`JointFit.model_error`), so the design is certified, and the
    campaign tested, over those plants (to first order).  Checked as a spec
    before it is returned.

    Raises
    ------
    UsageError
        If a group's error reaches the 50 % a spec allows (the joint, group
        and speed named), or the identified values do not make a valid spec.
    SpecError
        If the identified spec is invalid for another reason (its problems named).
    """
    for jf in fit.joints:
        for group, err in jf.model_error().items():
            if not err["relative"] < 0.5:
                raise UsageError(
                    f"joint {jf.joint}: the identified {group.replace('_', ' ')} is uncertain by "
                    f"{100 * err['relative']:.3g} % at {err['at_speed_rad_s']:.3g} rad/s: expected under "
                    "50 % (lmi.model_error_bounds); more payloads over a wider range, or longer holds, "
                    "narrow the intervals")
    bounds = fit.model_error_bounds()
    joints = []
    for jf, prior in zip(fit.joints, spec.friction.joints, strict=True):
        joints.append({"sigma0_Nm_rad": prior.sigma0_Nm_rad, "sigma1_Nms_rad": prior.sigma1_Nms_rad,
                       **{k: float(f"{jf.estimate[k]:.6g}") for k in FRICTION_PARAMETERS}})
    mapping: dict[str, Any] = {
        "extends": extends,
        "name": f"{spec.name}-identified"[:SAFE_NAME_MAX],
        "friction": {"joints": joints},
        "controller": {"mismatch": {"friction": 0.0, "load_friction": 0.0}},
        "lmi": {"model_error_bounds": dict(bounds)},
    }
    if spec.campaign is not None:
        mapping["campaign"] = {"plant_error_bounds": dict(bounds)}
    lines = [f"# Friction identified by loadwatch from {', '.join(log['file'] for log in fit.logs)}",
             f"# ({len(fit.segments)} constant-speed segments, torque column {fit.torque}, spec "
             f"{fit.spec_sha256[:12]}).",
             f"# Estimates with their {100 * CONFIDENCE:.0f} % intervals:"]
    for jf in fit.joints:
        parts = [f"{k} {jf.estimate[k]:.4g} [{jf.interval[k][0]:.4g}, {jf.interval[k][1]:.4g}]"
                 + (" (at its bound)" if jf.at_bound[k] else "") for k in FRICTION_PARAMETERS]
        lines.append(f"#   joint {jf.joint}: " + "; ".join(parts))
    lines.append("# sigma0 and sigma1 act only in presliding, which a servo-rate log does not "
                 "resolve: kept from the spec.")
    lines.append("# model_error_bounds: the worst relative half-width of the intervals per group.")
    text = "\n".join(lines) + "\n" + yaml.safe_dump(mapping, sort_keys=False, width=100)
    out = Path(out)
    load_spec_text(text, str(out), out.resolve().parent)
    return text
