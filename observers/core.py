"""Shared runtime pieces: the controller's sample, the load gain F_L, the band.

Only the standard library and numpy are used here: this is code that ships to
a robot controller.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

__all__ = ["ControllerSample", "LoadGain", "LowVelocityBand", "as_vector"]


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
