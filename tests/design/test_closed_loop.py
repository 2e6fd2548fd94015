"""Closed-loop behaviour on the paper case: accuracy, detection, isolation, band.

These run the real 15 s scenarios of the built-in examples (about a second
each with the compiled plant).
"""

from __future__ import annotations

import numpy as np
import pytest

from design.assembly.monitors import build_monitors
from design.assembly.plant import build_controller, build_numeric_models
from design.assembly.scenarios import build_scenario
from design.model.arm import ArmModel, model_parameters, true_parameters
from design.model.reference import reference_closed_loop
from design.spec import load_spec
from observers import JointStatus
from sim.closed_loop import run_closed_loop

EXAMPLES = ["paper-2dof", "paper-2dof-vertical-mass"]


@pytest.fixture(scope="module")
def setups():
    out = {}
    for name in EXAMPLES:
        spec = load_spec(example=name)
        out[name] = (spec, build_numeric_models(spec))
    return out


def _run(setups, example: str, scenario: str, controller: str):
    spec, models = setups[example]
    scen = next(s for s in spec.simulation.scenarios if s.name == scenario)
    return run_closed_loop(
        models.plant,
        build_controller(spec, controller, models.terms),
        build_monitors(spec),
        build_scenario(spec, scen),
        controller_name=controller,
    )


@pytest.mark.slow
@pytest.mark.parametrize("example", EXAMPLES)
def test_integrator_matches_cvodes_reference(setups, example):
    """Fixed-step scheme vs CVODES at 1e-10 over the whole 15 s paper run.

    Acceptance bound of the foundation issue: max |dq| <= 1e-4 rad.  The
    friction torque bound 0.1 Nm is the performance issue's.
    """
    spec, _ = setups[example]
    res = _run(setups, example, "paper-overloads", "pd")
    scen = next(s for s in spec.simulation.scenarios if s.name == "paper-overloads")
    ref = reference_closed_loop(spec, build_scenario(spec, scen), "pd", tolerance=1e-10)
    assert ref.t.size == res.t.size == 15000
    dq = np.abs(res.q - ref.q).max()
    dtau_F = np.abs(res.tau_F - ref.tau_F).max()
    assert dq <= 1e-4
    assert dtau_F <= 0.1
    # Measured 2.6e-7 / 3.1e-7 rad: keep a regression margin well inside the bound.
    assert dq <= 5e-6


@pytest.mark.slow
@pytest.mark.parametrize("example", EXAMPLES)
def test_validate_passes_the_paper_acceptance(cli_runs, example):
    """Every check passes except, honestly scored, the incipient ramp's early alarm.

    The paper's 5 % model errors bias the load estimate upwards (bias column of
    the report), so on the slow ramp the alarm rises while the true load is
    still under the threshold: a false alarm, with its true-load ratio, and the
    ramp event masked by it.  Everything else passes.
    """
    syn_code, code, out, rec = cli_runs[example]
    assert syn_code == 0
    assert rec["observers"] == ["dob", "pi", "momentum", "kalman"]
    assert rec["baselines"] == ["momentum", "kalman"]
    assert rec["schema_version"] == 4 and len(rec["spec_sha256"]) == 64
    # Every simulated plant stayed finite: the scores below are of monitors that saw it.
    for r in rec["runs"]:
        assert r["diverged_at_s"] is None
        assert r["checks"][0] == {"name": "closed_loop_finite", "value": None, "limit": None,
                                  "passed": True, "source": r["checks"][0]["source"]}
    # The baselines' runs are scored by the same checks, outside the verdict.
    baseline = [r for r in rec["runs"] if r["baseline"]]
    assert {r["observer"] for r in baseline} == {"momentum", "kalman"}
    assert all(r["checks"] for r in baseline)
    assert len(baseline) == len(rec["runs"]) // 2
    assert max(c["runs"] for c in rec["checks"]) == len(rec["runs"]) - len(baseline)
    failed = {(r["scenario"], r["controller"], r["observer"]) for r in rec["runs"]
              if not r["passed"] and not r["baseline"]}
    assert {s for s, _, _ in failed} == {"incipient-ramp"}
    assert code == 1 and rec["passed"] is False
    for r in rec["runs"]:
        if r["scenario"] == "incipient-ramp" and not r["baseline"]:
            assert [c["name"] for c in r["checks"] if not c["passed"]] == ["false_alarms"]
            (fa,) = r["false_alarm_list"]
            assert fa["during"] == "ramp_below_threshold" and fa["joint"] == 2
            assert 0.8 < fa["true_load_to_threshold"] < 1.0
            (ev,) = r["events"]
            assert ev["status"] == "masked" and fa["t_s"] < ev["detectable_from_s"]
            # The bias that raised it: joint 2's estimate sits above the true load.
            assert r["estimate_bias_rms_Nm"][1] > 1.0
    runs = {(r["scenario"], r["controller"]): r for r in rec["runs"] if r["observer"] == "dob"}
    for ctrl in ("pd", "pid"):
        run = runs[("paper-overloads", ctrl)]
        events = run["events"]
        assert [(e["joint"], e["onset_s"]) for e in events] == [(1, 2.0), (2, 6.0), (1, 10.0), (2, 10.0)]
        for e in events:
            assert e["status"] == "detected" and e["isolated"] is True
            assert 0.0 < e["delay_from_onset_s"] <= 0.1
            assert e["delay_from_observable_s"] == e["delay_from_onset_s"]  # moving at the onset
        assert run["false_alarms"] == 0
        # Single overloads are labelled overloads from first to last; the two
        # overloads that start together at 10 s end labelled a collision: two
        # joints alarmed within the detector's 20 ms window is its collision rule.
        assert [(e["first_class"], e["final_class"]) for e in events[:2]] == [("overload", "overload")] * 2
        assert [e["final_class"] for e in events[2:]] == ["collision"] * 2
        push = runs[("collision", ctrl)]["events"][0]
        assert push["distinguishable"] is True and push["final_class"] == "collision"
        assert push["detectable_from_s"] is not None and push["detectable_from_s"] <= push["detected_s"]
    pd_err = max(runs[("paper-overloads", "pd")]["max_tracking_error_rad"])
    pid_err = max(runs[("paper-overloads", "pid")]["max_tracking_error_rad"])
    # Paper, section 4: PD errors of order 1e-3 rad, PID of order 1e-4 rad.
    assert 3e-4 < pd_err < 1e-2
    assert pid_err < 2e-3
    assert pid_err < pd_err
    for fig in rec["figures"]:
        assert (out / fig).stat().st_size > 10_000  # a drawn PNG, not an empty file
    assert any("loads-paper-overloads" in f for f in rec["figures"])
    # The PI observer (eq 11) beside the DOB: every event detected and isolated,
    # no false alarm, detected earlier, and its estimate not noisier than 1.5 x.
    comp = {c["observer"]: c for c in rec["observer_comparison"]}
    pi, dob = comp["pi"], comp["dob"]
    assert pi["isolated"] == pi["detected"] == pi["events"] - pi["masked"] > 0
    assert pi["median_delay_from_onset_s"] < dob["median_delay_from_onset_s"]
    assert pi["median_delay_from_observable_s"] < dob["median_delay_from_observable_s"]
    for pi_noise, dob_noise in zip(pi["estimate_noise_std_Nm"], dob["estimate_noise_std_Nm"], strict=True):
        assert 0 < pi_noise < 1.5 * dob_noise


@pytest.mark.slow
@pytest.mark.parametrize("example", EXAMPLES)
@pytest.mark.parametrize("controller", ["pd", "pid"])
def test_healthy_run_raises_no_alarm(setups, example, controller):
    res = _run(setups, example, "healthy", controller)
    log = res.monitors["dob"]
    assert not log.alarm.any()
    # The joints were observable most of the time, so "no alarm" means something.
    assert log.observable.mean() > 0.8


@pytest.mark.slow
def test_fault_at_standstill_is_unobservable_until_the_joint_moves(setups):
    res = _run(setups, "paper-2dof", "standstill-onset", "pd")
    log = res.monitors["dob"]
    t = res.t
    qd_d = res.signals["qd_d"][:, 0]
    moving = np.flatnonzero(np.abs(qd_d) > 0.1)[0]  # joint 1 leaves standstill after 0.5 s
    assert t[moving] > 0.5
    onset = int(np.searchsorted(t, 0.2))
    first_obs = onset + int(np.flatnonzero(log.observable[onset:, 0])[0])
    assert first_obs >= moving
    # Unobservable from the onset until the band releases the joint, no alarm before.
    assert not log.observable[onset:first_obs, 0].any()
    assert not log.alarm[:first_obs, 0].any()
    det = first_obs + int(np.flatnonzero(log.alarm[first_obs:, 0])[0])
    assert t[det] - t[first_obs] <= 0.1
    assert not log.alarm[:, 1].any()


@pytest.mark.slow
def test_same_seed_is_bit_identical(setups):
    a = _run(setups, "paper-2dof", "paper-overloads", "pid")
    b = _run(setups, "paper-2dof", "paper-overloads", "pid")
    np.testing.assert_array_equal(a.q, b.q)
    np.testing.assert_array_equal(a.tau, b.tau)
    np.testing.assert_array_equal(a.monitors["dob"].estimate, b.monitors["dob"].estimate)


@pytest.mark.slow
def test_dob_converges_to_the_load_plus_the_bias_the_mismatch_allows(setups):
    """Constant-velocity phase of both joints (2.0-3.5 s), healthy, PD.

    Eq 12 with the model errors kept: the estimate settles at
    ``(F_L tau_L + dh + dtau_FSS + dH q''_d) / F_L_model``, computed here from
    the true and the mismatched CasADi models along the simulated states.
    """
    spec, _ = setups["paper-2dof"]
    res = _run(setups, "paper-2dof", "healthy", "pd")
    t = res.t
    w = (t >= 2.0) & (t < 3.5)
    assert np.all(res.signals["qdd_d"][w] == 0.0)
    true_m, model_m = ArmModel(true_parameters(spec)), ArmModel(model_parameters(spec))
    fns = [(m.inertia_fun(), m.bias_fun(), m.static_friction_fun(), m.load_gain_fun())
           for m in (true_m, model_m)]
    q, qd = res.q[w], res.qd[w]
    load = res.signals["tau_L_clean"][w]
    qdd_d = res.signals["qdd_d"][w]
    (Ht, ht, ft, Lt), (Hm, hm, fm, Lm) = fns
    pred = np.empty_like(q)
    for k in range(q.shape[0]):
        dist = (ht(q[k], qd[k]) - hm(q[k], qd[k]) + ft(qd[k]) - fm(qd[k])
                + (Ht(q[k]) - Hm(q[k])) @ qdd_d[k]).full().ravel()
        pred[k] = (Lt(qd[k]).full().ravel() * load[k] + dist) / Lm(qd[k]).full().ravel()
    est = res.monitors["dob"].estimate[w]
    bias = pred.mean(axis=0) - load.mean(axis=0)
    assert np.all(bias > 1.0)  # the mismatch leaves a real, positive bias (2.6 and 1.5 Nm)
    # 3 standard errors of a mean of 1.5 s of a k_d = 25 rad/s low-pass of noise:
    # about 19 independent samples.
    se = est.std(axis=0) / np.sqrt(1.5 * 25 / 2)
    np.testing.assert_array_less(np.abs(est.mean(axis=0) - pred.mean(axis=0)), 3 * se)


def test_unobservable_status_is_reported_while_standing_still(setups):
    """The detector's status, not only the observer's flag, says UNOBSERVABLE."""
    spec, models = setups["paper-2dof"]
    scen = next(s for s in spec.simulation.scenarios if s.name == "healthy")
    monitors = build_monitors(spec)
    scenario = build_scenario(spec, scen)
    ctrl = build_controller(spec, "pd", models.terms)
    sig = scenario.signals()
    x = models.plant.initial_state(sig["q_d"][0], sig["qd_d"][0])
    n = spec.n_joints
    statuses = []
    for k in range(400):  # joint 1 stands still for the first 0.5 s
        ctrl.step(x[:n], x[n:2 * n], sig["q_d"][k], sig["qd_d"][k], sig["qdd_d"][k])
        monitors[0].step(ctrl.sample)
        statuses.append(int(monitors[0].detector.status[0]))
        x, _ = models.plant.advance(x, ctrl.tau, sig["tau_L"][k], sig["force"][k])
        x = x.copy()
    assert set(statuses) == {JointStatus.UNOBSERVABLE}
