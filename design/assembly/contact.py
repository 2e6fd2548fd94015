"""What a collision force looks like to the load monitors: the apparent joint load.

A contact force ``f`` enters the joints as ``J(q)^T f`` (the paper's remark in
section 3.2), beside the friction ``tau_FSS(q') + F_L(q') tau_L`` of eqs 7-8.
An observer that estimates ``tau_L`` through its model's ``F_L`` therefore
reads the force as the apparent load

.. math::

    \\tau_{L,\\mathrm{app},i} = -\\frac{(J(q)^T f)_i}{F_{L,i}(\\dot q_i)},

positive when the torque opposes the motion (it looks like an overload of
joint ``i``), negative when it drives the joint (no load can do that: the
detector's collision rule).  Scoring uses it to say when a collision became
detectable and whether a joint-space observer can tell it from an overload.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from design.model.arm import ArmModel, model_parameters
from design.spec import DesignSpec

__all__ = ["ApparentLoad", "apparent_contact_load"]

ApparentLoad = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


def apparent_contact_load(spec: DesignSpec) -> ApparentLoad:
    """``(q, q', f) -> tau_L,app`` per sample, shapes ``(N, n), (N, n), (N, 2) -> (N, n)``.

    ``J`` from the arm's kinematics, ``F_L`` of the model the observers use
    (mismatch included: they divide by it).  Where ``F_L`` vanishes (a joint at
    rest) the force is invisible to the load estimate and the value is NaN.
    """
    torque_fn = ArmModel(model_parameters(spec)).contact_load_fun()

    def apparent(q_log: np.ndarray, qd_log: np.ndarray, force: np.ndarray) -> np.ndarray:
        out = np.zeros_like(q_log)
        active = np.flatnonzero(np.any(force != 0.0, axis=1))
        if not active.size:
            return out
        mapped = torque_fn.map(active.size)
        tau, gain = (np.asarray(v).T for v in mapped(q_log[active].T, qd_log[active].T, force[active].T))
        with np.errstate(divide="ignore", invalid="ignore"):
            out[active] = np.where(gain != 0.0, -tau / gain, np.nan)
        return out

    return apparent
