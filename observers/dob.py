"""The disturbance observer of eq 14, in discrete time.

Under computed-torque control with the static friction compensated, the
closed loop (eq 9) gives, when ``q''_d - q''`` is small (eq 12),

.. math::

    \\tau_L = F_L(\\dot q)^{-1} H(q)\\,\\tau_{PID} + d,

and eq 14 low-pass filters that signal, ``tauhat_L' = K_d (F_L^-1 H tau_PID
- tauhat_L)``.  With the signal held over a sample of length ``T_s`` the exact
discretisation is

.. math::

    \\hat\\tau_{L,k} = \\hat\\tau_{L,k-1} + (1 - e^{-k_d T_s})
        \\left(F_L(\\dot q_k)^{-1} H(q_k)\\,\\tau_{PID,k} - \\hat\\tau_{L,k-1}\\right).

``F_L`` vanishes at ``q' = 0``: inside the low-velocity band the estimate is
held, and the joint is reported unobservable.
"""

from __future__ import annotations

import numpy as np

from observers.core import (
    ControllerSample,
    FloatArray,
    LoadGain,
    LowVelocityBand,
    PerSampleArray,
    as_vector,
    floats,
    matvec,
)

__all__ = ["DisturbanceObserver"]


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

    gain = PerSampleArray(float)  # F_L(q') of the last sample: a new array every sample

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
        self._alpha = self.alpha.tolist()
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
        """Advance one sample; returns the load estimate (held in the band).

        ``estimate`` is updated in place (the same array every sample);
        ``gain`` and ``observable`` are new arrays.
        """
        self.advance(sample)
        return self.estimate

    def advance(self, sample: ControllerSample) -> tuple[list[float], list[float], list[bool]]:
        """:meth:`step`, also returning ``estimate``, ``gain`` and ``observable`` as lists.

        On Python floats, joint by joint; the sample is read once.
        """
        try:
            qdot, H = sample.qdot.tolist(), sample.inertia.tolist()
            tau_pid = sample.tau_pid.tolist()
        except AttributeError:  # array-likes other than numpy arrays
            qdot, H, tau_pid = floats(sample.qdot), floats(sample.inertia), floats(sample.tau_pid)
        observable = self.band.advance(qdot)
        self.observable = self.band.observable
        gain = self.load_gain.values(qdot)
        self._gain_values, self._gain_array = gain, None  # the gain array (PerSampleArray)
        estimate = self.estimate.tolist()
        if True in observable:
            torque = matvec(H, tau_pid)  # H(q) tau_PID of eq 12
            estimate_out = self.estimate
            for i, alpha in enumerate(self._alpha):
                g = gain[i]
                if observable[i] and g != 0.0:
                    # tauhat += alpha (F_L^-1 H tau_PID - tauhat) (eq 14, discretised);
                    # held in the band.
                    e = estimate[i]
                    estimate[i] = estimate_out[i] = e + alpha * (torque[i] / g - e)
        return estimate, gain, observable
