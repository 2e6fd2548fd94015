"""Tests of the symbolic arm model (design.model) and its compiled form (design.native).

Every quantity is checked against a reference computed by another route:
closed forms from Spong, Hutchinson and Vidyasagar, finite differences,
automatic differentiation of the kinetic energy, independent numerical
integration (CVODES), or the numpy runtime (observers.LoadGain).
"""

from __future__ import annotations

import math
import os

import casadi as ca
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from design.model.arm import ArmModel, ArmParameters, model_parameters, true_parameters
from design.model.native import SymbolicFunction, numeric_functions
from design.spec import MismatchSpec, load_spec
from observers import LoadGain
from sim.native import NativeFunction

EPS = np.finfo(float).eps

# A deliberately non-symmetric planar elbow arm (every per-link value differs).
L2 = np.array([1.3, 0.8])
LC2 = np.array([0.55, 0.35])
M2 = np.array([7.0, 3.2])
I2 = np.array([1.4, 0.45])
G0 = 9.81


def make_params(length, com, mass, inertia, gravity=(0.0, 0.0), friction=None) -> ArmParameters:
    """ArmParameters with the paper's joint-1 friction on every joint unless given."""
    n = len(length)
    fr = {
        "sigma0": 1.0e5,
        "sigma1": 300.0,
        "Fv": 1.5,
        "Fc": 3.0,
        "Fs": 4.0,
        "qs": 0.02,
        "F_CL": 0.15,
        "F_SCL": 0.05,
    }
    if friction:
        fr.update(friction)
    return ArmParameters(
        length_m=np.asarray(length, dtype=float),
        com_m=np.asarray(com, dtype=float),
        mass_kg=np.asarray(mass, dtype=float),
        inertia_kg_m2=np.asarray(inertia, dtype=float),
        gravity_m_s2=np.asarray(gravity, dtype=float),
        **{k: np.broadcast_to(np.asarray(v, dtype=float), (n,)).copy() for k, v in fr.items()},
    )


def ev(fun: ca.Function, *args) -> list[np.ndarray]:
    """Evaluate a CasADi function numerically; column vectors come back 1-D."""
    out = fun(*[ca.DM(np.asarray(a, dtype=float)) for a in args])
    if not isinstance(out, (list, tuple)):
        out = [out]
    res = []
    for o in out:
        a = np.array(ca.DM(o).full())
        res.append(a.ravel() if a.shape[1] == 1 else a)
    return res


def forward_kinematics(params: ArmParameters, q: np.ndarray) -> np.ndarray:
    theta = np.cumsum(q)
    return np.array(
        [np.sum(params.length_m * np.cos(theta)), np.sum(params.length_m * np.sin(theta))]
    )


@pytest.fixture(scope="module")
def spec_h():
    return load_spec(example="paper-2dof")


@pytest.fixture(scope="module")
def spec_v():
    return load_spec(example="paper-2dof-vertical-mass")


@pytest.fixture(scope="module")
def elbow():
    return ArmModel(make_params(L2, LC2, M2, I2))


@pytest.fixture(scope="module")
def elbow_vertical():
    return ArmModel(make_params(L2, LC2, M2, I2, gravity=(0.0, -G0)))


@pytest.fixture(scope="module")
def paper_model(spec_h):
    return ArmModel(true_parameters(spec_h))


# --------------------------------------------------------------- rigid body: closed forms
def test_inertia_matches_spong_planar_elbow(elbow):
    """H(q) against the planar elbow manipulator of Spong, Hutchinson, Vidyasagar,
    *Robot Modeling and Control*, Wiley 2006, sec. 7.4.2:
    d11 = m1 lc1^2 + m2 (l1^2 + lc2^2 + 2 l1 lc2 cos q2) + I1 + I2,
    d12 = d21 = m2 (lc2^2 + l1 lc2 cos q2) + I2, d22 = m2 lc2^2 + I2.
    """
    (l1, _), (lc1, lc2), (m1, m2), (i1, i2) = L2, LC2, M2, I2
    Hf = elbow.inertia_fun()
    rng = np.random.default_rng(11)
    for q in rng.uniform(-np.pi, np.pi, size=(50, 2)):
        c2 = math.cos(q[1])
        d11 = m1 * lc1**2 + m2 * (l1**2 + lc2**2 + 2 * l1 * lc2 * c2) + i1 + i2
        d12 = m2 * (lc2**2 + l1 * lc2 * c2) + i2
        d22 = m2 * lc2**2 + i2
        ref = np.array([[d11, d12], [d12, d22]])
        (H,) = ev(Hf, q)
        # rtol 1e-12: both are a handful of floating-point operations (error
        # ~1e-15); the floor 1e-12 * |H| covers d12, which changes sign with q2
        # for these parameters.
        np.testing.assert_allclose(H, ref, rtol=1e-12, atol=1e-12 * np.abs(ref).max())
    # H does not depend on q1 (rotation of the whole arm).
    (Ha,) = ev(Hf, [0.3, 0.7])
    (Hb,) = ev(Hf, [-2.1, 0.7])
    np.testing.assert_allclose(Ha, Hb, rtol=1e-13)  # roundoff of sin^2+cos^2 only


def test_gravity_matches_spong_planar_elbow(elbow_vertical, spec_v, spec_h):
    """g(q) in a vertical plane, gravity along -y (Spong et al. 2006, sec. 7.4.2):
    g1 = (m1 lc1 + m2 l1) g cos q1 + m2 lc2 g cos(q1+q2), g2 = m2 lc2 g cos(q1+q2).
    """
    (l1, _), (lc1, lc2), (m1, m2) = L2, LC2, M2
    gf = elbow_vertical.gravity_fun()
    scale = ((m1 * lc1 + m2 * l1) + m2 * lc2) * G0
    rng = np.random.default_rng(12)
    for q in rng.uniform(-np.pi, np.pi, size=(50, 2)):
        c12 = math.cos(q[0] + q[1])
        ref = np.array(
            [(m1 * lc1 + m2 * l1) * G0 * math.cos(q[0]) + m2 * lc2 * G0 * c12, m2 * lc2 * G0 * c12]
        )
        (g,) = ev(gf, q)
        # rtol 1e-12 on a few flops; floor 1e-12 * max|g| since g_i crosses zero.
        np.testing.assert_allclose(g, ref, rtol=1e-12, atol=1e-12 * scale)

    # The paper's arm (l = 1, lc = 0.5, m = 5): stretched along +x the joints
    # carry (5*0.5 + 5*1 + 5*0.5) * 9.81 = 98.1 Nm and 5*0.5*9.81 = 24.525 Nm;
    # hanging straight down (q1 = -pi/2, q2 = 0) they carry nothing.
    gv = ArmModel(true_parameters(spec_v)).gravity_fun()
    np.testing.assert_allclose(ev(gv, [0.0, 0.0])[0], [98.1, 24.525], rtol=1e-14)
    np.testing.assert_allclose(ev(gv, [-np.pi / 2, 0.0])[0], [0.0, 0.0], atol=1e-13)
    # Horizontal plane: gravity does no work, g is exactly zero.
    gh = ArmModel(true_parameters(spec_h)).gravity_fun()
    for q in rng.uniform(-np.pi, np.pi, size=(5, 2)):
        assert np.all(ev(gh, q)[0] == 0.0)


def test_coriolis_matches_spong_planar_elbow(elbow):
    """C(q, q') and C q' against Spong et al. 2006, sec. 7.4.2, h = -m2 l1 lc2 sin q2:
    (C q')_1 = h q2' q1' + h (q1' + q2') q2', (C q')_2 = -h q1'^2, and the
    Christoffel-symbol matrix C = [[h q2', h (q1' + q2')], [-h q1', 0]].
    """
    l1, lc2, m2 = L2[0], LC2[1], M2[1]
    Cf = elbow.coriolis_fun()
    terms = elbow.controller_terms_fun()
    rng = np.random.default_rng(13)
    for _ in range(50):
        q = rng.uniform(-np.pi, np.pi, 2)
        qd = rng.uniform(-5, 5, 2)
        h = -m2 * l1 * lc2 * math.sin(q[1])
        ref_vec = np.array([h * qd[1] * qd[0] + h * (qd[0] + qd[1]) * qd[1], -h * qd[0] ** 2])
        ref_mat = np.array([[h * qd[1], h * (qd[0] + qd[1])], [-h * qd[0], 0.0]])
        (C,) = ev(Cf, q, qd)
        c = ev(terms, q, qd)[1]
        # rtol 1e-12 (a few flops); floor 1e-12 * |m2 l1 lc2| (1 + |q'|)^2 for
        # entries that vanish or cancel.
        floor = 1e-12 * m2 * l1 * lc2 * (1 + np.abs(qd).max()) ** 2
        np.testing.assert_allclose(C, ref_mat, rtol=1e-12, atol=floor)
        np.testing.assert_allclose(c, ref_vec, rtol=1e-12, atol=floor)


# ------------------------------------------------------------ rigid body: properties
@st.composite
def arm_and_state(draw):
    n = draw(st.sampled_from([2, 3]))
    pos = lambda lo, hi: st.floats(lo, hi, allow_nan=False, allow_infinity=False)  # noqa: E731
    length = [draw(pos(0.2, 2.0)) for _ in range(n)]
    com = [draw(pos(0.05, 1.0)) * lk for lk in length]
    mass = [draw(pos(0.1, 10.0)) for _ in range(n)]
    inertia = [draw(pos(0.01, 3.0)) for _ in range(n)]
    q = np.array([draw(pos(-np.pi, np.pi)) for _ in range(n)])
    qd = np.array([draw(pos(-5.0, 5.0)) for _ in range(n)])
    return make_params(length, com, mass, inertia), q, qd


PROPERTY = settings(
    max_examples=100,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.too_slow],
)


@PROPERTY
@given(arm_and_state())
def test_inertia_symmetric_positive_definite(case):
    params, q, _ = case
    n = params.n
    (H,) = ev(ArmModel(params).inertia_fun(), q)
    # Symmetry to 1e-12 relative (the model symmetrises H; only roundoff left).
    assert np.abs(H - H.T).max() <= 1e-12 * np.abs(H).max()
    # H >= sum_i I_i w_i w_i^T with w_i = (1, .., 1, 0, .., 0) (i ones): the
    # rotational kinetic energy alone.  Its smallest eigenvalue is a strictly
    # positive lower bound; 1e-9 relative slack for the eigen-solver.
    W = np.zeros((n, n))
    for i in range(n):
        w = np.zeros(n)
        w[: i + 1] = 1.0
        W += params.inertia_kg_m2[i] * np.outer(w, w)
    lam_min = np.linalg.eigvalsh(0.5 * (H + H.T)).min()
    bound = np.linalg.eigvalsh(W).min()
    assert bound > 0
    assert lam_min >= bound * (1 - 1e-9)


@PROPERTY
@given(arm_and_state())
def test_hdot_minus_2c_is_skew(case):
    params, q, qd = case
    n = params.n
    model = ArmModel(params)
    Hf, Cf = model.inertia_fun(), model.coriolis_fun()
    delta = 1e-5
    Hdot = np.zeros((n, n))
    for i in range(n):
        e = np.zeros(n)
        e[i] = delta
        Hdot += (ev(Hf, q + e)[0] - ev(Hf, q - e)[0]) / (2 * delta) * qd[i]
    (C,) = ev(Cf, q, qd)
    N = Hdot - 2 * C
    scale = np.abs(ev(Hf, q)[0]).max() * (1 + np.abs(qd).max())
    # Central differences with step 1e-5: truncation ~delta^2 |H'''| ~ 1e-10 |H|,
    # roundoff ~eps |H| / delta ~ 1e-11 |H|; 1e-6 relative leaves a wide margin,
    # while a wrong Christoffel term would be of order |H| |q'|.
    assert np.abs(N + N.T).max() <= 1e-6 * scale


@PROPERTY
@given(arm_and_state())
def test_coriolis_equals_lagrange_by_automatic_differentiation(case):
    params, q, qd = case
    n = params.n
    model = ArmModel(params)
    # Second route: T = 1/2 q'^T H(q) q', and C q' = d/dt(dT/dq') - dT/dq
    # without the H q'' term, i.e. (d^2 T / dq' dq) q' - dT/dq.
    qs, qds = ca.SX.sym("q", n), ca.SX.sym("qd", n)
    Hs = model.inertia_fun()(qs)
    T = 0.5 * ca.dot(qds, Hs @ qds)
    c_lag = ca.jacobian(ca.gradient(T, qds), qs) @ qds - ca.gradient(T, qs)
    (ref,) = ev(ca.Function("c_lagrange", [qs, qds], [c_lag]), q, qd)
    c = ev(model.controller_terms_fun(), q, qd)[1]
    (C,) = ev(model.coriolis_fun(), q, qd)
    # Both routes are exact derivatives of the same H; they differ by roundoff
    # only, ~n^2 eps |H| |q'|^2: 1e-11 of that scale.
    scale = np.abs(ev(model.inertia_fun(), q)[0]).max() * (1 + np.abs(qd).max()) ** 2
    np.testing.assert_allclose(c, ref, rtol=0, atol=1e-11 * scale)
    np.testing.assert_allclose(C @ qd, ref, rtol=0, atol=1e-11 * scale)


@PROPERTY
@given(arm_and_state())
def test_coriolis_transposed_is_the_kinetic_energy_gradient(case):
    """The momentum observer's C^T q' (p' = tau + C^T q' - g + tau_ext): the
    controller's term against C^T q' with C from the Christoffel symbols, and
    against 1/2 q'^T (dH/dq_k) q' by central differences of H (a numeric route)."""
    params, q, qd = case
    n = params.n
    model = ArmModel(params)
    c_t = ev(model.controller_terms_fun(), q, qd)[5]
    (C,) = ev(model.coriolis_fun(), q, qd)
    Hf = model.inertia_fun()
    delta = 1e-5
    fd = np.zeros(n)
    for k in range(n):
        e = np.zeros(n)
        e[k] = delta
        dH = (ev(Hf, q + e)[0] - ev(Hf, q - e)[0]) / (2 * delta)
        fd[k] = 0.5 * qd @ dH @ qd
    scale = np.abs(ev(Hf, q)[0]).max() * (1 + np.abs(qd).max()) ** 2
    np.testing.assert_allclose(c_t, C.T @ qd, rtol=0, atol=1e-11 * scale)
    # Truncation ~delta^2 |H'''| and roundoff ~eps |H| / delta: 1e-6 of the scale.
    np.testing.assert_allclose(c_t, fd, rtol=0, atol=1e-6 * scale)


# ----------------------------------------------------------------------- Jacobian
@pytest.mark.parametrize("n", [1, 2, 3, 4])
def test_jacobian_against_finite_differences(n):
    rng = np.random.default_rng(20 + n)
    params = make_params(
        rng.uniform(0.3, 1.5, n), rng.uniform(0.1, 0.5, n), rng.uniform(1, 5, n), rng.uniform(0.1, 1, n)
    )
    model = ArmModel(params)
    Jf = model.jacobian_fun()
    delta = 1e-6
    for q in rng.uniform(-np.pi, np.pi, size=(20, n)):
        ref = np.zeros((2, n))
        for i in range(n):
            e = np.zeros(n)
            e[i] = delta
            ref[:, i] = (forward_kinematics(params, q + e) - forward_kinematics(params, q - e)) / (
                2 * delta
            )
        (J,) = ev(Jf, q)
        J = J.reshape(2, n)
        # Step 1e-6: truncation ~delta^2 sum(l) ~ 1e-12, roundoff ~eps sum(l)/delta
        # ~ 1e-9; 1e-8 absolute (link lengths ~1 m).
        np.testing.assert_allclose(J, ref, rtol=0, atol=1e-8)


def test_jacobian_two_link_closed_form(elbow):
    """J = [[-l1 s1 - l2 s12, -l2 s12], [l1 c1 + l2 c12, l2 c12]] (Spong et al. 2006)."""
    l1, l2 = L2
    Jf = elbow.jacobian_fun()
    rng = np.random.default_rng(21)
    for q in rng.uniform(-np.pi, np.pi, size=(50, 2)):
        s1, c1 = math.sin(q[0]), math.cos(q[0])
        s12, c12 = math.sin(q[0] + q[1]), math.cos(q[0] + q[1])
        ref = np.array([[-l1 * s1 - l2 * s12, -l2 * s12], [l1 * c1 + l2 * c12, l2 * c12]])
        (J,) = ev(Jf, q)
        # rtol 1e-12 (a few flops); floor 1e-12 * (l1 + l2) where entries cross zero.
        np.testing.assert_allclose(J, ref, rtol=1e-12, atol=1e-12 * (l1 + l2))


# ----------------------------------------------------------------------- friction
V_GRID = np.array([1e-5, 1e-4, 1e-3, 5e-3, 0.02, 0.05, 0.2, 1.0, 5.0, 20.0])
TL_GRID = np.array([0.0, 5.0, 20.0, 60.0])


def _stribeck_reference(p: ArmParameters, v: np.ndarray, tl: np.ndarray) -> np.ndarray:
    """g(v, tau_L) of eq 7, written out with numpy."""
    return p.Fc + p.F_CL * tl + (p.Fs - p.Fc + p.F_SCL * tl) * np.exp(-np.abs(v) / p.qs)


def test_lugre_steady_state_is_the_loaded_stribeck_curve(paper_model):
    p = paper_model.p
    lugre = paper_model.lugre_fun()
    steady = paper_model.steady_friction_fun()
    tfss = paper_model.static_friction_fun()
    fl = paper_model.load_gain_fun()
    for sgn in (1.0, -1.0):
        for vv in V_GRID:
            for tt in TL_GRID:
                v = np.full(2, sgn * vv)
                tl = np.full(2, tt)
                g = _stribeck_reference(p, v, tl)
                z_ss = g * np.sign(v) / p.sigma0
                zdot, tau_F = ev(lugre, v, z_ss, tl)
                # z' = v (1 - sigma0 z_ss / g): a few roundings of |v|.
                np.testing.assert_allclose(zdot, 0.0, atol=8 * EPS * vv)
                ref = g * np.sign(v) + p.Fv * v
                (ts,) = ev(steady, v, tl)
                # Tolerance 1e-9 Nm (values are 2-100 Nm; observed ~1e-14).
                np.testing.assert_allclose(tau_F, ref, rtol=0, atol=1e-9)
                np.testing.assert_allclose(ts, ref, rtol=0, atol=1e-9)
                # The split of eq 8: tau_FSS(v) + F_L(v) tau_L.
                split = ev(tfss, v)[0] + ev(fl, v)[0] * tl
                np.testing.assert_allclose(split, ref, rtol=0, atol=1e-9)


def test_lugre_relaxes_to_the_stribeck_curve_at_constant_velocity(paper_model):
    """Integrate only the bristle ODE at frozen v from z = 0 until steady state."""
    p = paper_model.p
    lugre = paper_model.lugre_fun()
    steady = paper_model.steady_friction_fun()
    # y = sigma0 z (Nm), in scaled time s = t / t_end:
    # y' = t_end sigma0 (v - |v| y / g); parameters (v, g, t_end) per run.
    y, prm = ca.SX.sym("y"), ca.SX.sym("prm", 3)
    v_, g_, tend = prm[0], prm[1], prm[2]
    s0 = float(p.sigma0[0])
    assert np.all(p.sigma0 == s0)
    ode = tend * s0 * (v_ - ca.fabs(v_) * y / g_)
    integ = ca.integrator(
        "bristle", "cvodes", {"x": y, "p": prm, "ode": ode}, 0.0, 1.0,
        {"reltol": 1e-13, "abstol": 1e-14, "max_num_steps": 100000},
    )
    for sgn in (1.0, -1.0):
        for vv in V_GRID:
            for tt in TL_GRID:
                v = np.full(2, sgn * vv)
                tl = np.full(2, tt)
                g = _stribeck_reference(p, v, tl)
                z_end = np.zeros(2)
                for j in range(2):
                    rate = s0 * vv / g[j]  # bristle relaxation rate, 1/s
                    # 45 time constants: the initial offset decays by e^-45 ~ 3e-20.
                    yf = integ(x0=0.0, p=[v[j], g[j], 45.0 / rate])["xf"]
                    z_end[j] = float(yf) / s0
                zdot, tau_F = ev(lugre, v, z_end, tl)
                (ts,) = ev(steady, v, tl)
                err = np.abs(tau_F - ts).max()
                # 1e-9 Nm: CVODES at reltol 1e-13 leaves |dy| ~ 1e-13 g (observed
                # |dz / z| <= 7e-14); tau_F sees dy once through sigma0 z and
                # amplified by sigma1 |v| / g (<= 3e3 at 20 rad/s) through
                # sigma1 z'; observed worst 1.1e-10 Nm.
                assert err <= 1e-9, (v, tl, tau_F, ts)
                # z itself: 1e-12 relative (observed 7e-14).
                np.testing.assert_allclose(z_end, g * np.sign(v) / p.sigma0, rtol=1e-12)


def test_load_gain_casadi_matches_numpy_runtime(spec_h, spec_v):
    v = np.concatenate([-V_GRID[::-1], [0.0], V_GRID, [0.01999, 0.02, 0.02001, 0.7, 3.0]])
    for spec in (spec_h, spec_v):
        for p in (true_parameters(spec), model_parameters(spec)):
            fl = ArmModel(p).load_gain_fun()
            rt = LoadGain(p.F_CL, p.F_SCL, p.qs)
            got = np.array([ev(fl, [x, x])[0] for x in v])
            ref = np.array([rt(np.array([x, x])) for x in v])
            # 1e-15 relative: the two differ only in exp(-|v|/qs) versus
            # exp(|v| * (-1/qs)), a last-bit difference in the exponent.
            np.testing.assert_allclose(got, ref, rtol=1e-15, atol=0)
            # Closed form of eq 8 at two points: zero at rest, F_CL + F_SCL/e at v = qs.
            assert np.all(got[v == 0.0] == 0.0)
            at_qs = np.array(ev(fl, p.qs)[0])
            np.testing.assert_allclose(at_qs, p.F_CL + p.F_SCL * math.exp(-1.0), rtol=1e-15)
            np.testing.assert_allclose(
                np.array(ev(fl, -p.qs)[0]), -(p.F_CL + p.F_SCL * math.exp(-1.0)), rtol=1e-15
            )


# ----------------------------------------------------------------------- eq 9
@pytest.mark.parametrize("example", ["paper-2dof", "paper-2dof-vertical-mass"])
def test_closed_loop_eq9_matches_forward_dynamics_under_exact_computed_torque(example):
    model = ArmModel(true_parameters(load_spec(example=example)))
    p = model.p
    terms = model.controller_terms_fun()
    fd = model.forward_dynamics_fun()
    cl = model.closed_loop_fun()
    lugre = model.lugre_fun()
    rng = np.random.default_rng(9)
    for _ in range(40):
        q = rng.uniform(-np.pi, np.pi, 2)
        qd = rng.uniform(-2, 2, 2)
        tl = rng.uniform(0, 60, 2)
        zmax = (p.Fs + p.F_SCL * tl) / p.sigma0
        z = rng.uniform(-1, 1, 2) * zmax
        qdd_d = rng.uniform(-5, 5, 2)
        tpid = rng.uniform(-10, 10, 2)
        H, c, g, tfss, FL, _ = ev(terms, q, qd)
        tau = H @ (qdd_d + tpid) + c + g + tfss  # eq 2 with the exact model
        qdd_plant, _ = ev(fd, q, qd, z, tau, tl, np.zeros(2))
        _, tau_F = ev(lugre, qd, z, tl)
        tau_FD = tau_F - tfss - FL * tl
        (qdd_cl,) = ev(cl, q, qd, qdd_d, tpid, tl, tau_FD, np.zeros(2))
        # 1e-9 rad/s^2: both are one linear solve with |tau| ~ 1e2-1e3 Nm and
        # cond(H) ~ 10, so roundoff is ~1e-12.
        np.testing.assert_allclose(qdd_plant, qdd_cl, rtol=0, atol=1e-9)
        # Non-vacuous: friction keeps the joints off the desired acceleration.
        assert np.abs(qdd_cl - (qdd_d + tpid)).max() > 1e-3


@pytest.mark.parametrize("example", ["paper-2dof", "paper-2dof-vertical-mass"])
def test_closed_loop_eq9_with_a_mismatched_controller_model(example):
    """With eq 2 evaluated on the spec's mismatched model (H~, h~, tau~_FSS),
    the plant's q'' is eq 9 with d_r = (H - H~) u + (h - h~) + (tau_FSS - tau~_FSS),
    u = q''_d + tau_PID, and tau_FD from the true friction.
    """
    spec = load_spec(example=example)
    plant = ArmModel(true_parameters(spec))
    ctrl = ArmModel(model_parameters(spec))
    p = plant.p
    terms_true, terms_ctrl = plant.controller_terms_fun(), ctrl.controller_terms_fun()
    fd, cl, lugre = plant.forward_dynamics_fun(), plant.closed_loop_fun(), plant.lugre_fun()
    rng = np.random.default_rng(19)
    for _ in range(40):
        q = rng.uniform(-np.pi, np.pi, 2)
        qd = rng.uniform(-2, 2, 2)
        tl = rng.uniform(0, 60, 2)
        z = rng.uniform(-1, 1, 2) * (p.Fs + p.F_SCL * tl) / p.sigma0
        u = rng.uniform(-5, 5, 2) + rng.uniform(-10, 10, 2)
        H, c, g, tfss, FL, _ = ev(terms_true, q, qd)
        Hm, cm, gm, tfssm, _, _ = ev(terms_ctrl, q, qd)
        tau = Hm @ u + cm + gm + tfssm
        qdd_plant, _ = ev(fd, q, qd, z, tau, tl, np.zeros(2))
        _, tau_F = ev(lugre, qd, z, tl)
        d_r = (H - Hm) @ u + (c + g - cm - gm) + (tfss - tfssm)
        (qdd_cl,) = ev(cl, q, qd, u, np.zeros(2), tl, tau_F - tfss - FL * tl, d_r)
        # Same 1e-9 rad/s^2 roundoff budget as with the exact model.
        np.testing.assert_allclose(qdd_plant, qdd_cl, rtol=0, atol=1e-9)
        # Non-vacuous: the mismatch term moves q'' by more than the tolerance.
        assert np.abs(np.linalg.solve(H, d_r)).max() > 1e-3


# ----------------------------------------------------------------------- mismatch
def test_model_parameters_apply_the_spec_mismatch(spec_h, spec_v):
    # rtol 1e-15: one multiplication by (1 + m) per parameter, exact to an ulp or two.
    for spec, mass_factor in ((spec_h, 1.0), (spec_v, 0.95)):
        t, m = true_parameters(spec), model_parameters(spec)
        np.testing.assert_array_equal(t.length_m, [1.0, 1.0])
        np.testing.assert_array_equal(t.com_m, [0.5, 0.5])
        np.testing.assert_array_equal(t.mass_kg, [5.0, 5.0])
        np.testing.assert_array_equal(t.inertia_kg_m2, [1.0, 1.0])
        np.testing.assert_allclose(m.inertia_kg_m2, 0.95 * t.inertia_kg_m2, rtol=1e-15)
        np.testing.assert_allclose(m.mass_kg, mass_factor * t.mass_kg, rtol=1e-15)
        for name in ("Fc", "Fs", "Fv", "F_CL", "F_SCL"):
            np.testing.assert_allclose(getattr(m, name), 0.95 * getattr(t, name), rtol=1e-15)
        for name in ("length_m", "com_m", "gravity_m_s2", "sigma0", "sigma1", "qs"):
            np.testing.assert_array_equal(getattr(m, name), getattr(t, name))
    np.testing.assert_array_equal(true_parameters(spec_h).gravity_m_s2, [0.0, 0.0])
    np.testing.assert_array_equal(true_parameters(spec_v).gravity_m_s2, [0.0, -9.81])
    np.testing.assert_array_equal(true_parameters(spec_h).Fc, [3.0, 2.0])
    # An explicit mismatch overrides the spec's, each group by its own factor.
    mm = MismatchSpec(inertia=0.1, mass=-0.2, friction=0.3, load_friction=-0.4)
    t, m = true_parameters(spec_h), model_parameters(spec_h, mm)
    np.testing.assert_allclose(m.inertia_kg_m2, 1.1 * t.inertia_kg_m2, rtol=1e-15)
    np.testing.assert_allclose(m.mass_kg, 0.8 * t.mass_kg, rtol=1e-15)
    for name in ("Fc", "Fs", "Fv"):
        np.testing.assert_allclose(getattr(m, name), 1.3 * getattr(t, name), rtol=1e-15)
    for name in ("F_CL", "F_SCL"):
        np.testing.assert_allclose(getattr(m, name), 0.6 * getattr(t, name), rtol=1e-15)


# ----------------------------------------------------------------------- compiled code
@pytest.fixture(scope="module")
def cache_env(tmp_path_factory):
    mp = pytest.MonkeyPatch()
    if not os.environ.get("LOADWATCH_CACHE_DIR"):
        mp.setenv("LOADWATCH_CACHE_DIR", str(tmp_path_factory.mktemp("lwcache")))
    yield
    mp.undo()


def _random_plant_input(rng, p):
    q = rng.uniform(-np.pi, np.pi, 2)
    v = rng.uniform(-1.5, 1.5, 2)
    tl = rng.uniform(0, 40, 2)
    z = rng.uniform(-1, 1, 2) * (p.Fs + p.F_SCL * tl) / p.sigma0
    tau = rng.uniform(-40, 40, 2)
    f = rng.uniform(-20, 20, 2)
    return np.concatenate([q, v, z]), tau, tl, f


def _assert_blocks_close(got, ref, n, rtol):
    # q, q', z compared block by block, each relative to its own magnitude.
    for blk in (slice(0, n), slice(n, 2 * n), slice(2 * n, 3 * n)):
        np.testing.assert_allclose(
            got[blk], ref[blk], rtol=rtol, atol=rtol * np.abs(ref[blk]).max()
        )


def test_compiled_functions_match_symbolic_evaluation(cache_env, spec_v):
    spec = spec_v
    plant = ArmModel(true_parameters(spec))
    ctrl = ArmModel(model_parameters(spec))
    ts, k = 1e-3, 10
    f_plant = plant.plant_sample_fun(ts, k)
    f_terms = ctrl.controller_terms_fun()
    f_jac = plant.jacobian_fun()  # a non-symmetric matrix output: checks the layout
    (n_plant, n_terms, n_jac), compiled = numeric_functions(
        [f_plant, f_terms, f_jac], tag="lwtest_model"
    )
    assert compiled
    assert all(isinstance(fn, NativeFunction) for fn in (n_plant, n_terms, n_jac))
    assert n_terms.outputs[0].shape == (2, 2)
    assert n_jac.outputs[0].shape == (2, 2)
    s_jac = SymbolicFunction(f_jac)
    p = plant.p
    rng = np.random.default_rng(10)
    for _ in range(20):
        x, tau, tl, f = _random_plant_input(rng, p)
        # Buffer interface: write inputs in place, call, read outputs.
        for buf, a in zip(n_plant.inputs, (x, tau, tl, f), strict=True):
            buf[...] = a
        n_plant.call()
        x_nat, tf_nat = (o.copy() for o in n_plant.outputs)
        x_sym, tf_sym = ev(f_plant, x, tau, tl, f)
        # 1e-12 relative: same expression graph, C at -O2 versus CasADi's
        # virtual machine; only operation order and libm differ (~1e-15).
        _assert_blocks_close(x_nat, x_sym, 2, 1e-12)
        np.testing.assert_allclose(tf_nat, tf_sym, rtol=1e-12, atol=1e-12 * np.abs(tf_sym).max())
        # Convenience interface returns copies of the same numbers.
        x_call, _ = n_plant(x, tau, tl, f)
        np.testing.assert_array_equal(x_call, x_nat)

        q, qd = x[:2], x[2:4]
        got = n_terms(q, qd)
        ref = ev(f_terms, q, qd)
        for name, a, b in zip(("H", "c", "g", "tau_FSS", "F_L", "c_T"), got, ref, strict=True):
            a = a.reshape(b.shape)
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * np.abs(b).max(), err_msg=name)
        (J_ref,) = ev(f_jac, q)
        for fn in (n_jac, s_jac):
            (J,) = fn(q)
            np.testing.assert_allclose(J, J_ref, rtol=1e-12, atol=1e-12 * np.abs(J_ref).max())


def test_the_contact_free_plant_sample_is_the_plant_sample_at_zero_force(spec_h, spec_v):
    """``plant_sample_free`` (no contact Jacobians, for the compiled loop's
    samples without a contact force) gives the plant sample's state and
    friction at f = 0 bit for bit, and ignores f where the other does not."""
    rng = np.random.default_rng(15)
    for spec in (spec_h, spec_v):
        model = ArmModel(true_parameters(spec))
        full = model.plant_sample_fun(1e-3, 10)
        free = model.plant_sample_fun(1e-3, 10, contact=False)
        assert free.name() == "plant_sample_free"
        for _ in range(10):
            x, tau, tl, f = _random_plant_input(rng, model.p)
            x_full, tf_full = ev(full, x, tau, tl, np.zeros(2))
            x_free, tf_free = ev(free, x, tau, tl, np.zeros(2))
            np.testing.assert_array_equal(x_free, x_full)
            np.testing.assert_array_equal(tf_free, tf_full)
            x_pushed, _ = ev(full, x, tau, tl, f)
            x_free_pushed, _ = ev(free, x, tau, tl, f)
            np.testing.assert_array_equal(x_free_pushed, x_free)
            assert np.abs(x_pushed[2:4] - x_full[2:4]).max() > 1e-6  # the force moves the full plant


def test_the_spd_solve_is_a_linear_solve():
    """The plant's L D L^T solve against numpy's LU (LAPACK) on seeded random
    symmetric positive definite matrices of 1 to 7 joints, condition numbers
    up to 4e4: 1e-12 relative to the solution."""
    from design.model.arm import spd_solve

    rng = np.random.default_rng(16)
    for n in range(1, 8):
        A = ca.SX.sym("A", n, n)
        b = ca.SX.sym("b", n)
        fn = ca.Function("solve", [A, b], [spd_solve(A, b)])
        for _ in range(20):
            Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
            H = Q @ np.diag(np.logspace(-2, 2, n) * rng.uniform(0.5, 2.0, n)) @ Q.T
            H = 0.5 * (H + H.T)
            rhs = rng.standard_normal(n)
            ref = np.linalg.solve(H, rhs)
            got = np.array(fn(H, rhs)).ravel()
            assert np.abs(got - ref).max() <= 1e-12 * max(1.0, np.abs(ref).max()), (n, H)


def test_plant_sample_equals_successive_substeps(spec_h, spec_v):
    ts, k = 1e-3, 10
    rng = np.random.default_rng(14)
    for spec in (spec_h, spec_v):
        model = ArmModel(true_parameters(spec))
        sample = model.plant_sample_fun(ts, k)
        sub = model.plant_substep_fun(ts / k)
        lugre = model.lugre_fun()
        for _ in range(10):
            x, tau, tl, f = _random_plant_input(rng, model.p)
            x_s, tf_s = ev(sample, x, tau, tl, f)
            xx = x.copy()
            for _ in range(k):
                (xx,) = ev(sub, xx, tau, tl, f)
            # Identical arithmetic in the same order: agreement to 1e-13 relative
            # (observed bit-for-bit).
            _assert_blocks_close(x_s, xx, 2, 1e-13)
            # The logged tau_F is eq 4 at the start of the sample.
            (ref_tf,) = ev(lugre, x[2:4], x[4:6], tl)[1:]
            np.testing.assert_allclose(tf_s, ref_tf, rtol=1e-13, atol=1e-13 * np.abs(ref_tf).max())
            # Non-vacuous: the state moved.
            assert np.abs(x_s[:4] - x[:4]).max() > 1e-6


# ----------------------------------------------------------------------- integrator
def _one_link_model():
    params = make_params([1.0], [0.5], [5.0], [1.0])
    return ArmModel(params), 5.0 * 0.5**2 + 1.0  # H = m lc^2 + I


@pytest.mark.parametrize(
    ("v0", "z0", "h"),
    [
        (1.0, 0.0, 1e-4),  # lam h ~ 2
        (1.0, 0.0, 1e-3),  # lam h ~ 22: far beyond any explicit scheme's limit
        (0.01, -2e-5, 1e-4),  # |v| < qs, lam h ~ 0.02
        (-0.3, 3e-5, 5e-4),  # reversal of the bristle deflection, lam h ~ 3
    ],
)
def test_substep_bristle_update_is_exact_for_frozen_midpoint_velocity(v0, z0, h):
    """One substep of a 1-link arm (constant H, no Coriolis, no gravity).

    The step freezes v at v_m = v + h/2 a0, a0 = (tau - tau_F(v, z)) / H; at
    that velocity z(h) and the mean friction over the step are computed here by
    CVODES (with a quadrature of z), so z_next, q_next = q + h v_m and
    v_next = v + h (tau - mean tau_F) / H are predicted independently.
    """
    model, Htot = _one_link_model()
    p = model.p
    sig0, sig1, Fv = float(p.sigma0[0]), float(p.sigma1[0]), float(p.Fv[0])
    tau, tl, q0 = 12.0, 10.0, 0.4

    def level(v):
        return float(_stribeck_reference(p, np.array([v]), np.array([tl]))[0])

    zdot0 = v0 - sig0 * abs(v0) * z0 / level(v0)
    a0 = (tau - (sig0 * z0 + sig1 * zdot0 + Fv * v0)) / Htot
    v_m = v0 + 0.5 * h * a0
    g_m = level(v_m)
    # State (y, w) = (sigma0 z, integral of sigma0 z) in Nm and Nm s.
    y = ca.SX.sym("y", 2)
    ode = ca.vertcat(sig0 * v_m - sig0 * abs(v_m) * y[0] / g_m, y[0])
    integ = ca.integrator(
        "frozen", "cvodes", {"x": y, "ode": ode}, 0.0, h,
        {"reltol": 1e-14, "abstol": 1e-18, "max_num_steps": 100000},
    )
    yf = np.array(integ(x0=[sig0 * z0, 0.0])["xf"]).ravel()
    z_ref = yf[0] / sig0
    mean_friction = yf[1] / h + sig1 * (z_ref - z0) / h + Fv * v_m
    v_ref = v0 + h * (tau - mean_friction) / Htot

    (x_next,) = ev(model.plant_substep_fun(h), [q0, v0, z0], [tau], [tl], [0.0, 0.0])
    # q: one multiply-add; 1e-15 relative.
    np.testing.assert_allclose(x_next[0], q0 + h * v_m, rtol=1e-15)
    # z: the reference's global error at reltol 1e-14 is ~2e-13 of the steady
    # deflection g / sigma0 (it shrinks with the CVODES tolerance, so the step
    # itself is exact); 2e-12 of g / sigma0 is a 10x margin.  A forward-Euler
    # bristle step would miss by 1e-4 to 20 times g / sigma0 in these cases.
    np.testing.assert_allclose(x_next[2], z_ref, rtol=0, atol=2e-12 * g_m / sig0)
    # v: the mean friction inherits the same relative error on ~300 Nm through
    # h / H (observed <= 1.2e-15 rad/s); 1e-14 rad/s.
    np.testing.assert_allclose(x_next[1], v_ref, rtol=0, atol=1e-14)


ODE_TAU = np.array([25.0, -12.0])  # both joints break away, in opposite directions
ODE_TL = np.array([10.0, 5.0])
ODE_T = 0.2


@pytest.fixture(scope="module")
def ode_reference(paper_model):
    x, prm, rhs = paper_model.ode_rhs()
    integ = ca.integrator(
        "plant_ref", "cvodes", {"x": x, "p": prm, "ode": rhs}, 0.0, ODE_T,
        {"reltol": 1e-12, "abstol": 1e-12, "max_num_steps": 200000},
    )
    pv = np.r_[ODE_TAU, ODE_TL, 0.0, 0.0]
    return np.array(integ(x0=np.zeros(6), p=pv)["xf"]).ravel(), (x, prm, rhs, pv)


def _integrate_substeps(model, h):
    N = int(round(ODE_T / h))
    F = model.plant_substep_fun(h).fold(N)
    out = F(
        ca.DM.zeros(6), ca.repmat(ca.DM(ODE_TAU), 1, N), ca.repmat(ca.DM(ODE_TL), 1, N),
        ca.DM.zeros(2, N),
    )
    return np.array(out).ravel()


def test_substep_integrator_is_second_order(paper_model, ode_reference):
    ref, _ = ode_reference
    # Both joints actually move (sliding, not presliding).
    assert abs(ref[2]) > 1.0 and abs(ref[3]) > 1.0
    hs = [4e-4, 2e-4, 1e-4]
    errs = [np.abs(_integrate_substeps(paper_model, h)[:4] - ref[:4]).max() for h in hs]
    # The smallest error (h = 1e-4, ~3e-6) stays >1e3 above the accuracy of
    # the CVODES reference (tolerances 1e-12), so the ratios measure the scheme.
    assert errs[-1] > 1e3 * 1e-12
    ratios = [errs[0] / errs[1], errs[1] / errs[2]]
    # Second order: halving h divides the error by 4; 3..5 leaves room for the
    # higher-order terms at these steps (observed 4.16 and 4.09).
    for r in ratios:
        assert 3.0 <= r <= 5.0, (errs, ratios)


def test_explicit_rk4_is_unstable_on_the_stiff_bristles(paper_model, ode_reference):
    ref, (x, prm, rhs, pv) = ode_reference
    f = ca.Function("rhs", [x, prm], [rhs])
    X, P = ca.SX.sym("X", 6), ca.SX.sym("P", prm.numel())

    def rk4(h):
        k1 = f(X, P)
        k2 = f(X + h / 2 * k1, P)
        k3 = f(X + h / 2 * k2, P)
        k4 = f(X + h * k3, P)
        return ca.Function("rk4", [X, P], [X + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])

    def run(h):
        N = int(round(ODE_T / h))
        with np.errstate(all="ignore"):
            return np.array(rk4(h).fold(N)(ca.DM.zeros(6), ca.repmat(ca.DM(pv), 1, N))).ravel()

    z_scale = np.max((paper_model.p.Fs + paper_model.p.F_SCL * ODE_TL) / paper_model.p.sigma0)
    # At the controller period h = 1e-3 the bristle rate sigma0 |v| / g reaches
    # 3e4-1e5 1/s (|v| up to 3.6 rad/s), lam h ~ 30-130, far beyond RK4's
    # real-axis stability limit of ~2.8: the bristle state
    # leaves any physical range (|z| <= (Fs + F_SCL tau_L) / sigma0 ~ 5e-5).
    z = run(1e-3)[4:]
    assert (not np.all(np.isfinite(z))) or np.abs(z).max() > 1e3 * z_scale
    # The same RK4 is correct where stable (h = 1e-5, lam h <= 1.3): 1e-8
    # against CVODES, ~1e4 above RK4's O(h^4) truncation at this step.
    np.testing.assert_allclose(run(1e-5)[:4], ref[:4], rtol=0, atol=1e-8)
    # The exponential substep at the same h = 1e-3 stays bounded, and its error
    # is still on the h^2 line: at most 1.5 x (10^2 x its error at h = 1e-4).
    xs = _integrate_substeps(paper_model, 1e-3)
    assert np.all(np.isfinite(xs)) and np.abs(xs[4:]).max() <= z_scale * (1 + 1e-12)
    err_1e3 = np.abs(xs[:4] - ref[:4]).max()
    err_1e4 = np.abs(_integrate_substeps(paper_model, 1e-4)[:4] - ref[:4]).max()
    assert err_1e3 <= 1.5 * 100 * err_1e4, (err_1e3, err_1e4)


def test_a_structurally_zero_term_compiles_dense(cache_env, spec_v):
    """A link whose centre of mass sits on its joint axis (``com_m: 0``) zeroes
    ``b = m2 l1 lc2``, so the Coriolis vector c = (-b sin q2 (2 q1' q2' + q2'^2),
    b sin q2 q1'^2) is structurally zero in part; CasADi stores that output
    sparse, which crashed the compiled functions.  Outputs are made dense:
    c = 0, and g = ((m1 lc1 + m2 l1) g cos q1, 0) (Spong et al. 2006, sec. 7.4.2)."""
    mapping = spec_v.to_mapping()
    mapping["robot"]["links"][1]["com_m"] = 0.0
    from design.spec import spec_from_mapping

    spec = spec_from_mapping(mapping)
    p = model_parameters(spec)
    terms = ArmModel(p).controller_terms_fun()
    assert not terms.sparsity_out(1).is_dense()
    ((n_terms,), compiled) = numeric_functions([terms], tag="lwtest_com0")
    assert compiled and n_terms.outputs[1].shape == (2,)
    (m1, m2), (lc1, _), (l1, _) = p.mass_kg, p.com_m, p.length_m
    g0 = float(np.linalg.norm(p.gravity_m_s2))
    assert lc1 > 0 and g0 > 9.0
    for q1 in (0.0, 0.7, -2.0):
        _, c, g, _, _, _ = n_terms(np.array([q1, 0.4]), np.array([0.3, -0.2]))
        np.testing.assert_allclose(c.reshape(-1), [0.0, 0.0], atol=1e-12)
        np.testing.assert_allclose(g.reshape(-1), [(m1 * lc1 + m2 * l1) * g0 * math.cos(q1), 0.0],
                                   rtol=1e-12, atol=1e-12)
