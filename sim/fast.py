"""The closed loop in one foreign call: a compiled run of :func:`run_closed_loop`.

The design layer links the CasADi-generated plant and controller model with
the exported C observers (``observer.c``) and a loop driver
(``closed_loop.c``) into one library; :class:`CompiledLoop` calls it through
ctypes with the scenario's precomputed signals and returns the same
:class:`~sim.closed_loop.SimResult` as the Python loop -- the same arithmetic
in the same order, with no per-sample interpreter overhead.
"""

from __future__ import annotations

import ctypes

import numpy as np

from sim.closed_loop import MonitorLog, Scenario, SimResult

__all__ = ["CompiledLoop"]

_PD = ctypes.POINTER(ctypes.c_double)
_PI = ctypes.POINTER(ctypes.c_int)


class _Loop(ctypes.Structure):
    _fields_ = [
        ("n_samples", ctypes.c_long),
        ("sample_time_s", ctypes.c_double),
        *[(f, _PD) for f in ("q_d", "qd_d", "qdd_d", "tau_L", "force", "q_noise", "qd_noise",
                             "params", "kp", "kd", "ki")],
        ("use_dob", ctypes.c_int),
        ("use_pi", ctypes.c_int),
        ("use_momentum", ctypes.c_int),
        *[(f, _PD) for f in ("q", "qd", "tau", "tau_pid", "tau_F", "dob_estimate", "dob_limit",
                             "pi_estimate", "pi_limit")],
        *[(f, _PI) for f in ("dob_alarm", "dob_observable", "dob_incident", "pi_alarm",
                             "pi_observable", "pi_incident", "pi_certified")],
        *[(f, _PD) for f in ("momentum_estimate", "momentum_limit")],
        *[(f, _PI) for f in ("momentum_alarm", "momentum_observable", "momentum_incident")],
        ("use_kalman", ctypes.c_int),
        *[(f, _PD) for f in ("kalman_estimate", "kalman_limit")],
        *[(f, _PI) for f in ("kalman_alarm", "kalman_observable", "kalman_incident",
                             "kalman_certified")],
        *[(f, _PI) for f in ("dob_rejected", "pi_rejected", "momentum_rejected", "kalman_rejected")],
    ]


def _ptr(a: np.ndarray, kind: type) -> object:
    return a.ctypes.data_as(kind)


class CompiledLoop:
    """A compiled closed loop for one spec (plant, controller model, observers).

    Parameters
    ----------
    library:
        Shared library with ``lw_run_loop``.
    n:
        Number of joints.
    sample_time_s:
        Controller period.
    params:
        Default plant parameter vector (the spec's true plant).
    with_pi:
        Whether the library's observer has PI gains (else the DOB and the momentum
        observer run without it, and without the Kalman filter).
    """

    def __init__(self, library: str, n: int, sample_time_s: float, params: np.ndarray,
                 with_pi: bool) -> None:
        self._lib = ctypes.CDLL(library)
        self._run = self._lib.lw_run_loop
        self._run.argtypes = [ctypes.POINTER(_Loop)]
        self._run.restype = ctypes.c_int
        self.n = int(n)
        self.sample_time_s = float(sample_time_s)
        self.default_parameters = np.array(params, dtype=float)
        self.with_pi = bool(with_pi)

    def run(self, scenario: Scenario, gains: tuple[np.ndarray, np.ndarray, np.ndarray | None], *,
            controller_name: str = "", parameters: np.ndarray | None = None) -> SimResult:
        """Simulate ``scenario`` with controller ``gains = (kp, kd, ki)`` (``ki`` None for PD)."""
        n = self.n
        sig = scenario.signals()
        N = sig["t"].size
        kp, kd, ki = gains
        ki = np.zeros(n) if ki is None else ki
        params = self.default_parameters if parameters is None else np.asarray(parameters, dtype=float)
        keep = {k: np.ascontiguousarray(sig[k], dtype=np.float64)
                for k in ("q_d", "qd_d", "qdd_d", "tau_L", "force", "q_noise", "qd_noise")}
        consts = {"params": np.ascontiguousarray(params), "kp": np.ascontiguousarray(kp, dtype=float),
                  "kd": np.ascontiguousarray(kd, dtype=float), "ki": np.ascontiguousarray(ki, dtype=float)}
        out = {k: np.zeros((N, n)) for k in ("q", "qd", "tau", "tau_pid", "tau_F", "dob_estimate",
                                             "dob_limit", "pi_estimate", "pi_limit",
                                             "momentum_estimate", "momentum_limit",
                                             "kalman_estimate", "kalman_limit")}
        flags = {k: np.zeros((N, n), dtype=np.intc) for k in ("dob_alarm", "dob_observable",
                                                              "pi_alarm", "pi_observable",
                                                              "momentum_alarm", "momentum_observable",
                                                              "kalman_alarm", "kalman_observable")}
        for k in ("dob_incident", "pi_incident", "pi_certified", "momentum_incident",
                  "kalman_incident", "kalman_certified", "dob_rejected", "pi_rejected",
                  "momentum_rejected", "kalman_rejected"):
            flags[k] = np.zeros(N, dtype=np.intc)
        loop = _Loop(n_samples=N, sample_time_s=self.sample_time_s, use_dob=1,
                     use_pi=int(self.with_pi), use_momentum=1, use_kalman=int(self.with_pi))
        for k, a in {**keep, **consts}.items():
            setattr(loop, k, _ptr(a, _PD))
        for k, a in out.items():
            setattr(loop, k, _ptr(a, _PD))
        for k, a in flags.items():
            setattr(loop, k, _ptr(a, _PI))
        code = self._run(ctypes.byref(loop))
        if code != 0:
            raise RuntimeError(f"compiled closed loop failed (code {code})")
        monitors = {}
        # In the order of design.assembly.monitors.build_monitors.
        for name in ("dob", "pi", "momentum", "kalman") if self.with_pi else ("dob", "momentum"):
            monitors[name] = MonitorLog(
                estimate=out[f"{name}_estimate"],
                limit=out[f"{name}_limit"],
                alarm=flags[f"{name}_alarm"].astype(bool),
                observable=flags[f"{name}_observable"].astype(bool),
                incident=flags[f"{name}_incident"].astype(np.int8),
                certified=(flags[f"{name}_certified"].astype(bool) if name in ("pi", "kalman")
                           else None),
                rejected=flags[f"{name}_rejected"].astype(bool),
            )
        return SimResult(scenario=scenario, controller=controller_name, signals=sig, q=out["q"],
                         qd=out["qd"], tau=out["tau"], tau_pid=out["tau_pid"], tau_F=out["tau_F"],
                         monitors=monitors)
