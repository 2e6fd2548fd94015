"""One joint-load monitor: an estimator, its threshold rule and a detector."""

from __future__ import annotations

import operator
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from observers.core import (
    SAMPLE_FIELDS,
    BoolArray,
    ControllerSample,
    FloatArray,
    LoadGain,
    LowVelocityBand,
    SampleFault,
    SampleReader,
)
from observers.detector import (
    CellScaledThreshold,
    ConstantThreshold,
    EnvelopeThreshold,
    OverloadDetector,
    ThresholdCells,
)
from observers.dob import DisturbanceObserver
from observers.gains import VerifiedGains, load_gains, verify_gains
from observers.momentum import MomentumObserver
from observers.pi import PIObserver

__all__ = ["LoadEstimator", "LoadMonitor", "monitors_from_gains"]

#: The threshold rules a monitor runs (eq 10).
Threshold = ConstantThreshold | EnvelopeThreshold | CellScaledThreshold

_FAULT_NONE = SampleFault.NONE  # bound once: enum attribute access is slow per sample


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

    Attributes
    ----------
    sample_fault:
        :class:`~observers.SampleFault` of the last sample (``NONE``: used).
    rejected_samples:
        Samples rejected since construction or :meth:`reset`.

    Notes
    -----
    Every sample is checked before any part sees it, every field that some
    part reads (the estimator's and the threshold's ``FIELDS``; all of them
    for parts of other types): a NaN or an infinity, a magnitude above
    :data:`~observers.core.SAMPLE_LIMIT` or an inertia matrix that is not
    symmetric positive definite (:func:`~observers.core.inertia_fault`)
    rejects it.  A rejected
    sample moves nothing -- estimate, band, threshold and detector keep their
    state, the alarms are held -- and the detector reports every joint
    ``INVALID`` for it; the next good sample continues as if it never came.
    A monitor fed only bad samples says so at every sample: it never reads
    ``NORMAL``.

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
        threshold: Threshold,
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
        self.sample_fault = SampleFault.NONE
        self.rejected_samples = 0

    def _bind(self) -> None:
        self._lists = (type(self._estimator) in _LIST_ESTIMATORS
                       and type(self._threshold) in _LIST_THRESHOLDS
                       and type(self._detector) is OverloadDetector)
        if self._lists:
            est_fields, thr_fields = self._estimator.FIELDS, self._threshold.FIELDS  # type: ignore[attr-defined]
            self._reader = SampleReader((*est_fields, *thr_fields), self._estimator.n)
            names = self._reader.names
            positions = [names.index(f) for f in est_fields]
            # None: the estimator takes every field read, in order (the
            # parts' FIELDS follow the sample's order).
            self._est_args = None if positions == list(range(len(names))) else _getter(positions)
            self._thr_args = _getter([names.index(f) for f in thr_fields])
            # Bound once: a step calls them on every sample.  (The parts are
            # exact package types, whose methods are not replaced.)
            self._est_update = self._estimator.update  # type: ignore[attr-defined]
            # A constant threshold has nothing to do per sample: its read-only
            # array and values are handed on as they are.
            constant = type(self._threshold) is ConstantThreshold
            self._thr_update = None if constant else self._threshold.update
            self._constant = (self._threshold.value, self._threshold._values) if constant else None
            # The package's estimators and thresholds give finite values only.
            self._det_decide = self._detector.decide
        else:
            self._reader = SampleReader(SAMPLE_FIELDS, self._estimator.n)
        self._read_checked = self._reader.read_checked

    @property
    def fields(self) -> tuple[str, ...]:
        """The sample fields this monitor checks (those its parts read), in sample order."""
        return self._reader.names

    @property
    def estimator(self) -> LoadEstimator:
        """The load observer."""
        return self._estimator

    @estimator.setter
    def estimator(self, value: LoadEstimator) -> None:
        self._estimator = value
        self._bind()

    @property
    def threshold(self) -> Threshold:
        """The ``tau_Lmax`` rule."""
        return self._threshold

    @threshold.setter
    def threshold(self, value: Threshold) -> None:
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
        """Reset estimator, threshold state and detector; the counts restart."""
        self._estimator.reset()
        self._threshold.reset()
        self._detector.reset()
        self.sample_fault = SampleFault.NONE
        self.rejected_samples = 0

    def step(self, sample: ControllerSample) -> BoolArray:
        """Advance one sample; returns the alarms (held on a rejected sample).

        Raises
        ------
        ValueError
            If a field of ``sample`` has the wrong shape (a wiring error).
        """
        values, fault = self._read_checked(sample)
        if fault:
            return self._reject(fault)
        if self._lists:
            result = self._est_update(*(values if self._est_args is None else
                                        self._est_args(values)))
            if result is None:  # the estimator's arithmetic overflowed; it restarted
                return self._reject(self._estimator.sample_fault, counted=True)  # type: ignore[attr-defined]
            estimate, gain, observable = result
            if self._thr_update is None:
                self.limits, limits = self._constant
            else:
                self.limits, limits = self._thr_update(*self._thr_args(values), gain, observable)
            # decide() takes every sample it is given (it rejects none).
            self.sample_fault = _FAULT_NONE
            return self._det_decide(estimate, limits, observable)
        else:
            est = self._estimator.step(sample)
            observable = self._estimator.observable
            self.limits = self._threshold.limits(sample, self._estimator.gain, observable)
            alarm = self._detector.update(est, self.limits, observable)
            fault = self._detector.sample_fault
        self.sample_fault = fault
        if fault:
            self.rejected_samples += 1
        return alarm

    def _reject(self, fault: int, counted: bool = False) -> BoolArray:
        """Drop the sample: every part holds, the detector reports ``INVALID``."""
        self.sample_fault = SampleFault(fault)
        self.rejected_samples += 1
        if not counted and type(self._estimator) in _LIST_ESTIMATORS:
            self._estimator.reject(fault)  # type: ignore[attr-defined]
        return self._detector.hold(fault)


def _getter(positions: list[int]) -> Any:
    """``values -> tuple of values[i] for i in positions`` (a C-level itemgetter)."""
    if not positions:
        return lambda values: ()
    get = operator.itemgetter(*positions)
    return get if len(positions) > 1 else (lambda values: (get(values),))


# The parts whose values a step hands over as lists (exact types: a subclass
# may override the public methods).
_LIST_ESTIMATORS = (DisturbanceObserver, PIObserver, MomentumObserver)
_LIST_THRESHOLDS = (ConstantThreshold, EnvelopeThreshold, CellScaledThreshold)


def monitors_from_gains(
    gains: dict[str, Any] | str | Path | VerifiedGains,
    *,
    expected_spec_sha256: str | None = None,
    sample_time_s: float | None = None,
) -> list[LoadMonitor]:
    """The ``[dob, pi, momentum, kalman]`` monitors a gains file configures, from the file alone.

    The same settings observer.c is generated from (``loadwatch export-c``):
    the DOB of eq 14 with the file's load gain, bandwidths and band, the PI
    observer of eq 11 with its cells, and the generalized-momentum observer
    (a baseline, :class:`~observers.MomentumObserver`) with its bandwidths,
    and the scheduled Kalman filter (a baseline: a :class:`~observers.PIObserver`
    on the file's Kalman table, :meth:`~observers.VerifiedGains.kalman_table`),
    each with the file's threshold rule (eq 10) and detector.  The envelope
    thresholds of the PI and Kalman monitors filter at
    ``envelope_filter_rate_rad_s``, the others at their own bandwidths.  A
    file with learned scales (``learned_thresholds``) scales each monitor's
    rule by its own table (:class:`~observers.CellScaledThreshold`).

    ``expected_spec_sha256`` and ``sample_time_s`` are checked as
    :class:`~observers.PIObserver` checks them.

    Raises
    ------
    ArtifactError
        If the file fails verification (:func:`observers.gains.verify_gains`),
        or belongs to another spec or sample time.
    """
    if isinstance(gains, VerifiedGains):
        table = gains
    else:
        table = verify_gains(load_gains(gains) if isinstance(gains, (str, Path)) else gains)
    ts = table.sample_time_s

    def band() -> LowVelocityBand:
        return LowVelocityBand.from_seconds(table.band_enter_rad_s, table.band_exit_rad_s,
                                            table.band_exit_dwell_s, ts)

    cells = ThresholdCells(table.config_breakpoints, table.speed_breakpoints)

    def threshold(name: str, alpha: object) -> Threshold:
        thr = table.threshold
        rule: ConstantThreshold | EnvelopeThreshold
        if thr["kind"] == "constant":
            rule = ConstantThreshold(thr["tau_Lmax_Nm"])
        else:
            rule = EnvelopeThreshold(thr["base_Nm"], filter_alpha=alpha, **thr["bounds"])
        if table.learned_scales is None:
            return rule
        return CellScaledThreshold(rule, table.learned_scales[name], cells)

    def detector() -> OverloadDetector:
        return OverloadDetector(table.n, release_ratio=table.release_ratio,
                                persistence_samples=table.persistence_samples,
                                collision_window_samples=table.collision_window_samples)

    load_gain = LoadGain(table.F_CL, table.F_SCL, table.qs_rad_s)
    dob = DisturbanceObserver(table.dob_kd_rad_s, ts, load_gain, band())
    pi = PIObserver(table, expected_spec_sha256=expected_spec_sha256, sample_time_s=sample_time_s)
    pi_alpha = np.full(table.n, 1.0 - np.exp(-table.envelope_filter_rate_rad_s * ts))
    momentum = MomentumObserver(table.momentum_ko_rad_s, ts, load_gain, band())
    kalman = PIObserver(table.kalman_table(), expected_spec_sha256=expected_spec_sha256,
                        sample_time_s=sample_time_s)
    return [LoadMonitor("dob", dob, threshold("dob", dob.alpha), detector()),
            LoadMonitor("pi", pi, threshold("pi", pi_alpha), detector()),
            LoadMonitor("momentum", momentum, threshold("momentum", momentum.alpha), detector()),
            LoadMonitor("kalman", kalman, threshold("kalman", pi_alpha), detector())]
