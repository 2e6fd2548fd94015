"""Hostile controller samples in the compiled monitors, in lockstep with numpy.

observer.c checks every sample as :mod:`observers.core` does (non-finite
values, magnitudes above ``SAMPLE_LIMIT``, inertia matrices that are not
symmetric positive definite) and rejects it the same way: nothing moves, alarms are
held, every status reads ``LW_INVALID``.  The numpy monitors built from the
same gains file (:func:`observers.monitors_from_gains`) are the reference,
sample by sample.
"""

from __future__ import annotations

import math
import shutil

import equivalence as eq  # tests/observers, on the test path (pyproject)
import numpy as np
import pytest

from design.codegen.c_export import observer_sources
from design.model.native import compile_library
from observers import (
    SAMPLE_LIMIT,
    ControllerSample,
    JointStatus,
    SampleFault,
    ThresholdCells,
    monitors_from_gains,
    verify_gains,
)
from observers.native import NativeMonitor

needs_cc = pytest.mark.skipif(shutil.which("cc") is None, reason="no system C compiler (cc)")



FIELDS = eq.FIELDS


def _gains(n: int, envelope: bool, learned_scale_seed: int | None = None):
    threshold = None
    if envelope:
        threshold = {"kind": "envelope", "base_Nm": [12.0 + 2.0 * j for j in range(n)],
                     "bounds": {"inertia": 0.05, "mass": 0.04, "friction": 0.1,
                                "load_friction": 0.05}}
    config = [-math.pi + k * math.pi / 2 for k in range(4)] + [math.pi] if n == 2 else [
        -math.pi, 0.0, math.pi]
    return eq.synthetic_gains(n, seed=21, config_breakpoints=config,
                              speed_breakpoints=[0.05, 0.5, 1.5], threshold=threshold,
                              learned_scale_seed=learned_scale_seed)


def _stream(gains, N, seed, load_scale=1.0):
    """``N`` samples whose loads are relative to ``load_scale`` times the constant limits
    (with scales of up to 2 learned, twice them: its overloads still exceed the limits)."""
    lg = gains["observer"]["load_gain"]
    limits = [load_scale * (30.0 - 5.0 * j) for j in range(gains["n_joints"])]
    return eq.random_stream(gains["n_joints"], N, seed, limits, F_CL=lg["F_CL"],
                            F_SCL=lg["F_SCL"], qs=lg["qs_rad_s"])


def _step_both(numpy_monitors, native, data, N, n, limits=None, estimate_rtol=None):
    """Step both runtimes in lockstep, asserting agreement at every sample.

    Returns per sample and monitor (fault, alarms, C statuses); with
    ``limits`` (a list), appends each sample's C limits per monitor to it.
    ``estimate_rtol(k, name)``: the estimates' relative agreement at sample
    ``k`` for monitor ``name`` (1e-11 without it; a load gain F_L far below 1
    divides the rounding of both sums by it).
    """
    s_py, s_c = ControllerSample(n), ControllerSample(n)
    rows = []
    for k in range(N):
        for f in FIELDS:
            getattr(s_py, f)[...] = data[f][k]
            getattr(s_c, f)[...] = data[f][k]
        row = []
        for mon_py, mon_c in zip(numpy_monitors, native, strict=True):
            a_py = mon_py.step(s_py).tolist()
            a_c = mon_c.step(s_c).tolist()
            assert a_py == a_c, (k, mon_py.name, a_py, a_c)
            assert mon_py.detector.status.tolist() == mon_c.detector.status.tolist(), k
            assert int(mon_py.detector.incident) == mon_c.detector.incident, k
            assert int(mon_py.sample_fault) == int(mon_c.sample_fault), (k, mon_py.name)
            assert mon_py.rejected_samples == mon_c.rejected_samples, k
            scale = max(1.0, float(np.abs(mon_py.estimator.estimate).max()))
            rtol = 1e-11 if estimate_rtol is None else estimate_rtol(k, mon_py.name)
            assert np.abs(mon_c.estimator.estimate - mon_py.estimator.estimate).max() <= (
                rtol * scale), (k, mon_py.name)
            assert np.abs(mon_c.limits - mon_py.limits).max() <= 1e-11 * max(1.0, float(
                np.abs(mon_py.limits).max()))
            if hasattr(mon_py.estimator, "certified"):  # the PI step on either table
                obs = mon_c.state.obs
                assert mon_py.estimator.certified == bool(
                    obs.in_range and obs.has_gain and obs.gain_certified), (k, mon_py.name)
            row.append((int(mon_py.sample_fault), a_py, mon_c.detector.status.tolist()))
        rows.append(row)
        if limits is not None:
            limits.append([mon_c.limits.tolist() for mon_c in native])
    return rows


def _sample(data, k, n):
    sample = ControllerSample(n)
    for f in FIELDS:
        getattr(sample, f)[...] = data[f][k]
    return sample


def _rule_and_scales(gains):
    """The rule's limits before any sample (the constant, or the envelope's floor)
    and the verified table's learned scales."""
    thr = gains["detector"]["threshold"]
    if thr["kind"] == "constant":
        rule = thr["tau_Lmax_Nm"]
    else:
        rule = [b / (1.0 - thr["bounds"]["load_friction"]) for b in thr["base_Nm"]]
    return rule, verify_gains(gains).learned_scales


def _initial_limits(gains):
    """Per monitor, the limits after init: the rule's times each joint's first-cell scale."""
    rule, scales = _rule_and_scales(gains)
    return [[row[0] * r for row, r in zip(scales[name], rule, strict=True)]
            for name in ("dob", "pi", "momentum", "kalman")]


def _check_learned_limits(gains, data, rows, limits):
    """The compiled limits against the learned scales, from numbers of the file.

    At every sample a monitor used, joint ``j``'s limit is the rule's times
    the scale of the cell :class:`observers.ThresholdCells` puts the sample
    in -- exactly, for the constant rule; for the envelope, the quotient is
    at least the envelope's floor.  A rejected sample holds the limits.
    Returns the cells visited per joint.
    """
    table = verify_gains(gains)
    cells = ThresholdCells(table.config_breakpoints, table.speed_breakpoints)
    constant = gains["detector"]["threshold"]["kind"] == "constant"
    rule, _ = _rule_and_scales(gains)
    visited = [set() for _ in range(table.n)]
    for m, (name, held) in enumerate(zip(("dob", "pi", "momentum", "kalman"),
                                         _initial_limits(gains), strict=True)):
        scales = table.learned_scales[name]
        for k, row in enumerate(rows):
            if row[m][0] == int(SampleFault.NONE):
                where = cells.locate(data["q"][k].tolist(), data["qdot"][k].tolist())
                for j, c in enumerate(where):
                    visited[j].add(c)
                    scaled = limits[k][m][j]
                    if constant:
                        assert scaled == scales[j][c] * rule[j], (k, name, j)
                    else:
                        assert scaled / scales[j][c] >= rule[j] * (1.0 - 1e-15), (k, name, j)
                held = limits[k][m]
            else:
                assert limits[k][m] == held, (k, name)
    return visited


@needs_cc
@pytest.mark.parametrize("learned", [None, 8], ids=["rule", "learned"])
@pytest.mark.parametrize("envelope", [False, True], ids=["constant", "envelope"])
@pytest.mark.parametrize("n", [2, 3], ids=["2dof", "3dof"])
def test_compiled_monitors_reject_hostile_samples_as_numpy_does(n, envelope, learned):
    """With learned scales too: every monitor then reads q (a bad q is
    rejected by all four, not by the PI and Kalman monitors alone) and its
    limits are the rule's scaled per threshold cell."""
    gains = _gains(n, envelope, learned)
    lib = compile_library(observer_sources(gains), f"lw_hostile_{n}")
    N = 2500
    data = _stream(gains, N, seed=5 + n, load_scale=1.0 if learned is None else 2.0)
    rng = np.random.default_rng(17 + n)
    hostile = {}
    for k in rng.choice(np.arange(100, N), 80, replace=False):
        hostile[int(k)] = eq.corrupt(data, rng, int(k))
    numpy_monitors = monitors_from_gains(gains)
    native = [NativeMonitor(str(lib), kind, n) for kind in ("dob", "pi", "momentum", "kalman")]
    if learned is not None:
        assert [m.limits.tolist() for m in native] == _initial_limits(gains)
    limits = []
    rows = _step_both(numpy_monitors, native, data, N, n, limits)
    invalid = [int(JointStatus.INVALID)] * n
    for mon_py, mon_c in zip(numpy_monitors, native, strict=True):
        assert mon_py.fields == mon_c.fields
        assert ("q" in mon_py.fields) == (learned is not None or mon_py.name in ("pi", "kalman"))
    if learned is not None:
        visited = _check_learned_limits(gains, data, rows, limits)
        assert all(len(v) > 1 for v in visited), visited
    for k, corruptions in hostile.items():
        for m, (fault, alarm, status) in enumerate(rows[k]):
            expected = eq.expected_fault(corruptions, numpy_monitors[m].fields)
            assert fault == expected, (k, m, fault, expected)
            if expected:
                assert status == invalid and alarm == rows[k - 1][m][1], (k, m)
    for m, (mon_py, mon_c) in enumerate(zip(numpy_monitors, native, strict=True)):
        count = sum(1 for c in hostile.values() if eq.expected_fault(c, mon_py.fields))
        assert mon_py.rejected_samples == mon_c.rejected_samples == count > 20, m
    # The stream's overloads are still detected, by both monitors.
    for m in range(2):
        assert any(any(row[m][1]) for row in rows)


@needs_cc
@pytest.mark.parametrize("n", [2, 3], ids=["2dof", "3dof"])
def test_compiled_threshold_cells_at_the_partition_edges_are_numpy_cells(n):
    """Angles and speeds on the breakpoints, a last bit either side of them,
    at +-pi and turns away, up to the sample limit, speeds of either zero:
    the compiled cell lookup (its wrap of the angle included) picks
    observers.ThresholdCells's cell every time, and every cell of every joint
    is visited."""
    gains = _gains(n, False, learned_scale_seed=12)
    lib = compile_library(observer_sources(gains), f"lw_hostile_cells_{n}")
    N = 1200
    data = _stream(gains, N, seed=40 + n)
    table = verify_gains(gains)
    angles = []
    for bp in {v for axis in table.config_breakpoints for v in axis}:
        for turns in (0, 1, -1, 3, -7, 1000):
            a = bp + 2.0 * math.pi * turns
            angles += [a, math.nextafter(a, math.inf), math.nextafter(a, -math.inf)]
    angles += [0.0, -0.0, 1e-300, -1e-300, 1e6, -1e6, 123456.789, -98765.4321]
    speeds = [s * v for v in (*table.speed_breakpoints[0], 0.0, 0.01, 2.5) for s in (1.0, -1.0)]
    speeds += [math.nextafter(v, d) * s for v in table.speed_breakpoints[0]
               for d in (0.0, math.inf) for s in (1.0, -1.0)]
    rng = np.random.default_rng(n)
    data["q"][:, 1:] = rng.choice(angles, (N, n - 1))
    data["qdot"][...] = rng.choice(speeds, (N, n))
    numpy_monitors = monitors_from_gains(gains)
    native = [NativeMonitor(str(lib), kind, n) for kind in ("dob", "pi", "momentum", "kalman")]
    for mon in native:  # initialised, and again after a reset
        mon.step(_sample(data, 0, n))
        mon.reset()
    assert [mon.limits.tolist() for mon in native] == _initial_limits(gains)
    limits = []
    rows = _step_both(numpy_monitors, native, data, N, n, limits)
    assert all(row[m][0] == int(SampleFault.NONE) for row in rows for m in range(4))
    visited = _check_learned_limits(gains, data, rows, limits)
    cells = ThresholdCells(table.config_breakpoints, table.speed_breakpoints)
    assert [sorted(v) for v in visited] == [list(range(cells.count(j))) for j in range(n)]


@needs_cc
def test_compiled_limit_holds_where_the_scaled_limit_would_overflow():
    """Joint 2 without a Coulomb level: its F_L is 1e-11 at the partition's top
    speed (1.5 rad/s; a file with less is refused) and about 1e-303 at a
    measured speed far beyond it.  There the envelope's bias bound grows to
    some 4e306, finite, and the scale of 1e3 learned for positive speeds
    (the last interval's, as every faster sample) would make the limit
    infinite.  Both runtimes then hold joint 2's last limit (the sample is
    still used, nothing is rejected); while the joint runs backwards, where
    the scales are the seed's, its limit moves again."""
    gains = _gains(2, True, learned_scale_seed=5)
    lg = gains["observer"]["load_gain"]
    lg["F_CL"][1] = 0.0
    lg["qs_rad_s"][1] = 1.5 / math.log(lg["F_SCL"][1] / 1e-11)
    fast = lg["qs_rad_s"][1] * (math.log(lg["F_SCL"][1]) + 303.0 * math.log(10.0))
    assert 30.0 < fast < SAMPLE_LIMIT
    intervals = 2  # joint 2's speed intervals: cell c has the sign (c // intervals) % 2
    for rows in gains["learned_thresholds"]["scales"].values():
        rows[1] = [1e3 if (c // intervals) % 2 == 0 else v for c, v in enumerate(rows[1])]
    lib = compile_library(observer_sources(gains), "lw_hostile_hold")
    N = 1000
    data = _stream(gains, N, seed=3)
    data["qdot"][:, 0] = 0.8
    data["qdot"][:, 1] = 0.02  # in the band until sample 200
    forward = (np.arange(N) // 100) % 2 == 0
    data["qdot"][200:, 1] = np.where(forward[200:], fast, -fast)
    data["qdd_d"][:, 1] = 1e5
    data["tau_pid"][...] = 0.0
    numpy_monitors = monitors_from_gains(gains)
    native = [NativeMonitor(str(lib), kind, 2) for kind in ("dob", "pi", "momentum", "kalman")]
    limits = []
    # Beyond the partition (joint 2 from sample 200) the PI and Kalman
    # monitors run their last cell's gain, uncertified: their estimates
    # divide by F_L ~ 1e-303 there.
    def rtol(k, name):
        return 1e-9 if k >= 200 and name in ("pi", "kalman") else 1e-11

    rows = _step_both(numpy_monitors, native, data, N, 2, limits, estimate_rtol=rtol)
    assert all(row[m][0] == int(SampleFault.NONE) for row in rows for m in range(4))
    joint2 = np.array(limits)[:, :, 1]
    assert np.all(np.isfinite(joint2))
    for m, mon in enumerate(numpy_monitors):
        rule = mon.threshold.rule
        assert math.isinf(1e3 * (float(rule.floor[1]) + float(rule.bias[1])))
        for start in range(400, N, 100):  # the bias bound is large by sample 400
            window = set(joint2[start : start + 100, m].tolist())
            if forward[start]:
                assert len(window) == 1, (mon.name, start)
            else:
                assert len(window) > 50, (mon.name, start)


@needs_cc
def test_compiled_monitor_restarts_on_an_overflow_as_numpy_does():
    """A load gain that underflows to a subnormal makes F_L^-1 H tau overflow:
    both runtimes drop the sample (``NUMERIC``), restart the estimator and
    carry on when the joint leaves that speed."""
    gains = _gains(2, False)
    # Joint 2 without a Coulomb level: F_L is 1e-11 at the partition's top
    # speed (1.5 rad/s; a file with less is refused) and F_SCL exp(-714),
    # about 5e-312, at a measured speed far beyond it, where the PI and Kalman
    # monitors run their last cell's gain uncertified.
    lg = gains["observer"]["load_gain"]
    lg["F_CL"][1] = 0.0
    lg["qs_rad_s"][1] = 1.5 / math.log(lg["F_SCL"][1] / 1e-11)
    lib = compile_library(observer_sources(gains), "lw_hostile_numeric")
    N = 600
    data = _stream(gains, N, seed=3)
    data["qdot"][:, 0] = 0.8
    data["qdot"][:, 1] = 0.02  # in the band: not observable, nothing divides by F_L
    data["qdot"][200:260, 1] = 714.0 * lg["qs_rad_s"][1]
    numpy_monitors = monitors_from_gains(gains)
    native = [NativeMonitor(str(lib), kind, 2) for kind in ("dob", "pi", "momentum", "kalman")]
    rows = _step_both(numpy_monitors, native, data, N, 2)
    for m in range(4):
        faults = [row[m][0] for row in rows]
        assert int(SampleFault.NUMERIC) in faults[200:262], m
        assert set(faults[:200]) == {0} and set(faults[300:]) == {0}, m
    for mon in numpy_monitors:
        assert np.all(np.isfinite(mon.estimator.estimate))


@needs_cc
def test_mutated_sample_streams_never_blind_the_compiled_monitors():
    """The numpy property test on observer.c: 1000 streams with hostile samples
    before and after an overload; every one rejected and counted, no false
    alarm, and the overload detected no later than the rejected samples (and
    a gap's transient) delay it."""
    gains = eq.synthetic_gains(2, seed=21, config_breakpoints=[-math.pi + k * math.pi / 2
                                                               for k in range(4)] + [math.pi],
                               speed_breakpoints=[0.05, 0.5, 1.5])
    lib = compile_library(observer_sources(gains), "lw_hostile_property")
    N, onset = 300, 160
    clean = eq.overload_stream(gains, N, onset)
    native = [NativeMonitor(str(lib), kind, 2) for kind in ("dob", "pi", "momentum", "kalman")]
    reference = eq.detections(native, clean, onset)
    assert reference == eq.detections(monitors_from_gains(gains), clean, onset)
    rng = np.random.default_rng(7)
    for case in range(1000):
        data, hostile = eq.hostile_cases(clean, rng, 20, N - 30)
        got = eq.detections(native, data, onset, hostile)
        for i, k in enumerate(got):
            assert k is not None, (case, i)
            assert eq.allowed_delay(reference[i], hostile, onset, k, native[i].fields), (
                case, i, k, reference[i])


@needs_cc
def test_native_monitor_binds_only_a_sample_of_its_size_and_follows_rebinding():
    """A short array used to be read past its end (a crash) and a rebound
    field was never seen (estimates drifting with no error): a sample of
    another size or type is refused, and assigning a field copies into the
    buffer the C code reads, so the compiled monitor follows it exactly as
    numpy does."""
    gains = _gains(2, False)
    lib = compile_library(observer_sources(gains), "lw_hostile_bind")
    native = NativeMonitor(str(lib), "pi", 2)
    with pytest.raises(ValueError, match="expected 2 joints"):
        native.step(ControllerSample(3))

    class Loose:
        q = qdot = qdd_d = tau_pid = u = coriolis = gravity = static_friction = np.zeros(1)
        inertia = np.eye(1)

    with pytest.raises(TypeError, match="ControllerSample"):
        native.step(Loose())
    data = _stream(gains, 800, seed=9)
    reference = monitors_from_gains(gains)[1]
    s_c, s_py = ControllerSample(2), ControllerSample(2)
    for k in range(800):
        for f in FIELDS:  # rebinding, not writing in place
            setattr(s_c, f, data[f][k].copy())
            setattr(s_py, f, data[f][k].copy())
        assert native.step(s_c).tolist() == reference.step(s_py).tolist(), k
        scale = max(1.0, float(np.abs(reference.estimator.estimate).max()))
        assert np.abs(native.estimator.estimate - reference.estimator.estimate).max() <= 1e-11 * scale
    assert reference.estimator.estimate.any()


@needs_cc
def test_compiled_inertia_check_gives_numpy_verdicts_on_known_pivots():
    """The matrices of known LDL^T pivots and of measured asymmetry from the
    numpy test, one sample each, in the compiled monitors (2 and 3 joints;
    the Panda's 7 in tests/design/test_workspace.py): every verdict is
    numpy's.  While only well-conditioned matrices have been accepted (the
    clean one, one within the symmetry tolerance, between rejected ones), the
    estimates are numpy's too: on three joints the factorisation is reused
    for the solve (two use Cramer's rule in both).  (A pivot at the floor
    makes H^-1 a million times larger and the two solves part at that
    rounding: verdicts only, after it.)"""
    from test_hostile_samples import inertia_cases

    for n in (2, 3):
        gains = _gains(n, False)
        lib = compile_library(observer_sources(gains), f"lw_hostile_pivots_{n}")
        data = _stream(gains, 400, seed=31)
        well, floor = inertia_cases(n, seed=n)
        schedule = [(data["inertia"][k], SampleFault.NONE, True) for k in range(100)]
        schedule += [(M, e, True) for _ in range(20) for M, e in well]
        schedule += [(M, e, False) for M, e in floor]
        numpy_monitors = monitors_from_gains(gains)
        native = [NativeMonitor(str(lib), kind, n) for kind in ("dob", "pi", "momentum", "kalman")]
        s_py, s_c = ControllerSample(n), ControllerSample(n)
        for k, (matrix, expected, compare) in enumerate(schedule):
            for f in FIELDS:
                getattr(s_py, f)[...] = data[f][k]
                getattr(s_c, f)[...] = data[f][k]
            s_py.inertia[...] = matrix
            s_c.inertia[...] = matrix
            for mon_py, mon_c in zip(numpy_monitors, native, strict=True):
                mon_py.step(s_py)
                mon_c.step(s_c)
                assert int(mon_py.sample_fault) == int(mon_c.sample_fault) == int(expected), (
                    n, k, mon_py.name)
                if compare:
                    scale = max(1.0, float(np.abs(mon_py.estimator.estimate).max()))
                    assert np.abs(mon_c.estimator.estimate
                                  - mon_py.estimator.estimate).max() <= 1e-11 * scale, (n, k)
        rejected = sum(1 for _, e, _ in schedule if e == SampleFault.INERTIA)
        assert numpy_monitors[1].rejected_samples == rejected == 3 * 20 + n  # 3 of `well`, 20 rounds
        assert np.abs(numpy_monitors[1].estimator.estimate).max() > 0.0
