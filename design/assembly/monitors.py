"""The runtime monitors of a spec: the DOB of eq 14, the PI observer of eq 11,
the low-velocity band, the threshold rule and the detector of eq 10.

These are the very ``observers`` objects that ship to a robot, configured
from the spec; the gains export writes the same settings into ``gains.json``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from design.model.arm import model_parameters
from design.spec import ConstantThreshold as ConstantThresholdSpec
from design.spec import DesignSpec
from observers import (
    ConstantThreshold,
    DisturbanceObserver,
    EnvelopeThreshold,
    LoadGain,
    LoadMonitor,
    LowVelocityBand,
    OverloadDetector,
    PIObserver,
)

__all__ = [
    "build_band",
    "build_detector",
    "build_monitors",
    "build_threshold",
    "observer_load_gain",
    "samples",
]


def samples(seconds: float, sample_time_s: float) -> int:
    """Whole number of samples covering ``seconds`` (at least one)."""
    return max(1, int(np.ceil(seconds / sample_time_s - 1e-9)))


def observer_load_gain(spec: DesignSpec) -> LoadGain:
    """``F_L(q')`` of the observers' (mismatched) model, eq 8."""
    p = model_parameters(spec)
    return LoadGain(p.F_CL, p.F_SCL, p.qs)


def build_band(spec: DesignSpec) -> LowVelocityBand:
    """The low-velocity band of the spec."""
    b = spec.observers.band
    return LowVelocityBand.from_seconds(
        b.enter_rad_s, b.exit_rad_s, b.exit_dwell_s, spec.controller.sample_time_s
    )


def build_threshold(
    spec: DesignSpec, filter_alpha: np.ndarray
) -> ConstantThreshold | EnvelopeThreshold:
    """The threshold rule of eq 10 as the spec sets it."""
    thr = spec.detector.threshold
    if isinstance(thr, ConstantThresholdSpec):
        return ConstantThreshold(thr.tau_Lmax_Nm)
    b = thr.bounds
    return EnvelopeThreshold(
        thr.base_Nm,
        inertia=b.inertia,
        mass=b.mass,
        friction=b.friction,
        load_friction=b.load_friction,
        filter_alpha=filter_alpha,
    )


def build_detector(spec: DesignSpec) -> OverloadDetector:
    """The decision logic of eq 10 with the spec's persistence and hysteresis."""
    d, ts = spec.detector, spec.controller.sample_time_s
    return OverloadDetector(
        spec.n_joints,
        release_ratio=d.release_ratio,
        persistence_samples=samples(d.persistence_s, ts) if d.persistence_s > 0 else 1,
        collision_window_samples=int(round(d.collision_window_s / ts)),
    )


def build_monitors(spec: DesignSpec, gains: dict[str, Any] | None = None) -> list[LoadMonitor]:
    """The load monitors: the DOB of eq 14, and the PI observer of eq 11 if ``gains`` are given.

    The PI observer's envelope threshold (if any) filters the bias bound at the
    observer's fastest allowed rate, twice the pole-disk radius: its estimate
    follows a bias change at least that fast.
    """
    ts = spec.controller.sample_time_s
    dob = DisturbanceObserver(
        spec.observers.dob.kd_rad_s, ts, observer_load_gain(spec), build_band(spec)
    )
    monitors = [LoadMonitor("dob", dob, build_threshold(spec, dob.alpha), build_detector(spec))]
    if gains is not None:
        pi = PIObserver(gains, expected_spec_sha256=spec.sha256, sample_time_s=ts)
        rate = 2.0 * (spec.lmi.pole_disk_radius_rad_s if spec.lmi else 1.0 / ts)
        alpha = np.full(spec.n_joints, 1.0 - np.exp(-rate * ts))
        monitors.append(LoadMonitor("pi", pi, build_threshold(spec, alpha), build_detector(spec)))
    return monitors
