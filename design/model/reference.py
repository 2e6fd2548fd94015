"""Reference closed loop integrated by SUNDIALS CVODES (through CasADi).

A second route to the simulator's results: the same sampled computed-torque
loop, written here entirely in CasADi, with the plant between samples
integrated by the variable-order BDF method of CVODES at tight tolerances
instead of the fixed-step scheme of
:meth:`design.model.arm.ArmModel.plant_substep_fun`.  The whole run is one
``mapaccum`` call over the samples, so it costs seconds, not minutes.  Used
by the accuracy tests and benchmarks; it is not part of the runtime.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from design.model.arm import ArmModel, model_parameters, true_parameters
from design.spec import DesignSpec, PIDGains
from sim.closed_loop import Scenario

__all__ = ["ReferenceRun", "reference_closed_loop"]


@dataclass(frozen=True)
class ReferenceRun:
    """Reference states at the sample instants (rows), like :class:`sim.SimResult`."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    z: np.ndarray
    tau_F: np.ndarray


def reference_closed_loop(
    spec: DesignSpec,
    scenario: Scenario,
    controller: str,
    *,
    tolerance: float = 1e-10,
    duration_s: float | None = None,
    integrator: str = "cvodes",
) -> ReferenceRun:
    """Integrate one scenario with SUNDIALS at ``tolerance`` (relative and absolute).

    Parameters
    ----------
    spec:
        The design spec.
    scenario:
        The numeric scenario (desired trajectory, loads, noise, faults) of one
        of ``spec.simulation.scenarios``, as :func:`design.assembly.scenarios.build_scenario`
        makes it.
    controller:
        ``"pd"`` or ``"pid"``.
    tolerance:
        CVODES ``reltol`` and ``abstol``.
    duration_s:
        Simulate only the first part of the scenario.
    integrator:
        ``"cvodes"`` (BDF for ODEs) or ``"idas"`` (the DAE solver, here on
        the ODE: a second, independent variable-order code).

    Returns
    -------
    ReferenceRun
        States at ``t_k``, and the friction torque ``tau_F`` at ``t_k`` with
        that sample's load, as the simulator logs it.
    """
    scen = scenario
    sig = scen.signals()
    n_samples = sig["t"].size
    if duration_s is not None:
        n_samples = min(n_samples, int(round(duration_s / scen.sample_time_s)))
    n, ts = spec.n_joints, spec.controller.sample_time_s

    plant = ArmModel(true_parameters(spec))
    x, p, xdot = plant.ode_rhs()
    if integrator not in ("cvodes", "idas"):
        raise ValueError(f"integrator: expected 'cvodes' or 'idas', got {integrator!r}")
    solver = ca.integrator(
        f"{integrator}_plant",
        integrator,
        {"x": x, "p": p, "ode": xdot},
        0.0,
        ts,
        {"reltol": tolerance, "abstol": tolerance, "max_num_steps": 100000},
    )

    gains = dict(spec.controller_variants())[controller]
    kp, kd = ca.DM(gains.kp_1_s2), ca.DM(gains.kd_1_s)
    ki = ca.DM(gains.ki_1_s3) if isinstance(gains, PIDGains) else ca.DM.zeros(n)
    model = ArmModel(model_parameters(spec))
    terms = model.controller_terms_fun()

    xi = ca.MX.sym("xi", 4 * n)  # plant state [q, qd, z] and the PID integral
    u = ca.MX.sym("u", 6 * n + 2)  # q_d, qd_d, qdd_d, tau_L, q noise, qd noise, f
    q, qd, integral = xi[:n], xi[n : 2 * n], xi[3 * n :]
    q_d, qd_d, qdd_d = u[:n], u[n : 2 * n], u[2 * n : 3 * n]
    tau_L = u[3 * n : 4 * n]
    q_m = q + u[4 * n : 5 * n]
    qd_m = qd + u[5 * n : 6 * n]
    force = u[6 * n :]
    e = q_d - q_m
    tau_pid = kp * e + kd * (qd_d - qd_m) + ki * integral
    H, c, g, tau_fss, _, _ = terms(q_m, qd_m)
    tau = H @ (qdd_d + tau_pid) + c + g + tau_fss  # eq 2
    x_next = solver(x0=xi[: 3 * n], p=ca.vertcat(tau, tau_L, force))["xf"]
    step = ca.Function("reference_step", [xi, u], [ca.vertcat(x_next, integral + ts * e)])
    run = step.mapaccum("reference_run", n_samples)

    k = slice(0, n_samples)
    inputs = np.hstack(
        [sig["q_d"][k], sig["qd_d"][k], sig["qdd_d"][k], sig["tau_L"][k],
         sig["q_noise"][k], sig["qd_noise"][k], sig["force"][k]]
    ).T
    x0 = np.concatenate([sig["q_d"][0], sig["qd_d"][0], np.zeros(n), np.zeros(n)])
    states = np.asarray(run(x0, inputs)).T  # row k: state at t_{k+1}
    states = np.vstack([x0, states[:-1]])  # row k: state at t_k
    lugre = plant.lugre_fun()
    _, tau_F = lugre(states[:, n : 2 * n].T, states[:, 2 * n : 3 * n].T, sig["tau_L"][k].T)
    return ReferenceRun(
        t=sig["t"][k],
        q=states[:, :n],
        qd=states[:, n : 2 * n],
        z=states[:, 2 * n : 3 * n],
        tau_F=np.asarray(tau_F).T,
    )
