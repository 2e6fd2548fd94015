"""Rigid-body terms of eq 1 for a serial arm described by a URDF, through adam-robotics.

``adam`` (its CasADi backend) evaluates the composite-rigid-body algorithm
for the mass matrix and the recursive Newton-Euler algorithm for the bias
torques as CasADi SX expressions, from the reduced URDF of
:func:`design.spec.urdf.reduce_urdf` (locked joints made fixed before the
library sees them: version 0.5.0 builds a wrong mass matrix when any
prismatic joint is present, even one left out of the actuated list).

The workbench varies a plant's rigid-body parameters by two scale factors,
``mass_scale`` on every link mass (centres of mass kept) and
``inertia_scale`` on every rotational inertia about the centre of mass.
Eq 1 is linear in both, so the model is assembled exactly as

.. math::

    H = a H_m(q) + b H_I(q), \\qquad h = a h_m(q, q') + b h_I(q, q'),
    \\qquad g = a g_m(q),

from two descriptions of the same kinematics: one with the rotational
inertias zeroed and one with the masses zeroed, where the factors are
symbols (a parametric plant); numeric factors are written into the one
description the library reads, as ``a m`` and ``b I``.  The end-effector point
Jacobian is the derivative of the tool frame's position (CasADi's AD of the
library's forward kinematics; the library's own Jacobian fails for exactly
two actuated joints in 0.5.0).

References
----------
.. [1] R. Featherstone, *Rigid Body Dynamics Algorithms*, Springer 2008,
   ch. 5-6 (RNEA, CRBA).
.. [2] adam-robotics, https://github.com/ami-iit/adam (CasADi backend).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

if TYPE_CHECKING:
    from design.spec import UrdfRobotSpec

__all__ = ["UrdfBody", "UrdfTerms", "inertia_variant", "joint_position_limits", "scaled_inertias", "urdf_body",
           "urdf_terms"]


@dataclass(frozen=True)
class UrdfBody:
    """What the rigid-body model of a URDF robot is built from (hashable, picklable)."""

    text: str  # the reduced URDF
    joints: tuple[str, ...]
    gravity_m_s2: tuple[float, float, float]
    tool_frame: str
    armature_kg_m2: tuple[float, ...] = ()  # per actuated joint, added to H's diagonal
    # Where contact forces act, (link, point in its frame); the tool frame's origin if empty.
    contact_sites: tuple[tuple[str, tuple[float, float, float]], ...] = ()

    @property
    def n(self) -> int:
        """Number of actuated joints."""
        return len(self.joints)


def urdf_body(robot: UrdfRobotSpec,
              contact_sites: tuple[tuple[str, tuple[float, float, float]], ...] = ()) -> UrdfBody:
    """The :class:`UrdfBody` of a validated ``robot.kind: urdf`` section and its contact sites."""
    reduced, problems = robot.reduced()
    if reduced is None:  # a validated spec has none; kept for direct callers
        raise ValueError("; ".join(f"{p.path}: {p.expected}" for p in problems))
    armature = robot.armature_kg_m2 or [0.0] * len(reduced.joints)
    return UrdfBody(reduced.text, reduced.joints, tuple(float(g) for g in robot.gravity_m_s2),  # type: ignore[arg-type]
                    robot.tool_frame, tuple(float(a) for a in armature), tuple(contact_sites))


def joint_position_limits(body: UrdfBody) -> tuple[np.ndarray, np.ndarray]:
    """``(lower, upper)`` of each actuated joint (rad) from the URDF's ``<limit>``; ``+-pi``
    for a continuous joint, a revolute one without limits or one that turns fully."""
    root = ET.fromstring(body.text)
    found = {j.get("name"): j for j in root.iter("joint")}
    lo, hi = np.full(body.n, -np.pi), np.full(body.n, np.pi)
    for i, name in enumerate(body.joints):
        joint = found[name]
        limit = joint.find("limit")
        if joint.get("type") == "revolute" and limit is not None:
            lower, upper = float(limit.get("lower", "nan")), float(limit.get("upper", "nan"))
            # A range of a full turn or more covers every configuration (H is
            # periodic in each angle): +-pi then.
            if np.isfinite(lower) and np.isfinite(upper) and 0 < upper - lower < 2 * np.pi:
                lo[i], hi[i] = lower, upper
    return lo, hi


def inertia_variant(text: str, *, keep_mass: bool, keep_inertia: bool) -> str:
    """The same URDF with the masses or the rotational inertias set to zero."""
    return scaled_inertias(text, 1.0 if keep_mass else 0.0, 1.0 if keep_inertia else 0.0)


def scaled_inertias(text: str, mass_scale: float, inertia_scale: float) -> str:
    """The same URDF with every link mass times ``mass_scale`` (centres of mass kept) and every
    rotational inertia about the centre of mass times ``inertia_scale``."""
    a, b = float(mass_scale), float(inertia_scale)  # repr of a numpy scalar is not a number
    root = ET.fromstring(text)
    for inertial in root.iter("inertial"):
        mass = inertial.find("mass")
        mass.set("value", repr(a * float(mass.get("value", "0"))))  # type: ignore[union-attr]
        tensor = inertial.find("inertia")
        for key in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"):
            tensor.set(key, repr(b * float(tensor.get(key, "0"))))  # type: ignore[union-attr]
    return ET.tostring(root, encoding="unicode")


@dataclass(frozen=True)
class UrdfTerms:
    """Eq 1's terms as SX in ``(q, q')``, at the plant's mass and inertia scales."""

    H: ca.SX
    h: ca.SX  # C q' + g
    g: ca.SX
    tool_position: ca.SX  # (3,) in the base frame
    contact_positions: ca.SX  # (3 x sites,) each contact site's point in the base frame


def urdf_terms(body: UrdfBody, q: ca.SX, qd: ca.SX, mass_scale: object = 1.0,
               inertia_scale: object = 1.0) -> UrdfTerms:
    """Mass matrix, bias and gravity torques and the tool position, from adam.

    The library works with a floating base; the fixed base is its identity
    pose at rest, and the joint block of its quantities is the fixed-base arm's.
    Numeric scales are written into the URDF the library reads (one
    evaluation); symbolic ones (a parametric plant) combine the two
    descriptions of :func:`inertia_variant`, as the module docstring says.
    The armature is not included.
    """
    from adam.casadi import KinDynComputations

    gravity = np.array([*body.gravity_m_s2, 0.0, 0.0, 0.0])
    base = ca.SX.eye(4)
    still = ca.SX.zeros(6)

    def terms(text: str) -> tuple[ca.SX, ca.SX, ca.SX, KinDynComputations]:
        kd = KinDynComputations(text, list(body.joints), gravity=gravity)
        return (kd.mass_matrix_fun()(base, q)[6:, 6:], kd.bias_force_fun()(base, q, still, qd)[6:],
                kd.gravity_term_fun()(base, q)[6:], kd)

    symbolic = any(isinstance(s, (ca.SX, ca.MX)) for s in (mass_scale, inertia_scale))
    if symbolic:
        H_m, h_m, g_m, kd = terms(inertia_variant(body.text, keep_mass=True, keep_inertia=False))
        H_i, h_i, _, _ = terms(inertia_variant(body.text, keep_mass=False, keep_inertia=True))
        # The rotational inertias carry no weight: g is the masses' alone.
        H, h, g = (mass_scale * H_m + inertia_scale * H_i, mass_scale * h_m + inertia_scale * h_i,
                   mass_scale * g_m)
    else:
        H, h, g, kd = terms(scaled_inertias(body.text, float(mass_scale), float(inertia_scale)))
    tool = kd.forward_kinematics_fun(body.tool_frame)(base, q)[:3, 3]
    points = []
    for link, point in body.contact_sites or ((body.tool_frame, (0.0, 0.0, 0.0)),):
        T = kd.forward_kinematics_fun(link)(base, q)
        points.append(T[:3, :3] @ ca.DM(list(point)) + T[:3, 3])
    assert H.shape == (body.n, body.n)
    return UrdfTerms(H, h, g, tool, ca.vertcat(*points))
