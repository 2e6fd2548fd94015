"""Desired joint trajectories built from velocity phases.

Each joint starts at rest at ``q0`` and goes through phases; in a phase of
length ``T`` the velocity moves from its previous level ``v0`` to ``v1`` along
a raised cosine,

.. math::

    \\dot q_d(\\tau) = v_0 + \\tfrac{\\Delta v}{2}\\,(1 - \\cos(\\pi\\tau/T)),\\qquad
    \\ddot q_d(\\tau) = \\tfrac{\\Delta v}{2}\\,\\tfrac{\\pi}{T}\\,\\sin(\\pi\\tau/T),

so acceleration is continuous and zero at every phase boundary, and a phase
with ``v1 == v0`` is a constant-velocity phase.  Positions are the exact
integral.  This gives the accelerating, decelerating and constant-velocity
regimes in both directions that the paper's experiment uses (section 4).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True, slots=True)
class Phase:
    """Move the desired velocity to ``to_rad_s`` over ``duration_s``."""

    duration_s: float
    to_rad_s: float


@dataclass(frozen=True, slots=True)
class JointProfile:
    """Start angle and velocity phases of one joint."""

    q0_rad: float
    phases: tuple[Phase, ...]


class PhaseTrajectory:
    """Desired positions, velocities and accelerations of all joints.

    Parameters
    ----------
    joints:
        One :class:`JointProfile` per joint.  After its last phase a joint
        keeps its final velocity.
    """

    def __init__(self, joints: Sequence[JointProfile]) -> None:
        if not joints:
            raise ValueError("PhaseTrajectory needs at least one joint")
        self.joints = tuple(joints)
        self._tables = [self._table(j) for j in self.joints]

    @staticmethod
    def _table(profile: JointProfile) -> tuple[FloatArray, ...]:
        starts, durations, v_from, v_to, q_start = [], [], [], [], []
        t, v, q = 0.0, 0.0, profile.q0_rad
        for phase in profile.phases:
            if not phase.duration_s > 0:
                raise ValueError(f"phase duration must be > 0 s, got {phase.duration_s!r}")
            starts.append(t)
            durations.append(phase.duration_s)
            v_from.append(v)
            v_to.append(phase.to_rad_s)
            q_start.append(q)
            # Exact integral of the raised-cosine velocity over the phase.
            q += 0.5 * (v + phase.to_rad_s) * phase.duration_s
            t += phase.duration_s
            v = phase.to_rad_s
        return (
            np.array(starts),
            np.array(durations),
            np.array(v_from),
            np.array(v_to),
            np.array(q_start),
            np.array([t, v, q]),
        )

    @property
    def n_joints(self) -> int:
        """Number of joints."""
        return len(self.joints)

    def evaluate(self, t: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Desired ``(q_d, q'_d, q''_d)`` at times ``t``, each of shape ``(len(t), n)``."""
        t = np.asarray(t, dtype=float)
        q = np.empty((t.size, self.n_joints))
        v = np.empty_like(q)
        a = np.empty_like(q)
        for j, (starts, dur, v0, v1, q0, end) in enumerate(self._tables):
            k = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(starts) - 1)
            tau = t - starts[k]
            inside = tau < dur[k]
            T = dur[k]
            dv = v1[k] - v0[k]
            arg = np.pi * np.minimum(tau, T) / T
            vel = v0[k] + 0.5 * dv * (1.0 - np.cos(arg))
            acc = 0.5 * dv * (np.pi / T) * np.sin(arg)
            pos = q0[k] + v0[k] * tau + 0.5 * dv * (tau - (T / np.pi) * np.sin(arg))
            after = ~inside
            # Past the final phase: constant final velocity.
            t_end, v_end, q_end = end
            last = after & (t >= t_end)
            vel = np.where(last, v_end, vel)
            acc = np.where(after, 0.0, acc)
            pos = np.where(last, q_end + v_end * (t - t_end), pos)
            q[:, j], v[:, j], a[:, j] = pos, vel, acc
        return q, v, a
