"""Friction identification: the experiment a robot runs, and the fit of its logs.

Owns the excitation experiment that makes the static friction law of eqs 6-8
identifiable (:mod:`design.identification.experiment`: constant-speed sweeps
over speeds, both directions, at several payloads, written as a spec the
robot -- or ``loadwatch simulate`` -- runs) and the nonlinear least-squares
fit of that law to logged constant-velocity segments, with standard errors,
correlations, residuals and a spec fragment whose model-error bounds come
from the confidence intervals (:mod:`design.identification.fit`).
May import: :mod:`design.errors`, :mod:`design.records`, :mod:`design.spec`,
:mod:`design.model`, :mod:`design.logs`, :mod:`design.report`, ``numpy``,
``scipy``, ``casadi`` (IPOPT ships with it) and ``yaml``.
"""

from design.identification.experiment import (
    ExperimentPlan,
    experiment_plan,
    experiment_text,
    extends_reference,
)
from design.identification.fit import (
    FRICTION_PARAMETERS,
    FrictionFit,
    JointFit,
    Segment,
    find_segments,
    fit_friction,
    fragment_text,
    identify_logs,
)

__all__ = [
    "FRICTION_PARAMETERS",
    "ExperimentPlan",
    "FrictionFit",
    "JointFit",
    "Segment",
    "experiment_plan",
    "experiment_text",
    "extends_reference",
    "find_segments",
    "fit_friction",
    "fragment_text",
    "identify_logs",
]
