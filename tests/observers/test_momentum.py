"""The generalized-momentum observer against its closed form.

On a stream whose momentum obeys ``p' = beta + tau_ext`` exactly, with
``beta = H u + C q' + C^T q'`` held over each sample and ``tau_ext``
constant, the discrete residual of :class:`observers.MomentumObserver` is
``tau_ext (1 - exp(-K_O t))`` at every sample: the first-order response with
time constant ``1 / K_O`` (De Luca and Mattone 2003).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from observers import ControllerSample, LoadGain, LowVelocityBand, MomentumObserver, SampleFault

TS = 1e-3
KO = np.array([25.0, 50.0])  # time constants of 40 and 20 samples
TAU_EXT = np.array([3.0, -1.5])  # Nm


def _observer() -> MomentumObserver:
    return MomentumObserver(KO, TS, LoadGain([0.15, 0.12], [0.05, 0.04], [0.02, 0.03]),
                            LowVelocityBand([0.05, 0.05], [0.1, 0.1], 1))


def _stream(N: int, seed: int, gap: int | None = None) -> dict[str, np.ndarray]:
    """Samples whose momenta grow by ``T (beta_k + tau_ext)`` from sample to sample.

    Random positive definite ``H``, commands and Coriolis terms; the speeds
    follow from ``p_{k+1}``.  With ``gap``, sample ``gap`` is the one to drop:
    its ``beta`` equals the one before, so the held ``beta`` spans the gap
    exactly.
    """
    rng = np.random.default_rng(seed)
    n = KO.size
    A = rng.normal(size=(N, n, n))
    H = A @ A.transpose(0, 2, 1) + n * np.eye(n)
    qdot = np.zeros((N, n))
    u, c, c_t = (rng.normal(0.0, 2.0, (N, n)) for _ in range(3))
    if gap is not None:
        u[gap] = np.linalg.solve(H[gap], H[gap - 1] @ u[gap - 1])
        c[gap], c_t[gap] = c[gap - 1], c_t[gap - 1]
    p = np.array([0.5, -0.8])
    for k in range(N):
        qdot[k] = np.linalg.solve(H[k], p)
        beta = H[k] @ u[k] + c[k] + c_t[k]
        p = p + TS * (beta + TAU_EXT)
    return {"inertia": H, "qdot": qdot, "u": u, "coriolis": c, "coriolis_transposed": c_t}


def _step(mo: MomentumObserver, data: dict[str, np.ndarray], k: int, sample: ControllerSample) -> None:
    for f, v in data.items():
        getattr(sample, f)[...] = v[k]
    mo.step(sample)


def test_the_residual_rises_with_the_time_constant_one_over_ko():
    N = 400
    data = _stream(N, 1)
    mo, s = _observer(), ControllerSample(2)
    residuals = []
    for k in range(N):
        _step(mo, data, k, s)
        residuals.append(mo.residual.copy())
    t = TS * np.arange(N)[:, None]
    expected = TAU_EXT * (1.0 - np.exp(-KO * t))
    assert np.abs(np.array(residuals) - expected).max() <= 1e-9 * np.abs(TAU_EXT).max()
    # One time constant after the start, 1 - 1/e of the torque.
    for j, ko in enumerate(KO):
        k = round(1.0 / (ko * TS))
        assert residuals[k][j] == pytest.approx((1.0 - math.exp(-1.0)) * TAU_EXT[j], rel=1e-9)


def test_a_dropped_sample_neither_blinds_nor_kicks_the_residual():
    N, gap = 300, 120
    data = _stream(N, 2, gap=gap)
    mo, s = _observer(), ControllerSample(2)
    for k in range(N):
        if k == gap:
            bad = {**{f: v[k] for f, v in data.items()}}
            bad["qdot"] = np.array([math.nan, 0.3])
            for f, v in bad.items():
                getattr(s, f)[...] = v
            before = mo.residual.copy()
            mo.step(s)
            assert mo.sample_fault == SampleFault.NON_FINITE and not mo.valid
            assert np.array_equal(mo.residual, before)  # nothing moved
            continue
        _step(mo, data, k, s)
    assert mo.rejected_samples == 1
    # The residual after the gap is the closed form: the formula spanned two samples.
    expected = TAU_EXT * (1.0 - np.exp(-KO * TS * (N - 1)))
    assert np.abs(mo.residual - expected).max() <= 1e-9 * np.abs(TAU_EXT).max()


def test_the_load_estimate_is_the_residual_through_f_l_held_in_the_band():
    data = _stream(200, 3)
    mo, s = _observer(), ControllerSample(2)
    for k in range(199):
        _step(mo, data, k, s)
    # The last sample: joint 1 observable, joint 2 brought into the band.
    held = mo.estimate[1]
    s.qdot[1] = 0.0
    mo.step(s)
    gain = mo.load_gain.values(s.qdot.tolist())
    assert mo.observable.tolist() == [True, False]
    assert mo.estimate[0] == pytest.approx(-mo.residual[0] / gain[0], rel=1e-15)
    assert mo.estimate[1] == held


def test_the_momentum_observer_refuses_bad_settings():
    lg, band = LoadGain([0.1], [0.05], [0.02]), LowVelocityBand([0.05], [0.1], 1)
    with pytest.raises(ValueError, match="ko_rad_s"):
        MomentumObserver([0.0], TS, lg, band)
    with pytest.raises(ValueError, match="sample_time_s"):
        MomentumObserver([25.0], 0.0, lg, band)
