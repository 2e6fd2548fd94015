r"""The generalized-momentum observer (De Luca and Mattone 2003), in discrete time.

The baseline a robot vendor ships for collision detection (Haddadin, De Luca
and Albu-Schaeffer 2017, sec. IV): with the generalized momentum
``p = H(q) q'`` and ``H' = C + C^T``, eq 1 gives

.. math::

    \dot p = \tau + C(q, \dot q)^T \dot q - g(q) + \tau_{ext},

so the residual ``r = K_O (p - \int (\tau + C^T q' - g + r) dt - p(0))``
obeys ``r' = K_O (\tau_{ext} - r)``: a first-order image of the torque the
model does not explain, with no acceleration and no inverse of ``H``.

Under the computed torque of eq 2 the known torque is ``tau - g - tau_FSS =
H u + C q'`` (``u = q''_d + tau_PID``), so the observer is driven by
``beta = H u + C q' + C^T q'``, from the controller's own model terms (the
sample's ``inertia``, ``coriolis`` and ``coriolis_transposed``).  What it
does not explain is the friction beyond the compensated static part and any
external force, eq 8: ``tau_ext = -(F_L(q') tau_L + tau_FD) + J^T f``.  The
residual is mapped to a load estimate through ``F_L`` as the DOB's signal is
(eqs 12-14),

.. math::

    \hat\tau_{L,i} = -r_i / F_{L,i}(\dot q_i),

held in the low-velocity band, where ``F_L`` vanishes.

Discretisation: the momentum difference over the sample gives the mean of
``p'`` exactly, and ``beta`` is held from the sample before (the torque is
held between samples; ``C q'`` and ``C^T q'`` are taken there too), so the
update is exact when ``tau_ext`` and ``beta`` are constant over the sample:

.. math::

    r_{k} = e^{-K_O T} r_{k-1} + (1 - e^{-K_O T})
        \left(\frac{p_k - p_{k-1}}{T} - \beta_{k-1}\right),

with ``r_0 = 0`` at the first sample, where ``p(0)`` is taken.  After
rejected samples the same formula spans the gap (``T`` times the samples
elapsed), so a dropped sample neither blinds the residual nor kicks it.
"""

from __future__ import annotations

import math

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

__all__ = ["MomentumObserver"]


class MomentumObserver:
    """Generalized-momentum residual mapped to joint loads, held in the low-velocity band.

    Parameters
    ----------
    ko_rad_s:
        Residual bandwidths ``K_O`` per joint (1/s), > 0: the residual follows
        a step of external torque with the time constant ``1 / K_O``.
    sample_time_s:
        Sample time of the controller, > 0.
    load_gain:
        ``F_L(q')`` of the model the observer uses (eq 8).
    band:
        Observability band; the observer owns and advances it.

    Attributes
    ----------
    residual:
        ``r`` (Nm): the torque the rigid-body model and the compensated
        static friction do not explain, filtered at ``K_O``.
    estimate:
        Load estimates ``-r / F_L`` (Nm), held for joints in the band.

    Examples
    --------
    A joint at rest in its model, pushed by 2 Nm: the residual rises as
    ``2 (1 - exp(-K_O t))``.

    >>> from observers import LoadGain, LowVelocityBand, ControllerSample
    >>> mo = MomentumObserver([25.0], 1e-3, LoadGain([0.15], [0.05], [0.02]),
    ...                       LowVelocityBand([0.05], [0.1], 1))
    >>> s = ControllerSample(1)
    >>> s.inertia[:] = 2.0
    >>> for k in range(41):      # 40 ms: one time constant
    ...     s.qdot[:] = k * 1e-3  # q'' = 1 rad/s^2, so H q'' = 2 Nm that nothing commanded
    ...     _ = mo.step(s)
    >>> round(float(mo.residual[0]), 6), round(2.0 * (1 - math.exp(-1.0)), 6)
    (1.264241, 1.264241)
    """

    gain = PerSampleArray(float)  # F_L(q') of the last sample: a new array every sample
    # The sample fields it reads, as update() takes them.
    FIELDS = ("qdot", "u", "inertia", "coriolis", "coriolis_transposed")

    def __init__(
        self,
        ko_rad_s: object,
        sample_time_s: float,
        load_gain: LoadGain,
        band: LowVelocityBand,
    ) -> None:
        n = load_gain.n
        self.ko, self.sample_time_s = filter_settings(ko_rad_s, "ko_rad_s", sample_time_s,
                                                    load_gain, band)
        self.n = n
        self.load_gain = load_gain
        self.band = band
        # The weight of the new sample per sample, as the DOB's alpha (the
        # envelope threshold filters its bias bound at the same rate).
        self.alpha = 1.0 - np.exp(-self.ko * self.sample_time_s)
        self._decay = np.exp(-self.ko * self.sample_time_s).tolist()
        self._ko = self.ko.tolist()
        self.residual = np.zeros(n)
        self.estimate = np.zeros(n)
        self.gain = np.zeros(n)
        self.valid = True  # the last sample was used
        self.sample_fault = SampleFault.NONE  # why it was not
        self.rejected_samples = 0  # since construction or reset()
        self._reader = SampleReader(self.FIELDS, n)
        self._momentum: list[float] = [0.0] * n
        self._known: list[float] = [0.0] * n
        self._started = False
        self._elapsed = 1  # samples since the last one used

    @property
    def observable(self) -> BoolArray:
        """Per joint, outside the low-velocity band: the band's array (a new one every sample)."""
        return self.band.observable

    def reset(self) -> None:
        """Back to the start: zero residual and estimates, every joint unobservable."""
        self._restart()
        self.valid = True
        self.sample_fault = SampleFault.NONE
        self.rejected_samples = 0

    def _restart(self) -> None:
        self.residual[:] = 0.0
        self.estimate[:] = 0.0
        self.band.reset()
        self._started = False
        self._elapsed = 1

    def step(self, sample: ControllerSample) -> FloatArray:
        """Advance one sample; returns the load estimate (held in the band).

        ``residual`` and ``estimate`` are updated in place (the same arrays
        every sample); ``gain`` and ``observable`` are new arrays.  A rejected
        sample (``valid`` false, :attr:`sample_fault` says why) changes
        nothing but the time the next sample spans.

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
        result = self.update(*values)  # qdot, u, H, C q', C^T q': SAMPLE_FIELDS order
        if result is None:
            return self.estimate.tolist(), self.gain.tolist(), self.observable.tolist()
        return result

    def reject(self, fault: int) -> None:
        """Drop this sample: the state is kept, the next sample spans the gap."""
        self.valid = False
        self.sample_fault = SampleFault(fault)
        self.rejected_samples += 1
        self._elapsed += 1

    def update(self, qdot: list[float], u: list[float], H: list[float], coriolis: list[float],
               coriolis_transposed: list[float]) -> tuple[list[float], list[float], list[bool]] | None:
        """One step on a sample already checked (finite, in range, ``H`` positive definite).

        ``H`` is the inertia matrix by its row-major values (a flat list).

        Returns ``estimate``, ``gain`` and ``observable`` as lists, or None if
        the arithmetic overflowed: the observer then restarts as after
        :meth:`reset` and the sample counts as rejected (``NUMERIC``).
        """
        self.valid = True
        self.sample_fault = _FAULT_NONE
        momentum = matvec(H, qdot)  # p = H(q) q'
        pushed = matvec(H, u)
        known = [pushed[i] + coriolis[i] + coriolis_transposed[i] for i in range(self.n)]
        residual = self.residual.tolist()
        if self._started:
            elapsed = self._elapsed
            span = elapsed * self.sample_time_s
            decay = self._decay if elapsed == 1 else [math.exp(-k * span) for k in self._ko]
            previous, held = self._momentum, self._known
            for i, a in enumerate(decay):
                unexplained = (momentum[i] - previous[i]) / span - held[i]
                residual[i] = a * residual[i] + (1.0 - a) * unexplained
        self._started = True
        self._elapsed = 1
        observable, gain = self.band.advance_with_gain(qdot, self.load_gain)
        self._gain_values, self._gain_array = gain, None  # the gain array (PerSampleArray)
        estimate = self.estimate.tolist()
        for i, g in enumerate(gain):
            if observable[i] and g != 0.0:
                estimate[i] = -residual[i] / g
        if not math.isfinite(sum(residual) + sum(estimate) + sum(momentum) + sum(known)):
            self._restart()
            self.reject(_NUMERIC)
            return None
        self._momentum, self._known = momentum, known
        self.residual[:] = residual
        self.estimate[:] = estimate
        return estimate, gain, observable
