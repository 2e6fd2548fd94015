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
from observers import ControllerSample, JointStatus, SampleFault, monitors_from_gains
from observers.native import NativeMonitor

needs_cc = pytest.mark.skipif(shutil.which("cc") is None, reason="no system C compiler (cc)")



FIELDS = eq.FIELDS


def _gains(n: int, envelope: bool):
    threshold = None
    if envelope:
        threshold = {"kind": "envelope", "base_Nm": [12.0 + 2.0 * j for j in range(n)],
                     "bounds": {"inertia": 0.05, "mass": 0.04, "friction": 0.1,
                                "load_friction": 0.05}}
    config = [-math.pi + k * math.pi / 2 for k in range(4)] + [math.pi] if n == 2 else [
        -math.pi, 0.0, math.pi]
    return eq.synthetic_gains(n, seed=21, config_breakpoints=config,
                              speed_breakpoints=[0.05, 0.5, 1.5], threshold=threshold)


def _stream(gains, N, seed):
    lg = gains["observer"]["load_gain"]
    limits = [30.0 - 5.0 * j for j in range(gains["n_joints"])]
    return eq.random_stream(gains["n_joints"], N, seed, limits, F_CL=lg["F_CL"],
                            F_SCL=lg["F_SCL"], qs=lg["qs_rad_s"])


def _step_both(numpy_monitors, native, data, N, n):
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
            assert np.abs(mon_c.estimator.estimate - mon_py.estimator.estimate).max() <= 1e-11 * scale
            assert np.abs(mon_c.limits - mon_py.limits).max() <= 1e-11 * max(1.0, float(
                np.abs(mon_py.limits).max()))
            if hasattr(mon_py.estimator, "certified"):  # the PI step on either table
                obs = mon_c.state.obs
                assert mon_py.estimator.certified == bool(
                    obs.in_range and obs.has_gain and obs.gain_certified), (k, mon_py.name)
            row.append((int(mon_py.sample_fault), a_py, mon_c.detector.status.tolist()))
        rows.append(row)
    return rows


@needs_cc
@pytest.mark.parametrize("envelope", [False, True], ids=["constant", "envelope"])
@pytest.mark.parametrize("n", [2, 3], ids=["2dof", "3dof"])
def test_compiled_monitors_reject_hostile_samples_as_numpy_does(n, envelope):
    gains = _gains(n, envelope)
    lib = compile_library(observer_sources(gains), f"lw_hostile_{n}")
    N = 2500
    data = _stream(gains, N, seed=5 + n)
    rng = np.random.default_rng(17 + n)
    hostile = {}
    for k in rng.choice(np.arange(100, N), 80, replace=False):
        hostile[int(k)] = eq.corrupt(data, rng, int(k))
    numpy_monitors = monitors_from_gains(gains)
    native = [NativeMonitor(str(lib), kind, n) for kind in ("dob", "pi", "momentum", "kalman")]
    rows = _step_both(numpy_monitors, native, data, N, n)
    invalid = [int(JointStatus.INVALID)] * n
    for mon_py, mon_c in zip(numpy_monitors, native, strict=True):
        assert mon_py.fields == mon_c.fields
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
def test_compiled_monitor_restarts_on_an_overflow_as_numpy_does():
    """A load gain that underflows to a subnormal makes F_L^-1 H tau overflow:
    both runtimes drop the sample (``NUMERIC``), restart the estimator and
    carry on when the joint leaves that speed."""
    gains = _gains(2, False)
    # Joint 2 without a Coulomb level and with a tiny Stribeck speed: F_L(0.3 rad/s)
    # = F_SCL exp(-714), about 5e-312.
    gains["observer"]["load_gain"]["F_CL"][1] = 0.0
    gains["observer"]["load_gain"]["qs_rad_s"][1] = 0.3 / 714.0
    lib = compile_library(observer_sources(gains), "lw_hostile_numeric")
    N = 600
    data = _stream(gains, N, seed=3)
    data["qdot"][:, 0] = 0.8
    data["qdot"][:, 1] = 0.02  # in the band: not observable, nothing divides by F_L
    data["qdot"][200:260, 1] = 0.3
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
