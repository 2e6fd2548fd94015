"""Sampled computed-torque control (eq 2) with PD or PID linear part."""

from __future__ import annotations

from typing import Protocol

import numpy as np

from observers import ControllerSample
from sim.native import FloatArray

__all__ = ["ComputedTorqueController", "ModelTerms"]


class ModelTerms(Protocol):
    """Compiled model evaluation: inputs ``[q, q']``, outputs ``[H, C q', g, tau_FSS, F_L, C^T q']``.

    Satisfied by :class:`sim.native.NativeFunction` built from
    ``ArmModel.controller_terms_fun`` (any object with the same buffers works).
    """

    inputs: list[FloatArray]
    outputs: list[FloatArray]

    def call(self) -> None:
        """Evaluate with the current inputs."""


class ComputedTorqueController:
    """Eq 2: ``tau = H(q) (q''_d + tau_PID) + h(q, q') + tau_FSS(q')``.

    ``tau_PID = K_P e + K_D e' + K_I I`` with ``e = q_d - q`` and the discrete
    integral ``I_{k+1} = I_k + T_s e_k`` (forward Euler, so ``tau_PID,k`` uses
    ``I_k``); ``K_I = 0`` gives the PD law.  The model terms are those of the
    controller's (mismatched) model, evaluated at the *measured* state.

    Parameters
    ----------
    terms:
        Compiled model evaluation (see :class:`ModelTerms`).
    kp, kd, ki:
        Per-joint gains in 1/s^2, 1/s, 1/s^3 (``ki`` None for PD).
    sample_time_s:
        Controller period.
    """

    def __init__(
        self,
        terms: ModelTerms,
        kp: FloatArray,
        kd: FloatArray,
        ki: FloatArray | None,
        sample_time_s: float,
    ) -> None:
        self.terms = terms
        self.kp = np.asarray(kp, dtype=float)
        self.kd = np.asarray(kd, dtype=float)
        self.n = self.kp.size
        self.ki = np.zeros(self.n) if ki is None else np.asarray(ki, dtype=float)
        self.sample_time_s = float(sample_time_s)
        self.integral = np.zeros(self.n)
        self.sample = ControllerSample(self.n)
        self.tau = np.zeros(self.n)
        self._q_in, self._v_in = terms.inputs[0], terms.inputs[1]
        self._H, self._c, self._g, self._fss, _, self._c_t = terms.outputs

    def reset(self) -> None:
        """Zero the integral state."""
        self.integral[:] = 0.0

    def step(
        self, q: FloatArray, qdot: FloatArray, q_d: FloatArray, qdot_d: FloatArray, qdd_d: FloatArray
    ) -> FloatArray:
        """Torque for this sample from the measured state and the reference."""
        s = self.sample
        e = q_d - q
        s.tau_pid[:] = self.kp * e + self.kd * (qdot_d - qdot) + self.ki * self.integral
        self.integral += self.sample_time_s * e
        self._q_in[:] = q
        self._v_in[:] = qdot
        self.terms.call()
        s.q[:] = q
        s.qdot[:] = qdot
        s.qdd_d[:] = qdd_d
        np.add(qdd_d, s.tau_pid, out=s.u)
        s.inertia[:] = self._H
        s.coriolis[:] = self._c
        s.gravity[:] = self._g
        s.static_friction[:] = self._fss
        s.coriolis_transposed[:] = self._c_t
        # tau = H u + C q' + g + tau_FSS   (eq 2)
        np.dot(s.inertia, s.u, out=self.tau)
        self.tau += s.coriolis
        self.tau += s.gravity
        self.tau += s.static_friction
        return self.tau
