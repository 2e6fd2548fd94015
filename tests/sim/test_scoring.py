"""Scoring rules of :mod:`sim.metrics` on synthetic logs whose right answer is known by construction.

Every log here is written by hand: alarms, incident labels, estimates and
thresholds are set sample by sample, so the expected event status, delays,
classes, false alarms and noise/bias figures follow from the construction
and the definitions in the module docstring.
"""

from __future__ import annotations

import numpy as np
import pytest

from observers import SAMPLE_LIMIT, Incident
from sim.closed_loop import MonitorLog, Scenario, SimResult
from sim.faults import CollisionFault, RampFault, StepFault
from sim.metrics import (
    EventStatus,
    diverged_at,
    estimate_accuracy,
    evaluate_monitor,
    moving_average_split,
)
from sim.trajectory import JointProfile, Phase, PhaseTrajectory

TS = 0.001
N = 4000  # 4 s
NOMINAL = np.array([20.0, 10.0])
LIMIT = np.array([30.0, 15.0])


def _result(faults, *, clean=None, alarm=None, incident=None, observable=None, estimate=None,
            certified=None, qdd_d=None, samples: int = N) -> SimResult:
    """A run of ``samples`` samples whose monitor log is exactly what the arguments say."""
    N = samples  # noqa: N806 - the module's sample-count name
    t = np.arange(N) * TS
    trajectory = PhaseTrajectory([JointProfile(0.0, (Phase(1.0, 1.0),)),
                                  JointProfile(0.0, (Phase(1.0, 1.0),))])
    scenario = Scenario(name="synthetic", duration_s=N * TS, sample_time_s=TS, trajectory=trajectory,
                        nominal_load_Nm=NOMINAL, load_noise_std_Nm=np.zeros(2),
                        position_noise_std_rad=0.0, velocity_noise_std_rad_s=0.0,
                        faults=tuple(faults), seed=1)
    clean = np.tile(NOMINAL, (N, 1)) if clean is None else clean
    sig = {"t": t, "q_d": np.zeros((N, 2)), "qd_d": np.ones((N, 2)),
           "qdd_d": np.zeros((N, 2)) if qdd_d is None else qdd_d,
           "tau_L": clean, "tau_L_clean": clean, "force": np.zeros((N, 2)),
           "q_noise": np.zeros((N, 2)), "qd_noise": np.zeros((N, 2))}
    log = MonitorLog(
        estimate=clean.copy() if estimate is None else estimate,
        limit=np.tile(LIMIT, (N, 1)),
        alarm=np.zeros((N, 2), dtype=bool) if alarm is None else alarm,
        observable=np.ones((N, 2), dtype=bool) if observable is None else observable,
        incident=np.zeros(N, dtype=np.int8) if incident is None else incident,
        certified=certified,
    )
    zeros = np.zeros((N, 2))
    return SimResult(scenario=scenario, controller="pd", signals=sig, q=zeros, qd=zeros,
                     tau=zeros, tau_pid=zeros, tau_F=zeros, monitors={"m": log})


def _score(result: SimResult, recovery_s: float = 0.5) -> dict:
    return evaluate_monitor(result, "m", recovery_s=recovery_s)


def _alarm(spans: dict[int, list[tuple[int, int]]]) -> tuple[np.ndarray, np.ndarray]:
    """Alarms on joint (0-based) over sample spans, and the OVERLOAD incident while any is up."""
    alarm = np.zeros((N, 2), dtype=bool)
    for j, ranges in spans.items():
        for a, b in ranges:
            alarm[a:b, j] = True
    incident = np.where(alarm.any(axis=1), Incident.OVERLOAD, Incident.NONE).astype(np.int8)
    return alarm, incident


def test_class_is_the_one_given_while_the_incident_was_active():
    """An overload labelled while active, cleared before the recovery window ends.

    Read after the window (the old rule) the class would be ``none``.
    """
    alarm, incident = _alarm({0: [(1010, 1060)]})
    incident[1040:1060] = Incident.COLLISION  # relabelled while active
    ev = _score(_result([StepFault(1, 1.0, 1.05, 1.0)], alarm=alarm, incident=incident))["events"][0]
    assert ev["status"] == EventStatus.DETECTED
    assert ev["detected_s"] == pytest.approx(1.010)
    assert (ev["first_class"], ev["first_class_s"]) == ("overload", pytest.approx(1.010))
    assert (ev["final_class"], ev["final_class_s"]) == ("collision", pytest.approx(1.040))
    assert ev["incident_end_s"] == pytest.approx(1.060)


def test_an_alarm_already_up_is_masked_not_a_zero_delay_detection():
    """A false alarm from 0.8 s holds through a step at 1.0 s: masked, one false alarm."""
    alarm, incident = _alarm({0: [(800, 2000)]})
    out = _score(_result([StepFault(1, 1.0, 1.5, 1.0)], alarm=alarm, incident=incident))
    ev = out["events"][0]
    assert ev["status"] == EventStatus.MASKED
    assert ev["alarm_before_reference"] is True
    assert ev["detected_s"] is None and ev["delay_from_onset_s"] is None
    assert out["false_alarms"] == 1
    assert out["false_alarm_list"][0]["t_s"] == pytest.approx(0.8)
    # The class of the incident in progress is still reported, from when it was given.
    assert (ev["first_class"], ev["first_class_s"]) == ("overload", pytest.approx(0.8))


def test_a_new_rise_after_onset_detects_a_masked_start():
    """The earlier alarm clears at 1.2 s; the alarm rises again at 1.25 s: delay 250 ms."""
    alarm, incident = _alarm({0: [(800, 1200), (1250, 1600)]})
    ev = _score(_result([StepFault(1, 1.0, 1.5, 1.0)], alarm=alarm, incident=incident))["events"][0]
    assert ev["status"] == EventStatus.DETECTED
    assert ev["delay_from_onset_s"] == pytest.approx(0.25)


def test_zero_delay_only_when_the_alarm_rose_in_the_onset_sample():
    alarm, incident = _alarm({0: [(1000, 1100)]})
    ev = _score(_result([StepFault(1, 1.0, 1.5, 1.0)], alarm=alarm, incident=incident))["events"][0]
    assert ev["status"] == EventStatus.DETECTED and ev["delay_from_onset_s"] == 0.0
    alarm, incident = _alarm({0: [(999, 1100)]})  # rose one sample early
    ev = _score(_result([StepFault(1, 1.0, 1.5, 1.0)], alarm=alarm, incident=incident))["events"][0]
    assert ev["status"] == EventStatus.MASKED and ev["delay_from_onset_s"] is None


def test_a_collision_during_an_overload_is_detected_by_the_change_of_class():
    """Joint 1 is in overload alarm from 1.0 s; the push at 2.0 s relabels the incident at 2.012 s."""
    alarm, incident = _alarm({0: [(1000, 3000)]})
    incident[2012:2400] = Incident.COLLISION
    faults = [StepFault(1, 1.0, 3.0, 1.0), CollisionFault(2.0, 2.3, (10.0, 10.0))]
    events = _score(_result(faults, alarm=alarm, incident=incident))["events"]
    push = events[1]
    assert push["status"] == EventStatus.DETECTED
    assert push["delay_from_onset_s"] == pytest.approx(0.012)
    assert push["isolated"] is True and push["classified_s"] == pytest.approx(2.012)


def _ramp_load(start_s: float, rise_s: float, magnitude: float) -> np.ndarray:
    t = np.arange(N) * TS
    clean = np.tile(NOMINAL, (N, 1))
    clean[:, 1] = NOMINAL[1] * (1 + magnitude * np.clip((t - start_s) / rise_s, 0, 1) * (t >= start_s))
    return clean


def test_a_ramp_is_judged_from_when_its_load_reaches_the_threshold():
    """Joint 2: 10 Nm ramping +150 % over 2 s from 1 s; the 15 Nm threshold is reached at 1 + 2/3 s.

    An alarm rising at 1.2 s (true load 11.5 Nm, 0.767 of the threshold) is a
    false alarm; it clears; the alarm rising at 1.7 s is the detection, 33 ms
    after the load became detectable.
    """
    clean = _ramp_load(1.0, 2.0, 1.5)
    alarm, incident = _alarm({1: [(1200, 1300), (1700, 3500)]})
    out = _score(_result([RampFault(2, 1.0, 3.0, 2.0, 1.5)], clean=clean, alarm=alarm,
                         incident=incident))
    ev = out["events"][0]
    k_reach = int(np.flatnonzero(clean[:, 1] >= LIMIT[1])[0])
    assert ev["detectable_from_s"] == pytest.approx(k_reach * TS)
    assert ev["detectable_from_s"] == pytest.approx(1.0 + 2.0 / 3.0, abs=TS)
    assert ev["status"] == EventStatus.DETECTED
    assert ev["delay_from_detectable_s"] == pytest.approx(1.7 - k_reach * TS)
    assert ev["delay_from_onset_s"] == pytest.approx(0.7)
    assert ev["load_at_detection_rel"] == pytest.approx(1.5 * 0.7 / 2.0, abs=1e-3)
    assert out["false_alarms"] == 1
    fa = out["false_alarm_list"][0]
    assert fa["during"] == "ramp_below_threshold"
    assert fa["true_load_to_threshold"] == pytest.approx(11.5 / 15.0, abs=1e-3)
    assert fa["true_load_rel"] == pytest.approx(0.15, abs=1e-3)


def test_a_ramp_alarm_raised_before_detectable_and_held_masks_the_event():
    clean = _ramp_load(1.0, 2.0, 1.5)
    alarm, incident = _alarm({1: [(1500, 3500)]})
    out = _score(_result([RampFault(2, 1.0, 3.0, 2.0, 1.5)], clean=clean, alarm=alarm,
                         incident=incident))
    assert out["events"][0]["status"] == EventStatus.MASKED
    assert out["false_alarms"] == 1


def test_a_ramp_that_never_reaches_the_threshold_is_below_threshold():
    """+30 % of 10 Nm stays under 15 Nm: any alarm is a false alarm, the event is not 'missed'."""
    clean = _ramp_load(1.0, 1.0, 0.3)
    alarm, incident = _alarm({1: [(2500, 2600)]})
    out = _score(_result([RampFault(2, 1.0, 3.0, 1.0, 0.3)], clean=clean, alarm=alarm,
                         incident=incident))
    ev = out["events"][0]
    assert ev["status"] == EventStatus.BELOW_THRESHOLD and ev["detectable_from_s"] is None
    assert out["false_alarms"] == 1
    assert out["false_alarm_list"][0]["true_load_to_threshold"] == pytest.approx(13.0 / 15.0)


def test_delays_from_onset_and_from_observability_side_by_side():
    """Onset at 1.0 s at standstill; observable from 1.3 s; alarm at 1.32 s."""
    observable = np.ones((N, 2), dtype=bool)
    observable[500:1300, 0] = False
    alarm, incident = _alarm({0: [(1320, 1500)]})
    ev = _score(_result([StepFault(1, 1.0, 2.0, 1.0)], alarm=alarm, incident=incident,
                        observable=observable))["events"][0]
    assert ev["observable_from_s"] == pytest.approx(1.3)
    assert ev["delay_from_onset_s"] == pytest.approx(0.32)
    assert ev["delay_from_observable_s"] == pytest.approx(0.02)


def test_an_undetected_event_with_no_alarm_is_missed():
    clean = np.tile(NOMINAL, (N, 1))
    clean[1000:2000, 1] *= 2.0  # the step's +100 %: 20 Nm over the 15 Nm threshold
    ev = _score(_result([StepFault(2, 1.0, 2.0, 1.0)], clean=clean))["events"][0]
    assert ev["detectable_from_s"] == pytest.approx(1.0)
    assert ev["status"] == EventStatus.MISSED and ev["first_class"] is None


def test_an_undetected_step_under_the_threshold_is_below_threshold():
    """+20 % of 10 Nm is 12 Nm, under 15 Nm: not an overload by the threshold's own definition."""
    clean = np.tile(NOMINAL, (N, 1))
    clean[1000:2000, 1] *= 1.2
    ev = _score(_result([StepFault(2, 1.0, 2.0, 0.2)], clean=clean))["events"][0]
    assert ev["status"] == EventStatus.BELOW_THRESHOLD and ev["detectable_from_s"] is None


def test_noise_is_told_apart_from_bias():
    """Estimate = load + 2 Nm slow drift (6 s period) + 0.3 Nm white noise.

    A 6 s sinusoid over a 0.2 s centred window changes the average by a
    relative (pi 0.2 / 6)^2 / 6 ~ 2e-3, so the high-pass residual is the white
    noise (std 0.3 (1 - 1/201)^0.5) and the low-pass error is the drift (RMS
    2 / sqrt 2 over whole periods).
    """
    rng = np.random.default_rng(7)
    samples = 24000  # four whole periods
    t = np.arange(samples) * TS
    clean = np.tile(NOMINAL, (samples, 1))
    drift = 2.0 * np.sin(2 * np.pi * t / 6.0)
    estimate = clean + drift[:, None] + 0.3 * rng.standard_normal((samples, 2))
    result = _result([], clean=clean, estimate=estimate, samples=samples)
    out = evaluate_monitor(result, "m", recovery_s=0.5, settle_s=0.001, noise_window_s=0.2)
    # The campaign's healthy runs are scored by the same split on its own.
    alone = estimate_accuracy(result, "m", recovery_s=0.5, settle_s=0.001, noise_window_s=0.2)
    assert alone == {k: out[k] for k in alone} and len(alone) == 5
    for j in range(2):
        assert out["estimate_noise_std_Nm"][j] == pytest.approx(0.3, rel=0.03)
        assert out["estimate_bias_rms_Nm"][j] == pytest.approx(2.0 / np.sqrt(2), rel=0.03)
        # The average keeps noise of std 0.3 / sqrt(201); its maximum over the run sits a few of those high.
        assert out["estimate_bias_max_Nm"][j] == pytest.approx(2.0, abs=5 * 0.3 / np.sqrt(201))
    assert out["noise_window_s"] == pytest.approx(0.201)


def test_moving_average_split_passes_a_line_and_keeps_to_runs():
    values = 3.0 + 0.5 * np.arange(100.0)
    mask = np.ones(100, dtype=bool)
    mask[40:45] = False  # two runs: 40 and 55 samples
    residual, smooth = moving_average_split(values, mask, 11)
    assert residual.size == smooth.size == (40 - 10) + (55 - 10)
    np.testing.assert_allclose(residual, 0.0, atol=1e-12)
    np.testing.assert_allclose(smooth[:30], values[5:35], atol=1e-12)


def test_uncertified_fraction_counts_samples_off_every_certified_cell():
    certified = np.ones(N, dtype=bool)
    certified[:1000] = False
    assert _score(_result([], certified=certified))["uncertified_fraction"] == pytest.approx(0.25)
    assert _score(_result([]))["uncertified_fraction"] is None


def test_a_collision_is_detectable_when_its_apparent_load_reaches_a_threshold():
    """Apparent load 40 Nm on joint 1 from 2.010 s (over 30 Nm), 5 Nm on joint 2 (under 15 Nm)."""
    contact = np.zeros((N, 2))
    contact[2010:2300] = [40.0, 5.0]
    alarm, incident = _alarm({0: [(2015, 2350)]})
    result = _result([CollisionFault(2.0, 2.3, (10.0, 10.0))], alarm=alarm, incident=incident)
    ev = evaluate_monitor(result, "m", recovery_s=0.5, contact_load=contact)["events"][0]
    assert ev["detectable_from_s"] == pytest.approx(2.010)
    assert ev["distinguishable"] is False  # one joint, loaded against its motion: an overload to see
    assert ev["status"] == EventStatus.DETECTED and ev["isolated"] is False
    contact[2010:2300, 1] = -16.0  # joint 2 driven below -threshold: no load does that
    ev = evaluate_monitor(result, "m", recovery_s=0.5, contact_load=contact)["events"][0]
    assert ev["distinguishable"] is True
    weak = np.where(contact != 0.0, 1.0, 0.0)
    quiet = _result([CollisionFault(2.0, 2.3, (1.0, 1.0))])
    ev = evaluate_monitor(quiet, "m", recovery_s=0.5, contact_load=weak)["events"][0]
    assert ev["status"] == EventStatus.BELOW_THRESHOLD and ev["detectable_from_s"] is None
    ev = evaluate_monitor(quiet, "m", recovery_s=0.5)["events"][0]  # not known: not claimed
    assert ev["status"] == EventStatus.MISSED and ev["distinguishable"] is None


def test_a_load_over_the_threshold_hidden_by_the_band_is_missed_not_excused():
    """+100 % on joint 2 (20 Nm over 15 Nm) while the joint stands in the band throughout."""
    clean = np.tile(NOMINAL, (N, 1))
    clean[1000:2000, 1] *= 2.0
    observable = np.ones((N, 2), dtype=bool)
    observable[:, 1] = False
    ev = _score(_result([StepFault(2, 1.0, 2.0, 1.0)], clean=clean, observable=observable))["events"][0]
    assert ev["detectable_from_s"] is None and ev["status"] == EventStatus.MISSED


def test_another_joints_rise_does_not_detect_a_masked_overload():
    """Joint 1 in alarm from 0.8 s (masks its step at 1.0 s); joint 2's alarm at 1.2 s relabels
    the incident, which is no detection of joint 1's overload."""
    alarm, incident = _alarm({0: [(800, 2000)], 1: [(1200, 1300)]})
    incident[1200:1300] = Incident.COLLISION
    incident[1300:2000] = Incident.OVERLOAD
    ev = _score(_result([StepFault(1, 1.0, 1.5, 1.0)], alarm=alarm, incident=incident))["events"][0]
    assert ev["status"] == EventStatus.MASKED


def test_a_run_diverges_where_its_state_first_leaves_what_a_monitor_accepts():
    """Not finite, or a magnitude over SAMPLE_LIMIT (the monitors accept up to it): the first
    such sample, on q or q', on any joint."""
    from dataclasses import replace

    base = _result([])
    assert diverged_at(base) is None
    q, qd = np.zeros((N, 2)), np.zeros((N, 2))
    q[:, 0] = SAMPLE_LIMIT  # at the limit: accepted, not diverged
    qd[:, 1] = -SAMPLE_LIMIT
    assert diverged_at(replace(base, q=q, qd=qd)) is None
    for k, array, joint, value in [(2500, qd, 1, np.nan), (1800, q, 1, -np.inf),
                                   (1200, q, 0, np.nextafter(SAMPLE_LIMIT, np.inf))]:
        array[k:, joint] = value
        assert diverged_at(replace(base, q=q, qd=qd)) == pytest.approx(k * TS, abs=1e-12)
