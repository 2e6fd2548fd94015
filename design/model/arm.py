"""Symbolic model of a planar n-link arm with load-dependent LuGre friction (CasADi).

Everything the rest of the workbench needs numerically is built here once, as
named :class:`casadi.Function` objects (``*_fun`` methods), and leaves this
module only as compiled code or plain numbers -- never as symbols
(:mod:`design.model.native` compiles them).

The model is that of the paper:

* eq 1, ``H(q) q'' + h(q, q') = tau - tau_F``, with ``h = C(q, q') q' + g(q)``
  and ``C`` from the Christoffel symbols of ``H``;
* eq 4, LuGre friction per joint, ``z' = q' - sigma0 |q'| z / g(q', tau_L)``,
  ``tau_F = sigma0 z + sigma1 z' + Fv q'``;
* eq 7, the Stribeck level growing with the joint load,
  ``g(v, tau_L) = Fc + F_CL tau_L + (Fs - Fc + F_SCL tau_L) exp(-|v|/qs)``;
* eq 6/8, the static part ``tau_FSS(v)`` and the load gain ``F_L(v)``;
* eq 9, the closed loop under computed-torque control;
* a collision force ``f`` at the end effector entering as ``J(q)^T f``.

The rigid-body terms ``H``, ``h``, ``g`` and ``J`` come from closed forms
for a planar arm (``robot.kind: planar``) or from a URDF through
adam-robotics (``robot.kind: urdf``, :mod:`design.model.urdf`); friction,
closed loop, LPV model and integrator are the same for both.

References
----------
.. [1] ICINCO 2011, "Detection of overload generated faults in robot
   manipulators with friction", eqs 1-9.
.. [2] M. W. Spong, S. Hutchinson, M. Vidyasagar, *Robot Modeling and
   Control*, Wiley 2006, sec. 7.3 (Christoffel symbols) and 7.4.2 (planar
   elbow manipulator).
.. [3] K. J. Astrom, C. Canudas de Wit, "Revisiting the LuGre friction
   model", IEEE Control Systems Magazine 28(6), 2008.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, replace

import casadi as ca
import numpy as np

from design.model.recursion import forward_dynamics, kinetic_energy
from design.model.urdf import UrdfBody, urdf_body, urdf_terms
from design.spec import DesignSpec, MismatchSpec, UrdfRobotSpec

__all__ = [
    "PLANT_PARAMETERS",
    "URDF_PLANT_PARAMETERS",
    "ArmModel",
    "ArmParameters",
    "model_parameters",
    "parameter_vector",
    "plant_parameter_names",
    "true_parameters",
    "with_parameter_vector",
]

# Parameters a compiled plant takes as an input (so Monte Carlo runs can draw
# a new true plant without recompiling); lengths, centres of mass, bristle
# dynamics, Stribeck velocities and gravity stay fixed.
PLANT_PARAMETERS = ("mass_kg", "inertia_kg_m2", "Fc", "Fs", "Fv", "F_CL", "F_SCL")
# A URDF robot's rigid body varies by two scale factors (see design.model.urdf).
URDF_PLANT_PARAMETERS = ("mass_scale", "inertia_scale", "Fc", "Fs", "Fv", "F_CL", "F_SCL")


@dataclass(frozen=True)
class ArmParameters:
    """Numeric parameters of the arm and its friction (arrays of length n).

    A planar arm has ``length_m``, ``com_m``, ``mass_kg`` and
    ``inertia_kg_m2`` per link and ``gravity_m_s2`` in its plane (2,); a URDF
    robot has its ``body`` with gravity in the base frame, and ``mass_scale``,
    ``inertia_scale`` (1,) on all link masses and rotational inertias.
    """

    length_m: np.ndarray | None
    com_m: np.ndarray | None
    mass_kg: np.ndarray | None
    inertia_kg_m2: np.ndarray | None
    gravity_m_s2: np.ndarray  # (2,) in the plane of motion, (3,) in a URDF's base frame
    sigma0: np.ndarray
    sigma1: np.ndarray
    Fv: np.ndarray
    Fc: np.ndarray
    Fs: np.ndarray
    qs: np.ndarray
    F_CL: np.ndarray
    F_SCL: np.ndarray
    body: UrdfBody | None = None
    mass_scale: np.ndarray | None = None
    inertia_scale: np.ndarray | None = None

    @property
    def n(self) -> int:
        """Number of joints (the friction of each is always numeric)."""
        return int(np.asarray(self.qs).size)


def plant_parameter_names(params: ArmParameters) -> tuple[str, ...]:
    """The parameters a compiled plant takes as input: :data:`PLANT_PARAMETERS` or the URDF's."""
    return PLANT_PARAMETERS if params.body is None else URDF_PLANT_PARAMETERS


def parameter_vector(params: ArmParameters) -> np.ndarray:
    """The :func:`plant_parameter_names` of ``params``, stacked."""
    return np.concatenate([np.asarray(getattr(params, name), dtype=float).ravel()
                           for name in plant_parameter_names(params)])


def with_parameter_vector(params: ArmParameters, vector: object) -> ArmParameters:
    """``params`` with its :func:`plant_parameter_names` taken from ``vector`` (numbers or SX)."""
    out, start = {}, 0
    for name in plant_parameter_names(params):
        size = int(np.asarray(getattr(params, name)).size)
        out[name] = vector[start : start + size]  # type: ignore[index]
        start += size
    return replace(params, **out)


def _scale(x: object) -> ca.SX | float:
    """A plant scale factor: the symbol of a parametric model, else the number."""
    return x[0] if isinstance(x, (ca.SX, ca.MX)) else float(np.ravel(x)[0])


def _const(x: object) -> ca.SX | ca.DM:
    """A CasADi constant for numbers, the expression itself for symbols."""
    return x if isinstance(x, (ca.SX, ca.MX)) else ca.DM(x)


def true_parameters(spec: DesignSpec) -> ArmParameters:
    """The plant's parameters, exactly as the spec gives them."""
    fr = spec.friction.joints

    def arr(values: list[float]) -> np.ndarray:
        return np.array(values, dtype=float)

    robot = spec.robot
    if isinstance(robot, UrdfRobotSpec):
        rigid = dict(length_m=None, com_m=None, mass_kg=None, inertia_kg_m2=None,
                     gravity_m_s2=arr(list(robot.gravity_m_s2)),
                     body=urdf_body(robot, spec.contact_sites),
                     mass_scale=np.ones(1), inertia_scale=np.ones(1))
    else:
        links = robot.links
        grav = robot.gravity
        rigid = dict(
            length_m=arr([lk.length_m for lk in links]),
            com_m=arr([lk.com_m for lk in links]),
            mass_kg=arr([lk.mass_kg for lk in links]),
            inertia_kg_m2=arr([lk.inertia_kg_m2 for lk in links]),
            gravity_m_s2=np.array([0.0, -grav.g_m_s2]) if grav.plane == "vertical" else np.zeros(2),
        )
    return ArmParameters(
        **rigid,  # type: ignore[arg-type]
        sigma0=arr([j.sigma0_Nm_rad for j in fr]),
        sigma1=arr([j.sigma1_Nms_rad for j in fr]),
        Fv=arr([j.Fv_Nms_rad for j in fr]),
        Fc=arr([j.Fc_Nm for j in fr]),
        Fs=arr([j.Fs_Nm for j in fr]),
        qs=arr([j.qs_rad_s for j in fr]),
        F_CL=arr([j.F_CL for j in fr]),
        F_SCL=arr([j.F_SCL for j in fr]),
    )


def model_parameters(spec: DesignSpec, mismatch: MismatchSpec | None = None) -> ArmParameters:
    """The parameters the controller and observers believe in.

    Each is ``true * (1 + mismatch)`` (the paper's robustness test: inertia
    and friction parameters 5 % low, section 4).
    """
    mm = spec.controller.mismatch if mismatch is None else mismatch
    p = true_parameters(spec)
    if p.body is not None:
        rigid = dict(mass_scale=p.mass_scale * (1 + mm.mass),  # type: ignore[operator]
                     inertia_scale=p.inertia_scale * (1 + mm.inertia))  # type: ignore[operator]
    else:
        rigid = dict(inertia_kg_m2=p.inertia_kg_m2 * (1 + mm.inertia),  # type: ignore[operator]
                     mass_kg=p.mass_kg * (1 + mm.mass))  # type: ignore[operator]
    return replace(
        p,
        **rigid,
        Fc=p.Fc * (1 + mm.friction),
        Fs=p.Fs * (1 + mm.friction),
        Fv=p.Fv * (1 + mm.friction),
        F_CL=p.F_CL * (1 + mm.load_friction),
        F_SCL=p.F_SCL * (1 + mm.load_friction),
    )


def spd_solve(H: ca.SX, b: ca.SX) -> ca.SX:
    """``H^-1 b`` for a symmetric positive definite ``H``, by ``L D L^T`` of its lower triangle.

    The factorisation without square roots (Golub and Van Loan, *Matrix
    Computations*, 4th ed., sec. 4.1.2), then ``L y = b``, ``D z = y``,
    ``L^T x = z``: on a symbolic 7 x 7 matrix about a third of the operations
    of CasADi's general ``solve`` (266 against 917); a mass matrix needs no
    pivoting.
    """
    n = H.shape[0]
    L = [[None] * n for _ in range(n)]
    D = [None] * n
    for i in range(n):
        w = []  # W_ij = L_ij D_j
        for j in range(i):
            acc = H[i, j]
            for m in range(j):
                acc = acc - w[m] * L[j][m]
            w.append(acc)
            L[i][j] = acc / D[j]
        pivot = H[i, i]
        for m in range(i):
            pivot = pivot - w[m] * L[i][m]
        D[i] = pivot
    y = []
    for i in range(n):
        acc = b[i]
        for m in range(i):
            acc = acc - L[i][m] * y[m]
        y.append(acc)
    x = [None] * n
    for i in reversed(range(n)):
        acc = y[i] / D[i]
        for j in range(i + 1, n):
            acc = acc - L[j][i] * x[j]
        x[i] = acc
    return ca.vertcat(*x)


def _phi1(x: ca.SX) -> ca.SX:
    """(1 - exp(-x)) / x for x >= 0, finite and accurate down to x = 0."""
    safe = ca.fmax(x, 1e-8)
    return ca.if_else(x > 1e-8, -ca.expm1(-safe) / safe, 1.0 - 0.5 * x)


class ArmModel:
    """Symbolic planar arm with LuGre friction, for one parameter set.

    Parameters
    ----------
    params:
        The numeric parameters (true plant or the controller's model).
    """

    def __init__(self, params: ArmParameters, parameter_input: ca.SX | None = None) -> None:
        self.p = params
        self.parameter_input = parameter_input
        # Symbols the parameters depend on (a parametric plant): appended as a
        # last input to the functions that need them.
        self._extra = [] if parameter_input is None else [parameter_input]
        self._extra_names = [] if parameter_input is None else ["p"]
        n = params.n
        self.n = n
        self.q = ca.SX.sym("q", n)
        self.qd = ca.SX.sym("qd", n)
        self._build_rigid_body()
        # C(q, q')^T q' = dT/dq with T = q'^T H q' / 2 (H' = C + C^T): the term
        # the momentum observer's balance p' = tau + C^T q' - g + tau_ext needs.
        # A URDF robot's T comes from the bodies' velocities (O(n): on the
        # Panda about a quarter of the operations of differentiating q'^T H q').
        energy = (kinetic_energy(params.body, self.q, self.qd, *self._scales) if params.body is not None
                  else 0.5 * ca.dot(self.qd, self.H @ self.qd))
        self.c_transposed = ca.gradient(energy, self.q)

    # ----------------------------------------------------------- rigid body
    def _build_rigid_body(self) -> None:
        if self.p.body is not None:
            self._build_urdf_body()
            return
        p, n, q, qd = self.p, self.n, self.q, self.qd
        self.force_dim = 2
        theta = ca.cumsum(q)  # absolute link angles in the plane
        H = ca.SX.zeros(n, n)
        potential = ca.SX(0)
        joint_pos = ca.SX.zeros(2)
        for i in range(n):
            u = ca.vertcat(ca.cos(theta[i]), ca.sin(theta[i]))
            com = joint_pos + p.com_m[i] * u
            Jv = ca.jacobian(com, q)
            Jw = ca.DM.zeros(1, n)
            Jw[0, : i + 1] = 1.0
            H += p.mass_kg[i] * (Jv.T @ Jv) + p.inertia_kg_m2[i] * (Jw.T @ Jw)
            potential -= p.mass_kg[i] * ca.dot(ca.DM(p.gravity_m_s2), com)
            joint_pos = joint_pos + p.length_m[i] * u
        H = ca.simplify(0.5 * (H + H.T))
        self.H = H
        self.end_effector = joint_pos
        self.J = ca.jacobian(joint_pos, q)
        self.g = ca.gradient(potential, q)
        self._C = self._christoffel()
        self.c = self._C @ qd
        self.h = self.c + self.g

    def _build_urdf_body(self) -> None:
        """Eq 1's terms from the URDF, scaled by the mass and inertia factors (:mod:`design.model.urdf`)."""
        p = self.p
        assert p.body is not None and p.mass_scale is not None and p.inertia_scale is not None
        a, b = _scale(p.mass_scale), _scale(p.inertia_scale)
        self._scales = (a, b)
        terms = urdf_terms(p.body, self.q, self.qd, a, b)
        # 3 entries per contact site (the tool frame's origin first).
        self.force_dim = int(terms.contact_positions.shape[0])
        self.H = terms.H
        if any(p.body.armature_kg_m2):
            # Rotor inertia reflected through the gear: a constant diagonal term
            # (no Coriolis part, the rotor spins about the joint axis).
            self.H = self.H + ca.diag(ca.DM(list(p.body.armature_kg_m2)))
        self.g = terms.g
        self.h = terms.h
        self.c = self.h - self.g
        self.end_effector = terms.tool_position
        # Stacked over the contact sites: J^T f = sum over sites of J_c^T f_c.
        self.J = ca.jacobian(terms.contact_positions, self.q)
        self._C = None

    def accelerations(self, q: ca.SX, qd: ca.SX, torque: ca.SX) -> ca.SX:
        """``q'' = H(q)^-1 (torque - h(q, q'))`` of eq 1 at the given state.

        A URDF robot's by the articulated-body algorithm
        (:func:`design.model.recursion.forward_dynamics`, no mass matrix
        formed), a planar arm's by :func:`spd_solve` of its closed-form ``H``.
        """
        if self.p.body is not None:
            return forward_dynamics(self.p.body, q, qd, torque, *self._scales)
        H = ca.substitute(self.H, self.q, q)
        h = ca.substitute(ca.substitute(self.h, self.q, q), self.qd, qd)
        return spd_solve(H, torque - h)

    def accelerations_fun(self) -> ca.Function:
        """``(q, q', torque[, p]) -> q''`` of :meth:`accelerations` (``p``: a parametric model's vector)."""
        torque = ca.SX.sym("torque", self.n)
        return ca.Function("accelerations", [self.q, self.qd, torque, *self._extra],
                           [self.accelerations(self.q, self.qd, torque)],
                           ["q", "qd", "torque", *self._extra_names], ["qdd"])

    def _christoffel(self) -> ca.SX:
        """``C(q, q')`` from the Christoffel symbols of the first kind (Spong et al. 2006, sec. 7.3).

        ``C_kj = sum_i 1/2 (dH_kj/dq_i + dH_ki/dq_j - dH_ij/dq_k) q'_i``, so
        that ``H' - 2C`` is skew-symmetric.
        """
        n, q, qd, H = self.n, self.q, self.qd, self.H
        dH = [ca.jacobian(H[:, j], q) for j in range(n)]  # dH[j][k, i] = dH_kj/dq_i
        C = ca.SX.zeros(n, n)
        for k in range(n):
            for j in range(n):
                acc = ca.SX(0)
                for i in range(n):
                    acc += 0.5 * (dH[j][k, i] + dH[i][k, j] - dH[j][i, k]) * qd[i]
                C[k, j] = acc
        return C

    @property
    def C(self) -> ca.SX:  # noqa: N802 - the textbook's name
        """The Coriolis matrix (built on first use for a URDF robot: the bias torques do not need it)."""
        if self._C is None:
            self._C = self._christoffel()
        return self._C

    # -------------------------------------------------------------- friction
    def stribeck_level(self, v: ca.SX, tau_L: ca.SX) -> ca.SX:
        """g_i(v, tau_L) of eq 4 with the load dependence of eq 7."""
        p = self.p
        decay = ca.exp(-ca.fabs(v) / _const(p.qs))
        return _const(p.Fc) + _const(p.F_CL) * tau_L + (
            (_const(p.Fs) - _const(p.Fc)) + _const(p.F_SCL) * tau_L
        ) * decay

    def lugre(self, v: ca.SX, z: ca.SX, tau_L: ca.SX) -> tuple[ca.SX, ca.SX]:
        """Bristle rate z' and friction torque tau_F of eq 4."""
        p = self.p
        zdot = v - _const(p.sigma0) * ca.fabs(v) * z / self.stribeck_level(v, tau_L)
        tau_F = _const(p.sigma0) * z + _const(p.sigma1) * zdot + _const(p.Fv) * v
        return zdot, tau_F

    def static_friction(self, v: ca.SX) -> ca.SX:
        """tau_FSS(v) of eq 6 (load-free static part)."""
        p = self.p
        level = _const(p.Fc) + (_const(p.Fs) - _const(p.Fc)) * ca.exp(-ca.fabs(v) / _const(p.qs))
        return level * ca.sign(v) + _const(p.Fv) * v

    def load_gain(self, v: ca.SX) -> ca.SX:
        """Diagonal of F_L(v) of eq 8; zero at v = 0, odd in v."""
        p = self.p
        return (_const(p.F_CL) + _const(p.F_SCL) * ca.exp(-ca.fabs(v) / _const(p.qs))) * ca.sign(v)

    # -------------------------------------------------------------- functions
    def inertia_fun(self) -> ca.Function:
        """``H(q)``, eq 1."""
        return ca.Function("H", [self.q], [self.H], ["q"], ["H"])

    def inertia_derivative_fun(self) -> ca.Function:
        """``q -> (H, d vec(H)/dq)``: the mass matrix and its derivative (column-major ``vec``).

        Row ``i + n j`` of the derivative is ``dH_ij/dq`` (AD of the same expression).
        """
        return ca.Function("inertia_derivative", [self.q], [self.H, ca.jacobian(ca.vec(self.H), self.q)],
                           ["q"], ["H", "dH_dq"])

    def coriolis_fun(self) -> ca.Function:
        """``C(q, q')`` from the Christoffel symbols, so that ``H' - 2C`` is skew."""
        return ca.Function("C", [self.q, self.qd], [self.C], ["q", "qd"], ["C"])

    def gravity_fun(self) -> ca.Function:
        """``g(q)``, the gradient of the potential energy."""
        return ca.Function("g", [self.q], [self.g], ["q"], ["g"])

    def bias_fun(self) -> ca.Function:
        """``h(q, q') = C(q, q') q' + g(q)``, eq 1."""
        return ca.Function("h", [self.q, self.qd], [self.h], ["q", "qd"], ["h"])

    def jacobian_fun(self) -> ca.Function:
        """End-effector position Jacobian ``J(q)``: 2 x n in the plane, 3 x n for a URDF's tool frame."""
        return ca.Function("J", [self.q], [self.J], ["q"], ["J"])

    def contact_load_fun(self) -> ca.Function:
        """``(q, q', f) -> (J(q)^T f, F_L(q'))``: a contact force's joint torques and eq 8's gain.

        What an observer that estimates ``tau_L`` through ``F_L`` makes of the
        force is ``-(J^T f)_i / F_L,i`` (see :mod:`design.assembly.contact`).
        """
        f = ca.SX.sym("f", self.force_dim)
        return ca.Function("contact_load", [self.q, self.qd, f],
                           [ca.mtimes(self.J.T, f), self.load_gain(self.qd)],
                           ["q", "qd", "f"], ["torque", "F_L"])

    def lugre_fun(self) -> ca.Function:
        """``(v, z, tau_L) -> (z', tau_F)``, eqs 4 and 7."""
        v, z, tl = (ca.SX.sym(s, self.n) for s in ("v", "z", "tau_L"))
        zdot, tau_F = self.lugre(v, z, tl)
        return ca.Function(
            "lugre", [v, z, tl, *self._extra], [zdot, tau_F],
            ["v", "z", "tau_L", *self._extra_names], ["zdot", "tau_F"],
        )

    def static_friction_fun(self) -> ca.Function:
        """``tau_FSS(v)``, eq 6."""
        v = ca.SX.sym("v", self.n)
        return ca.Function("tau_FSS", [v], [self.static_friction(v)], ["v"], ["tau_FSS"])

    def steady_friction_fun(self) -> ca.Function:
        """``tau_FSS(v) + F_L(v) tau_L``: the Stribeck curve under load, eqs 7-8."""
        v, tl = ca.SX.sym("v", self.n), ca.SX.sym("tau_L", self.n)
        out = self.static_friction(v) + self.load_gain(v) * tl
        return ca.Function("tau_FSS_L", [v, tl], [out], ["v", "tau_L"], ["tau_F"])

    def load_gain_fun(self) -> ca.Function:
        """Diagonal of ``F_L(v)``, eq 8."""
        v = ca.SX.sym("v", self.n)
        return ca.Function("F_L", [v], [self.load_gain(v)], ["v"], ["F_L"])

    def forward_dynamics_fun(self) -> ca.Function:
        """``(q, q', z, tau, tau_L, f) -> (q'', z')`` of the plant, eqs 1 and 4."""
        n = self.n
        z, tau, tl = (ca.SX.sym(s, n) for s in ("z", "tau", "tau_L"))
        f = ca.SX.sym("f", self.force_dim)
        zdot, tau_F = self.lugre(self.qd, z, tl)
        qdd = ca.solve(self.H, tau + self.J.T @ f - self.h - tau_F)
        return ca.Function(
            "forward_dynamics",
            [self.q, self.qd, z, tau, tl, f],
            [qdd, zdot],
            ["q", "qd", "z", "tau", "tau_L", "f"],
            ["qdd", "zdot"],
        )

    def closed_loop_fun(self) -> ca.Function:
        """Eq 9: ``q'' = q''_d + tau_PID - H^-1 (F_L tau_L + tau_FD + d_r)``."""
        n = self.n
        qdd_d, tpid, tl, tfd, dr = (ca.SX.sym(s, n) for s in ("qdd_d", "tau_pid", "tau_L", "tau_FD", "d_r"))
        FL = ca.diag(self.load_gain(self.qd))
        qdd = qdd_d + tpid - ca.solve(self.H, FL @ tl + tfd + dr)
        return ca.Function(
            "closed_loop",
            [self.q, self.qd, qdd_d, tpid, tl, tfd, dr],
            [qdd],
            ["q", "qd", "qdd_d", "tau_pid", "tau_L", "tau_FD", "d_r"],
            ["qdd"],
        )

    def controller_terms_fun(self) -> ca.Function:
        """Model terms a computed-torque controller evaluates each sample.

        ``(q, q') -> (H, c, g, tau_FSS, F_L, c_T)`` with ``c = C(q, q') q'``
        and ``c_T = C(q, q')^T q'`` (for the momentum observer).
        """
        return ca.Function(
            "controller_terms",
            [self.q, self.qd],
            ca.cse([self.H, self.c, self.g, self.static_friction(self.qd), self.load_gain(self.qd),
                    self.c_transposed]),
            ["q", "qd"],
            ["H", "c", "g", "tau_FSS", "F_L", "c_T"],
        )

    # ------------------------------------------------------------- integrator
    def plant_substep_fun(self, h: float, *, contact: bool = True) -> ca.Function:
        """One plant step of length ``h`` with the torque held (second order).

        ``contact=False`` drops the contact forces' ``J^T f`` (the input ``f``
        stays, unread): the same step where ``f = 0``, without evaluating the
        contact Jacobians.

        Explicit midpoint for the rigid body, and for the stiff bristle state
        the exact solution of eq 4 at the frozen midpoint velocity ``v_m``:
        with ``lam = sigma0 |v_m| / g`` and ``z_ss = g sgn(v_m) / sigma0``,

        .. math::

            z_{k+1} = z_{ss} + (z_k - z_{ss}) e^{-\\lambda h}.

        The rigid-body update uses the *average* friction over the step,
        ``sigma0 zbar + sigma1 (z_{k+1} - z_k)/h + Fv v_m`` with
        ``zbar = z_ss + (z_k - z_ss)(1 - e^{-lam h})/(lam h)``, which is exact
        for frozen velocity however stiff the bristles are (``lam h`` >> 1).
        """
        n, p = self.n, self.p
        x = ca.SX.sym("x", 3 * n)
        tau, tl = ca.SX.sym("tau", n), ca.SX.sym("tau_L", n)
        f = ca.SX.sym("f", self.force_dim)
        q, v, z = x[:n], x[n : 2 * n], x[2 * n :]

        def applied(qq: ca.SX) -> ca.SX:
            """The applied torque tau + J^T f at qq."""
            return tau + ca.substitute(self.J, self.q, qq).T @ f if contact else tau

        _, F0 = self.lugre(v, z, tl)
        a0 = self.accelerations(q, v, applied(q) - F0)
        q_m = q + 0.5 * h * v
        v_m = v + 0.5 * h * a0
        g_level = self.stribeck_level(v_m, tl)
        sigma0 = _const(p.sigma0)
        lam_h = sigma0 * ca.fabs(v_m) / g_level * h
        z_ss = g_level * ca.sign(v_m) / sigma0
        z_next = z_ss + (z - z_ss) * ca.exp(-lam_h)
        z_bar = z_ss + (z - z_ss) * _phi1(lam_h)
        friction = sigma0 * z_bar + _const(p.sigma1) * (z_next - z) / h + _const(p.Fv) * v_m
        a_m = self.accelerations(q_m, v_m, applied(q_m) - friction)
        # Merged common subexpressions (the two rigid-body evaluations share
        # kinematics): fewer operations, the same values.
        x_next = ca.cse(ca.vertcat(q + h * v_m, v + h * a_m, z_next))
        return ca.Function(
            "plant_substep", [x, tau, tl, f, *self._extra], [x_next],
            ["x", "tau", "tau_L", "f", *self._extra_names], ["x_next"],
        )

    def plant_sample_fun(self, sample_time: float, substeps: int, *, contact: bool = True
                         ) -> ca.Function:
        """``substeps`` plant steps over one controller sample (ZOH inputs).

        Returns ``(x_next, tau_F)``, ``tau_F`` being the friction torque at the
        start of the sample (for logging).  A parametric model takes its
        parameter vector ``p`` as a fifth input.  ``contact=False`` gives
        ``plant_sample_free``, the sample without contact forces (see
        :meth:`plant_substep_fun`).
        """
        n = self.n
        step = self.plant_substep_fun(sample_time / substeps, contact=contact)
        x = ca.MX.sym("x", 3 * n)
        tau, tl = ca.MX.sym("tau", n), ca.MX.sym("tau_L", n)
        f = ca.MX.sym("f", self.force_dim)
        extra = [ca.MX.sym("p", e.numel()) for e in self._extra]
        folded = step.fold(substeps)
        x_next = folded(
            x, ca.repmat(tau, 1, substeps), ca.repmat(tl, 1, substeps), ca.repmat(f, 1, substeps),
            *[ca.repmat(e, 1, substeps) for e in extra],
        )
        _, tau_F = self.lugre_fun()(x[n : 2 * n], x[2 * n :], tl, *extra)
        return ca.Function(
            "plant_sample" if contact else "plant_sample_free",
            [x, tau, tl, f, *extra],
            [x_next, tau_F],
            ["x", "tau", "tau_L", "f", *self._extra_names],
            ["x_next", "tau_F"],
        )

    @staticmethod
    def parametric(base: ArmParameters) -> ArmModel:
        """The model with the :data:`PLANT_PARAMETERS` as a symbolic input ``p``.

        Its :meth:`plant_sample_fun` then serves every draw of a Monte Carlo
        campaign from one compiled function.
        """
        p_sym = ca.SX.sym("p", parameter_vector(base).size)
        return ArmModel(with_parameter_vector(base, p_sym), parameter_input=p_sym)

    def lpv_fun(self) -> ca.Function:
        """The augmented model of eq 11: ``(q, q') -> (A, B, C)``.

        ``x = (q, q', tau_L)``, ``A = [[0, I, 0], [0, 0, -H(q)^-1 F_L(q')],
        [0, 0, 0]]``, ``B = [0; I; 0]``, ``C = [[I, 0, 0], [0, I, 0]]``, with
        ``u = q''_d + tau_PID`` and ``y = (q, q')``.
        """
        n = self.n
        eye, zero = ca.DM.eye(n), ca.DM.zeros(n, n)
        coupling = -ca.solve(self.H, ca.diag(self.load_gain(self.qd)))
        A = ca.vertcat(
            ca.horzcat(zero, eye, zero),
            ca.horzcat(zero, zero, coupling),
            ca.horzcat(zero, zero, zero),
        )
        B = ca.DM(np.vstack([np.zeros((n, n)), np.eye(n), np.zeros((n, n))]))
        C = ca.DM(np.hstack([np.eye(2 * n), np.zeros((2 * n, n))]))
        return ca.Function("lpv", [self.q, self.qd], [A, B, C], ["q", "qd"], ["A", "B", "C"])

    def cosine_terms(self) -> tuple[tuple[int, ...], ...]:
        """Joint sets ``S_m`` of the angles ``psi_m = sum_{j in S_m} q_j`` that ``H`` depends on.

        In a planar arm the entry ``H_ab`` couples links ``a`` and ``b`` through
        ``cos(theta_a - theta_b)``, the cosine of the sum of the relative
        angles between them (Spong et al. 2006, sec. 7.4): for two links
        ``{q2}``, for three ``{q2}, {q3}, {q2 + q3}``.  0-based joint indices,
        single angles first.
        """
        n = self.n
        spans = [tuple(range(a, b + 1)) for a in range(1, n) for b in range(a, n)]
        return tuple(sorted(spans, key=lambda s: (len(s), s)))

    def inertia_cosine_terms(self) -> tuple[np.ndarray, np.ndarray]:
        """``H(q) = H_0 + sum_m cos(psi_m) H_m`` over :meth:`cosine_terms`.

        Read off numerically: ``H`` at configurations of multiples of ``pi/2``
        (where the cosines are exactly 0 or +-1), as many as there are
        unknown matrices, solved as a linear system, then checked at random
        configurations (``H`` is affine in the cosines, so the fit is exact
        to rounding).  For two links this is ``H_0 = H(pi/2)``,
        ``H_1 = H(0) - H_0``.

        Returns
        -------
        H0:
            ``(n, n)``.
        terms:
            ``(M, n, n)``, one matrix per cosine term.

        Raises
        ------
        ValueError
            If ``H`` is not affine in the cosines (a non-planar arm).
        """
        n = self.n
        H = self.inertia_fun()
        spans = self.cosine_terms()
        exact_cos = (1.0, 0.0, -1.0, 0.0)  # cos(k pi/2)

        def features(quarters: tuple[int, ...]) -> np.ndarray:
            return np.array([1.0] + [exact_cos[sum(quarters[j - 1] for j in s) % 4] for s in spans])

        rows: list[np.ndarray] = []
        configs: list[tuple[int, ...]] = []
        for quarters in itertools.product((1, 0, 2), repeat=n - 1):
            candidate = rows + [features(quarters)]
            if np.linalg.matrix_rank(np.array(candidate)) == len(candidate):
                rows, configs = candidate, configs + [quarters]
            if len(rows) == len(spans) + 1:
                break
        Y = np.array([np.array(H([0.0, *[0.5 * np.pi * k for k in c]])).ravel() for c in configs])
        coef = np.linalg.solve(np.array(rows), Y).reshape(len(spans) + 1, n, n)
        rng = np.random.default_rng(0)
        for q in rng.uniform(-np.pi, np.pi, size=(8, n)):
            cosines = [np.cos(sum(q[j] for j in s)) for s in spans]
            fit = coef[0] + np.tensordot(np.array(cosines), coef[1:], axes=1)
            err = np.abs(np.array(H(q)) - fit).max()
            if err > 1e-9 * (1 + np.abs(coef[0]).max()):
                raise ValueError(f"H(q) is not affine in the cosines of the relative angles (error {err:.3g})")
        return coef[0], coef[1:]

    def ode_rhs(self) -> tuple[ca.SX, ca.SX, ca.SX]:
        """``(x, p, x')`` of the plant for an ODE integrator; ``p = [tau, tau_L, f]``."""
        n = self.n
        z, tau, tl = (ca.SX.sym(s, n) for s in ("z", "tau", "tau_L"))
        f = ca.SX.sym("f", self.force_dim)
        zdot, tau_F = self.lugre(self.qd, z, tl)
        qdd = ca.solve(self.H, tau + self.J.T @ f - self.h - tau_F)
        x = ca.vertcat(self.q, self.qd, z)
        return x, ca.vertcat(tau, tl, f), ca.vertcat(self.qd, qdd, zdot)
