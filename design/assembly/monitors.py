"""The runtime monitors of a spec: the DOB of eq 14, the PI observer of eq 11,
the generalized-momentum observer and the scheduled Kalman filter (the
baselines), the low-velocity band, the
threshold rule and the detector of eq 10.

These are the very ``observers`` objects that ship to a robot.  The settings
come from one place, :func:`runtime_settings`: the gains export writes them
into ``gains.json``, and with a gains file the monitors are built from the
file (as observer.c is) after checking that the spec gives the same settings.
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
    MomentumObserver,
    OverloadDetector,
    VerifiedGains,
    monitors_from_gains,
    verify_gains,
)
from observers.gains import ArtifactError

__all__ = [
    "BASELINE_OBSERVERS",
    "build_band",
    "build_detector",
    "build_monitors",
    "build_threshold",
    "observer_load_gain",
    "runtime_settings",
    "samples",
]


# Observers run for comparison: scored against the spec's checks and shown
# beside the others, but not part of the verdict (the design is the DOB and
# the PI observer; a baseline is what it is compared with).
BASELINE_OBSERVERS = ("momentum", "kalman")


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


def runtime_settings(spec: DesignSpec) -> dict[str, Any]:
    """The monitors' settings a spec gives, in the gains file's layout.

    ``observer``: ``F_L`` of the observers' model (eq 8), the DOB bandwidths
    (eq 14), the momentum observer's, the band; ``detector``: the threshold rule and the decision
    logic of eq 10 in samples, and the rate at which the PI monitor's
    envelope filters its bias bound (twice the pole-disk radius: the
    observer's estimate follows a bias change at least that fast).
    """
    ts = spec.controller.sample_time_s
    load_gain = observer_load_gain(spec)
    det = build_detector(spec)
    band = spec.observers.band
    rate = 2.0 * (spec.lmi.pole_disk_radius_rad_s if spec.lmi else 1.0 / ts)
    return {
        "observer": {
            "load_gain": {"F_CL": load_gain.F_CL.tolist(), "F_SCL": load_gain.F_SCL.tolist(),
                          "qs_rad_s": load_gain.qs.tolist()},
            "dob_kd_rad_s": [float(k) for k in spec.observers.dob.kd_rad_s],
            "momentum_ko_rad_s": [float(k) for k in spec.observers.momentum_ko_rad_s],
            "band": {"enter_rad_s": [float(v) for v in band.enter_rad_s],
                     "exit_rad_s": [float(v) for v in band.exit_rad_s],
                     "exit_dwell_s": float(band.exit_dwell_s)},
        },
        "detector": {
            "threshold": spec.detector.threshold.to_mapping(),
            "release_ratio": det.release_ratio,
            "persistence_samples": det.persistence,
            "collision_window_samples": det.window,
            "envelope_filter_rate_rad_s": rate,
        },
    }


def _first_difference(expected: Any, got: Any, path: str) -> tuple[str, Any, Any] | None:
    if isinstance(expected, dict) and isinstance(got, dict):
        for key in sorted(set(expected) | set(got)):
            found = _first_difference(expected.get(key), got.get(key), f"{path}.{key}")
            if found:
                return found
        return None
    if isinstance(expected, list) and isinstance(got, list) and len(expected) == len(got):
        for i, (e, g) in enumerate(zip(expected, got, strict=True)):
            found = _first_difference(e, g, f"{path}[{i}]")
            if found:
                return found
        return None
    return None if expected == got else (path, expected, got)


def check_gains_settings(spec: DesignSpec, table: VerifiedGains) -> None:
    """Refuse a gains file whose monitor settings are not the spec's.

    The spec hash ties a gains file to its spec; this catches a file whose
    settings were edited after synthesis (the monitors run the file's).
    """
    found = _first_difference(runtime_settings(spec), table.runtime_settings(), "")
    if found:
        path, expected, got = found
        raise ArtifactError(
            f"gains file {path[1:]}: got {str(got)[:60]}; the spec gives {str(expected)[:60]} "
            "(edited after synthesis?): re-run loadwatch synthesize"
        )


def build_monitors(
    spec: DesignSpec, gains: dict[str, Any] | VerifiedGains | None = None
) -> list[LoadMonitor]:
    """The load monitors: the DOB of eq 14, the PI observer of eq 11 if ``gains`` are
    given, the momentum observer (a baseline) and, with gains, the scheduled
    Kalman filter (a baseline, :mod:`design.synthesis.kalman`), in that order.

    Without gains, the DOB and momentum monitors are configured from the
    spec.  With gains, every monitor is built from the verified file, as
    observer.c is, once the file is shown to belong to this spec (hash,
    sample time) and to hold the settings the spec gives
    (:func:`check_gains_settings`).

    Raises
    ------
    ArtifactError
        On a gains file that fails verification or does not match the spec.
    """
    ts = spec.controller.sample_time_s
    if gains is not None:
        table = gains if isinstance(gains, VerifiedGains) else verify_gains(gains)
        monitors = monitors_from_gains(table, expected_spec_sha256=spec.sha256, sample_time_s=ts)
        check_gains_settings(spec, table)
        return monitors
    dob = DisturbanceObserver(
        spec.observers.dob.kd_rad_s, ts, observer_load_gain(spec), build_band(spec)
    )
    momentum = MomentumObserver(spec.observers.momentum_ko_rad_s, ts, observer_load_gain(spec),
                                build_band(spec))
    return [LoadMonitor("dob", dob, build_threshold(spec, dob.alpha), build_detector(spec)),
            LoadMonitor("momentum", momentum, build_threshold(spec, momentum.alpha),
                        build_detector(spec))]
