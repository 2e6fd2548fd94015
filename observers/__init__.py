"""Loadwatch runtime: load observers and overload detection for a robot controller.

This package needs only the Python standard library and numpy, so it can ship
to the computer that runs the robot's control loop.  It holds the
disturbance observer of eq 14 (:class:`DisturbanceObserver`), the overload
decision of eq 10 with isolation and collision classification
(:class:`OverloadDetector` with :class:`ConstantThreshold` or the
state-dependent :class:`EnvelopeThreshold`, either scaled per threshold cell
by learned factors, :class:`CellScaledThreshold`), and the low-velocity band where
the load cannot be observed (:class:`LowVelocityBand`), and the
gain-scheduled PI observer of eq 11 (:class:`PIObserver`), which runs the
certified gains of a ``gains.json`` written by ``loadwatch synthesize``, and
the generalized-momentum observer (:class:`MomentumObserver`) that robot
vendors ship, as the baseline beside them.
"""

from observers.core import (
    INERTIA_FLOOR,
    SAMPLE_LIMIT,
    SYMMETRY_TOLERANCE,
    ControllerSample,
    LoadGain,
    LowVelocityBand,
    SampleFault,
)
from observers.detector import (
    CellScaledThreshold,
    ConstantThreshold,
    EnvelopeThreshold,
    Incident,
    JointStatus,
    OverloadDetector,
    ThresholdCells,
)
from observers.dob import DisturbanceObserver
from observers.gains import VerifiedGains, verify_gains
from observers.momentum import MomentumObserver
from observers.monitor import LoadEstimator, LoadMonitor, monitors_from_gains
from observers.pi import ArtifactError, PIObserver, load_gains

__all__ = [
    "INERTIA_FLOOR",
    "SAMPLE_LIMIT",
    "SYMMETRY_TOLERANCE",
    "ArtifactError",
    "CellScaledThreshold",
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
    "MomentumObserver",
    "OverloadDetector",
    "PIObserver",
    "SampleFault",
    "ThresholdCells",
    "VerifiedGains",
    "load_gains",
    "monitors_from_gains",
    "verify_gains",
]
