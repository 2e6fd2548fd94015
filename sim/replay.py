"""Logged controller periods fed to monitors as they were fed on the robot.

A log (``design.logs``) holds per period the measured state, the reference
acceleration and the PD/PID term; :class:`LoggedSamples` rebuilds from them
the :class:`observers.ControllerSample` of eq 2 -- with the controller
model's terms at the measured state, the same arithmetic as
:class:`sim.controller.ComputedTorqueController` -- and :func:`replay_rows`
steps monitors through a block of rows, restarting them where a segment of
the log begins (after a gap).
"""

from __future__ import annotations

import ctypes
from typing import Any

import numpy as np

from observers import ControllerSample, SampleFault
from sim.closed_loop import MonitorLog
from sim.controller import ModelTerms
from sim.native import FloatArray

__all__ = ["COMPILED_MONITORS", "CompiledReplay", "LoggedSamples", "replay_rows"]


class LoggedSamples:
    """The controller sample of one logged period (eq 2).

    ``u = q''_d + tau_PID`` and the terms ``H(q), C(q, q') q', g(q),
    tau_FSS(q'), C^T q'`` of the controller's model at the measured state.
    """

    def __init__(self, terms: ModelTerms, n: int) -> None:
        self.terms = terms
        self.n = n
        self.sample = ControllerSample(n)
        self._q_in, self._v_in = terms.inputs[0], terms.inputs[1]
        self._H, self._c, self._g, self._fss, _, self._c_t = terms.outputs

    def load(self, q: FloatArray, qdot: FloatArray, qdd_d: FloatArray, tau_pid: FloatArray
             ) -> ControllerSample:
        """The sample of a period with the logged ``tau_pid``."""
        s = self.sample
        self._terms(q, qdot)
        s.q[:] = q
        s.qdot[:] = qdot
        s.qdd_d[:] = qdd_d
        s.tau_pid[:] = tau_pid
        np.add(qdd_d, s.tau_pid, out=s.u)
        self._copy_terms()
        return s

    def load_from_torque(self, q: FloatArray, qdot: FloatArray, qdd_d: FloatArray,
                         tau: FloatArray) -> ControllerSample:
        """The sample of a period that logged the commanded torque instead of ``tau_pid``.

        Eq 2 solved for ``u``: ``u = H^-1 (tau - C q' - g - tau_FSS)``, and
        ``tau_PID = u - q''_d``.  A singular or non-finite ``H`` leaves ``u``
        NaN: the monitors reject the sample.
        """
        s = self.sample
        self._terms(q, qdot)
        s.q[:] = q
        s.qdot[:] = qdot
        s.qdd_d[:] = qdd_d
        self._copy_terms()
        try:
            s.u[:] = np.linalg.solve(s.inertia, tau - s.coriolis - s.gravity - s.static_friction)
        except np.linalg.LinAlgError:
            s.u[:] = np.nan
        np.subtract(s.u, qdd_d, out=s.tau_pid)
        return s

    def _terms(self, q: FloatArray, qdot: FloatArray) -> None:
        self._q_in[:] = q
        self._v_in[:] = qdot
        self.terms.call()

    def _copy_terms(self) -> None:
        s = self.sample
        s.inertia[:] = self._H
        s.coriolis[:] = self._c
        s.gravity[:] = self._g
        s.static_friction[:] = self._fss
        s.coriolis_transposed[:] = self._c_t


def replay_rows(samples: LoggedSamples, monitors: list[Any], q: np.ndarray, qd: np.ndarray,
                qdd_d: np.ndarray, tau_pid: np.ndarray | None, tau: np.ndarray | None,
                restart: set[int] | frozenset[int] = frozenset()) -> dict[str, MonitorLog]:
    """Step ``monitors`` through rows of a log; reset them before each row in ``restart``.

    Exactly one of ``tau_pid`` and ``tau`` is given (see :class:`LoggedSamples`).
    """
    N, n = q.shape
    traces = {m.name: MonitorLog.allocate(N, n, certified=hasattr(m.estimator, "certified"))
              for m in monitors}
    pairs = [(m, traces[m.name]) for m in monitors]
    for k in range(N):
        if k in restart:
            for m in monitors:
                m.reset()
        if tau_pid is not None:
            sample = samples.load(q[k], qd[k], qdd_d[k], tau_pid[k])
        else:
            assert tau is not None
            sample = samples.load_from_torque(q[k], qd[k], qdd_d[k], tau[k])
        for m, tr in pairs:
            tr.alarm[k] = m.step(sample)
            tr.estimate[k] = m.estimator.estimate
            tr.limit[k] = m.limits
            tr.observable[k] = m.estimator.observable
            tr.incident[k] = m.detector.incident
            tr.rejected[k] = m.sample_fault != SampleFault.NONE
            if tr.certified is not None:
                tr.certified[k] = m.estimator.certified
    return traces


_PD = ctypes.POINTER(ctypes.c_double)
_PI = ctypes.POINTER(ctypes.c_int)
#: The monitors of the compiled replay, in its slot order.
COMPILED_MONITORS = ("dob", "pi", "momentum", "kalman")


class _IO(ctypes.Structure):
    _fields_ = [
        ("n_rows", ctypes.c_long),
        *[(f, _PD) for f in ("q", "qd", "qdd_d", "tau_pid")],
        ("restart", _PI),
        ("estimate", _PD * 4), ("limit", _PD * 4),
        *[(f, _PI * 4) for f in ("alarm", "observable", "incident", "rejected", "certified")],
    ]


class CompiledReplay:
    """:func:`replay_rows` in one foreign call per block, with the monitors' state kept in C.

    ``library`` is built by the design layer from CasADi's controller terms,
    the exported observers of one gains file and ``replay.c``; the four
    monitors (:data:`COMPILED_MONITORS`) run the same arithmetic as the numpy
    runtime and carry their state from block to block.
    """

    def __init__(self, library: str, n: int) -> None:
        self._lib = ctypes.CDLL(library)
        self.n = n
        self._lib.lw_replay_size.restype = ctypes.c_ulong
        self._state = ctypes.create_string_buffer(int(self._lib.lw_replay_size()))
        self._lib.lw_replay_init.argtypes = [ctypes.c_void_p]
        self._lib.lw_replay_rows.argtypes = [ctypes.c_void_p, ctypes.POINTER(_IO)]
        self._lib.lw_replay_free.argtypes = [ctypes.c_void_p]
        if self._lib.lw_replay_init(self._state):
            raise MemoryError("lw_replay_init: no memory for the model's work arrays")

    def __del__(self) -> None:
        lib = getattr(self, "_lib", None)
        if lib is not None:
            lib.lw_replay_free(self._state)

    def rows(self, q: np.ndarray, qd: np.ndarray, qdd_d: np.ndarray, tau_pid: np.ndarray,
             restart: set[int] | frozenset[int] = frozenset()) -> dict[str, MonitorLog]:
        """A block of logged rows; the monitors reset before each row in ``restart``."""
        N, n = q.shape
        inputs = [np.ascontiguousarray(a, dtype=float) for a in (q, qd, qdd_d, tau_pid)]
        flags = np.zeros(N, dtype=np.intc)
        flags[[k for k in restart if 0 <= k < N]] = 1
        est = [np.empty((N, n)) for _ in COMPILED_MONITORS]
        lim = [np.empty((N, n)) for _ in COMPILED_MONITORS]
        ints = {f: [np.empty((N, n) if f in ("alarm", "observable") else N, dtype=np.intc)
                    for _ in COMPILED_MONITORS]
                for f in ("alarm", "observable", "incident", "rejected", "certified")}
        io = _IO(N, *[a.ctypes.data_as(_PD) for a in inputs], flags.ctypes.data_as(_PI),
                 (_PD * 4)(*[a.ctypes.data_as(_PD) for a in est]),
                 (_PD * 4)(*[a.ctypes.data_as(_PD) for a in lim]),
                 *[(_PI * 4)(*[a.ctypes.data_as(_PI) for a in ints[f]])
                   for f in ("alarm", "observable", "incident", "rejected", "certified")])
        if self._lib.lw_replay_rows(self._state, ctypes.byref(io)):
            raise RuntimeError("lw_replay_rows: the model terms could not be evaluated")
        return {name: MonitorLog(estimate=est[s], limit=lim[s], alarm=ints["alarm"][s].astype(bool),
                                 observable=ints["observable"][s].astype(bool),
                                 incident=ints["incident"][s].astype(np.int8),
                                 certified=(ints["certified"][s].astype(bool)
                                            if name in ("pi", "kalman") else None),
                                 rejected=ints["rejected"][s].astype(bool))
                for s, name in enumerate(COMPILED_MONITORS)}
