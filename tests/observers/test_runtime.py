"""Runtime pieces (numpy only): band, load gain, DOB, thresholds, detector."""

from __future__ import annotations

import numpy as np
import pytest

from observers import (
    CellScaledThreshold,
    ConstantThreshold,
    ControllerSample,
    DisturbanceObserver,
    EnvelopeThreshold,
    Incident,
    JointStatus,
    LoadGain,
    LoadMonitor,
    LowVelocityBand,
    OverloadDetector,
    SampleFault,
    ThresholdCells,
)

TS = 1e-3


def _band(n: int = 1, dwell: int = 3) -> LowVelocityBand:
    return LowVelocityBand([0.05] * n, [0.1] * n, dwell)


# ----------------------------------------------------------------- band
def test_band_starts_unobservable_and_needs_dwell_to_leave():
    band = _band(dwell=3)
    assert not band.update(np.array([0.0]))[0]
    # Above exit for 2 samples: still in the band; the 3rd releases it.
    assert not band.update(np.array([0.2]))[0]
    assert not band.update(np.array([0.2]))[0]
    assert band.update(np.array([0.2]))[0]


def test_band_single_sample_excursion_does_not_release():
    band = _band(dwell=3)
    for v in [0.2, 0.2, 0.07, 0.2, 0.2]:  # the dip between enter and exit resets the run
        assert not band.update(np.array([v]))[0]
    assert band.update(np.array([0.2]))[0]


def test_band_hysteresis_between_enter_and_exit():
    band = _band(dwell=1)
    assert band.update(np.array([0.2]))[0]
    # Between enter (0.05) and exit (0.1) an observable joint stays observable...
    assert band.update(np.array([0.07]))[0]
    # ...and falls into the band at once below enter, for either sign.
    assert not band.update(np.array([-0.04]))[0]
    # Between enter and exit an unobservable joint stays unobservable.
    assert not band.update(np.array([-0.07]))[0]


def test_band_non_finite_speed_is_unobservable():
    band = _band(n=2, dwell=1)
    band.update(np.array([0.5, 0.5]))
    obs = band.update(np.array([np.nan, 0.5]))
    assert obs.tolist() == [False, True]


def test_band_with_gain_is_the_band_and_the_gain_in_one_pass():
    """advance_with_gain gives the reference runtime's band and what
    LoadGain.values gives, on speeds through the band, at standstill, signed
    zeros and non-finite values."""
    import equivalence  # tests/observers, on pytest's pythonpath

    reference = equivalence.load_reference()
    rng = np.random.default_rng(7)
    gain = LoadGain([0.14, 0.2, 0.0], [0.05, 0.0, 0.03], [0.02, 0.1, 0.05])
    fused, alone = _band(3, dwell=2), _band(3, dwell=2)
    ref_band = reference.LowVelocityBand([0.05] * 3, [0.1] * 3, 2)
    speeds = rng.choice([0.0, -0.0, 0.04, -0.07, 0.09, 0.3, -1.2, 40.0, np.nan, np.inf],
                        size=(400, 3)).tolist()
    for qdot in speeds:
        observable, values = fused.advance_with_gain(qdot, gain)
        assert observable == ref_band.update(np.array(qdot)).tolist()
        np.testing.assert_array_equal(values, gain.values(qdot))  # value for value, NaN where NaN
        assert fused.observable.tolist() == observable == alone.advance(qdot)  # the band alone


def test_band_rejects_bad_parameters():
    with pytest.raises(ValueError, match="exit > enter"):
        LowVelocityBand([0.1], [0.1], 1)
    with pytest.raises(ValueError, match="dwell_samples"):
        LowVelocityBand([0.05], [0.1], 0)
    assert LowVelocityBand.from_seconds([0.05], [0.1], 0.02, 1e-3).dwell == 20


# ------------------------------------------------------------ load gain
def test_load_gain_is_odd_and_zero_at_standstill():
    gain = LoadGain([0.15, 0.1], [0.05, 0.02], [0.02, 0.05])
    v = np.array([0.3, -0.01])
    expected = np.array([(0.15 + 0.05 * np.exp(-0.3 / 0.02)), -(0.1 + 0.02 * np.exp(-0.01 / 0.05))])
    np.testing.assert_allclose(gain(v), expected, rtol=1e-15)
    np.testing.assert_allclose(gain(-v), -expected, rtol=1e-15)
    assert gain(np.zeros(2)).tolist() == [0.0, 0.0]
    with pytest.raises(ValueError, match="qs"):
        LoadGain([0.1], [0.0], [0.0])


# ------------------------------------------------------------------ DOB
def _dob(kd: float = 25.0, dwell: int = 1) -> DisturbanceObserver:
    return DisturbanceObserver([kd], TS, LoadGain([0.15], [0.05], [0.02]), _band(dwell=dwell))


def _sample(qdot: float, inertia: float, tau_pid: float) -> ControllerSample:
    s = ControllerSample(1)
    s.qdot[:] = qdot
    s.inertia[:] = inertia
    s.tau_pid[:] = tau_pid
    return s


def test_dob_matches_exact_discretisation_of_eq14():
    """Step response of the ZOH-discretised first-order filter, in closed form."""
    dob = _dob(kd=25.0, dwell=1)
    v = 1.0
    F_L = 0.15 + 0.05 * np.exp(-v / 0.02)
    s = _sample(v, 2.0, 1.5)
    raw = 2.0 * 1.5 / F_L  # F_L^-1 H tau_PID, eq 12
    est = [dob.step(s)[0] for _ in range(200)]
    k = np.arange(1, 201)
    expected = raw * (1.0 - np.exp(-25.0 * TS * k))
    np.testing.assert_allclose(est, expected, rtol=1e-12)


def test_dob_reads_the_same_load_in_both_directions():
    a, b = _dob(), _dob()
    for _ in range(3000):
        ea = a.step(_sample(0.5, 3.0, 1.0))[0]
        eb = b.step(_sample(-0.5, 3.0, -1.0))[0]
    assert ea == pytest.approx(eb, rel=1e-12)
    assert ea > 0


def test_dob_holds_estimate_in_the_band():
    dob = _dob()
    for _ in range(500):
        dob.step(_sample(0.5, 3.0, 1.0))
    held = dob.estimate.copy()
    for _ in range(100):  # standing still with a large PID output
        dob.step(_sample(0.0, 3.0, 50.0))
    np.testing.assert_array_equal(dob.estimate, held)
    assert not dob.observable[0]


def test_dob_validates_its_parameters():
    with pytest.raises(ValueError, match="kd_rad_s"):
        DisturbanceObserver([0.0], TS, LoadGain([0.1], [0.0], [0.1]), _band())
    with pytest.raises(ValueError, match=r"kd_rad_s: expected shape \(1,\)"):
        DisturbanceObserver([1.0, 2.0], TS, LoadGain([0.1], [0.0], [0.1]), _band())
    with pytest.raises(ValueError, match="sample_time_s"):
        DisturbanceObserver([1.0], -1.0, LoadGain([0.1], [0.0], [0.1]), _band())


# ------------------------------------------------------------ thresholds
def test_envelope_threshold_converges_to_its_steady_state():
    """Only a mass bound and gravity: limit -> base/(1-eps_L) + eps_m |g| / |F_L|."""
    alpha = 1.0 - np.exp(-25.0 * TS)
    thr = EnvelopeThreshold([10.0], inertia=0.0, mass=0.05, friction=0.0, load_friction=0.05,
                            filter_alpha=[alpha])
    s = ControllerSample(1)
    s.gravity[:] = 40.0
    F_L = np.array([-0.2])  # the bound uses |F_L|
    for _ in range(2000):
        lim = thr.limits(s, F_L, np.array([True]))
    assert lim[0] == pytest.approx(10.0 / 0.95 + 0.05 * 40.0 / 0.2, rel=1e-9)
    # In the band the bound is held even if F_L vanishes.
    held = lim.copy()
    lim = thr.limits(s, np.array([0.0]), np.array([False]))
    np.testing.assert_array_equal(lim, held)


def test_envelope_threshold_inertial_and_friction_terms():
    thr = EnvelopeThreshold([1.0, 1.0], inertia=0.05, mass=0.02, friction=0.1, load_friction=0.0,
                            filter_alpha=[1.0, 1.0])  # alpha = 1: no filtering
    s = ControllerSample(2)
    s.inertia[:] = [[4.0, -1.0], [-1.0, 2.0]]
    s.qdd_d[:] = [1.0, -2.0]
    s.coriolis[:] = [0.5, -0.25]
    s.gravity[:] = [3.0, -1.0]
    s.static_friction[:] = [-2.0, 1.0]
    lim = thr.limits(s, np.array([0.1, -0.2]), np.array([True, True]))
    eps_h = 0.05  # max(inertia, mass)
    inertial = np.array([4 * 1 + 1 * 2 + 0.5, 1 * 1 + 2 * 2 + 0.25])
    numer = eps_h * inertial + 0.02 * np.array([3.0, 1.0]) + 0.1 * np.array([2.0, 1.0])
    np.testing.assert_allclose(lim, 1.0 + numer / np.array([0.1, 0.2]), rtol=1e-12)


def _scaled_envelope() -> tuple[CellScaledThreshold, EnvelopeThreshold, list[list[float]]]:
    """An envelope rule on two joints, scaled per cell, and an unscaled copy of the rule."""
    cells = ThresholdCells([[-np.pi, 0.0, np.pi]], [[0.1, 0.5, 2.0], [0.1, 1.0]])
    rng = np.random.default_rng(6)
    scales = [rng.uniform(0.5, 2.0, cells.count(j)).tolist() for j in range(2)]

    def rule() -> EnvelopeThreshold:
        return EnvelopeThreshold([10.0, 5.0], inertia=0.05, mass=0.05, friction=0.05,
                                 load_friction=0.05, filter_alpha=[0.1, 0.1])

    return CellScaledThreshold(rule(), scales, cells), rule(), scales


def test_learned_scales_multiply_the_rule_in_the_cell_of_each_sample():
    """limit_i = scale_i[cell] * rule_i, the cell found by hand from q2, the sign and |q'_i|."""
    scaled, rule, scales = _scaled_envelope()
    rng = np.random.default_rng(7)
    s = ControllerSample(2)
    s.inertia[:] = [[2.0, 0.3], [0.3, 1.0]]
    gain, observable = np.array([0.15, -0.12]), np.array([True, True])
    seen = set()
    for _ in range(300):
        s.q[:] = rng.uniform(-4.0, 4.0, 2)
        s.qdot[:] = rng.uniform(-2.5, 2.5, 2)
        s.qdd_d[:] = rng.normal(0.0, 3.0, 2)
        s.gravity[:] = rng.normal(0.0, 5.0, 2)
        got = scaled.limits(s, gain, observable).copy()
        base = rule.limits(s, gain, observable)
        wrapped = (s.q[1] + np.pi) % (2 * np.pi) - np.pi
        config = 0 if wrapped < 0.0 else 1
        for j, (edges, m) in enumerate([([0.5], 2), ([], 1)]):
            interval = int(np.searchsorted(edges, abs(s.qdot[j]), side="right"))
            cell = (config * 2 + (0 if s.qdot[j] > 0 else 1)) * m + interval
            seen.add((j, cell))
            assert got[j] == pytest.approx(scales[j][cell] * base[j], rel=1e-15)
    assert len(seen) == 8 + 4  # every cell of both joints was visited


def test_a_hostile_position_is_rejected_when_learned_scales_read_it():
    """q is read by the learned scales only: a NaN there is flagged, held, never a verdict."""
    scaled, _, _ = _scaled_envelope()
    mon = LoadMonitor("dob", DisturbanceObserver([25.0, 25.0], TS, LoadGain([0.14, 0.14], [0.05, 0.05],
                                                                            [0.02, 0.02]),
                                                 _band(2, dwell=1)),
                      scaled, OverloadDetector(2))
    assert "q" in mon.fields
    s = ControllerSample(2)
    s.inertia[:] = [[2.0, 0.0], [0.0, 1.0]]
    s.qdot[:] = [1.0, 1.0]
    for _ in range(5):
        mon.step(s)
    limits = mon.limits.copy()
    s.q[:] = [0.0, np.nan]
    mon.step(s)
    assert mon.sample_fault == SampleFault.NON_FINITE
    assert (mon.detector.status == JointStatus.INVALID).all()
    np.testing.assert_array_equal(mon.limits, limits)


# -------------------------------------------------------------- detector
def _run(det: OverloadDetector, est, lim, obs):
    return det.update(np.asarray(est, float), np.asarray(lim, float), np.asarray(obs, bool))


def test_detector_persistence_and_release():
    det = OverloadDetector(1, release_ratio=0.9, persistence_samples=3)
    for _ in range(2):
        assert not _run(det, [12.0], [10.0], [True])[0]
    assert _run(det, [12.0], [10.0], [True])[0]  # third sample over the limit
    assert _run(det, [9.5], [10.0], [True])[0]  # hysteresis: 9.5 > 0.9 * 10
    assert not _run(det, [8.9], [10.0], [True])[0]
    assert det.status[0] == JointStatus.NORMAL


def test_detector_holds_and_reports_unobservable():
    det = OverloadDetector(1, persistence_samples=1)
    assert _run(det, [12.0], [10.0], [True])[0]
    # Standing still: the decision is held, the status says unobservable.
    assert _run(det, [0.0], [10.0], [False])[0]
    assert det.status[0] == JointStatus.UNOBSERVABLE
    det.reset()
    assert not _run(det, [0.0], [10.0], [False])[0]
    assert det.status[0] == JointStatus.UNOBSERVABLE  # never a stale NORMAL


def test_detector_classifies_incidents():
    det = OverloadDetector(2, persistence_samples=1, collision_window_samples=5)
    _run(det, [12.0, 1.0], [10.0, 10.0], [True, True])
    assert det.incident == Incident.OVERLOAD
    for _ in range(3):
        _run(det, [12.0, 1.0], [10.0, 10.0], [True, True])
    _run(det, [12.0, 11.0], [10.0, 10.0], [True, True])  # joint 2 within the window
    assert det.incident == Incident.COLLISION
    for _ in range(2):
        _run(det, [1.0, 1.0], [10.0, 10.0], [True, True])
    assert det.incident == Incident.NONE
    # A second joint rising after the window is a new, single-joint incident.
    _run(det, [12.0, 1.0], [10.0, 10.0], [True, True])
    for _ in range(10):
        _run(det, [12.0, 1.0], [10.0, 10.0], [True, True])
    _run(det, [12.0, 12.0], [10.0, 10.0], [True, True])
    assert det.incident == Incident.OVERLOAD


def test_alarm_arrays_are_read_only_new_every_sample_and_keep_their_values():
    det = OverloadDetector(2, persistence_samples=1)
    history = [_run(det, est, [10.0, 10.0], [True, True])
               for est in ([12.0, 1.0], [12.0, 1.0], [1.0, 12.0], [1.0, 1.0])]
    assert [a.tolist() for a in history] == [[True, False], [True, False], [False, True],
                                             [False, False]]
    assert len({id(a) for a in history}) == len(history)  # a new array every sample
    for a in history:
        assert not a.flags.writeable
        with pytest.raises(ValueError, match="read-only"):
            a[0] = True
    det.reset()
    assert det.alarm.tolist() == [False, False] and history[0].tolist() == [True, False]
    held = det.hold(1)  # a rejected sample: the held alarms, as a new read-only array
    assert held is det.alarm and all(held is not a for a in history)
    assert held.tolist() == [False, False] and not held.flags.writeable
    assert det.status.tolist() == [int(JointStatus.INVALID)] * 2


def test_a_constant_threshold_cannot_be_changed_under_its_detector():
    thr = ConstantThreshold([10.0, 12.0])
    with pytest.raises(ValueError, match="read-only"):
        thr.value[0] = float("nan")  # it would blind the detector (decide() trusts it)
    assert thr.update([0.1, 0.1], [True, True])[1] == [10.0, 12.0]


def test_negative_apparent_load_is_an_external_force():
    det = OverloadDetector(2, persistence_samples=1)
    _run(det, [-15.0, 1.0], [10.0, 10.0], [True, True])
    assert det.alarm.tolist() == [True, False]
    assert det.incident == Incident.COLLISION


def test_monitor_composes_estimator_threshold_detector():
    dob = _dob(dwell=1)
    mon = LoadMonitor("dob", dob, ConstantThreshold([15.0]), OverloadDetector(1, persistence_samples=1))
    s = _sample(1.0, 2.0, 1.5)  # raw estimate 20 Nm > 15
    alarms = [bool(mon.step(s)[0]) for _ in range(200)]
    first = alarms.index(True)
    # First-order response crosses 15/20 of its final value at -ln(1 - 0.75)/kd.
    assert first + 1 == int(np.ceil(-np.log(0.25) / (25.0 * TS)))
    np.testing.assert_array_equal(mon.limits, [15.0])


def test_negative_crossing_upgrades_an_ongoing_incident():
    """A joint-2 alarm, then joint 1 pushed below -limit after the window closed."""
    det = OverloadDetector(2, persistence_samples=1, collision_window_samples=3)
    _run(det, [1.0, 12.0], [10.0, 10.0], [True, True])
    for _ in range(10):
        _run(det, [1.0, 12.0], [10.0, 10.0], [True, True])
    assert det.incident == Incident.OVERLOAD
    _run(det, [-11.0, 12.0], [10.0, 10.0], [True, True])
    assert det.incident == Incident.COLLISION


# ------------------------------------------------ PI observer: leaving a stretch with nothing to do
def _pi_stream(n: int, samples: int, seed: int) -> dict[str, np.ndarray]:
    """Joints observable, then all in the band for 60 samples, then joint 2 leaves it at 0.3 rad/s."""
    import equivalence as eq

    gains = eq.synthetic_gains(n, seed=seed, config_breakpoints=[-np.pi, 0.0, np.pi],
                               speed_breakpoints=[0.05, 0.5, 1.5], drop_fraction=0.0)
    lg = gains["observer"]["load_gain"]
    data = eq.random_stream(n, samples, seed, [30.0] * n, F_CL=lg["F_CL"], F_SCL=lg["F_SCL"],
                            qs=lg["qs_rad_s"])
    data["qdot"][:300] = 0.4  # observable, inside the partition
    data["qdot"][300:360] = 0.01  # every joint in the band: no load to estimate
    data["qdot"][360:] = 0.01
    data["qdot"][360:, 1] = 0.3
    data["q"][300:] = data["q"][300] + 1e-3 * np.cumsum(data["qdot"][300:], axis=0)
    return gains, data


def _pi_estimates(gains: dict, data: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    from observers import PIObserver

    pi = PIObserver(gains, sample_time_s=gains["sample_time_s"])
    n = gains["n_joints"]
    out: dict[str, list] = {"estimate": [], "observable": [], "disturbance": [], "cell": []}
    for k in range(data["q"].shape[0]):
        s = ControllerSample(n)
        s.q, s.qdot, s.u, s.inertia = data["q"][k], data["qdot"][k], data["u"][k], data["inertia"][k]
        out["estimate"].append(pi.step(s).copy())
        out["observable"].append(pi.observable.copy())
        out["disturbance"].append(pi.disturbance.copy())
        out["cell"].append(pi.cell)
    return {k: np.array(v) for k, v in out.items()}


def test_pi_estimates_the_disturbances_while_every_joint_is_in_the_band():
    """With no load observable the empty pattern's cell runs: loads held, disturbances estimated.

    The cell is the one of the empty pattern at the sample's configuration
    (read from the gains file); the held loads do not move by a bit; the
    disturbances move; the joint that leaves the band starts from its held
    load.  (The synthetic gains are stable, not designed: what the estimates
    are worth is measured on planar-3dof, tests/design/test_three_link.py.)
    """
    gains, data = _pi_stream(2, 600, seed=5)
    run = _pi_estimates(gains, data)
    gap = np.flatnonzero(~run["observable"].any(axis=1))
    gap = gap[gap >= 300]  # the stretch in the band (the joints also start in it)
    assert gap.size > 10 and gap[-1] + 1 < 600 and run["observable"][gap[-1] + 1:].any()
    bp = gains["partition"]["configuration"][0]["breakpoints_rad"]
    empty = {tuple(c["config_index"]): c["index"] for c in gains["cells"] if not c["observable"]}
    for k in gap:
        wrapped = (data["q"][k, 1] + np.pi) % (2 * np.pi) - np.pi
        assert run["cell"][k] == empty[(int(np.searchsorted(bp, wrapped)) - 1,)]
    np.testing.assert_array_equal(run["estimate"][gap], np.repeat(run["estimate"][gap[:1]], gap.size, 0))
    assert np.ptp(run["disturbance"][gap], axis=0).min() > 0.0
    k = gap[-1] + 1
    assert run["observable"][k, 1]
    base = run["estimate"]
    assert abs(base[k, 1] - base[k - 1, 1]) < 0.05 * max(1.0, abs(base[k - 1, 1]))
