"""Overload decision of eq 10, isolation to joints, collision classification.

Eq 10 raises ``f_OL,i = 1`` when ``|tauhat_L,i| > tau_Lmax,i(q, q', tau)``.
The threshold may be constant (:class:`ConstantThreshold`) or depend on the
state (:class:`EnvelopeThreshold`, which bounds the load bias that the model
error leaves in the estimate); either may be scaled per threshold cell by
factors learned from healthy runs (:class:`CellScaledThreshold`).
:class:`OverloadDetector` adds what a robot needs around the comparison:
persistence before an alarm, hysteresis before it clears, a held decision
while the joint cannot be observed, and a classification of each incident
as a single-joint overload or a collision.
"""

from __future__ import annotations

import enum
import math
from bisect import bisect_right
from typing import Any

import numpy as np

from observers.core import (
    SAMPLE_FIELDS,
    BoolArray,
    ControllerSample,
    FloatArray,
    PerSampleArray,
    SampleFault,
    SampleReader,
    as_vector,
    flags,
    floats,
    matvec,
    values_fault,
)

__all__ = [
    "CellScaledThreshold",
    "ConstantThreshold",
    "EnvelopeThreshold",
    "Incident",
    "JointStatus",
    "OverloadDetector",
    "ThresholdCells",
]


class JointStatus(enum.IntEnum):
    """What a joint's monitor can say about it."""

    NORMAL = 0
    OVERLOAD = 1
    UNOBSERVABLE = 2
    INVALID = 3  # this sample was rejected (see SampleFault); the decision is held


class Incident(enum.IntEnum):
    """Classification of the current incident (alarms grouped in time)."""

    NONE = 0
    OVERLOAD = 1
    COLLISION = 2


class ConstantThreshold:
    """``tau_Lmax,i`` constant (eq 10)."""

    FIELDS: tuple[str, ...] = ()  # the sample fields it reads

    def __init__(self, tau_Lmax_Nm: object) -> None:
        n = np.asarray(tau_Lmax_Nm, dtype=float).size
        self.value = as_vector(tau_Lmax_Nm, n, "tau_Lmax_Nm")
        if np.any(self.value <= 0):
            raise ValueError(f"tau_Lmax_Nm: expected > 0, got {self.value.tolist()}")
        # Read-only, so that its values stay the finite positive ones checked
        # here: a monitor's detector relies on that (OverloadDetector.decide).
        self.value.flags.writeable = False
        self._values = self.value.tolist()  # read, never written, by its users

    def reset(self) -> None:
        """Stateless; present for a uniform interface."""

    def limits(
        self, sample: ControllerSample, load_gain: FloatArray, observable: BoolArray
    ) -> FloatArray:
        """The thresholds for this sample."""
        return self.value

    def advance(
        self, sample: ControllerSample, load_gain: list[float], observable: list[bool]
    ) -> tuple[FloatArray, list[float]]:
        """:meth:`limits` on Python values: the array it returns, and its values."""
        return self.value, self._values[:]

    def update(self, load_gain: list[float], observable: list[bool]) -> tuple[FloatArray, list[float]]:
        """:meth:`advance` on a checked sample (the constant reads no field)."""
        return self.value, self._values[:]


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

    # The sample fields it reads, as update() takes them.
    FIELDS = ("qdd_d", "inertia", "coriolis", "gravity", "static_friction")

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
        self.floor.flags.writeable = False  # finite and positive, as checked (see decide)
        self.bias = np.zeros(n)
        self._value = self.floor.copy()
        self._reader = SampleReader(self.FIELDS, n)
        # Per joint (alpha, floor) as Python floats for the per-sample code.
        self._joints = list(zip(self.alpha.tolist(), self.floor.tolist(), strict=True))

    def reset(self) -> None:
        """Forget the filtered bias."""
        self.bias[:] = 0.0
        self._value[:] = self.floor

    def limits(
        self, sample: ControllerSample, load_gain: FloatArray, observable: BoolArray
    ) -> FloatArray:
        """The thresholds for this sample (call once per sample).

        The same array every sample, updated in place.
        """
        return _limits_by_advance(self, sample, load_gain, observable)

    def advance(
        self, sample: ControllerSample, load_gain: list[float], observable: list[bool]
    ) -> tuple[FloatArray, list[float]]:
        """:meth:`limits` on Python values: the array it returns, and its values.

        A sample with a non-finite or absurd value in the fields the envelope
        reads, or in ``load_gain``, leaves the filtered bias as it was.
        """
        values, fault = self._reader.read_checked(sample)
        if fault or values_fault(load_gain):
            return self._value, self._value.tolist()
        return self.update(*values, load_gain, observable)

    def update(self, qdd_d: list[float], H: list[float], coriolis: list[float],
               gravity: list[float], friction: list[float], load_gain: list[float],
               observable: list[bool]) -> tuple[FloatArray, list[float]]:
        """One step on values already checked (finite, in range).

        ``H`` is the inertia matrix by its row-major values (a flat list).

        Joint by joint on Python floats: ``|H| |q''_d| + |C q'|`` and the
        numerator of ``b_i`` in the order of the formula above, the filtered
        bias updated only where the joint is observable and ``F_L`` non-zero
        (held in the band), then ``floor + bias``.  A bias that would not be
        finite (a gain ``F_L`` that underflowed) is held instead.
        """
        # |H| |q''_d|
        inertial = matvec([abs(h) for h in H], [abs(a) for a in qdd_d])
        bias = self.bias.tolist()
        limits = [0.0] * len(bias)
        eps_inertial, eps_mass, eps_friction = self.eps_inertial, self.eps_mass, self.eps_friction
        bias_out, value_out = self.bias, self._value
        for i, (alpha, floor) in enumerate(self._joints):
            mag = abs(load_gain[i])
            if observable[i] and mag > 0.0:
                numer = (eps_inertial * (inertial[i] + abs(coriolis[i]))
                         + eps_mass * abs(gravity[i]) + eps_friction * abs(friction[i]))
                b = bias[i] + alpha * (numer / mag - bias[i])
                if b - b == 0.0:  # finite
                    bias_out[i] = b
                else:
                    b = bias[i]
            else:
                b = bias[i]  # held
            limits[i] = value_out[i] = floor + b
        return value_out, limits


class ThresholdCells:
    """The threshold cell of each joint: where a learned scale applies.

    Joint ``j``'s cell is the scheduling partition's configuration cell (the
    wrapped angles of joints 2..n), the sign of ``q'_j`` and the interval of
    ``|q'_j|`` on joint ``j``'s speed axis -- the cell of eq 11's schedule
    seen from joint ``j`` alone, without hysteresis and clipped to the
    partition (below its first speed, the first interval; above its top, the
    last).  Its index is ``(config * 2 + sign) * m_j + interval`` with
    ``sign`` 0 for ``q'_j > 0`` and 1 otherwise, ``config`` the
    configuration intervals in mixed radix (joint 2 most significant) and
    ``m_j`` joint ``j``'s number of speed intervals.

    Parameters
    ----------
    config_breakpoints:
        Per axis (joints 2..n; none for a workspace design), increasing angles
        in [-pi, pi] (rad).
    speed_breakpoints:
        Per joint, increasing speeds (rad/s).
    """

    def __init__(self, config_breakpoints: Any, speed_breakpoints: Any) -> None:
        self.config_bp = [[float(v) for v in bp] for bp in config_breakpoints]
        self.speed_bp = [[float(v) for v in bp] for bp in speed_breakpoints]
        self.n = len(self.speed_bp)
        self.config_counts = [len(bp) - 1 for bp in self.config_bp]
        self.speed_counts = [len(bp) - 1 for bp in self.speed_bp]
        if min(self.config_counts + self.speed_counts, default=1) < 1:
            raise ValueError("ThresholdCells: every axis needs two breakpoints or more")
        self.config_cells = math.prod(self.config_counts)
        # Per axis and per joint, what the per-sample lookup reads.
        self._config = list(zip(self.config_bp, self.config_counts, strict=True))
        self._speed = [(bp, m) for bp, m in zip(self.speed_bp, self.speed_counts, strict=True)]

    def count(self, joint: int) -> int:
        """Number of threshold cells of ``joint`` (0-based)."""
        return self.config_cells * 2 * self.speed_counts[joint]

    def locate(self, q: list[float], qdot: list[float]) -> list[int]:
        """Per joint, the cell index of a sample (Python floats in, ints out)."""
        config = self.config_code(q)
        cells = []
        for v, (bp, m) in zip(qdot, self._speed, strict=True):
            i = bisect_right(bp, v if v >= 0.0 else -v) - 1
            i = 0 if i < 0 else (m - 1 if i >= m else i)
            cells.append((config * 2 + (0 if v > 0 else 1)) * m + i)
        return cells

    def config_code(self, q: list[float]) -> int:
        """The configuration cell of ``q`` (mixed radix over joints 2..n)."""
        config = 0
        for a, (bp, count) in enumerate(self._config):
            # The angle wrapped to [-pi, pi) (Python's % takes the divisor's sign).
            i = bisect_right(bp, (q[a + 1] + math.pi) % _TWO_PI - math.pi) - 1
            config = config * count + (0 if i < 0 else (count - 1 if i >= count else i))
        return config

    def locate_all(self, q: np.ndarray, qdot: np.ndarray) -> np.ndarray:
        """:meth:`locate` on ``(samples, n)`` arrays: ``(samples, n)`` cell indices."""
        q = np.asarray(q, dtype=float)
        qdot = np.asarray(qdot, dtype=float)
        config = np.zeros(q.shape[0], dtype=np.int64)
        for a, bp in enumerate(self.config_bp):
            value = np.mod(q[:, a + 1] + math.pi, _TWO_PI) - math.pi
            i = np.clip(np.searchsorted(bp, value, side="right") - 1, 0, self.config_counts[a] - 1)
            config = config * self.config_counts[a] + i
        out = np.empty(qdot.shape, dtype=np.int64)
        for j, bp in enumerate(self.speed_bp):
            m = self.speed_counts[j]
            i = np.clip(np.searchsorted(bp, np.abs(qdot[:, j]), side="right") - 1, 0, m - 1)
            out[:, j] = (config * 2 + np.where(qdot[:, j] > 0, 0, 1)) * m + i
        return out


class CellScaledThreshold:
    """A threshold rule scaled per joint and threshold cell: learned ``tau_Lmax,i(q, q', tau)``.

    ``tau_Lmax,i = s_i[c_i(q, q')] * rule_i`` with ``rule`` a
    :class:`ConstantThreshold` or an :class:`EnvelopeThreshold` (eq 10) and
    ``c_i`` the joint's cell (:class:`ThresholdCells`).  The scales are learned
    from healthy Monte Carlo runs (``design.validation.learning``) and shipped
    in the gains file; this class only applies them.

    Parameters
    ----------
    rule:
        The threshold rule the scales multiply.
    scales:
        Per joint, one positive finite scale per threshold cell.
    cells:
        Where each sample lies.
    """

    def __init__(self, rule: ConstantThreshold | EnvelopeThreshold, scales: Any,
                 cells: ThresholdCells) -> None:
        rows = [[float(v) for v in row] for row in scales]
        if len(rows) != cells.n:
            raise ValueError(f"scales: expected {cells.n} joints, got {len(rows)}")
        for j, row in enumerate(rows):
            if len(row) != cells.count(j):
                raise ValueError(f"scales[{j}]: expected {cells.count(j)} cells, got {len(row)}")
            if not all(math.isfinite(v) and v > 0 for v in row):
                raise ValueError(f"scales[{j}]: expected finite scales > 0")
        self.rule = rule
        self.cells = cells
        self.scales = rows
        self.FIELDS = tuple(f for f in SAMPLE_FIELDS if f in {"q", "qdot", *rule.FIELDS})
        self._value = np.zeros(cells.n)
        self._reader = SampleReader(self.FIELDS, cells.n)
        # Per axis and per joint, the lookup's data (as ThresholdCells reads it).
        self._config, self._speed = cells._config, cells._speed
        # A constant rule's values (read-only, finite and positive, as it checked them).
        self._constant = rule._values if type(rule) is ConstantThreshold else None
        self.reset()

    def reset(self) -> None:
        """Reset the rule's state; the limits restart at the rule's, scaled by each
        joint's first cell."""
        self.rule.reset()
        self._value[:] = np.array([row[0] for row in self.scales]) * _initial(self.rule)
        self._values = self._value.tolist()

    def limits(
        self, sample: ControllerSample, load_gain: FloatArray, observable: BoolArray
    ) -> FloatArray:
        """The thresholds for this sample (call once per sample)."""
        return _limits_by_advance(self, sample, load_gain, observable)

    def advance(
        self, sample: ControllerSample, load_gain: list[float], observable: list[bool]
    ) -> tuple[FloatArray, list[float]]:
        """:meth:`limits` on Python values; a bad sample leaves every limit as it was."""
        values, fault = self._reader.read_checked(sample)
        if fault or values_fault(load_gain):
            return self._value, self._values[:]
        return self.update(*values, load_gain, observable)

    def update(self, q: list[float], qdot: list[float], *rest: Any) -> tuple[FloatArray, list[float]]:
        """One step on values already checked: ``q``, ``qdot``, then the rule's fields,
        ``load_gain`` and ``observable`` (as the rule's ``update`` takes them).

        A product that would not be finite holds that joint's last limit.
        """
        # A constant rule has nothing to do per sample: its values are read as they are.
        base = self._constant if self._constant is not None else self.rule.update(*rest)[1]
        # ThresholdCells.locate and the product in one pass: this runs every sample.
        config = 0
        for a, (bp, count) in enumerate(self._config):
            i = bisect_right(bp, (q[a + 1] + math.pi) % _TWO_PI - math.pi) - 1
            config = config * count + (0 if i < 0 else (count - 1 if i >= count else i))
        config2 = 2 * config
        values = self._values
        for j, (v, (bp, m), row) in enumerate(zip(qdot, self._speed, self.scales, strict=True)):
            i = bisect_right(bp, v if v >= 0.0 else -v) - 1
            i = 0 if i < 0 else (m - 1 if i >= m else i)
            x = row[(config2 + (0 if v > 0 else 1)) * m + i] * base[j]
            if x - x == 0.0:  # finite
                values[j] = x
        self._value[:] = values
        return self._value, values[:]


def _limits_by_advance(threshold: EnvelopeThreshold | CellScaledThreshold, sample: ControllerSample,
                       load_gain: Any, observable: Any) -> FloatArray:
    """A threshold's public ``limits``: its ``advance`` on the arrays' Python values."""
    try:
        gain, obs = load_gain.tolist(), observable.tolist()
    except AttributeError:  # array-likes other than numpy arrays
        gain, obs = floats(load_gain), flags(observable)
    return threshold.advance(sample, gain, obs)[0]


def _initial(rule: ConstantThreshold | EnvelopeThreshold) -> FloatArray:
    """The rule's limits before any sample: the constant, or the envelope's floor."""
    return rule.value if isinstance(rule, ConstantThreshold) else rule.floor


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

    A sample whose estimates or limits are not all finite is rejected
    (:meth:`hold`): alarms, runs and the incident are held, every joint's
    status is ``INVALID`` for that sample, and ``rejected_samples`` counts it.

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

    Attributes
    ----------
    alarm:
        Per joint, the alarm after the last sample: a new read-only array
        every sample (a caller may keep it; it keeps its values).
    status:
        :class:`JointStatus` per joint: a new array every sample.
    incident:
        :class:`Incident` of the alarms going on.
    """

    # JointStatus per joint: a new array every sample, built when read.
    status = PerSampleArray(np.int8, build=lambda state: _joint_statuses(*state))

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
        # Read-only arrays, one per distinct value, whose views are handed out.
        self._alarm_arrays: dict[tuple[bool, ...], BoolArray] = {}
        self._alarm_values = [False] * self.n  # the state; ``alarm`` is its array
        self.alarm = self._alarm_array(self._alarm_values)
        self.status = np.full(self.n, JointStatus.UNOBSERVABLE, dtype=np.int8)
        self.incident = Incident.NONE
        self._run = [0] * self.n  # observable samples over the limit, per joint
        self._incident_joints = [False] * self.n
        self._incident_external = False
        self._incident_age = 0
        self.sample_fault = SampleFault.NONE  # of the last sample
        self.rejected_samples = 0  # since construction or reset()

    def hold(self, fault: int) -> BoolArray:
        """Reject this sample: hold every decision, report each joint ``INVALID``.

        Returns the alarms (a new array, with the held values).
        """
        self.sample_fault = SampleFault(fault)
        self.rejected_samples += 1
        self.alarm = self.alarm.view()
        self._status_values, self._status_array = (None, self.n), None  # every joint INVALID
        return self.alarm

    def reset(self) -> None:
        """Clear every alarm and incident; the rejected-sample count restarts."""
        self.sample_fault = SampleFault.NONE
        self.rejected_samples = 0
        self._alarm_values = [False] * self.n
        self.alarm = self._alarm_array(self._alarm_values)
        self.status[:] = JointStatus.UNOBSERVABLE
        self.incident = Incident.NONE
        self._run = [0] * self.n
        self._incident_joints = [False] * self.n
        self._incident_external = False
        self._incident_age = 0

    def update(self, estimate: FloatArray, limits: FloatArray, observable: BoolArray) -> BoolArray:
        """Advance one sample; returns the per-joint alarms (eq 10).

        ``alarm`` and ``status`` are new arrays every sample (callers may keep
        the previous ones); ``alarm`` is read-only.
        """
        try:
            estimate, limits, observable = estimate.tolist(), limits.tolist(), observable.tolist()
        except AttributeError:  # array-likes other than numpy arrays
            estimate, limits, observable = floats(estimate), floats(limits), flags(observable)
        return self.advance(estimate, limits, observable)

    def advance(
        self, estimate: list[float], limits: list[float], observable: list[bool]
    ) -> BoolArray:
        """:meth:`update` on Python values, joint by joint."""
        total = sum(estimate) + sum(limits)
        # ``total - total`` is 0 for a finite sum only; a finite sum needs no
        # per-value look (an infinity or a NaN makes the sum non-finite).
        if total - total != 0.0 and not all(map(_isfinite, [*estimate, *limits])):
            return self.hold(_NON_FINITE)
        return self.decide(estimate, limits, observable)

    def decide(
        self, estimate: list[float], limits: list[float], observable: list[bool]
    ) -> BoolArray:
        """:meth:`advance` on values known to be finite.

        A :class:`~observers.LoadMonitor` built from this package's parts
        calls it: their estimators restart rather than return a non-finite
        estimate, and their thresholds are finite by construction (read-only
        arrays, a bias held where it would not be finite).
        """
        self.sample_fault = _FAULT_NONE
        alarm = self._alarm_values
        run = self._run
        persistence, release = self.persistence, self.release_ratio
        rising = None  # joints whose alarm rises this sample, if any
        for i, obs in enumerate(observable):
            if obs:
                magnitude = abs(estimate[i])
                limit = limits[i]
                r = run[i] = run[i] + 1 if magnitude > limit else 0
                if alarm[i]:
                    if magnitude < release * limit:
                        alarm[i] = False  # hysteresis: cleared below release_ratio * limit
                elif r >= persistence:
                    alarm[i] = True
                    rising = rising or [False] * self.n
                    rising[i] = True
            elif not alarm[i] and run[i] >= persistence:
                # In the band the run is held, and can still raise the alarm
                # (the decision is held: it is never cleared there).
                alarm[i] = True
                rising = rising or [False] * self.n
                rising[i] = True
        arr = self._alarm_arrays.get(key := tuple(alarm))  # as _alarm_array, inline
        self.alarm = arr = arr.view() if arr is not None else self._alarm_array(key)
        # The statuses follow from the alarms and observability: built when read.
        self._status_values, self._status_array = (key, observable), None
        if rising is not None or True in key:
            self._classify(rising, alarm, estimate, limits)
        else:
            # No incident going on.  With none already (the incident's joints
            # and external flag were cleared when it ended, or by reset()),
            # only its age moves.
            if self.incident != _I_NONE:
                self.incident = _I_NONE
                self._incident_joints = [False] * self.n
                self._incident_external = False
            self._incident_age += 1
        return arr

    def _alarm_array(self, alarm: tuple[bool, ...] | list[bool]) -> BoolArray:
        """Return a new read-only array of ``alarm``: a view of the one kept for that value.

        A view costs a third of a copy and a fifth of an array built from a
        list; read-only, it keeps its values when the next sample comes.
        """
        arr = self._alarm_arrays.get(key := tuple(alarm))
        if arr is None:
            arr = self._alarm_arrays[key] = np.array(key, dtype=bool)
            arr.flags.writeable = False
        return arr.view()

    def _classify(self, rising: list[bool] | None, alarm: list[bool], estimate: list[float],
                  limits: list[float]) -> None:
        """The incident while an alarm rises (``rising``) or is up."""
        if rising is not None:
            if self.incident == _I_NONE or self._incident_age > self.window:
                self._incident_joints = [False] * self.n
                self._incident_external = False
                self._incident_age = 0
            joints = self._incident_joints
            for i, r in enumerate(rising):
                if r:
                    joints[i] = True
        # Friction cannot make the apparent load negative: at any time during
        # an incident, an alarmed joint below -limit means an external force.
        if not self._incident_external:
            for i, a in enumerate(alarm):
                if a and estimate[i] < -limits[i]:
                    self._incident_external = True
                    break
        several = self._incident_joints.count(True) >= 2
        self.incident = _I_COLLISION if several or self._incident_external else _I_OVERLOAD
        self._incident_age += 1


def _joint_statuses(alarms: tuple[bool, ...] | None, observable: Any) -> list[int]:
    """Give the :class:`JointStatus` of each joint after a sample.

    ``OVERLOAD`` or ``NORMAL`` by the alarm where the joint is observable,
    else ``UNOBSERVABLE``; every joint ``INVALID`` (``alarms`` None,
    ``observable`` the joints' count) for a rejected sample.
    """
    if alarms is None:
        return [_S_INVALID] * observable
    return [(_S_OVERLOAD if a else _S_NORMAL) if o else _S_UNOBSERVABLE
            for a, o in zip(alarms, observable)]


# Members bound once: attribute access on an enum class is slow in the
# per-sample code, and IntEnum members compare and convert as their ints.
_S_NORMAL, _S_OVERLOAD, _S_UNOBSERVABLE, _S_INVALID = (int(s) for s in JointStatus)
_FAULT_NONE, _NON_FINITE = SampleFault.NONE, int(SampleFault.NON_FINITE)
_isfinite = math.isfinite
_TWO_PI = 2.0 * math.pi
_I_NONE, _I_OVERLOAD, _I_COLLISION = Incident.NONE, Incident.OVERLOAD, Incident.COLLISION
