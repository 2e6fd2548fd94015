"""The runtime reproduces its earlier implementation, sample by sample (numpy only).

``reference_runtime.py`` is a verbatim copy of the numpy runtime as it was
before it was rewritten for speed.  Both are stepped on the same long,
seeded sample streams (see ``equivalence.py``): cell changes, band entry
and exit, out-of-partition speeds, cells without a gain, overloads and
collisions, with both threshold rules, for the DOB and the PI monitor, on
two and three joints.  Continuous outputs must agree to 1e-12 of their
scale, discrete ones exactly.
"""

from __future__ import annotations

import math

import equivalence as eq  # tests/observers, on the test path (pyproject)
import numpy as np
import pytest

import observers

REF = eq.load_reference()
TOL = eq.RELATIVE_TOLERANCE

# Eight configuration intervals, as the paper's partition: many cell changes.
CONFIG_2 = [-math.pi + k * math.pi / 4 for k in range(8)] + [math.pi]
CONFIG_3 = [-math.pi, 0.0, math.pi]
SPEED = [0.05, 0.5, 1.5]


def _gains(n: int, seed: int = 11):
    return eq.synthetic_gains(n, seed=seed, config_breakpoints=CONFIG_2 if n == 2 else CONFIG_3,
                              speed_breakpoints=SPEED)


def _stream(gains, N: int, seed: int):
    lg = gains["observer"]["load_gain"]
    n = gains["n_joints"]
    return eq.random_stream(n, N, seed, gains["detector"]["threshold"]["tau_Lmax_Nm"],
                            F_CL=lg["F_CL"], F_SCL=lg["F_SCL"], qs=lg["qs_rad_s"])


def _check(dev: dict, *, pi: bool, min_cell_changes: int) -> None:
    for name in ("estimate", "limits", "gain") + (("disturbance", "v_hat", "q_hat") if pi else ()):
        assert dev[name] <= TOL, (name, dev)
    # The stream exercises what is compared.
    assert dev["alarm_samples"] > 0 and dev["collision_samples"] > 0
    assert dev["unobservable_samples"] > 0
    if pi:
        assert dev["cell_changes"] >= min_cell_changes
        assert dev["out_of_range_samples"] > 0 and dev["no_gain_samples"] > 0


def test_monitors_match_the_reference_implementation_quick():
    """A short stream for every run; the long ones below are marked slow."""
    _run_and_check(2, 4000, 3, envelope=False, min_cell_changes=10)


@pytest.mark.slow
@pytest.mark.parametrize("envelope", [False, True], ids=["constant", "envelope"])
@pytest.mark.parametrize(("n", "N", "seed", "changes"), [(2, 12000, 1, 50), (3, 5000, 2, 20)],
                         ids=["2dof", "3dof"])
def test_monitors_match_the_reference_implementation(n, N, seed, changes, envelope):
    _run_and_check(n, N, seed, envelope=envelope, min_cell_changes=changes)


def _run_and_check(n: int, N: int, seed: int, *, envelope: bool, min_cell_changes: int) -> None:
    gains = _gains(n)
    data = _stream(gains, N, seed)
    new = eq.monitors(observers, gains, envelope=envelope)
    ref = eq.monitors(REF, gains, envelope=envelope)
    for m_new, m_ref in zip(new, ref, strict=True):
        dev = eq.compare(m_new, m_ref, data)
        _check(dev, pi=m_new.name == "pi", min_cell_changes=min_cell_changes)
        if envelope:
            assert dev["bias"] <= TOL


def test_cell_lookup_finds_the_cells_the_reference_found():
    """Every cell visited in turn is found, as the reference found it.

    (Records the reference tolerated -- a float index, an index outside its
    axis, joints out of order, two records for one cell -- are refused on
    load now: see ``test_gains_verification.py``.)
    """
    gains = _gains(2, seed=13)
    cells = gains["cells"]
    data = eq.cell_sweep(gains)
    dev = eq.compare(eq.monitors(observers, gains, envelope=False)[1],
                     eq.monitors(REF, gains, envelope=False)[1], data)
    for name in ("estimate", "disturbance", "v_hat", "q_hat"):
        assert dev[name] <= TOL, (name, dev)
    assert set(dev["cells_found"]) == {c["index"] for c in cells}


@pytest.mark.parametrize("envelope", [False, True], ids=["constant", "envelope"])
@pytest.mark.parametrize("n", [2, 3], ids=["2dof", "3dof"])
def test_hostile_samples_are_dropped_as_if_they_never_came(n, envelope):
    """NaN, infinities, absurd magnitudes and inertia matrices that are not
    positive definite, in any field: a monitor rejects the sample when a field
    it reads was hit (with the right :class:`~observers.SampleFault`), and on
    every other sample it is the reference run on the stream without the
    rejected ones -- so a later overload is detected as it would have been."""
    gains = _gains(n, seed=5)
    N = 3000
    data = _stream(gains, N, 7)
    rng = np.random.default_rng(3 + n)
    hostile = {int(k): eq.corrupt(data, rng, int(k))
               for k in rng.choice(np.arange(200, N), 60, replace=False)}
    new = eq.monitors(observers, gains, envelope=envelope)
    ref = eq.monitors(REF, gains, envelope=envelope)
    for m_new, m_ref in zip(new, ref, strict=True):
        # compare() steps the reference on the samples the new monitor uses only.
        dev = eq.compare(m_new, m_ref, data, hostile=hostile)
        for name in ("estimate", "limits", "gain"):
            assert dev[name] <= TOL, (name, dev)
        assert dev["alarm_samples"] > 0  # the stream's overloads are detected
        # Every corruption of a field it reads, and nothing else, was rejected;
        # a good share of the 60 hit one.
        hits = sum(bool(eq.expected_fault(c, m_new.fields)) for c in hostile.values())
        assert m_new.rejected_samples == hits >= 20


def test_returned_arrays_alias_as_before():
    """Which arrays are updated in place and which are new each sample is part
    of the behaviour: callers keep or copy them accordingly."""
    gains = _gains(2)
    data = _stream(gains, 400, 3)
    for envelope in (False, True):
        for m_new, m_ref in zip(eq.monitors(observers, gains, envelope=envelope),
                                eq.monitors(REF, gains, envelope=envelope), strict=True):
            views = {}
            for key, mon, sample in (("new", m_new, observers.ControllerSample(2)),
                                     ("ref", m_ref, REF.ControllerSample(2))):
                same = []
                for k in (300, 301):
                    for f in eq.FIELDS:
                        if hasattr(sample, f):  # the reference predates coriolis_transposed
                            getattr(sample, f)[...] = data[f][k]
                    alarm = mon.step(sample)
                    est = mon.estimator
                    same.append([alarm, est.estimate, est.observable, est.gain, mon.limits,
                                 mon.detector.status, mon.detector.alarm, est.band.observable])
                views[key] = [a is b for a, b in zip(*same, strict=True)]
                views[key] += [same[1][0] is same[1][6], same[1][2] is same[1][7]]
            assert views["new"] == views["ref"], (m_new.name, envelope, views)


def test_band_and_detector_accept_array_likes_as_before():
    band = observers.LowVelocityBand([0.05] * 2, [0.1] * 2, 2)
    ref_band = REF.LowVelocityBand([0.05] * 2, [0.1] * 2, 2)
    for v in ([0.2, -0.2], (0.2, 0.01), [0.3, 0.3], np.array([0.04, 0.3])):
        assert band.update(v).tolist() == ref_band.update(v).tolist()
    det, ref_det = observers.OverloadDetector(2), REF.OverloadDetector(2)
    limits = np.array([10.0, 10.0])
    for est in ([12.0, 1.0], (-12.0, 11.0), [1.0, 1.0]):
        a = det.update(est, limits, [True, True])
        b = ref_det.update(est, limits, [True, True])
        assert a.tolist() == b.tolist() and det.status.tolist() == ref_det.status.tolist()
        assert int(det.incident) == int(ref_det.incident)
    gain = observers.LoadGain([0.1, 0.2], [0.05, 0.0], [0.02, 0.1])
    ref_gain = REF.LoadGain([0.1, 0.2], [0.05, 0.0], [0.02, 0.1])
    v = np.array([0.3, -0.0])
    np.testing.assert_allclose(gain(v), ref_gain(v), rtol=1e-15)
