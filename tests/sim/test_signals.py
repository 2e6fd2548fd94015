"""Trajectories, fault profiles and seeded noise of the simulator (numpy only)."""

from __future__ import annotations

import numpy as np
import pytest

from sim.closed_loop import Scenario
from sim.faults import CollisionFault, RampFault, StepFault, end_effector_force, load_multiplier
from sim.trajectory import JointProfile, Phase, PhaseTrajectory


def _traj() -> PhaseTrajectory:
    return PhaseTrajectory(
        [
            JointProfile(0.3, (Phase(0.5, 0.0), Phase(1.0, 1.0), Phase(2.0, 1.0), Phase(2.0, -1.0))),
            JointProfile(-1.0, (Phase(1.5, -0.8), Phase(1.0, 0.4))),
        ]
    )


def test_raised_cosine_phase_in_closed_form():
    tr = _traj()
    t = np.array([0.0, 0.5, 1.0, 1.5, 2.5, 6.0])
    q, v, a = tr.evaluate(t)
    # Joint 1, phase 2 (0.5-1.5 s): v = 0.5 (1 - cos(pi tau)), a = 0.5 pi sin(pi tau).
    assert v[2, 0] == pytest.approx(0.5)
    assert a[2, 0] == pytest.approx(0.5 * np.pi)
    assert q[2, 0] == pytest.approx(0.3 + 0.5 * (0.5 - np.sin(np.pi * 0.5) / np.pi))
    assert (v[3, 0], a[3, 0]) == pytest.approx((1.0, 0.0), abs=1e-12)
    # After the last phase (ends at 5.5 s): constant final velocity -1.
    assert v[5, 0] == -1.0 and a[5, 0] == 0.0
    q_end = 0.3 + 0.5 * 1.0 + 2.0 * 1.0 + 0.0  # the reversal phase has zero mean velocity
    assert q[5, 0] == pytest.approx(q_end - 0.5)


def test_positions_integrate_velocities_and_velocities_accelerations():
    tr = _traj()
    dt = 1e-4
    t = np.arange(0, 6.0, dt)
    q, v, a = tr.evaluate(t)
    # Trapezoidal integration is exact to O(dt^2 * max|a'|).
    q_int = q[0] + np.concatenate([np.zeros((1, 2)), np.cumsum(0.5 * (v[1:] + v[:-1]) * dt, axis=0)])
    np.testing.assert_allclose(q, q_int, atol=1e-7)
    v_int = v[0] + np.concatenate([np.zeros((1, 2)), np.cumsum(0.5 * (a[1:] + a[:-1]) * dt, axis=0)])
    np.testing.assert_allclose(v, v_int, atol=1e-7)
    # Acceleration is continuous: no jump larger than one step of its slope.
    assert np.abs(np.diff(a, axis=0)).max() < 1e-3


def test_fault_profiles():
    t = np.arange(0, 5.0, 0.5)
    faults = (
        StepFault(joint=1, start_s=1.0, end_s=2.0, magnitude=1.0),
        RampFault(joint=2, start_s=1.0, end_s=4.0, rise_s=2.0, magnitude=1.5),
        CollisionFault(start_s=3.0, end_s=3.5, force_N=(1.0, -2.0)),
    )
    m = load_multiplier(faults, t, 2)
    np.testing.assert_allclose(m[:, 0], [1, 1, 2, 2, 1, 1, 1, 1, 1, 1])
    np.testing.assert_allclose(m[:, 1], [1, 1, 1, 1.375, 1.75, 2.125, 2.5, 2.5, 1, 1])
    f = end_effector_force(faults, t)
    np.testing.assert_array_equal(f[6], [1.0, -2.0])
    assert np.count_nonzero(f.any(axis=1)) == 1


def _scenario(name: str = "s", seed: int = 7) -> Scenario:
    return Scenario(
        name=name, duration_s=1.0, sample_time_s=1e-3, trajectory=_traj(),
        nominal_load_Nm=np.array([20.0, 10.0]), load_noise_std_Nm=np.array([1.0, 0.5]),
        position_noise_std_rad=1e-6, velocity_noise_std_rad_s=1e-3,
        faults=(StepFault(joint=1, start_s=0.5, end_s=0.8, magnitude=1.0),), seed=seed,
    )


def test_seeded_signals_are_bit_identical_and_scenario_specific():
    a, b = _scenario().signals(), _scenario().signals()
    for key in a:
        np.testing.assert_array_equal(a[key], b[key])
    c = _scenario(name="other").signals()
    assert not np.array_equal(a["qd_noise"], c["qd_noise"])
    d = _scenario(seed=8).signals()
    assert not np.array_equal(a["tau_L"], d["tau_L"])


def test_load_noise_statistics_and_fault_level():
    sig = _scenario().signals()
    t, tau_L = sig["t"], sig["tau_L"]
    healthy = t < 0.5
    # 500 samples: the sample mean is within 4 sigma/sqrt(500) of nominal.
    assert abs(tau_L[healthy, 0].mean() - 20.0) < 4 * 1.0 / np.sqrt(500)
    assert tau_L[healthy, 0].std() == pytest.approx(1.0, rel=0.15)
    np.testing.assert_array_equal(sig["tau_L_clean"][(t >= 0.5) & (t < 0.8), 0], 40.0)
    assert np.all(tau_L >= 0.0)
