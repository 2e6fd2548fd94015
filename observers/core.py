"""Shared runtime pieces: the controller's sample, the load gain F_L, the band.

Only the standard library and numpy are used here: this is code that ships to
a robot controller.

The monitors step at the controller's rate (1 kHz) from Python, on two or
three joints.  At that size a numpy call costs far more than its arithmetic
(about a microsecond, against tens of nanoseconds for a float operation), so
the per-sample code works on Python floats and lists: it reads each input
array once (``tolist``), computes joint by joint, and writes each output
array once -- or, for outputs nobody may read (:class:`PerSampleArray`),
builds it when it is read.  The arrays of the public API are kept as they
were: arrays updated in place stay the same objects, arrays that were new
every sample still are.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

_INF = math.inf

__all__ = ["ControllerSample", "LoadGain", "LowVelocityBand", "as_vector"]


def as_vector(values: object, n: int, name: str) -> FloatArray:
    """A finite float vector of length ``n``, or a ``ValueError`` that says why."""
    arr = np.asarray(values, dtype=float).reshape(-1)
    if arr.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},), got {np.shape(values)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected finite values, got {arr.tolist()}")
    return arr


def floats(values: object) -> list:
    """``values`` as Python numbers (nested lists for a matrix), read in one call.

    An array is read with ``tolist``; anything else array-like goes through
    ``numpy.asarray`` first, as the numpy expressions it replaces accepted it.
    """
    if isinstance(values, np.ndarray):
        return values.tolist()
    return np.asarray(values, dtype=float).tolist()


def flags(values: object) -> list:
    """``values`` as Python booleans, read in one call (see :func:`floats`)."""
    if isinstance(values, np.ndarray):
        return values.tolist()
    return np.asarray(values, dtype=bool).tolist()


def matvec(rows: list[list[float]], x: list[float]) -> list[float]:
    """``A x`` on Python floats (``A`` as the nested lists of ``tolist``).

    Each row is summed left to right, as observer.c does.  Two joints, the
    common case, are written out: a Python loop costs more than the four
    products.
    """
    if len(x) == 2:
        x0, x1 = x
        (a, b), (c, d) = rows
        return [a * x0 + b * x1, c * x0 + d * x1]
    out = []
    for row in rows:
        acc = 0.0
        for a, b in zip(row, x, strict=True):
            acc += a * b
        out.append(acc)
    return out


def divide(a: float, b: float) -> float:
    """``a / b``, with numpy's result (an infinity or NaN, and its warning) for ``b == 0``.

    Python raises on a division by zero where the numpy code this replaces
    went on with IEEE values; a robot's control loop must not get an
    exception from a degenerate sample.
    """
    if b:
        return a / b
    return float(np.divide(np.float64(a), np.float64(b)))


class PerSampleArray:
    """An array attribute that is new every sample, built from its values when first read.

    For an attribute ``name``, the step stores the sample's values as a list
    in ``_name_values`` and sets ``_name_array`` to None; the first read
    after that builds the array, and later reads return that same array until
    the next sample.  Callers see what an array built by the step would give
    them -- a new array each sample, which keeps its values when the next one
    comes -- but nothing is built for an output nobody reads this sample.
    Assigning the attribute stores the given array as it is.
    """

    def __init__(self, dtype: type) -> None:
        self.dtype = dtype

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name
        self.values = f"_{name}_values"
        self.array = f"_{name}_array"

    def __get__(self, obj: object, owner: type | None = None) -> Any:
        if obj is None:
            return self
        state = obj.__dict__
        arr = state[self.array]
        if arr is None:
            arr = state[self.array] = np.array(state[self.values], dtype=self.dtype)
        return arr

    def __set__(self, obj: object, value: object) -> None:
        obj.__dict__[self.array] = value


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
        # Per joint (F_CL, F_SCL, -1/qs) as Python floats, for values().
        self._terms = list(zip(self.F_CL.tolist(), self.F_SCL.tolist(), self._neg_inv_qs.tolist(),
                              strict=True))

    @property
    def n(self) -> int:
        """Number of joints."""
        return int(self.F_CL.size)

    def __call__(self, qdot: FloatArray) -> FloatArray:
        """F_L,i(q'_i) for all joints."""
        return (self.F_CL + self.F_SCL * np.exp(np.abs(qdot) * self._neg_inv_qs)) * np.sign(qdot)

    def values(self, qdot: list[float]) -> list[float]:
        """F_L,i(q'_i) (eq 8) of Python floats, as Python floats: the per-sample form.

        ``(v > 0) - (v < 0)`` is ``sgn(v)``; for a NaN speed the level is NaN
        already, so the gain is NaN as with ``numpy.sign``.
        """
        exp = math.exp
        terms = self._terms
        gain = [0.0] * len(terms)
        for j, (c, s, k) in enumerate(terms):
            v = qdot[j]
            gain[j] = (c + s * exp(abs(v) * k)) * ((v > 0.0) - (v < 0.0))
        return gain

    def value(self, j: int, v: float) -> float:
        """F_L,j(v) of one joint, as :meth:`values` computes it."""
        c, s, k = self._terms[j]
        return (c + s * math.exp(abs(v) * k)) * ((v > 0.0) - (v < 0.0))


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
        self._speeds = list(zip(self.enter.tolist(), self.exit.tolist(), strict=True))
        self._run = [0] * n  # consecutive samples above exit, per joint
        self._arrays: dict[tuple[bool, ...], BoolArray] = {}  # observable, by value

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
        self._run = [0] * len(self._run)

    def update(self, qdot: FloatArray) -> BoolArray:
        """Advance one sample with the measured velocities; returns ``observable``."""
        self.advance(floats(qdot))
        return self.observable

    def advance(self, qdot: list[float]) -> list[bool]:
        """:meth:`update` on Python floats; returns ``observable`` as a list too.

        ``observable`` becomes a new array (as ``update`` always made one); the
        previous one is left as it was.
        """
        observable = self.observable.tolist()
        run = self._run
        dwell = self.dwell
        for j, (enter, exit_) in enumerate(self._speeds):
            # A comparison with NaN is false and ``< inf`` excludes infinities:
            # a non-finite speed is never above exit, nor outside the band.
            speed = abs(qdot[j])
            r = run[j] = run[j] + 1 if exit_ < speed < _INF else 0
            if observable[j]:
                observable[j] = enter <= speed < _INF  # into the band at once below enter
            else:
                observable[j] = r >= dwell  # out of it after dwell samples above exit
        # A new array, copied from one kept per distinct value: flags and
        # statuses take few values (2^n, 3^n), and copying a small array costs
        # about half of building one from a list.
        arr = self._arrays.get(key := tuple(observable))
        if arr is None:
            arr = self._arrays[key] = np.array(observable, dtype=bool)
        self.observable = arr.copy()
        return observable
