"""Fault models: step and ramp overloads of a joint load, end-effector collisions.

An overload multiplies the nominal joint load: ``tau_L,i(t) = tau_L0,i (1 +
m(t))`` with ``m`` the relative magnitude (1.0 = +100 %, the paper's fault).
A collision is a force ``f`` at the end effector, which enters the joints as
``J(q)^T f`` (the paper's remark in section 3.2); the plant evaluates ``J`` at
its own state.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

__all__ = [
    "CollisionFault",
    "Fault",
    "RampFault",
    "StepFault",
    "affected_joints",
    "end_effector_force",
    "load_multiplier",
]


@dataclass(frozen=True, slots=True)
class StepFault:
    """Instantaneous overload of joint ``joint`` (1-based) on ``[start_s, end_s)``."""

    joint: int
    start_s: float
    end_s: float
    magnitude: float
    kind: str = "step"

    def relative_load(self, t: FloatArray) -> FloatArray:
        """Relative load increase at times ``t``."""
        return np.where((t >= self.start_s) & (t < self.end_s), self.magnitude, 0.0)


@dataclass(frozen=True, slots=True)
class RampFault:
    """Incipient overload rising linearly to ``magnitude`` over ``rise_s``."""

    joint: int
    start_s: float
    end_s: float
    rise_s: float
    magnitude: float
    kind: str = "ramp"

    def relative_load(self, t: FloatArray) -> FloatArray:
        """Relative load increase at times ``t``."""
        active = (t >= self.start_s) & (t < self.end_s)
        level = self.magnitude * np.clip((t - self.start_s) / self.rise_s, 0.0, 1.0)
        return np.where(active, level, 0.0)


@dataclass(frozen=True, slots=True)
class CollisionFault:
    """Contact force ``force_N`` (base frame: 2 entries in the plane, 3 in space) on ``[start_s, end_s)``.

    ``site`` is the index of the contact point among the plant's (0: the end
    effector); the force signal holds ``len(force_N)`` entries per site.
    """

    start_s: float
    end_s: float
    force_N: tuple[float, ...]
    kind: str = "collision"
    site: int = 0


Fault = StepFault | RampFault | CollisionFault


def affected_joints(fault: Fault, n: int) -> tuple[int, ...]:
    """0-based joints a fault acts on (a collision acts on all of them)."""
    if isinstance(fault, CollisionFault):
        return tuple(range(n))
    return (fault.joint - 1,)


def load_multiplier(faults: tuple[Fault, ...], t: FloatArray, n: int) -> FloatArray:
    """``1 + m_i(t)`` for every joint at times ``t``, shape ``(len(t), n)``."""
    out = np.ones((t.size, n))
    for f in faults:
        if isinstance(f, (StepFault, RampFault)):
            out[:, f.joint - 1] += f.relative_load(t)
    return out


def end_effector_force(faults: tuple[Fault, ...], t: FloatArray, dim: int = 2) -> FloatArray:
    """Total contact forces at times ``t``, shape ``(len(t), dim)``: each site's entries in turn."""
    out = np.zeros((t.size, dim))
    for f in faults:
        if isinstance(f, CollisionFault):
            active = (t >= f.start_s) & (t < f.end_s)
            width = len(f.force_N)
            start = f.site * width
            if start + width > dim:
                raise ValueError(f"collision at site {f.site}: the plant has {dim // width} contact "
                                 "site(s)")
            out[active, start : start + width] += np.asarray(f.force_N, dtype=float)
    return out
