"""Test-only reference: the numpy runtime of ``observers`` as it was before the
speed work (commit 2bca3a9), kept verbatim so that the optimised monitors can
be compared with it sample by sample.

Not part of any package and never imported by ``observers``: the tests load
it by path.  The five modules (core, detector, dob, monitor, pi) are
concatenated in dependency order; only the imports between them are removed
and each module's docstring is kept as a comment block.  Do not "fix" or
speed up anything here: its value is that it does not change -- apart from
deliberate changes of behaviour made since, each carried over here in the
runtime's own words and marked (one so far: after a sample with nothing to
estimate, or without a certified gain, the PI observer's motion states start
afresh on the next sample's own measurement, lines marked "band hand-over").
"""

from __future__ import annotations

import enum
import json
import math
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray


# ======================================================================
# observers/core.py
# ======================================================================
# Shared runtime pieces: the controller's sample, the load gain F_L, the band.
#
# Only the standard library and numpy are used here: this is code that ships to
# a robot controller.

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]



def as_vector(values: object, n: int, name: str) -> FloatArray:
    """A finite float vector of length ``n``, or a ``ValueError`` that says why."""
    arr = np.asarray(values, dtype=float).reshape(-1)
    if arr.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},), got {np.shape(values)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected finite values, got {arr.tolist()}")
    return arr


class ControllerSample:
    """What the computed-torque controller knows at one sample (eq 2).

    The controller fills it in place every sample; observers read it.  With
    ``e = q_d - q``: ``tau_pid`` is the linear term, ``u = q''_d + tau_pid``
    the commanded acceleration (the input ``u`` of eq 11), and ``inertia``,
    ``coriolis`` (``C(q,q') q'``), ``gravity`` and ``static_friction``
    (``tau_FSS``) the model terms the controller evaluated.
    """

    __slots__ = (
        "coriolis",
        "gravity",
        "inertia",
        "q",
        "qdd_d",
        "qdot",
        "static_friction",
        "tau_pid",
        "u",
    )

    def __init__(self, n: int) -> None:
        self.q = np.zeros(n)
        self.qdot = np.zeros(n)
        self.qdd_d = np.zeros(n)
        self.tau_pid = np.zeros(n)
        self.u = np.zeros(n)
        self.inertia = np.eye(n)
        self.coriolis = np.zeros(n)
        self.gravity = np.zeros(n)
        self.static_friction = np.zeros(n)


class LoadGain:
    """Diagonal of F_L(q') of eq 8: ``(F_CL + F_SCL exp(-|v|/qs)) sgn(v)``.

    It is zero at ``v = 0`` and changes sign with ``v``: the load acts on the
    motion only through friction, so it cannot be observed at standstill.
    """

    def __init__(self, F_CL: object, F_SCL: object, qs_rad_s: object) -> None:
        n = np.asarray(F_CL, dtype=float).size
        self.F_CL = as_vector(F_CL, n, "F_CL")
        self.F_SCL = as_vector(F_SCL, n, "F_SCL")
        self.qs = as_vector(qs_rad_s, n, "qs_rad_s")
        if np.any(self.F_CL < 0) or np.any(self.F_SCL < 0) or np.any(self.qs <= 0):
            raise ValueError("LoadGain: expected F_CL >= 0, F_SCL >= 0, qs > 0")
        self._neg_inv_qs = -1.0 / self.qs

    @property
    def n(self) -> int:
        """Number of joints."""
        return int(self.F_CL.size)

    def __call__(self, qdot: FloatArray) -> FloatArray:
        """F_L,i(q'_i) for all joints."""
        return (self.F_CL + self.F_SCL * np.exp(np.abs(qdot) * self._neg_inv_qs)) * np.sign(qdot)


class LowVelocityBand:
    """Per-joint observability from the joint speed, with hysteresis and dwell.

    A joint becomes *unobservable* as soon as ``|q'| < enter``.  It becomes
    *observable* again only after ``|q'| > exit`` has held for
    ``dwell_samples`` consecutive samples: a single noisy sample outside the
    band must not let an estimate update with a vanishing ``F_L`` and then
    freeze at a wrong value when the joint falls back into the band.
    Non-finite speeds count as unobservable.  Joints start unobservable.

    Parameters
    ----------
    enter_rad_s, exit_rad_s:
        Per-joint speeds, ``exit > enter >= 0``.
    dwell_samples:
        Consecutive samples above ``exit`` needed to leave the band (>= 1).
    """

    def __init__(self, enter_rad_s: object, exit_rad_s: object, dwell_samples: int) -> None:
        n = np.asarray(enter_rad_s, dtype=float).size
        self.enter = as_vector(enter_rad_s, n, "enter_rad_s")
        self.exit = as_vector(exit_rad_s, n, "exit_rad_s")
        if not np.all(self.exit > self.enter) or np.any(self.enter < 0):
            raise ValueError("LowVelocityBand: expected exit > enter >= 0 for every joint")
        if int(dwell_samples) < 1:
            raise ValueError(f"dwell_samples: expected >= 1, got {dwell_samples!r}")
        self.dwell = int(dwell_samples)
        self.observable = np.zeros(n, dtype=bool)
        self._run = np.zeros(n, dtype=np.int64)

    @classmethod
    def from_seconds(
        cls, enter_rad_s: object, exit_rad_s: object, dwell_s: float, sample_time_s: float
    ) -> LowVelocityBand:
        """Build with the dwell given in seconds (rounded up to whole samples)."""
        samples = max(1, math.ceil(dwell_s / sample_time_s - 1e-9))
        return cls(enter_rad_s, exit_rad_s, samples)

    def reset(self) -> None:
        """Back to the initial state: every joint unobservable."""
        self.observable[:] = False
        self._run[:] = 0

    def update(self, qdot: FloatArray) -> BoolArray:
        """Advance one sample with the measured velocities; returns ``observable``."""
        speed = np.abs(qdot)
        finite = np.isfinite(speed)
        above = finite & (speed > self.exit)
        self._run = np.where(above, self._run + 1, 0)
        leave_band = ~self.observable & (self._run >= self.dwell)
        enter_band = self.observable & ~(finite & (speed >= self.enter))
        self.observable = (self.observable | leave_band) & ~enter_band
        return self.observable


# ======================================================================
# observers/detector.py
# ======================================================================
# Overload decision of eq 10, isolation to joints, collision classification.
#
# Eq 10 raises ``f_OL,i = 1`` when ``|tauhat_L,i| > tau_Lmax,i(q, q', tau)``.
# The threshold may be constant (:class:`ConstantThreshold`) or depend on the
# state (:class:`EnvelopeThreshold`, which bounds the load bias that the model
# error leaves in the estimate).  :class:`OverloadDetector` adds what a robot
# needs around the comparison: persistence before an alarm, hysteresis before
# it clears, a held decision while the joint cannot be observed, and a
# classification of each incident as a single-joint overload or a collision.

class JointStatus(enum.IntEnum):
    """What a joint's monitor can say about it."""

    NORMAL = 0
    OVERLOAD = 1
    UNOBSERVABLE = 2


class Incident(enum.IntEnum):
    """Classification of the current incident (alarms grouped in time)."""

    NONE = 0
    OVERLOAD = 1
    COLLISION = 2


class ConstantThreshold:
    """``tau_Lmax,i`` constant (eq 10)."""

    def __init__(self, tau_Lmax_Nm: object) -> None:
        n = np.asarray(tau_Lmax_Nm, dtype=float).size
        self.value = as_vector(tau_Lmax_Nm, n, "tau_Lmax_Nm")
        if np.any(self.value <= 0):
            raise ValueError(f"tau_Lmax_Nm: expected > 0, got {self.value.tolist()}")

    def reset(self) -> None:
        """Stateless; present for a uniform interface."""

    def limits(
        self, sample: ControllerSample, load_gain: FloatArray, observable: BoolArray
    ) -> FloatArray:
        """The thresholds for this sample."""
        return self.value


class EnvelopeThreshold:
    """State-dependent ``tau_Lmax,i(q, q', tau)`` from bounds on the model error.

    With relative errors bounded by ``eps_H`` (inertia and mass), ``eps_m``
    (mass), ``eps_F`` (static friction) and ``eps_L`` (load coefficients), the
    bias the model error leaves in ``F_L^-1 H tau_PID`` (eq 12) is, to first
    order in the errors,

    .. math::

        b_i \\le \\frac{\\epsilon_H \\big(|H|\\,|\\ddot q_d| + |C\\dot q|\\big)_i
                 + \\epsilon_m |g_i(q)| + \\epsilon_F |\\tau_{FSS,i}(\\dot q)|}
                {|F_{L,i}(\\dot q)|},

    e.g. a 5 % mass error in a vertical plane reads as a load bias of about
    ``0.05 g_i(q) / F_L,i`` whose sign flips with the direction of motion.
    The estimate is a low-pass of the raw signal, so the bound is passed
    through the same first-order filter (a filter with a non-negative impulse
    response maps a bound on ``|b|`` to a bound on its output) and held in the
    band like the estimate.  The threshold is then

    .. math::

        \\tau_{L\\max,i} = \\frac{\\text{base}_i}{1 - \\epsilon_L} + \\bar b_i.

    Parameters
    ----------
    base_Nm:
        Largest healthy load per joint, noise included.
    inertia, mass, friction, load_friction:
        Bounds on the magnitudes of the relative model errors.
    filter_alpha:
        Per-sample filter gain of the estimator (``1 - exp(-k_d T_s)``).
    """

    def __init__(
        self,
        base_Nm: object,
        *,
        inertia: float,
        mass: float,
        friction: float,
        load_friction: float,
        filter_alpha: object,
    ) -> None:
        n = np.asarray(base_Nm, dtype=float).size
        self.base = as_vector(base_Nm, n, "base_Nm")
        self.alpha = as_vector(filter_alpha, n, "filter_alpha")
        bounds = {"inertia": inertia, "mass": mass, "friction": friction, "load_friction": load_friction}
        for name, value in bounds.items():
            if not (math.isfinite(value) and 0 <= value < 0.5):
                raise ValueError(f"{name}: expected a bound in [0, 0.5), got {value!r}")
        if np.any(self.base <= 0) or np.any((self.alpha <= 0) | (self.alpha > 1)):
            raise ValueError("EnvelopeThreshold: expected base > 0 and 0 < filter_alpha <= 1")
        self.eps_inertial = max(inertia, mass)
        self.eps_mass = mass
        self.eps_friction = friction
        self.floor = self.base / (1.0 - load_friction)
        self.bias = np.zeros(n)
        self._value = self.floor.copy()

    def reset(self) -> None:
        """Forget the filtered bias."""
        self.bias[:] = 0.0
        self._value[:] = self.floor

    def limits(
        self, sample: ControllerSample, load_gain: FloatArray, observable: BoolArray
    ) -> FloatArray:
        """The thresholds for this sample (call once per sample)."""
        inertial = np.abs(sample.inertia) @ np.abs(sample.qdd_d) + np.abs(sample.coriolis)
        numer = (
            self.eps_inertial * inertial
            + self.eps_mass * np.abs(sample.gravity)
            + self.eps_friction * np.abs(sample.static_friction)
        )
        mag = np.abs(load_gain)
        ok = observable & (mag > 0.0)
        raw = np.divide(numer, mag, out=np.zeros_like(numer), where=ok)
        self.bias += np.where(ok, self.alpha * (raw - self.bias), 0.0)
        np.add(self.floor, self.bias, out=self._value)
        return self._value


class OverloadDetector:
    """Eq 10 per joint, with persistence, hysteresis, band hold and classification.

    An alarm rises on joint ``i`` when ``|tauhat_L,i| > tau_Lmax,i`` has held
    for ``persistence_samples`` observable samples, and clears when
    ``|tauhat_L,i| < release_ratio * tau_Lmax,i``.  While a joint is
    unobservable its decision is held and its status is ``UNOBSERVABLE``,
    never a stale ``NORMAL``.

    Alarms that rise within ``collision_window_samples`` of each other form
    one incident.  An incident is a ``COLLISION`` when it involves several
    joints (the paper's remark: ``J(q)^T f`` loads more than one joint) or
    when, at any time while it lasts, an alarmed estimate is below the
    *negative* threshold: load-dependent friction always opposes the motion,
    so a negative apparent load is a torque that does work on the joint,
    i.e. an external force.  Otherwise it is an ``OVERLOAD`` of the alarmed
    joint.  A collision that loads one joint only, against its motion, is
    indistinguishable from that joint's overload and is reported as one.

    Parameters
    ----------
    n:
        Number of joints.
    release_ratio:
        Hysteresis, ``0 < release_ratio <= 1``.
    persistence_samples:
        Samples over the threshold before an alarm (>= 1).
    collision_window_samples:
        Window grouping alarms into one incident (>= 0).
    """

    def __init__(
        self,
        n: int,
        *,
        release_ratio: float = 0.9,
        persistence_samples: int = 1,
        collision_window_samples: int = 20,
    ) -> None:
        if not (0 < release_ratio <= 1):
            raise ValueError(f"release_ratio: expected in (0, 1], got {release_ratio!r}")
        if persistence_samples < 1 or collision_window_samples < 0:
            raise ValueError("expected persistence_samples >= 1 and collision_window_samples >= 0")
        self.n = int(n)
        self.release_ratio = float(release_ratio)
        self.persistence = int(persistence_samples)
        self.window = int(collision_window_samples)
        self.alarm = np.zeros(self.n, dtype=bool)
        self.status = np.full(self.n, JointStatus.UNOBSERVABLE, dtype=np.int8)
        self.incident = Incident.NONE
        self._run = np.zeros(self.n, dtype=np.int64)
        self._incident_joints = np.zeros(self.n, dtype=bool)
        self._incident_external = False
        self._incident_age = 0

    def reset(self) -> None:
        """Clear every alarm and incident."""
        self.alarm[:] = False
        self.status[:] = JointStatus.UNOBSERVABLE
        self.incident = Incident.NONE
        self._run[:] = 0
        self._incident_joints[:] = False
        self._incident_external = False
        self._incident_age = 0

    def update(self, estimate: FloatArray, limits: FloatArray, observable: BoolArray) -> BoolArray:
        """Advance one sample; returns the per-joint alarms (eq 10)."""
        magnitude = np.abs(estimate)
        over = observable & (magnitude > limits)
        self._run = np.where(over, self._run + 1, np.where(observable, 0, self._run))
        rising = ~self.alarm & (self._run >= self.persistence)
        clearing = self.alarm & observable & (magnitude < self.release_ratio * limits)
        self.alarm = (self.alarm | rising) & ~clearing
        self.status = np.where(
            observable,
            np.where(self.alarm, JointStatus.OVERLOAD, JointStatus.NORMAL),
            JointStatus.UNOBSERVABLE,
        ).astype(np.int8)
        self._classify(rising, estimate, limits)
        return self.alarm

    def _classify(self, rising: BoolArray, estimate: FloatArray, limits: FloatArray) -> None:
        if rising.any():
            if self.incident == Incident.NONE or self._incident_age > self.window:
                self._incident_joints[:] = False
                self._incident_external = False
                self._incident_age = 0
            self._incident_joints |= rising
        elif not self.alarm.any():
            self.incident = Incident.NONE
            self._incident_joints[:] = False
            self._incident_external = False
            self._incident_age += 1
            return
        # Friction cannot make the apparent load negative: at any time during
        # an incident, an alarmed joint below -limit means an external force.
        self._incident_external |= bool(np.any(self.alarm & (estimate < -limits)))
        several = int(self._incident_joints.sum()) >= 2
        self.incident = Incident.COLLISION if several or self._incident_external else Incident.OVERLOAD
        self._incident_age += 1


# ======================================================================
# observers/dob.py
# ======================================================================
# The disturbance observer of eq 14, in discrete time.
#
# Under computed-torque control with the static friction compensated, the
# closed loop (eq 9) gives, when ``q''_d - q''`` is small (eq 12),
#
# .. math::
#
#     \\tau_L = F_L(\\dot q)^{-1} H(q)\\,\\tau_{PID} + d,
#
# and eq 14 low-pass filters that signal, ``tauhat_L' = K_d (F_L^-1 H tau_PID
# - tauhat_L)``.  With the signal held over a sample of length ``T_s`` the exact
# discretisation is
#
# .. math::
#
#     \\hat\\tau_{L,k} = \\hat\\tau_{L,k-1} + (1 - e^{-k_d T_s})
#         \\left(F_L(\\dot q_k)^{-1} H(q_k)\\,\\tau_{PID,k} - \\hat\\tau_{L,k-1}\\right).
#
# ``F_L`` vanishes at ``q' = 0``: inside the low-velocity band the estimate is
# held, and the joint is reported unobservable.

class DisturbanceObserver:
    """Load estimator of eq 14 with a held estimate in the low-velocity band.

    Parameters
    ----------
    kd_rad_s:
        Filter bandwidths ``k_d`` per joint (eq 14), > 0.
    sample_time_s:
        Sample time of the controller, > 0.
    load_gain:
        ``F_L(q')`` of the model the observer uses (eq 8).
    band:
        Observability band; the observer owns and advances it.
    initial_Nm:
        Initial estimate.

    Examples
    --------
    >>> from observers import LoadGain, LowVelocityBand, ControllerSample
    >>> dob = DisturbanceObserver([25.0], 1e-3, LoadGain([0.15], [0.05], [0.02]),
    ...                           LowVelocityBand([0.05], [0.1], 1))
    >>> s = ControllerSample(1)
    >>> s.qdot[:] = 1.0; s.inertia[:] = 2.0; s.tau_pid[:] = 1.5   # F_L = 0.15
    >>> for _ in range(2000):
    ...     est = dob.step(s)
    >>> round(float(est[0]), 6)   # 2.0 * 1.5 / 0.15
    20.0
    """

    def __init__(
        self,
        kd_rad_s: object,
        sample_time_s: float,
        load_gain: LoadGain,
        band: LowVelocityBand,
        initial_Nm: object = 0.0,
    ) -> None:
        n = load_gain.n
        self.kd = as_vector(kd_rad_s, n, "kd_rad_s")
        if np.any(self.kd <= 0):
            raise ValueError(f"kd_rad_s: expected > 0, got {self.kd.tolist()}")
        if not (np.isfinite(sample_time_s) and sample_time_s > 0):
            raise ValueError(f"sample_time_s: expected > 0, got {sample_time_s!r}")
        if band.enter.size != n:
            raise ValueError(f"band: expected {n} joints, got {band.enter.size}")
        self.n = n
        self.sample_time_s = float(sample_time_s)
        self.load_gain = load_gain
        self.band = band
        self.alpha = 1.0 - np.exp(-self.kd * self.sample_time_s)
        self._initial = np.broadcast_to(np.asarray(initial_Nm, dtype=float), (n,)).copy()
        self.estimate = self._initial.copy()
        self.gain = np.zeros(n)
        self.observable = band.observable

    def reset(self) -> None:
        """Back to the initial estimate, every joint unobservable."""
        self.estimate[:] = self._initial
        self.band.reset()
        self.observable = self.band.observable

    def step(self, sample: ControllerSample) -> FloatArray:
        """Advance one sample; returns the load estimate (held in the band)."""
        self.observable = self.band.update(sample.qdot)
        self.gain = self.load_gain(sample.qdot)
        torque = sample.inertia @ sample.tau_pid  # H(q) tau_PID of eq 12
        ok = self.observable & (self.gain != 0.0)
        raw = np.divide(torque, self.gain, out=np.zeros(self.n), where=ok)
        # tauhat += alpha (F_L^-1 H tau_PID - tauhat), only where observable
        self.estimate += np.where(ok, self.alpha * (raw - self.estimate), 0.0)
        return self.estimate


# ======================================================================
# observers/monitor.py
# ======================================================================
# One joint-load monitor: an estimator, its threshold rule and a detector.

class LoadEstimator(Protocol):
    """What a load observer offers a monitor."""

    n: int
    estimate: FloatArray
    observable: BoolArray
    gain: FloatArray  # F_L(q') used this sample

    def reset(self) -> None:
        """Back to the initial state."""

    def step(self, sample: ControllerSample) -> FloatArray:
        """Advance one sample; returns the load estimate."""


class LoadMonitor:
    """Runs an estimator, evaluates eq 10 on its output, keeps the decision.

    Parameters
    ----------
    name:
        Label used in records (``"dob"``, ``"pi"``).
    estimator:
        A load observer (:class:`~observers.DisturbanceObserver`, ...).
    threshold:
        The ``tau_Lmax`` rule.
    detector:
        The decision logic.
    """

    def __init__(
        self,
        name: str,
        estimator: LoadEstimator,
        threshold: ConstantThreshold | EnvelopeThreshold,
        detector: OverloadDetector,
    ) -> None:
        if detector.n != estimator.n:
            raise ValueError(f"detector has {detector.n} joints, estimator {estimator.n}")
        self.name = name
        self.estimator = estimator
        self.threshold = threshold
        self.detector = detector
        self.limits: FloatArray = np.zeros(estimator.n)

    def reset(self) -> None:
        """Reset estimator, threshold state and detector."""
        self.estimator.reset()
        self.threshold.reset()
        self.detector.reset()

    def step(self, sample: ControllerSample) -> BoolArray:
        """Advance one sample; returns the alarms."""
        est = self.estimator.step(sample)
        observable = self.estimator.observable
        self.limits = self.threshold.limits(sample, self.estimator.gain, observable)
        return self.detector.update(est, self.limits, observable)


# ======================================================================
# observers/pi.py
# ======================================================================
# Gain-scheduled PI observer of eq 11 at run time (standard library + numpy).
#
# The observer estimates ``x = (q, q', tau~)`` from ``y = (q, q')`` and the
# controller's commanded acceleration ``u = q''_d + tau_PID``.  ``tau~`` holds
# the loads of the observable joints and, for joints in the low-velocity band
# (whose loads are held), a torque disturbance that absorbs their unknown
# presliding friction.  Its gains come from ``gains.json`` (written by
# ``loadwatch synthesize``): one certified gain per cell of the scheduling space.
#
# The corrections act in torque coordinates: with the scheduled coupling
# ``M = H(q)^-1 diag(F_L,s(q'), 1_b)`` at the measured state (``F_L,s`` is
# ``F_L`` at ``max(|q'|, 5 qs)``), ``xi = (q, q', M tau~)`` obeys the same
# chain in every cell, and each sample is
#
# .. math::
#
#     \xi_\tau = M\,\tilde\tau,\qquad
#     \hat\xi_{k+1} = G_c\,[\hat\xi_k;\; u_k;\; y_k - C\hat\xi_k],\qquad
#     \tilde\tau = \mathrm{diag}(F_{L,s}, 1)^{-1} H\,\xi_\tau,
#
# with ``G_c = [A_d, B_d, L_d]`` precomputed per cell: one matrix-vector
# product per sample, into preallocated buffers.  The position estimate is kept
# relative to the last measurement, ``dq = q_hat - q``, and the innovation
# ``y - C xi`` is formed first: the gain from a position error to the load is
# about 1e6, so adding small numbers to large absolute angles would put their
# last digit (4e-16 rad at 3 rad) into the estimate.  The chain's position
# block feeds only itself, so ``G_c`` acts on ``dq`` in place of ``q_hat`` and
# returns ``q_hat+ - q``.

GAINS_SCHEMA_VERSION = 1
_TWO_PI = 2.0 * math.pi


class ArtifactError(ValueError):
    """A gains file that cannot be used, with the reason."""


def load_gains(path: str | Path) -> dict[str, Any]:
    """Read a gains file (JSON) with the standard library."""
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ArtifactError(f"{path}: not a readable gains file ({exc})") from exc


def _wrap(angle: float) -> float:
    return (angle + math.pi) % _TWO_PI - math.pi


class _Axis:
    """Interval lookup with hysteresis at the borders."""

    def __init__(self, breakpoints: list[float], hysteresis: float, periodic: bool) -> None:
        self.bp = np.asarray(breakpoints, dtype=float)
        self.width = np.diff(self.bp)
        self.h = hysteresis
        self.periodic = periodic
        self.last = len(self.bp) - 2

    def locate(self, value: float, current: int) -> tuple[int, bool]:
        """``(interval, in_range)``; keeps ``current`` while inside its widened bounds."""
        if current >= 0:
            lo = self.bp[current] - self.h * self.width[current]
            hi = self.bp[current + 1] + self.h * self.width[current]
            if lo <= value <= hi or (
                self.periodic and (lo <= value - _TWO_PI <= hi or lo <= value + _TWO_PI <= hi)
            ):
                return current, True
        i = int(np.searchsorted(self.bp, value, side="right")) - 1
        if 0 <= i <= self.last:
            return i, True
        return (0 if i < 0 else self.last), False


class _Cell:
    __slots__ = ("G", "index", "out", "z")

    def __init__(self, record: dict[str, Any], n: int) -> None:
        self.index = int(record["index"])
        self.G = np.asarray(record["step_matrix"], dtype=float)
        expected = (3 * n, 6 * n)
        if self.G.shape != expected:
            raise ArtifactError(
                f"cell {self.index}: step_matrix shape {self.G.shape}, expected {expected}"
            )
        if not np.all(np.isfinite(self.G)):
            raise ArtifactError(f"cell {self.index}: non-finite gains")
        self.z = np.zeros(6 * n)
        self.out = np.zeros(3 * n)


class PIObserver:
    """Runtime PI observer over the cells of a gains file.

    Parameters
    ----------
    gains:
        The gains file's content (:func:`load_gains`) or its path.
    expected_spec_sha256:
        Refuse a gains file designed for another spec.
    sample_time_s:
        Refuse a gains file designed for another sample time.

    Attributes
    ----------
    estimate:
        Load estimates (Nm), held for joints in the band.
    observable:
        Per joint, outside the low-velocity band.
    gain:
        ``F_L(q')`` used this sample.
    in_range:
        The state lies inside the partition (else the nearest cell is used).
    has_gain:
        A verified gain exists for the current cell (else the estimate is held).
    valid:
        The inputs were finite (else nothing was updated).
    cell:
        Index of the current cell (-1 where there is no gain).

    Raises
    ------
    ArtifactError
        On a schema version, spec hash, sample time or shape mismatch.
    """

    def __init__(
        self,
        gains: dict[str, Any] | str | Path,
        *,
        expected_spec_sha256: str | None = None,
        sample_time_s: float | None = None,
    ) -> None:
        data = load_gains(gains) if isinstance(gains, (str, Path)) else gains
        if not isinstance(data, dict):
            raise ArtifactError("gains file: expected a JSON object")
        version = data.get("schema_version")
        if version != GAINS_SCHEMA_VERSION:
            raise ArtifactError(
                f"gains file schema_version {version!r}, this runtime reads {GAINS_SCHEMA_VERSION}"
            )
        if expected_spec_sha256 is not None and data.get("spec_sha256") != expected_spec_sha256:
            raise ArtifactError(
                f"gains file was designed for spec {str(data.get('spec_sha256'))[:12]}, "
                f"not {expected_spec_sha256[:12]}: re-run synthesis"
            )
        ts = data.get("sample_time_s")
        if not isinstance(ts, (int, float)) or not ts > 0:
            raise ArtifactError(f"gains file sample_time_s {ts!r}: expected a positive number")
        if sample_time_s is not None and abs(ts - sample_time_s) > 1e-12 * max(ts, sample_time_s):
            raise ArtifactError(
                f"gains file sample time {ts} s differs from the controller's {sample_time_s} s"
            )
        try:
            n = int(data["n_joints"])
            obs = data["observer"]
            self.load_gain = LoadGain(obs["load_gain"]["F_CL"], obs["load_gain"]["F_SCL"],
                                      obs["load_gain"]["qs_rad_s"])
            self.schedule_floor = np.asarray(obs["schedule_floor_rad_s"], dtype=float)
            band = obs["band"]
            self.band = LowVelocityBand.from_seconds(
                band["enter_rad_s"], band["exit_rad_s"], band["exit_dwell_s"], ts
            )
            part = data["partition"]
            h = float(part["hysteresis"])
            self._config_axes = [_Axis(a["breakpoints_rad"], h, True) for a in part["configuration"]]
            self._speed_axes = [_Axis(a["breakpoints_rad_s"], h, False) for a in part["speed"]]
            records = data["cells"]
        except (KeyError, TypeError, ValueError) as exc:
            raise ArtifactError(f"gains file is missing or has a malformed field: {exc}") from exc
        if len(self._speed_axes) != n or len(self._config_axes) != n - 1:
            raise ArtifactError("gains file partition does not match n_joints")
        self.n = n
        self.sample_time_s = float(ts)
        self.spec_sha256 = data.get("spec_sha256")
        self._cells: dict[tuple[Any, ...], _Cell] = {}
        for rec in records:
            if rec.get("status") != "verified":
                raise ArtifactError(f"cell {rec.get('index')}: status {rec.get('status')!r} exported")
            key = (
                tuple(j - 1 for j in rec["observable"]),
                tuple(rec["config_index"]),
                tuple((s["sign"], s["index"]) for s in rec["speed"]),
            )
            self._cells[key] = _Cell(rec, n)
        self._q_ref = np.zeros(n)  # the last measured positions
        self._dq = np.zeros(n)  # q_hat - q_ref
        self.v_hat = np.zeros(n)
        self.estimate = np.zeros(n)
        self.disturbance = np.zeros(n)  # band joints' friction torque, Nm
        self.gain = np.zeros(n)
        self.observable: BoolArray = self.band.observable
        self.in_range = True
        self.has_gain = True
        self.valid = True
        self.cell = -1
        self._config_idx = [-1] * (n - 1)
        self._speed_idx = [-1] * n
        if self.schedule_floor.shape != (n,) or not np.all(self.schedule_floor > 0):
            raise ArtifactError("gains file schedule_floor_rad_s: expected n positive speeds")
        self._f = np.zeros(n)
        self._tau = np.zeros(n)
        self._xi = np.zeros(n)
        self._was_observable = np.zeros(n, dtype=bool)
        self._started = False

    @property
    def q_hat(self) -> FloatArray:
        """Position estimate (rad)."""
        return self._q_ref + self._dq

    def _sync(self, q: FloatArray, qdot: FloatArray) -> None:
        """Motion states onto the measurements."""
        self._q_ref[:] = q
        self._dq[:] = 0.0
        self.v_hat[:] = qdot

    def reset(self) -> None:
        """Forget the state; the next sample re-initialises the motion states."""
        self.estimate[:] = 0.0
        self.disturbance[:] = 0.0
        self._was_observable[:] = False
        self.band.reset()
        self.observable = self.band.observable
        self._config_idx = [-1] * (self.n - 1)
        self._speed_idx = [-1] * self.n
        self._started = False
        self.cell = -1

    def _to_torque(self, inertia: FloatArray) -> None:
        """``xi_tau = H^-1 (F~ tau~)`` into its buffer (``F~`` in ``_f``, ``tau~`` in ``_tau``)."""
        rhs = self._f * self._tau
        if self.n == 2:
            a, b, c, d = inertia[0, 0], inertia[0, 1], inertia[1, 0], inertia[1, 1]
            inv_det = 1.0 / (a * d - b * c)
            self._xi[0] = (d * rhs[0] - b * rhs[1]) * inv_det
            self._xi[1] = (a * rhs[1] - c * rhs[0]) * inv_det
        else:
            self._xi[:] = np.linalg.solve(inertia, rhs)

    def step(self, sample: ControllerSample) -> FloatArray:
        """Advance one sample; returns the load estimate (Nm)."""
        q, qdot, u, H = sample.q, sample.qdot, sample.u, sample.inertia
        self.valid = bool(
            np.all(np.isfinite(q)) and np.all(np.isfinite(qdot)) and np.all(np.isfinite(u))
            and np.all(np.isfinite(H))
        )
        if not self.valid:
            return self.estimate
        self.observable = observable = self.band.update(qdot)
        self.gain = self.load_gain(qdot)
        # F_L at max(|q'|, 5 qs): the scheduled gain of the torque coordinates.
        scheduled = self.load_gain(np.where(np.abs(qdot) < self.schedule_floor,
                                            np.copysign(self.schedule_floor, qdot), qdot))
        # A joint entering the band hands its modelled load friction to its
        # disturbance state; a joint leaving it drops the disturbance.
        entering = self._was_observable & ~observable
        self.disturbance[:] = np.where(
            observable, 0.0, np.where(entering, scheduled * self.estimate, self.disturbance)
        )
        self._was_observable[:] = observable
        if not self._started:
            self._sync(q, qdot)
            self._started = True
        # With every joint in the band (obs empty) the empty pattern's cell
        # estimates the disturbances alone.
        obs = tuple(int(j) for j in np.flatnonzero(observable))
        in_range = True
        config = []
        for a, axis in enumerate(self._config_axes):
            i, ok = axis.locate(_wrap(float(q[a + 1])), self._config_idx[a])
            self._config_idx[a] = i
            config.append(i)
            in_range &= ok
        speed = []
        for j in obs:
            i, ok = self._speed_axes[j].locate(abs(float(qdot[j])), self._speed_idx[j])
            self._speed_idx[j] = i
            speed.append((1 if qdot[j] > 0 else -1, i))
            in_range &= ok
        self.in_range = in_range
        cell = self._cells.get((obs, tuple(config), tuple(speed)))
        if cell is None:
            # No certified gain here: hold the loads, keep the motion states on
            # the measurements so that the next certified cell starts clean.
            self.has_gain = False
            self.cell = -1
            self._sync(q, qdot)
            self._started = False  # the band hand-over fix of the scoring issue, carried over
            return self.estimate
        self.has_gain = True
        self.cell = cell.index
        np.copyto(self._f, np.where(observable, scheduled, 1.0))
        np.copyto(self._tau, np.where(observable, self.estimate, self.disturbance))
        self._to_torque(H)  # xi_tau = M tau~
        n = self.n
        z = cell.z
        # dq = q_hat - q = (q_ref - q) + dq_pred: the measured step is exact.
        np.subtract(self._q_ref, q, out=z[:n])
        z[:n] += self._dq
        z[n : 2 * n] = self.v_hat
        z[2 * n : 3 * n] = self._xi
        z[3 * n : 4 * n] = u
        np.negative(z[:n], out=z[4 * n : 5 * n])  # q - q_hat
        np.subtract(qdot, self.v_hat, out=z[5 * n :])
        np.dot(cell.G, z, out=cell.out)  # xi+ = [A_d, B_d, L_d] [xi; u; y - C xi]
        self._q_ref[:] = q
        self._dq[:] = cell.out[:n]  # q_hat+ - q
        self.v_hat[:] = cell.out[n : 2 * n]
        new = (H @ cell.out[2 * n :]) / self._f  # tau~ = diag(F~)^-1 H xi_tau
        np.copyto(self.estimate, new, where=observable)
        np.copyto(self.disturbance, new, where=~observable)
        return self.estimate
