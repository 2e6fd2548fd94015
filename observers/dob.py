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

A sample with a non-finite or absurd value, or an inertia matrix that is not
positive definite, is rejected (:class:`~observers.SampleFault`): nothing
moves, ``valid`` is false for it and ``rejected_samples`` counts it.  No
non-finite number ever enters the estimate.
"""

from __future__ import annotations

import numpy as np

from observers.core import (
    BoolArray,
    ControllerSample,
    FloatArray,
    LoadGain,
    LowVelocityBand,
    PerSampleArray,
    SampleFault,
    SampleReader,
    filter_settings,
    matvec,
)

_NUMERIC = int(SampleFault.NUMERIC)
_FAULT_NONE = SampleFault.NONE  # bound once: enum attribute access is slow per sample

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
    FIELDS = ("qdot", "tau_pid", "inertia")  # the sample fields it reads, as update() takes them

    def __init__(
        self,
        kd_rad_s: object,
        sample_time_s: float,
        load_gain: LoadGain,
        band: LowVelocityBand,
        initial_Nm: object = 0.0,
    ) -> None:
        n = load_gain.n
        self.kd, self.sample_time_s = filter_settings(kd_rad_s, "kd_rad_s", sample_time_s,
                                                    load_gain, band)
        self.n = n
        self.load_gain = load_gain
        self.band = band
        self.alpha = 1.0 - np.exp(-self.kd * self.sample_time_s)
        self._alpha = self.alpha.tolist()
        self._initial = np.broadcast_to(np.asarray(initial_Nm, dtype=float), (n,)).copy()
        self.estimate = self._initial.copy()
        self.gain = np.zeros(n)
        self.valid = True  # the last sample was used
        self.sample_fault = SampleFault.NONE  # why it was not
        self.rejected_samples = 0  # since construction or reset()
        self._reader = SampleReader(self.FIELDS, n)

    @property
    def observable(self) -> BoolArray:
        """Per joint, outside the low-velocity band: the band's array (a new one every sample)."""
        return self.band.observable

    def reset(self) -> None:
        """Back to the initial estimate, every joint unobservable; the counters restart."""
        self._restart()
        self.valid = True
        self.sample_fault = SampleFault.NONE
        self.rejected_samples = 0

    def _restart(self) -> None:
        self.estimate[:] = self._initial
        self.band.reset()

    def step(self, sample: ControllerSample) -> FloatArray:
        """Advance one sample; returns the load estimate (held in the band).

        ``estimate`` is updated in place (the same array every sample);
        ``gain`` and ``observable`` are new arrays.  A rejected sample
        (``valid`` false, :attr:`sample_fault` says why) changes nothing.

        Raises
        ------
        ValueError
            If a field of ``sample`` has the wrong shape.
        """
        self.advance(sample)
        return self.estimate

    def advance(self, sample: ControllerSample) -> tuple[list[float], list[float], list[bool]]:
        """:meth:`step`, also returning ``estimate``, ``gain`` and ``observable`` as lists."""
        values, fault = self._reader.read_checked(sample)
        if fault:
            self.reject(fault)
            return self.estimate.tolist(), self.gain.tolist(), self.observable.tolist()
        result = self.update(*values)  # qdot, tau_pid, H: SAMPLE_FIELDS order
        if result is None:
            return self.estimate.tolist(), self.gain.tolist(), self.observable.tolist()
        return result

    def reject(self, fault: int) -> None:
        """Drop this sample: the state is kept, ``valid`` is false, the count grows."""
        self.valid = False
        self.sample_fault = SampleFault(fault)
        self.rejected_samples += 1

    def update(self, qdot: list[float], tau_pid: list[float],
               H: list[float]) -> tuple[list[float], list[float], list[bool]] | None:
        """One step on a sample already checked (finite, in range, ``H`` positive definite).

        ``H`` is the inertia matrix by its row-major values (a flat list).

        On Python floats, joint by joint.  Returns ``estimate``, ``gain`` and
        ``observable`` as lists, or None if the arithmetic overflowed (a gain
        ``F_L`` that underflowed, say): the estimator then restarts as after
        :meth:`reset` and the sample counts as rejected (``NUMERIC``).
        """
        self.valid = True
        self.sample_fault = _FAULT_NONE
        observable, gain = self.band.advance_with_gain(qdot, self.load_gain)
        self._gain_values, self._gain_array = gain, None  # the gain array (PerSampleArray)
        estimate_out = self.estimate
        estimate = estimate_out.tolist()
        if True in observable:
            torque = matvec(H, tau_pid)  # H(q) tau_PID of eq 12
            alpha = self._alpha
            for i in range(self.n):
                g = gain[i]
                if observable[i] and g != 0.0:
                    # tauhat += alpha (F_L^-1 H tau_PID - tauhat) (eq 14, discretised);
                    # held in the band.
                    e = estimate[i]
                    e = e + alpha[i] * (torque[i] / g - e)
                    if e - e != 0.0:  # not finite: the arithmetic overflowed
                        self._restart()  # (which overwrites what this loop wrote)
                        self.reject(_NUMERIC)
                        return None
                    estimate[i] = estimate_out[i] = e
        return estimate, gain, observable
