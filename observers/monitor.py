"""One joint-load monitor: an estimator, its threshold rule and a detector."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from observers.core import BoolArray, ControllerSample, FloatArray
from observers.detector import ConstantThreshold, EnvelopeThreshold, OverloadDetector
from observers.dob import DisturbanceObserver
from observers.pi import PIObserver

__all__ = ["LoadEstimator", "LoadMonitor"]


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

    Notes
    -----
    With this package's own estimator, threshold and detector classes, a step
    hands their values from one to the next as Python lists (their
    ``advance`` methods) instead of converting the arrays of their public
    ``step``, ``limits`` and ``update`` at every hand-over; the arrays they
    expose are the same.  Any other part (a subclass, another estimator) is
    run through its public methods.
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
        self._estimator = estimator
        self._threshold = threshold
        self._detector = detector
        self._bind()
        self.limits: FloatArray = np.zeros(estimator.n)

    def _bind(self) -> None:
        self._lists = (type(self._estimator) in _LIST_ESTIMATORS
                       and type(self._threshold) in _LIST_THRESHOLDS
                       and type(self._detector) is OverloadDetector)

    @property
    def estimator(self) -> LoadEstimator:
        """The load observer."""
        return self._estimator

    @estimator.setter
    def estimator(self, value: LoadEstimator) -> None:
        self._estimator = value
        self._bind()

    @property
    def threshold(self) -> ConstantThreshold | EnvelopeThreshold:
        """The ``tau_Lmax`` rule."""
        return self._threshold

    @threshold.setter
    def threshold(self, value: ConstantThreshold | EnvelopeThreshold) -> None:
        self._threshold = value
        self._bind()

    @property
    def detector(self) -> OverloadDetector:
        """The decision logic."""
        return self._detector

    @detector.setter
    def detector(self, value: OverloadDetector) -> None:
        self._detector = value
        self._bind()

    def reset(self) -> None:
        """Reset estimator, threshold state and detector."""
        self._estimator.reset()
        self._threshold.reset()
        self._detector.reset()

    def step(self, sample: ControllerSample) -> BoolArray:
        """Advance one sample; returns the alarms."""
        if self._lists:
            estimate, gain, observable = self._estimator.advance(sample)  # type: ignore[attr-defined]
            self.limits, limits = self._threshold.advance(sample, gain, observable)
            return self._detector.advance(estimate, limits, observable)
        est = self._estimator.step(sample)
        observable = self._estimator.observable
        self.limits = self._threshold.limits(sample, self._estimator.gain, observable)
        return self._detector.update(est, self.limits, observable)


# The parts whose values a step hands over as lists (exact types: a subclass
# may override the public methods).
_LIST_ESTIMATORS = (DisturbanceObserver, PIObserver)
_LIST_THRESHOLDS = (ConstantThreshold, EnvelopeThreshold)
