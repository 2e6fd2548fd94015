"""Fixed-base recursions over a URDF's kinematic tree: forward dynamics and kinetic energy.

The plant integrator needs only the accelerations of eq 1, and the momentum
observer only ``C(q, q')^T q'``.  Both are cheaper from recursions over the
bodies than from the mass matrix: the articulated-body algorithm gives
``q''`` without forming or factorising ``H`` (Featherstone 2008, ch. 7),
and ``C^T q'`` is the gradient of the kinetic energy, a sum over the bodies
of the recursion's spatial velocities.  adam-robotics provides the tree, the
joint transforms and the spatial inertias (the same numbers its CRBA and
RNEA use); adam 0.5.0's own ABA is for a floating base only.

Links held by fixed joints (flange, hand, locked fingers) are merged into the
moving body that carries them, so the recursions run over the actuated
joints alone.  Spatial vectors are ordered linear part first, as adam orders
them.  Every body's inertia is split, as in :mod:`design.model.urdf`, into the
part of the masses and the part of the rotational inertias about the centres
of mass, so that a plant's ``mass_scale`` and ``inertia_scale`` enter as two
factors.

References
----------
.. [1] R. Featherstone, *Rigid Body Dynamics Algorithms*, Springer 2008,
   ch. 2 (spatial algebra), ch. 4 (joint and tree transforms), ch. 5 (gravity
   as a base acceleration), ch. 7 (articulated-body algorithm).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from design.model.urdf import UrdfBody, inertia_variant

__all__ = ["MovingBody", "forward_dynamics", "kinetic_energy", "moving_bodies"]


@dataclass(frozen=True)
class MovingBody:
    """One actuated joint and everything rigidly carried by it (numeric, body frame)."""

    parent: int  # index of the moving body it hangs from, -1 for the base
    joint: int  # index among the actuated joints
    tree: np.ndarray  # 6 x 6 motion transform, parent body frame -> this joint's frame at q = 0
    axis: np.ndarray  # (3,) unit joint axis in the joint frame
    mass_part: np.ndarray  # 6 x 6 spatial inertia of the masses (rotational inertias zeroed)
    inertia_part: np.ndarray  # 6 x 6 spatial inertia of the rotational inertias about the CoMs

    @property
    def subspace(self) -> ca.DM:
        """The joint's motion subspace ``S`` (a revolute joint: its axis, angular part)."""
        return ca.DM([0.0, 0.0, 0.0, *self.axis])


def _numeric(x: object) -> np.ndarray:
    """A constant of adam's CasADi backend as a numpy array."""
    value = x.array if hasattr(x, "array") else x  # adam wraps its SX in CasadiLike
    return np.array(ca.DM(value), dtype=float)


@lru_cache(maxsize=16)
def moving_bodies(body: UrdfBody) -> tuple[MovingBody, ...]:
    """The actuated joints' bodies of ``body`` in tree order (a parent before its children).

    Raises
    ------
    ValueError
        If an actuated joint is not revolute (a validated spec never has one).
    """
    from adam.casadi import KinDynComputations

    trees = []
    for keep_mass, keep_inertia in ((True, False), (False, True)):
        kd = KinDynComputations(inertia_variant(body.text, keep_mass=keep_mass, keep_inertia=keep_inertia),
                                list(body.joints))
        trees.append(kd.rbdalgos.model.tree)
    masses, rotations = trees
    math = kd.rbdalgos.math
    zero = math.asarray(ca.SX(0))
    index = {node.name: k for k, node in enumerate(masses)}
    # Each tree node's owner (the moving body that carries it, -1 for the
    # base) and the constant motion transform from the owner's frame to it.
    owner: list[int] = []
    to_node: list[np.ndarray] = []
    joints: list[tuple[int, int, np.ndarray, np.ndarray]] = []  # parent body, joint, tree, axis
    parts: list[list[np.ndarray]] = []  # per body: [masses, rotational inertias], merged
    for k, node in enumerate(masses):
        link, joint, parent_link = node.get_elements()
        parent = -1 if parent_link is None else index[parent_link.name]
        mass_part = _numeric(link.spatial_inertia())
        inertia_part = _numeric(rotations[k].get_elements()[0].spatial_inertia())
        if joint is None or parent < 0:
            owner.append(-1)
            to_node.append(np.eye(6))
            continue
        up_owner = owner[parent]
        up = _numeric(joint.spatial_transform(zero)) @ to_node[parent]  # owner frame -> this joint's
        if joint.type == "fixed":
            owner.append(up_owner)
            to_node.append(up)
            if up_owner >= 0:  # carried: its inertia joins the owner's, X^T I X
                parts[up_owner][0] += up.T @ mass_part @ up
                parts[up_owner][1] += up.T @ inertia_part @ up
            continue
        if joint.type not in ("revolute", "continuous") or joint.idx is None:
            raise ValueError(f"joint {joint.name!r}: type {joint.type!r} among the actuated joints "
                             f"(expected revolute)")
        owner.append(len(joints))
        to_node.append(np.eye(6))
        axis = _numeric(joint.axis).ravel()
        joints.append((up_owner, int(joint.idx), up, axis / np.linalg.norm(axis)))
        parts.append([mass_part, inertia_part])
    return tuple(MovingBody(parent, j, _rounding_zeroed(tree, 1.0), axis,
                            _rounding_zeroed(masses_k), _rounding_zeroed(rotations_k))
                 for (parent, j, tree, axis), (masses_k, rotations_k) in zip(joints, parts, strict=True))


def _rounding_zeroed(matrix: np.ndarray, scale: float | None = None) -> np.ndarray:
    """``matrix`` with the entries below ``1e-15 scale`` (default: its largest entry) set to zero.

    A URDF's quarter-turn ``rpy`` leaves ``cos(pi/2) = 6e-17`` in the
    transforms; as exact zeros they drop out of the generated code (the Panda's
    forward dynamics take about half the operations) and move the results at
    the level of rounding only.
    """
    limit = 1e-15 * (float(np.abs(matrix).max()) if scale is None else scale)
    return np.where(np.abs(matrix) < limit, 0.0, matrix)


def _joint_transform(body: MovingBody, q: ca.SX) -> ca.SX:
    """``X(q) = X_J(q) X_tree``, parent body frame -> body frame (Featherstone ch. 4).

    The joint's rotation is ``R = cos q P + a a^T + sin q K`` with ``P = 1 - a a^T``
    and ``K`` the cross-product matrix of the axis ``a``; the motion transform
    of a rotation is ``diag(R^T, R^T)``.
    """
    a = body.axis
    cos, sin = ca.cos(q), ca.sin(q)
    E = cos * ca.DM(np.eye(3) - np.outer(a, a)) + ca.DM(np.outer(a, a)) - sin * ca.DM(_cross(a))
    Z = ca.SX.zeros(3, 3)
    XJ = ca.vertcat(ca.horzcat(E, Z), ca.horzcat(Z, E))
    return XJ @ ca.DM(body.tree)


def _cross(a: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])


def _motion_cross(v: ca.SX) -> ca.SX:
    """``v x`` on motion vectors (linear part first): ``[[w~, u~], [0, w~]]``."""
    u, w = v[:3], v[3:]
    return ca.vertcat(ca.horzcat(ca.skew(w), ca.skew(u)), ca.horzcat(ca.SX.zeros(3, 3), ca.skew(w)))


def _velocities(bodies: tuple[MovingBody, ...], q: ca.SX, qd: ca.SX
                ) -> tuple[list[ca.SX], list[ca.SX], list[ca.SX]]:
    """Each body's joint transform, joint velocity ``S q'_j`` and spatial velocity
    (the articulated-body algorithm's first pass)."""
    X, vJ, v = [], [], []
    for b in bodies:
        X.append(_joint_transform(b, q[b.joint]))
        vJ.append(b.subspace * qd[b.joint])
        v.append(vJ[-1] if b.parent < 0 else X[-1] @ v[b.parent] + vJ[-1])
    return X, vJ, v


def _inertias(bodies: tuple[MovingBody, ...], mass_scale: object, inertia_scale: object) -> list[ca.SX]:
    return [mass_scale * ca.DM(b.mass_part) + inertia_scale * ca.DM(b.inertia_part) for b in bodies]


def forward_dynamics(body: UrdfBody, q: ca.SX, qd: ca.SX, tau: ca.SX,
                     mass_scale: object = 1.0, inertia_scale: object = 1.0) -> ca.SX:
    """``q'' = H(q)^-1 (tau - C(q, q') q' - g(q))`` of eq 1, by the articulated-body algorithm.

    ``tau`` is every joint torque (actuators, friction, ``J^T f`` of contact
    forces); the armature of ``body`` adds to each joint's articulated inertia
    ``S^T I^A S``, as it adds to ``H``'s diagonal (Pinocchio's ABA does the
    same).  Gravity enters as an acceleration of the base.
    """
    bodies = moving_bodies(body)
    X, vJ, v = _velocities(bodies, q, qd)
    inertia = _inertias(bodies, mass_scale, inertia_scale)
    armature = body.armature_kg_m2 or (0.0,) * body.n
    m = len(bodies)
    c = [_motion_cross(v[k]) @ vJ[k] for k in range(m)]
    IA = list(inertia)
    pA = [-_motion_cross(v[k]).T @ (inertia[k] @ v[k]) for k in range(m)]
    U, d, u = [None] * m, [None] * m, [None] * m
    for k in reversed(range(m)):
        b = bodies[k]
        S = b.subspace
        U[k] = IA[k] @ S
        d[k] = ca.dot(S, U[k]) + armature[b.joint]
        u[k] = tau[b.joint] - ca.dot(S, pA[k])
        if b.parent >= 0:
            Ia = IA[k] - (U[k] / d[k]) @ U[k].T
            pa = pA[k] + Ia @ c[k] + U[k] * (u[k] / d[k])
            IA[b.parent] = IA[b.parent] + X[k].T @ Ia @ X[k]
            pA[b.parent] = pA[b.parent] + X[k].T @ pa
    base = -ca.DM([*body.gravity_m_s2, 0.0, 0.0, 0.0])
    acc: list[ca.SX] = [None] * m  # type: ignore[list-item]
    qdd: list[ca.SX] = [None] * body.n  # type: ignore[list-item]
    for k, b in enumerate(bodies):
        a = X[k] @ (base if b.parent < 0 else acc[b.parent]) + c[k]
        qdd[b.joint] = (u[k] - ca.dot(U[k], a)) / d[k]
        acc[k] = a + b.subspace * qdd[b.joint]
    return ca.vertcat(*qdd)


def kinetic_energy(body: UrdfBody, q: ca.SX, qd: ca.SX,
                   mass_scale: object = 1.0, inertia_scale: object = 1.0) -> ca.SX:
    """``T = q'^T H(q) q' / 2`` as the sum over the bodies of ``v^T I v / 2``, armature included.

    Its gradient in ``q`` is ``C(q, q')^T q'`` (``H' = C + C^T``), the term of
    the momentum observer's balance.
    """
    bodies = moving_bodies(body)
    _, _, v = _velocities(bodies, q, qd)
    inertia = _inertias(bodies, mass_scale, inertia_scale)
    armature = body.armature_kg_m2 or (0.0,) * body.n
    energy = sum(0.5 * ca.dot(v[k], inertia[k] @ v[k]) for k in range(len(bodies)))
    return energy + sum(0.5 * armature[j] * qd[j] ** 2 for j in range(body.n))
