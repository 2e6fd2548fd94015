"""No single bad sample switches detection off (numpy runtime).

Every monitor checks each controller sample whole: a NaN or an infinity in
any field, a magnitude above ``SAMPLE_LIMIT`` or an inertia matrix that is
not symmetric positive definite rejects it (:class:`observers.SampleFault`), with the
alarms held and every joint ``INVALID``; the next good sample continues from
the last good state.  The same checks in observer.c are held to these
numbers in ``tests/design/test_hostile_samples_c.py``.
"""

from __future__ import annotations

import math

import equivalence as eq  # tests/observers, on the test path (pyproject)
import numpy as np
import pytest

from observers import (
    ControllerSample,
    DisturbanceObserver,
    LoadGain,
    LowVelocityBand,
    SampleFault,
    monitors_from_gains,
)

N, ONSET = 300, 160


def _gains():
    return eq.synthetic_gains(2, seed=21, config_breakpoints=[-math.pi + k * math.pi / 2
                                                              for k in range(4)] + [math.pi],
                              speed_breakpoints=[0.05, 0.5, 1.5])


def test_one_nan_no_longer_switches_detection_off():
    """The case that blinded the old runtime: one NaN tau_PID (and one NaN
    inertia entry) long before an overload.  Both monitors reject those samples
    and detect the overload; their estimates never hold a NaN."""
    gains = _gains()
    data = eq.overload_stream(gains, N, ONSET)
    monitors = monitors_from_gains(gains)
    reference = eq.detections(monitors, data, ONSET)
    # The clean stream's detections (185 and 219: 25 and 59 samples after the
    # onset, DOB and PI) leave room after them for the hostile samples.
    assert all(k is not None and k - ONSET < 80 for k in reference), reference
    data["tau_pid"][60, 0] = math.nan
    data["inertia"][90, 1, 0] = math.nan
    hostile = {60: [("tau_pid", "nan")], 90: [("inertia", "nan")]}
    got = eq.detections(monitors, data, ONSET, hostile)
    assert got == reference
    for m in monitors:
        assert np.all(np.isfinite(m.estimator.estimate))


def test_a_stream_of_bad_samples_never_reads_normal():
    """A sensor stuck at NaN: every sample is rejected and says so; when it
    recovers, the monitor carries on and detects the overload."""
    gains = _gains()
    data = eq.overload_stream(gains, N, ONSET)
    data["qdot"][40:120, 1] = math.nan
    hostile = {k: [("qdot", "nan")] for k in range(40, 120)}
    monitors = monitors_from_gains(gains)
    got = eq.detections(monitors, data, ONSET, hostile)
    assert all(k is not None for k in got)


@pytest.mark.parametrize("value", [1e300, -1e300, math.inf, math.nan])
def test_the_disturbance_observer_alone_rejects_what_it_reads(value):
    """Used without a monitor, the DOB checks the fields it reads (q', H,
    tau_PID): the estimate stays finite and ``valid`` says what happened."""
    dob = DisturbanceObserver([25.0], 1e-3, LoadGain([0.15], [0.05], [0.02]),
                              LowVelocityBand([0.05], [0.1], 1))
    s = ControllerSample(1)
    s.qdot[:] = 1.0
    s.inertia[:] = 2.0
    s.tau_pid[:] = 1.5
    for _ in range(500):
        dob.step(s)
    before = dob.estimate.copy()
    s.tau_pid[:] = value
    dob.step(s)
    assert not dob.valid and dob.rejected_samples == 1
    assert dob.estimate.tolist() == before.tolist()
    s.tau_pid[:] = 1.5
    s.gravity[:] = math.nan  # not read by the DOB
    dob.step(s)
    assert dob.valid and dob.sample_fault == SampleFault.NONE


def test_wrong_shapes_fail_loudly_and_rebinding_copies():
    gains = _gains()
    monitor = monitors_from_gains(gains)[1]
    s = ControllerSample(2)
    with pytest.raises(ValueError, match=r"ControllerSample\.u: expected shape \(2,\)"):
        s.u = np.array([1.0])
    with pytest.raises(ValueError, match="inertia"):
        s.inertia = np.eye(3)
    with pytest.raises(ValueError, match="expected 2 joints"):
        monitor.step(ControllerSample(3))

    class Loose:  # any object with the fields is read, shapes checked
        q = qdot = qdd_d = tau_pid = u = coriolis = gravity = static_friction = np.zeros(2)
        inertia = np.eye(2)

    loose = Loose()
    monitor.step(loose)
    loose.u = np.zeros(1)
    with pytest.raises(ValueError, match=r"sample\.u: expected shape \(2,\)"):
        monitor.step(loose)
    buffer = s.q
    s.q = np.array([0.5, -0.5])  # rebinding copies into the same buffer
    assert s.q is buffer and s.q.tolist() == [0.5, -0.5]


def test_mutated_sample_streams_never_blind_a_monitor():
    """1000 streams with hostile samples (single, in runs of 3 and 20, in every
    field, of every kind) before and after an overload's onset: every hostile
    sample that hits a field the monitor reads is rejected with the right
    fault and counted, every other sample is used, no alarm rises before the onset, and both monitors detect the
    overload no later than the rejected samples delay them (plus the slack
    of a gap's transient, 10 ms)."""
    gains = _gains()
    clean = eq.overload_stream(gains, N, ONSET)
    monitors = monitors_from_gains(gains)
    reference = eq.detections(monitors, clean, ONSET)
    rng = np.random.default_rng(2024)
    for case in range(1000):
        data, hostile = eq.hostile_cases(clean, rng, 20, N - 30)
        got = eq.detections(monitors, data, ONSET, hostile)
        for i, k in enumerate(got):
            assert k is not None, (case, i, sorted(hostile))
            assert eq.allowed_delay(reference[i], hostile, ONSET, k, monitors[i].fields), (
                case, i, k, reference[i])


def test_a_monitor_checks_the_fields_its_parts_read():
    dob, pi, momentum, kalman = monitors_from_gains(_gains())
    assert dob.fields == ("qdot", "tau_pid", "inertia")
    assert pi.fields == kalman.fields == ("q", "qdot", "u", "inertia")
    assert momentum.fields == ("qdot", "u", "inertia", "coriolis", "coriolis_transposed")
    s = ControllerSample(2)
    s.inertia[...] = np.eye(2)
    s.gravity[0] = math.nan  # read by none (constant thresholds)
    s.u[1] = math.inf  # read by the PI and momentum observers
    dob.step(s)
    pi.step(s)
    momentum.step(s)
    assert dob.sample_fault == SampleFault.NONE and pi.sample_fault == SampleFault.NON_FINITE
    assert momentum.sample_fault == SampleFault.NON_FINITE
    s.u[1] = 0.0
    s.coriolis_transposed[0] = 2e6  # read by the momentum observer only
    dob.step(s)
    pi.step(s)
    momentum.step(s)
    assert dob.sample_fault == SampleFault.NONE and pi.sample_fault == SampleFault.NONE
    assert momentum.sample_fault == SampleFault.OUT_OF_RANGE


def ldlt_matrix(pivots, seed):
    """``L D L^T`` with a seeded random unit lower ``L``: its LDL^T pivots are ``pivots``."""
    n = len(pivots)
    rng = np.random.default_rng(seed)
    L = np.eye(n) + np.tril(rng.uniform(-0.5, 0.5, (n, n)), -1)
    H = L @ np.diag(pivots) @ L.T
    return 0.5 * (H + H.T)  # the same matrix, its rounding made symmetric


def inertia_cases(n, seed):
    """Matrices whose inertia verdict is known by construction, as ``(H, SampleFault)``.

    ``well``: the clean ``L D L^T`` (pivots 0.5..2), one entry off its mirror
    by 0.5 and by 2 times ``SYMMETRY_TOLERANCE (|H_ii| + |H_jj|)`` (pair (2, 1),
    0-based: the tolerance is the check's rule), and each triangle alone.
    ``floor``: for each joint, its pivot 0.1 % below and above
    ``INERTIA_FLOOR`` (the others kept): ill-conditioned but decided.
    """
    from observers.core import INERTIA_FLOOR, SYMMETRY_TOLERANCE

    base = np.linspace(0.5, 2.0, n)
    H = ldlt_matrix(base, seed)
    i, j = (n - 1, 1) if n > 2 else (1, 0)
    width = abs(H[i, i]) + abs(H[j, j])
    well = [(H, SampleFault.NONE)]
    for offset, expected in ((0.5, SampleFault.NONE), (2.0, SampleFault.INERTIA)):
        M = H.copy()
        M[i, j] += offset * SYMMETRY_TOLERANCE * width
        well.append((M, expected))
    well += [(np.triu(H), SampleFault.INERTIA), (np.tril(H), SampleFault.INERTIA)]
    floor = []
    for joint in range(n):
        for factor, expected in ((0.999, SampleFault.INERTIA), (1.001, SampleFault.NONE)):
            pivots = base.copy()
            pivots[joint] = factor * INERTIA_FLOOR
            floor.append((ldlt_matrix(pivots, seed), expected))
    return well, floor


@pytest.mark.parametrize("n", [2, 3, 7])
def test_the_inertia_check_reads_the_ldlt_pivots_of_a_symmetric_matrix(n):
    """H = L D L^T built with known pivots D: a pivot 0.1 % above the inertia
    floor passes, 0.1 % below is rejected, whichever joint it is; numpy's
    Cholesky factor gives the built pivots back (the construction checked by
    a second route, to 1e-12).  Asymmetry is rejected beyond
    SYMMETRY_TOLERANCE of |H_ii| + |H_jj| and accepted within it; an upper
    triangle alone, which the old elimination accepted (its pivots are the
    diagonal), is rejected, and so is the lower one."""
    from observers.core import inertia_fault

    well, floor = inertia_cases(n, seed=n)
    H = well[0][0]
    chol = np.linalg.cholesky(H)
    assert np.allclose(np.diag(chol) ** 2, np.linspace(0.5, 2.0, n), rtol=1e-12, atol=0)
    for k, (M, expected) in enumerate(well + floor):
        assert inertia_fault(M.ravel().tolist()) == expected, k
    assert [e for _, e in well].count(SampleFault.INERTIA) == 3
    assert [e for _, e in floor].count(SampleFault.INERTIA) == n
