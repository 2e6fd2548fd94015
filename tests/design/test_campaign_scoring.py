"""Campaign scoring at every threshold scale, and the apparent load of a contact force.

The per-scale rules of ``design.validation.campaign`` are the rules of
``sim.metrics`` (a detection is a new rise after the reference instant; an
alarm already up masks; a ramp is judged from when its load reaches the
scaled threshold), checked on hand-made ratio traces whose answer follows
from the construction.  The apparent load ``-(J^T f)_i / F_L,i`` is checked
against the planar arm's Jacobian written out by hand.
"""

from __future__ import annotations

import numpy as np
import pytest

from design.assembly.contact import apparent_contact_load
from design.model.arm import model_parameters
from design.spec import load_spec
from design.validation.campaign import (
    _faulty_run_scores,
    _healthy_peak_levels,
    _out_of_sample_false_alarms,
    _sustained,
    healthy_peaks,
    scales,
)
from sim.closed_loop import MonitorLog
from sim.faults import CollisionFault, RampFault, StepFault

TS = 0.001
N = 3000


@pytest.fixture(scope="module")
def spec():
    return load_spec(example="paper-2dof")


def _log(limit=(30.0, 15.0)) -> MonitorLog:
    return MonitorLog(estimate=np.zeros((N, 2)), limit=np.tile(limit, (N, 1)),
                      alarm=np.zeros((N, 2), dtype=bool), observable=np.ones((N, 2), dtype=bool),
                      incident=np.zeros(N, dtype=np.int8))


def _scores(spec, fault, r_p, clean=None, contact=None, ratio=None):
    """Scores of a run whose persistence-filtered ratio is ``r_p`` (and raw ratio ``ratio``)."""
    t = np.arange(N) * TS
    clean = np.tile([20.0, 10.0], (N, 1)) if clean is None else clean
    grid = scales(spec.campaign)
    out = _faulty_run_scores(spec, fault, t, r_p, np.zeros((N, 2)), r_p if ratio is None else ratio,
                             _log(), clean, grid, contact)
    return grid, out


def test_an_alarm_up_at_onset_masks_and_only_a_new_rise_detects(spec):
    """Joint 1's ratio is 1.2 from 0.8 s, then 2.0 from 1.1 s; the step starts at 1.0 s."""
    r_p = np.zeros((N, 2))
    r_p[800:, 0] = 1.2
    r_p[1100:, 0] = 2.0
    grid, out = _scores(spec, StepFault(1, 1.0, 2.0, 1.0), r_p)
    for g, s in enumerate(grid):
        if s < 1.2:  # up before the onset and never rising again
            assert out["masked"][g] and out["delay_from_onset_s"][g] is None, s
        elif s < 2.0:  # the rise to 2.0 at 1.1 s is new at these scales
            assert not out["masked"][g] and out["delay_from_onset_s"][g] == pytest.approx(0.1), s
        else:
            assert not out["masked"][g] and out["delay_from_onset_s"][g] is None, s


def test_a_ramp_is_judged_at_each_scale_from_when_its_load_reaches_it(spec):
    """Joint 2's true load over the 15 Nm threshold grows as 0.5 + (t - 1) from 1 s.

    The estimate ratio follows it 20 ms late, so at every scale the detection
    comes 20 ms after the load reaches that scale.
    """
    t = np.arange(N) * TS
    ratio = np.where(t >= 1.0, 0.5 + (t - 1.0), 0.5)
    clean = np.tile([20.0, 10.0], (N, 1))
    clean[:, 1] = 15.0 * ratio
    r_p = np.zeros((N, 2))
    r_p[20:, 1] = ratio[:-20]
    grid, out = _scores(spec, RampFault(2, 1.0, 3.0, 2.0, 1.5), r_p, clean=clean)
    checked = 0
    for g, s in enumerate(grid):
        assert not out["masked"][g]
        if s < 0.5 + 1.98:
            checked += 1
            assert out["delay_from_detectable_s"][g] == pytest.approx(0.020 + TS, abs=1.5 * TS), s
            assert out["delay_from_onset_s"][g] == pytest.approx(s - 0.5 + 0.020, abs=2 * TS), s
        else:  # the ratio ends at 2.5 at 3 s: these scales are never reached
            assert out["delay_from_onset_s"][g] is None, s
    assert checked > 30


def test_collision_groups_by_what_joint_torques_can_tell(spec):
    """A contact whose apparent load is 1.4 x on joint 1 only, then 1.4 x on both at once."""
    r_p = np.zeros((N, 2))
    r_p[1005:, :] = 1.5
    contact = np.zeros((N, 2))
    contact[1000:1100, 0] = 1.4 * 30.0
    grid, out = _scores(spec, CollisionFault(1.0, 1.1, (1.0, 0.0)), r_p, contact=contact)
    g1 = int(np.argmin(np.abs(grid - 1.0)))
    assert out["contact_reaches_threshold"][g1] and not out["distinguishable"][g1]
    contact[1000:1100, 1] = 1.4 * 15.0
    _, out = _scores(spec, CollisionFault(1.0, 1.1, (1.0, 0.0)), r_p, contact=contact)
    assert out["distinguishable"][g1]
    assert not out["contact_reaches_threshold"][int(np.searchsorted(grid, 1.45))]
    contact[1000:1100, 1] = 0.0
    contact[1100:1200, 1] = 1.4 * 15.0  # joint 2 only after joint 1's contact: never both at once
    _, out = _scores(spec, CollisionFault(1.0, 1.3, (1.0, 0.0)), r_p, contact=contact)
    assert not out["distinguishable"][g1]
    contact[:] = 0.0
    contact[1000:1100] = [[-0.6 * 30.0, 0.0]]  # drives joint 1: no load can
    _, out = _scores(spec, CollisionFault(1.0, 1.1, (1.0, 0.0)), r_p, contact=contact)
    assert out["distinguishable"][int(np.argmin(np.abs(grid - 0.5)))]
    assert not out["distinguishable"][g1]


def test_apparent_contact_load_against_the_planar_jacobian(spec):
    rng = np.random.default_rng(3)
    q = rng.uniform(-np.pi, np.pi, (50, 2))
    qd = rng.uniform(-1.5, 1.5, (50, 2))
    force = rng.uniform(-80, 80, (50, 2))
    force[::7] = 0.0  # no contact: no load
    got = apparent_contact_load(spec)(q, qd, force)
    l1, l2 = (link.length_m for link in spec.robot.links)
    p = model_parameters(spec)
    for k in range(50):
        a, b = q[k]
        jac = np.array([[-l1 * np.sin(a) - l2 * np.sin(a + b), -l2 * np.sin(a + b)],
                        [l1 * np.cos(a) + l2 * np.cos(a + b), l2 * np.cos(a + b)]])
        gain = (np.array(p.F_CL) + np.array(p.F_SCL) * np.exp(-np.abs(qd[k]) / np.array(p.qs))) * np.sign(qd[k])
        np.testing.assert_allclose(got[k], -(jac.T @ force[k]) / gain, rtol=1e-12, atol=1e-9)
    standstill = apparent_contact_load(spec)(q[:1], np.zeros((1, 2)), np.array([[10.0, 5.0]]))
    assert np.all(np.isnan(standstill))


def test_the_alarm_at_each_scale_keeps_the_detectors_hysteresis(spec):
    """Ratio 1.05 from 0.8 s, 0.95 from 0.9 s, 1.2 from 1.1 s; step at 1.0 s; release ratio 0.9.

    At scale 1 the alarm raised at 0.8 s is not cleared by 0.95 (above 0.9):
    it is still up at the onset, and 1.2 is no new rise -- masked, as the
    detector would have it.  At scale 1.1 (release at 0.99) it cleared at
    0.9 s and 1.2 rises anew at 1.1 s.
    """
    assert spec.detector.release_ratio == 0.9
    r_p = np.zeros((N, 2))
    r_p[800:, 0] = 1.05
    r_p[900:, 0] = 0.95
    r_p[1100:, 0] = 1.2
    grid, out = _scores(spec, StepFault(1, 1.0, 2.0, 1.0), r_p)
    g1, g11 = int(np.argmin(np.abs(grid - 1.0))), int(np.argmin(np.abs(grid - 1.1)))
    assert grid[g1] == pytest.approx(1.0) and grid[g11] == pytest.approx(1.1)
    assert out["masked"][g1] and out["delay_from_onset_s"][g1] is None
    assert not out["masked"][g11] and out["delay_from_onset_s"][g11] == pytest.approx(0.1)


@pytest.mark.slow
def test_at_scale_1_the_campaign_scores_what_the_detector_did(cli_runs):
    """The per-scale reconstruction against the detector's own log, run by run.

    At threshold scale 1 the campaign's alarm states are the detector's: the
    delays, masked events and collision classes it derives from the ratio
    traces must be those :func:`sim.metrics.evaluate_monitor` reads from the
    detector's alarms and incident labels, on the same simulated runs.
    """
    from design.assembly.plant import build_compiled_loop, build_numeric_models
    from design.validation.campaign import draw_run, simulate_closed_loop, simulate_run
    from observers import load_gains
    from sim.metrics import evaluate_monitor

    spec = load_spec(example="paper-2dof")
    _, _, out, _ = cli_runs["paper-2dof"]
    gains = load_gains(out / "gains.json")
    models = build_numeric_models(spec)
    loop = build_compiled_loop(spec, gains)
    contact = apparent_contact_load(spec)
    grid = scales(spec.campaign)
    g1 = int(np.argmin(np.abs(grid - 1.0)))
    assert grid[g1] == pytest.approx(1.0)
    faulty = [i for i in range(spec.campaign.runs) if not draw_run(spec, i).healthy][:60]
    kinds = set()
    for i in faulty:
        rec = simulate_run(spec, models, gains, i, loop, contact)
        _, result = simulate_closed_loop(spec, models, gains, i, loop)
        load = contact(result.q, result.qd, result.signals["force"])
        for name in ("dob", "pi"):
            ev = evaluate_monitor(result, name, recovery_s=spec.checks.recovery_s,
                                  contact_load=load)["events"][0]
            camp = rec["observers"][name]
            kinds.add(ev["kind"])
            delay = camp["delay_from_onset_s"][g1]
            assert (delay is None) == (ev["status"] != "detected"), (i, name, ev["status"], delay)
            if delay is not None:
                assert delay == pytest.approx(ev["delay_from_onset_s"], abs=1e-9), (i, name)
            assert camp["masked"][g1] == (ev["status"] == "masked"), (i, name)
            if ev["kind"] == "collision" and delay is not None:
                assert camp["isolated"][g1] == ev["isolated"], (i, name)
                assert camp["distinguishable"][g1] == ev["distinguishable"], (i, name)
                if ev["isolated"]:  # labelled a collision, at the same sample
                    assert camp["classified_from_onset_s"][g1] == pytest.approx(
                        ev["classified_s"] - ev["onset_s"], abs=1e-9), (i, name)
    assert kinds == {"step", "ramp", "collision"}


def test_the_dominance_note_looks_first_where_a_monitor_would_run():
    """The PI falls short by 0.1 at a false-alarm rate of 0.02 and by 0.5 at 0.9: the note
    explains the first (an operating point), not the larger gap far from any."""
    from design.validation.campaign import _dominance

    grid = np.array([0.5, 1.0, 2.0])
    pi = {"false_alarm_rate": [0.9, 0.02, 0.0], "detection_rate": [0.4, 0.7, 0.5]}
    rival = {"false_alarm_rate": [0.9, 0.02, 0.0], "detection_rate": [0.9, 0.8, 0.5]}

    def run(pi_delays, rival_delays, magnitude):
        return {"fault": {"kind": "step", "magnitude": magnitude},
                "observers": {"pi": {"delay_from_onset_s": pi_delays},
                              "dob": {"delay_from_onset_s": rival_delays}}}

    healthy = {"fault": None, "observers": {"pi": {"fa_peak": [0.9, 0.8]}, "dob": {"fa_peak": [0.8, 0.7]}}}
    runs = [run([0.01, None, None], [0.01, 0.02, None], 0.3), run([0.01, 0.01, None], [0.01, 0.01, None], 1.0),
            healthy]
    out = _dominance(pi, rival, runs, grid, "dob", operating_max=0.1)
    assert out["dominates"] is False and out["dominates_at_operating_levels"] is False
    assert out["false_alarm_levels_where_not"] == [0.02, 0.9]
    assert out["largest_shortfall"]["false_alarm_rate"] == 0.02
    assert out["largest_shortfall"]["detection_rate_difference"] == pytest.approx(0.1)
    assert out["largest_shortfall"]["magnitudes"] == [0.3] and out["largest_shortfall"]["runs"] == 1
    assert "at the false-alarm rates a monitor would run at (up to 0.1)" in out["note"]
    # Short only far from any operating point: said so.
    pi_ok = {"false_alarm_rate": [0.9, 0.02, 0.0], "detection_rate": [0.4, 0.8, 0.5]}
    far = _dominance(pi_ok, rival, runs, grid, "dob", operating_max=0.1)
    assert far["dominates_at_operating_levels"] is True and far["largest_shortfall"]["false_alarm_rate"] == 0.9
    assert "only above the false-alarm rates a monitor would run at" in far["note"]
    assert out["healthy_peaks_in_transients"] == {"pi": None, "dob": None}  # runs of schema 4
    # Where each observer's highest healthy ratio came: the joint of the run's largest ratio.
    def peaked(fa_pi, where_pi, fa_dob, where_dob):
        return {"fault": None, "observers": {
            "pi": {"fa_peak": fa_pi, "healthy_peaks": {"ratio_peak_in_transient": where_pi}},
            "dob": {"fa_peak": fa_dob, "healthy_peaks": {"ratio_peak_in_transient": where_dob}}}}
    runs = runs[:2] + [peaked([0.9, 0.8], [True, False], [0.8, 0.7], [False, True]),
                       peaked([0.5, 0.95], [False, True], [0.6, 0.4], [True, False]),
                       peaked([0.3, 0.2], [False, True], [0.3, 0.2], [True, True])]
    out = _dominance(pi, rival, runs, grid, "dob", operating_max=0.1)
    assert out["healthy_peaks_in_transients"] == {"pi": pytest.approx(2 / 3), "dob": pytest.approx(2 / 3)}
    assert "in 67 % of the healthy runs for the PI observer and 67 % for the DOB" in out["note"]


def test_healthy_peaks_sit_where_the_construction_puts_them():
    """A hand-made healthy run: a sustained spike in a transient, a lower one in
    steady motion, one shorter than the persistence, one before the settling
    time and one while the joint is in the band."""
    from types import SimpleNamespace

    t = np.arange(N) * TS
    qdd_d = np.zeros((N, 2))
    qdd_d[800:1000, 1] = 1.5  # joint 2 accelerates: a transient for both joints
    est = np.full((N, 2), 10.0)
    est[:, 1] = 5.0
    est[100:103, 0] = 90.0    # before the 0.3 s settling time
    est[900:903, 0] = 25.0    # transient, 3 samples: sustained
    est[1500:1503, 0] = 18.0  # steady, 3 samples
    est[2000:2002, 0] = 40.0  # steady, 2 samples: shorter than the persistence
    est[2500:2503, 0] = -21.0  # steady and negative: |estimate|
    observable = np.ones((N, 2), dtype=bool)
    observable[1200:1300, 1] = False
    est[1240:1260, 1] = 60.0  # in the band: not seen
    est[1700:1703, 1] = 7.0   # steady
    log = SimpleNamespace(estimate=est, observable=observable, limit=np.tile([30.0, 15.0], (N, 1)))
    result = SimpleNamespace(t=t, signals={"qdd_d": qdd_d},
                             scenario=SimpleNamespace(nominal_load_Nm=np.array([12.0, 4.0])))
    def ratio_peak(log):  # what simulate_run hands over: the sustained ratio it scores
        ratio = np.where(log.observable, np.abs(log.estimate) / log.limit, 0.0)
        return _sustained(ratio, 3, log.observable)

    peaks = healthy_peaks(result, log, 3, ratio_peak(log))
    assert peaks["peak_Nm"] == [25.0, 7.0]
    assert peaks["transient_peak_Nm"] == [25.0, 5.0]
    assert peaks["steady_peak_Nm"] == [21.0, 7.0]
    assert peaks["peak_in_transient"] == [True, False]
    assert peaks["steady_excess_over_load_Nm"] == [9.0, 3.0]
    # The ratio's peak over the whole run (the run's fa_peak) is the 90 Nm spike
    # before the settling time on joint 1, the steady 7 Nm on joint 2.
    assert peaks["ratio_peak_in_transient"] == [False, False]
    # Accelerating throughout: no steady sample, nothing to report for it.
    result.signals["qdd_d"] = np.full((N, 2), 0.5)
    always = healthy_peaks(result, log, 3, ratio_peak(log))
    assert always["steady_peak_Nm"] == [None, None] and always["steady_excess_over_load_Nm"] == [None, None]
    assert always["peak_in_transient"] == [True, True] and always["transient_peak_Nm"] == [25.0, 7.0]
    assert always["ratio_peak_in_transient"] == [True, True]


def test_healthy_peak_levels_are_what_a_constant_threshold_must_clear(spec):
    """At most floor(target N) runs may exceed the level, and none fewer: 40 runs at
    5 % allow two, so the level is the third largest; a run without steady samples
    does not count for the steady level."""
    rng = np.random.default_rng(11)
    runs = []
    for i in range(40):
        steady, moving = rng.uniform(20, 30, 2), rng.uniform(15, 35, 2)
        calm = [None, float(steady[1])] if i == 0 else steady.tolist()
        runs.append({"observers": {"pi": {"healthy_peaks": {
            "peak_Nm": np.maximum(steady, moving).tolist(), "steady_peak_Nm": calm,
            "transient_peak_Nm": moving.tolist(), "peak_in_transient": (moving > steady).tolist(),
            "steady_excess_over_load_Nm": [None if c is None else c - 20.0 for c in calm]}}}})
    levels = _healthy_peak_levels(spec, runs, "pi", 2, 0.05)
    assert levels["false_alarm_target"] == 0.05 and levels["runs"] == 40 and levels["allowed_exceedances"] == 2
    assert levels["nominal_load_Nm"] == [20.0, 10.0]
    for j, got in enumerate(levels["joints"]):
        for key in ("peak_Nm", "steady_peak_Nm", "transient_peak_Nm", "steady_excess_over_load_Nm"):
            values = np.array([r["observers"]["pi"]["healthy_peaks"][key][j] for r in runs
                               if r["observers"]["pi"]["healthy_peaks"][key][j] is not None])
            allowed = int(0.05 * values.size + 1e-9)  # 2 of 40, 1 of 39
            assert np.sum(values > got[key]) <= allowed < np.sum(values >= got[key])
        moving = np.array([r["observers"]["pi"]["healthy_peaks"]["peak_in_transient"][j] for r in runs])
        assert got["share_peaking_in_transients"] == moving.mean()
    assert _healthy_peak_levels(spec, [], "pi", 2, 0.05) is None


def test_out_of_sample_false_alarms_count_each_healthy_run_once_at_the_other_halfs_thresholds():
    """Six healthy runs, no false alarm allowed: each half is scored at the
    smallest grid scale over the other half's peaks."""
    grid = np.array([0.5, 1.0, 1.5, 2.0])
    peaks = np.array([[0.9, 0.4], [1.2, 0.3], [0.8, 1.6], [0.7, 0.2], [1.9, 0.1], [0.6, 0.45]])
    got = _out_of_sample_false_alarms(peaks, grid, 0.0)
    # Runs 0, 2, 4 at the scales of runs 1, 3, 5 (1.5, 0.5): run 2 on joint 2, run 4 on
    # joint 1.  Runs 1, 3, 5 at those of runs 0, 2, 4 (2.0, 2.0): none.
    assert got["scales_per_fold"] == [[1.5, 0.5], [2.0, 2.0]]
    assert got["runs_with_a_false_alarm"] == 2 and got["false_alarms_per_joint"] == [1, 1]
    assert got["healthy_runs"] == 6
    # A half whose peaks no scale of the grid clears leaves the other half
    # unprotected (runs 0, 2, 4 all alarm on joint 1), and run 1's 2.5 now
    # exceeds the other half's 2.0.
    peaks[1, 0] = 2.5
    got = _out_of_sample_false_alarms(peaks, grid, 0.0)
    assert got["scales_per_fold"] == [[None, 0.5], [2.0, 2.0]]
    assert got["runs_with_a_false_alarm"] == 4 and got["false_alarms_per_joint"] == [4, 1]
    assert _out_of_sample_false_alarms(peaks[:1], grid, 0.0) is None


def test_the_true_load_reference_counts_what_a_perfect_estimator_tells_from_every_healthy_run():
    """Thresholds at the healthy runs' highest true-load peaks, per joint; a
    step or ramp counted when its fault joint's peak after onset is above
    its joint's threshold (strictly) and its peak before was not (else
    masked); collisions (no joint load) left out; bins as the report's step
    columns.  Counted here by hand."""
    from design.validation.campaign import true_load_reference

    healthy = [{"fault": None, "true_load": {"peak": p}}
               for p in ([21.0, 7.5], [24.0, 7.0], [22.5, 9.0])]
    healthy.append({"fault": None, "true_load": None})  # a run that records none

    def run(kind, joint, magnitude, after, before=(20.0, 8.0)):
        return {"fault": {"kind": kind, "joint": joint, "magnitude": magnitude},
                "true_load": {"peak_before_onset": list(before), "peak_after_onset": after}}

    faulty = [run("step", 1, 0.3, [24.0, 1.0]),   # at the threshold: not above it
              run("step", 1, 0.4, [24.3, 1.0]),
              run("step", 2, 0.3, [1.0, 8.9]),
              run("step", 2, 0.7, [1.0, 13.5]),
              run("step", 2, 0.8, [1.0, 14.0], before=(20.0, 9.5)),  # over it before: masked
              run("step", 1, 1.2, [36.0, 1.0]),
              run("ramp", 2, 1.0, [1.0, 9.2]),
              run("ramp", 1, 1.0, [23.7, 1.0]),
              {"fault": {"kind": "collision"}, "true_load": None}]
    ref = true_load_reference(healthy, faulty)
    assert ref["healthy_runs"] == 3 and ref["threshold_Nm"] == [24.0, 9.0]
    assert ref["by_kind"] == {"step": {"runs": 6, "detected": 3, "masked": 1},
                              "ramp": {"runs": 2, "detected": 1, "masked": 0}}
    assert [(b["magnitude"], b["runs"], b["detected"]) for b in ref["by_magnitude"]] == [
        ([0.25, 0.5], 3, 1), ([0.5, 1.0], 2, 1), ([1.0, 1.5], 1, 1)]
    assert true_load_reference([{"fault": None, "true_load": None}], faulty) is None


def test_a_runs_true_load_peaks_are_its_drawn_load(campaign_small):
    """With the load level constant over a run: a healthy run's peak on
    joint j is load_scale * nominal_j, and a step run's after onset
    (1 + magnitude) times it on the fault joint -- from the draws, not the
    simulation."""
    spec, runs = campaign_small
    nominal = spec.simulation.loads.nominal_Nm
    steps = 0
    for rec in runs:
        expected = [rec["load_scale"] * nominal[j] for j in range(2)]
        if rec["fault"] is None:
            np.testing.assert_allclose(rec["true_load"]["peak"], expected, rtol=1e-12)
        elif rec["fault"]["kind"] == "step":
            j = rec["fault"]["joint"] - 1
            np.testing.assert_allclose(rec["true_load"]["peak_before_onset"], expected, rtol=1e-12)
            assert rec["true_load"]["peak_after_onset"][j] == pytest.approx(
                (1.0 + rec["fault"]["magnitude"]) * expected[j], rel=1e-12)
            steps += 1
        elif rec["fault"]["kind"] == "collision":
            assert rec["true_load"] is None
    assert steps >= 2


@pytest.fixture(scope="module")
def campaign_small():
    """Twelve runs of paper-2dof's campaign (the Python loop, without gains: the DOB)."""
    from design.assembly.plant import build_numeric_models
    from design.validation.campaign import draw_run, simulate_run

    spec = load_spec(example="paper-2dof")
    models = build_numeric_models(spec)
    kinds = {}
    for i in range(200):
        draw = draw_run(spec, i)
        kind = "healthy" if draw.healthy else draw.fault["kind"]
        if len(kinds.setdefault(kind, [])) < 3:
            kinds[kind].append(i)
        if all(len(kinds.get(k, [])) >= 3 for k in ("healthy", "step", "collision")):
            break
    indices = [i for k in ("healthy", "step", "collision") for i in kinds[k]]
    return spec, [simulate_run(spec, models, None, i) for i in indices]
