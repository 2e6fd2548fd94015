"""Loadwatch runtime: load observers and overload detection for a robot controller.

This package needs only the Python standard library and numpy, so it can ship
to the computer that runs the robot's control loop.  It holds the
disturbance observer of eq 14 (:class:`DisturbanceObserver`), the overload
decision of eq 10 with isolation and collision classification
(:class:`OverloadDetector` with :class:`ConstantThreshold` or the
state-dependent :class:`EnvelopeThreshold`), and the low-velocity band where
the load cannot be observed (:class:`LowVelocityBand`).
"""

from observers.core import ControllerSample, LoadGain, LowVelocityBand
from observers.detector import (
    ConstantThreshold,
    EnvelopeThreshold,
    Incident,
    JointStatus,
    OverloadDetector,
)
from observers.dob import DisturbanceObserver
from observers.monitor import LoadEstimator, LoadMonitor

__all__ = [
    "ConstantThreshold",
    "ControllerSample",
    "DisturbanceObserver",
    "EnvelopeThreshold",
    "Incident",
    "JointStatus",
    "LoadEstimator",
    "LoadGain",
    "LoadMonitor",
    "LowVelocityBand",
    "OverloadDetector",
]
