"""Compiled observers from Python: the C export of ``loadwatch export-c`` through ctypes.

A library built from ``observer.c`` runs the same monitors as the numpy
runtime (DOB of eq 14, PI observer of eq 11, thresholds with their learned
scales if any, detector of eq 10) at a fraction of the cost per step:
:class:`NativeMonitor` keeps the C state in a ctypes structure, exposes its
arrays as numpy views (no copies) and passes a prebuilt pointer structure to
the controller's sample, so a step from Python is one foreign call.  Standard
library and numpy only.
"""

from __future__ import annotations

import ctypes
from typing import Any

import numpy as np

from observers.core import SAMPLE_FIELDS, ControllerSample, SampleFault

__all__ = ["NativeMonitor", "monitor_structures"]

_D = ctypes.c_double
_I = ctypes.c_int
_L = ctypes.c_long
_PD = ctypes.POINTER(ctypes.c_double)


class LwSample(ctypes.Structure):
    """``lw_sample`` of observer.h."""

    _fields_ = [(name, _PD) for name in SAMPLE_FIELDS]


def monitor_structures(n: int) -> dict[str, type[ctypes.Structure]]:
    """ctypes mirrors of observer.h's structures for ``LW_N = n``."""
    nc = max(n - 1, 1)

    def struct(name: str, fields: list[tuple[str, Any]]) -> type[ctypes.Structure]:
        return type(name, (ctypes.Structure,), {"_fields_": fields})

    band = struct("lw_band", [("observable", _I * n), ("run", _L * n)])
    threshold = struct("lw_threshold", [("bias", _D * n), ("value", _D * n)])
    detector = struct("lw_detector", [
        ("alarm", _I * n), ("status", _I * n), ("run", _L * n), ("incident", _I),
        ("incident_joints", _I * n), ("incident_external", _I), ("incident_age", _L)])
    dob = struct("lw_dob", [("estimate", _D * n), ("gain", _D * n), ("band", band)])
    pi = struct("lw_pi", [
        ("q_ref", _D * n), ("dq", _D * n), ("v_hat", _D * n), ("estimate", _D * n), ("disturbance", _D * n),
        ("gain", _D * n), ("band", band), ("was_observable", _I * n), ("config_idx", _I * nc),
        ("speed_idx", _I * n), ("started", _I), ("cell", _I), ("in_range", _I),
        ("has_gain", _I), ("valid", _I), ("gain_certified", _I)])
    momentum = struct("lw_momentum", [
        ("residual", _D * n), ("estimate", _D * n), ("gain", _D * n), ("band", band),
        ("momentum", _D * n), ("known", _D * n), ("started", _I), ("elapsed", _L)])
    checks = [("sample_fault", _I), ("rejected_samples", _L)]
    return {
        "momentum": struct("lw_momentum_monitor", [("obs", momentum), ("threshold", threshold),
                                                   ("detector", detector), *checks]),
        "dob": struct("lw_dob_monitor", [("obs", dob), ("threshold", threshold), ("detector", detector),
                                         *checks]),
        "pi": struct("lw_pi_monitor", [("obs", pi), ("threshold", threshold), ("detector", detector),
                                       *checks]),
        # The scheduled Kalman filter runs the PI observer's step on its own table.
        "kalman": struct("lw_kalman_monitor", [("obs", pi), ("threshold", threshold),
                                               ("detector", detector), *checks]),
    }


class _Estimator:
    """The estimator side of a native monitor (what :class:`LoadMonitor` users read)."""

    def __init__(self, obs: ctypes.Structure, n: int) -> None:
        self.n = n
        self.estimate = np.ctypeslib.as_array(obs.estimate)
        self.gain = np.ctypeslib.as_array(obs.gain)
        self._observable = np.ctypeslib.as_array(obs.band.observable)

    @property
    def observable(self) -> np.ndarray:
        """Per joint, outside the low-velocity band."""
        return self._observable.astype(bool)


class _Detector:
    def __init__(self, det: ctypes.Structure) -> None:
        self._det = det
        self.alarm_raw = np.ctypeslib.as_array(det.alarm)
        self.status = np.ctypeslib.as_array(det.status)

    @property
    def alarm(self) -> np.ndarray:
        """Per-joint alarms (eq 10)."""
        return self.alarm_raw.astype(bool)

    @property
    def incident(self) -> int:
        """Current incident class (:class:`observers.Incident` value)."""
        return int(self._det.incident)


class NativeMonitor:
    """A monitor running in a compiled observer library.

    Parameters
    ----------
    library:
        Path of a shared library built from ``observer.c``.
    kind:
        ``"dob"``, ``"pi"``, ``"momentum"`` or ``"kalman"`` (the scheduled
        Kalman filter: the PI observer's step on the file's Kalman table).
    n:
        Number of joints the library was generated for.
    name:
        Label in records (default: ``kind``).
    """

    def __init__(self, library: str, kind: str, n: int, name: str | None = None) -> None:
        if kind not in ("dob", "pi", "momentum", "kalman"):
            raise ValueError(f"kind: expected 'dob', 'pi', 'momentum' or 'kalman', got {kind!r}")
        self._lib = ctypes.CDLL(library)
        self.name = name or kind
        self.n = int(n)
        struct = monitor_structures(self.n)[kind]
        size = getattr(self._lib, f"lw_{kind}_monitor_size")
        size.restype = ctypes.c_ulong
        if int(size()) != ctypes.sizeof(struct):
            raise ValueError(f"{library}: generated for another number of joints or layout")
        self._state = struct()
        uses_envelope = getattr(self._lib, "lw_uses_envelope")
        uses_envelope.restype = ctypes.c_int
        read = {"dob": ("qdot", "inertia", "tau_pid"), "pi": ("q", "qdot", "u", "inertia"),
                "kalman": ("q", "qdot", "u", "inertia"),
                "momentum": ("qdot", "inertia", "u", "coriolis", "coriolis_transposed")}[kind]
        if uses_envelope():
            read += ("qdd_d", "inertia", "coriolis", "gravity", "static_friction")
        # Learned threshold scales look up each joint's cell from q and q'.  A
        # library exported before they existed has none.
        uses_learned = getattr(self._lib, "lw_uses_learned_thresholds", None)
        if uses_learned is not None:
            uses_learned.restype = ctypes.c_int
            if uses_learned():
                read += ("q", "qdot")
        #: The sample fields the compiled monitor checks (those it reads), in sample order.
        self.fields = tuple(f for f in SAMPLE_FIELDS if f in read)
        self._init = getattr(self._lib, f"lw_{kind}_monitor_init")
        self._step = getattr(self._lib, f"lw_{kind}_monitor_step")
        self._init.argtypes = [ctypes.c_void_p]
        self._step.argtypes = [ctypes.c_void_p, ctypes.c_void_p]
        self._init.restype = self._step.restype = None
        self._ptr = ctypes.addressof(self._state)
        self.estimator = _Estimator(self._state.obs, self.n)
        self.detector = _Detector(self._state.detector)
        self.limits = np.ctypeslib.as_array(self._state.threshold.value)
        self._sample: ControllerSample | None = None
        self._c_sample = LwSample()
        self.reset()

    @property
    def sample_fault(self) -> SampleFault:
        """Why the last sample was rejected (``SampleFault.NONE``: it was used)."""
        return SampleFault(self._state.sample_fault)

    @property
    def rejected_samples(self) -> int:
        """Samples rejected since :meth:`reset`."""
        return int(self._state.rejected_samples)

    @property
    def state(self) -> ctypes.Structure:
        """The C state (``obs``, ``threshold``, ``detector``)."""
        return self._state

    def reset(self) -> None:
        """Back to the initial state."""
        self._init(self._ptr)

    def _bind(self, sample: ControllerSample) -> None:
        # The C code reads n (n x n) doubles through each pointer: only a
        # ControllerSample of this size guarantees them, and its buffers never
        # change (assigning a field copies into its buffer), so the pointers
        # taken here stay right for every later sample.
        if type(sample) is not ControllerSample:
            raise TypeError(f"sample: expected an observers.ControllerSample, got {type(sample).__name__}")
        if sample.n != self.n:
            raise ValueError(f"ControllerSample: expected {self.n} joints, got {sample.n}")
        for f in SAMPLE_FIELDS:
            a = getattr(sample, f)
            shape = (self.n, self.n) if f == "inertia" else (self.n,)
            if a.shape != shape or a.dtype != np.float64 or not a.flags.c_contiguous:
                raise ValueError(f"ControllerSample.{f}: expected a contiguous float64 array of shape {shape}")
            setattr(self._c_sample, f, a.ctypes.data_as(_PD))
        self._sample = sample
        self._sample_ptr = ctypes.addressof(self._c_sample)

    def step(self, sample: ControllerSample) -> np.ndarray:
        """Advance one sample; returns the alarms (as :meth:`LoadMonitor.step`)."""
        if sample is not self._sample:
            self._bind(sample)
        self._step(self._ptr, self._sample_ptr)
        return self.detector.alarm
