"""One joint-load monitor: an estimator, its threshold rule and a detector."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from observers.core import BoolArray, ControllerSample, FloatArray
from observers.detector import ConstantThreshold, EnvelopeThreshold, OverloadDetector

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
