"""Friction identification: the fit's intervals cover, segments are found, logs become a spec.

References: the law of eqs 6-8 evaluated by hand on synthetic points (the
fit must return its parameters and intervals that cover them at their
stated rate, checked by Monte Carlo), torques built from the arm model and
the law (the segments must give the law back exactly), and a simulated
experiment whose true parameters are the spec's.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from robot_data import needs_robots
from scipy import stats

from design.cli import main
from design.errors import UsageError
from design.identification import FRICTION_PARAMETERS, experiment_plan, find_segments
from design.identification.fit import fit_joint
from design.logs import LogData, read_log, write_log
from design.model.arm import ArmModel, true_parameters
from design.spec import load_spec, trajectory_extent, uncertified_trajectory
from design.validation.recording import simulate_to_log

NAMES = list(FRICTION_PARAMETERS)
TRUE = np.array([3.0, 4.0, 1.5, 0.02, 0.15, 0.05])  # paper-2dof joint 1


def law(theta: np.ndarray, v: np.ndarray, load: np.ndarray) -> np.ndarray:
    """Eqs 6-8 at constant speed, written out."""
    Fc, Fs, Fv, qs, F_CL, F_SCL = theta
    return np.sign(v) * (Fc + F_CL * load + (Fs - Fc + F_SCL * load) * np.exp(-np.abs(v) / qs)) + Fv * v


def design_points() -> tuple[np.ndarray, np.ndarray]:
    speeds = np.geomspace(0.01, 1.4, 8)
    v = np.concatenate([speeds, -speeds] * 3)
    load = np.repeat([10.0, 20.0, 30.0], 16)
    return v, load


# ----------------------------------------------------------------------- the fit
@pytest.mark.parametrize("noise_exponent", [0.0, -0.6], ids=["alike", "slow-segments-noisier"])
def test_the_fit_returns_the_law_and_intervals_that_cover_at_their_rate(noise_exponent):
    v, load = design_points()
    rng = np.random.default_rng(20261223)
    # Nm: the segment-mean noise measured on paper-2dof's experiment, 0.0135 Nm
    # at 0.01 rad/s and 0.0078 at 1.4 rad/s: variance ~ |v|^-0.22 there.
    sigma = 0.01 * (np.abs(v) / 0.1) ** (noise_exponent / 2)
    replicates = 200
    z = np.empty((replicates, 6))
    reported = np.empty((replicates, 6))
    estimates = np.empty((replicates, 6))
    exponents = np.empty(replicates)
    for r in range(replicates):
        y = law(TRUE, v, load) + sigma * rng.standard_normal(v.size)
        fit = fit_joint(1, v, load, y, 0.02)
        est = np.array([fit.estimate[k] for k in NAMES])
        sd = np.array([fit.standard_error[k] for k in NAMES])
        lo = np.array([fit.interval[k][0] for k in NAMES])
        hi = np.array([fit.interval[k][1] for k in NAMES])
        # The interval is the estimate +- t(0.975, m - 6) standard errors.
        tq = stats.t.ppf(0.975, v.size - 6)
        np.testing.assert_allclose(hi - est, tq * sd, rtol=1e-12)
        np.testing.assert_allclose(est - lo, tq * sd, rtol=1e-12)
        z[r] = (est - TRUE) / sd
        reported[r], estimates[r], exponents[r] = sd, est, fit.noise_exponent
    coverage = np.mean(np.abs(z) <= stats.t.ppf(0.975, v.size - 6), axis=0)
    # 200 Bernoulli(0.95) draws: 0.90 is 3.2 standard deviations below the rate.
    assert np.all(coverage >= 0.90), dict(zip(NAMES, coverage, strict=True))
    assert np.all(coverage <= 0.995), dict(zip(NAMES, coverage, strict=True))
    # A second route to the standard error: the spread of the estimates themselves.
    spread = estimates.std(axis=0, ddof=1)
    np.testing.assert_allclose(reported.mean(axis=0), spread, rtol=0.15)
    # The noise model finds the slope the noise has, to within what the residuals'
    # uneven leverage shrinks it (measured: -0.555 for -0.6 over these replicates).
    assert abs(exponents.mean() - noise_exponent) < 0.1
    # Unbiased: the mean estimate within 3 of its standard errors of the truth.
    assert np.all(np.abs(estimates.mean(axis=0) - TRUE) <= 3 * spread / math.sqrt(replicates))


def test_noise_free_points_give_the_parameters_back():
    v, load = design_points()
    fit = fit_joint(1, v, load, law(TRUE, v, load), 0.02)
    np.testing.assert_allclose([fit.estimate[k] for k in NAMES], TRUE, rtol=1e-6)
    assert fit.residual_rms_Nm < 1e-8


@pytest.mark.parametrize(
    ("cut", "message"),
    [
        (lambda v, load: (v > 0), "segments in one direction only"),
        (lambda v, load: np.isclose(load, 20.0), "every segment carries the same load (20 Nm)"),
        (lambda v, load: np.abs(v) > 0.1, "slowest segment"),
        (lambda v, load: np.abs(v) < 0.011, "constant-speed points: expected at least 8"),
    ],
    ids=["one-direction", "one-payload", "no-slow-speeds", "too-few"],
)
def test_points_that_cannot_identify_the_law_are_refused_with_the_reason(cut, message):
    v, load = design_points()
    keep = cut(v, load)
    with pytest.raises(UsageError, match="joint 1: cannot identify its friction") as err:
        fit_joint(1, v[keep], load[keep], law(TRUE, v[keep], load[keep]), 0.02)
    assert message in str(err.value)


@pytest.mark.parametrize(("case", "theta"), [
    ("no-load-dependence-at-low-speed", np.array([3.0, 4.0, 1.5, 0.02, 0.15, 0.0])),
    ("no-stribeck-excess", np.array([3.0, 3.0, 1.5, 0.02, 0.15, 0.05])),
])
def test_a_parameter_on_its_bound_is_reported_and_the_rest_fitted(case, theta):
    v, load = design_points()
    rng = np.random.default_rng(7)
    y = law(theta, v, load) + 0.01 * rng.standard_normal(v.size)
    fit = fit_joint(1, v, load, y, 0.02)
    est = np.array([fit.estimate[k] for k in NAMES])
    sd = np.array([fit.standard_error[k] for k in NAMES])
    name = "F_SCL" if case.startswith("no-load") else "Fs_Nm"
    if fit.at_bound[name]:
        # One parameter (F_SCL on 0, or Fs on Fc) is not free: one more degree of freedom.
        assert fit.degrees_of_freedom == v.size - 5
        lo, hi = fit.interval[name]
        assert lo <= theta[NAMES.index(name)] <= hi and hi > lo
    else:
        assert fit.degrees_of_freedom == v.size - 6
    assert np.all(np.abs(est - theta) <= 4 * sd), dict(zip(NAMES, (est - theta) / sd, strict=True))
    assert all(err["relative"] < 0.5 for err in fit.model_error().values())


def test_the_groups_model_error_is_the_worst_corner_of_the_intervals():
    v, load = design_points()
    rng = np.random.default_rng(11)
    fit = fit_joint(1, v, load, law(TRUE, v, load) + 0.01 * rng.standard_normal(v.size), 0.02)
    est = np.array([fit.estimate[k] for k in NAMES])
    half = np.array([max(fit.interval[k][1] - fit.estimate[k], fit.estimate[k] - fit.interval[k][0])
                     for k in NAMES])
    a = np.abs(v)

    def curve(th):  # tau_FSS(|v|) and F_L(|v|) of eqs 6 and 8
        e = np.exp(-a / th[3])
        return th[0] * (1 - e) + th[1] * e + th[2] * a, th[4] + th[5] * e

    base = curve(est)
    worst = [np.zeros(a.size), np.zeros(a.size)]
    for corner in np.array(np.meshgrid(*[[-1, 1]] * 6)).T.reshape(-1, 6):
        for g, (c, b) in enumerate(zip(curve(est + corner * half), base, strict=True)):
            worst[g] = np.maximum(worst[g], np.abs(c - b) / b)
    err = fit.model_error()
    # First order against the exact corners: equal to the intervals' own curvature.
    assert err["friction"]["relative"] == pytest.approx(worst[0].max(), rel=0.02)
    assert err["load_friction"]["relative"] == pytest.approx(worst[1].max(), rel=0.02)


# ------------------------------------------------------------------- segments
def _model_log(tmp_path: Path) -> tuple[LogData, ArmModel, list[tuple[float, float, float]]]:
    """Holds of known speed and load, with torques from the arm model plus the law."""
    spec = load_spec(example="paper-2dof")
    model = ArmModel(true_parameters(spec))
    T = spec.controller.sample_time_s
    holds = [(0.05, 10.0, 1.0), (-0.05, 10.0, 1.0), (0.8, 20.0, 1.2), (-0.3, 20.0, 0.9)]
    v_parts, load_parts = [], []
    for speed, payload, seconds in holds:
        ramp = np.linspace(0.0, speed, 200, endpoint=False)  # 0.2 s ramps: 4 rad/s^2 at most
        v_parts += [ramp, np.full(int(round(seconds / T)), speed), ramp[::-1]]
        load_parts += [np.full(ramp.size, payload), np.full(int(round(seconds / T)), payload),
                       np.full(ramp.size, payload)]
    v1 = np.concatenate(v_parts)
    qd = np.column_stack([v1, 0.5 * v1])
    q = np.vstack([np.zeros(2), np.cumsum(qd[:-1] * T, axis=0)]) + [0.0, 0.4]
    load = np.column_stack([np.concatenate(load_parts)] * 2)
    t = np.arange(v1.size) * T
    mid = q + 0.5 * T * qd
    h = np.asarray(model.bias_fun().map(t.size)(mid.T, qd.T)).T
    H = np.asarray(model.inertia_fun().map(t.size)(mid.T)).reshape(2, t.size, 2)
    qdd = np.gradient(qd, T, axis=0)
    theta2 = np.array([2.0, 2.7, 1.0, 0.02, 0.15, 0.05])
    friction = np.column_stack([law(TRUE, qd[:, 0], load[:, 0]), law(theta2, qd[:, 1], load[:, 1])])
    tau = h + np.einsum("ikj,kj->ki", H, qdd) + friction
    cols = {"q": q, "qd": qd, "tau": tau, "load": load}
    path = write_log(tmp_path / "holds.csv", t, cols, {"format": "loadwatch-log", "version": 1,
                                                         "n_joints": 2, "sample_time_s": T})
    return read_log(path), model, holds


def test_segments_are_the_holds_and_give_the_law_back(tmp_path):
    log, model, holds = _model_log(tmp_path)
    segments = find_segments(log, model, torque="tau")
    assert len(segments) == len(holds)
    for seg, (speed, payload, _) in zip(segments, holds, strict=True):
        np.testing.assert_allclose(seg.velocity_rad_s, [speed, 0.5 * speed], rtol=1e-9)
        np.testing.assert_allclose(seg.load_Nm, [payload, payload])
        expected = law(TRUE, np.array([speed]), np.array([payload]))[0]
        # Exact apart from the trapezoid positions against the sampled velocity (O(T^2)).
        assert abs(seg.torque_Nm[0] - expected) < 1e-6
        assert seg.moving.all()


def test_a_load_change_or_a_bad_row_splits_a_segment(tmp_path):
    log, model, _ = _model_log(tmp_path)
    first = find_segments(log, model, torque="tau")[2]  # the 1.2 s hold at 0.8 rad/s
    mid_row = (first.first_row + first.last_row) // 2  # 1-based
    log.columns["load"][mid_row - 1 :, :] += 1.0
    split = [s for s in find_segments(log, model, torque="tau")
             if s.t_start_s >= first.t_start_s - 1e-9 and s.t_stop_s <= first.t_stop_s + 1e-9]
    # The part before the change is kept; the rest would start with the loop's
    # settling (0.3 s) and is too short after it.
    assert len(split) == 1 and split[0].first_row == first.first_row and split[0].last_row < mid_row

    # A bad value in a ramp changes no segment; one inside a hold removes that
    # hold's segment (what is left of it is shorter than the loop's settling).
    clean, _, _ = _model_log(tmp_path)
    reference = find_segments(clean, model, torque="tau")
    ramp_row = reference[0].last_row + 100  # 1-based: 0.1 s into the ramp after hold 1
    clean.columns["tau"][ramp_row - 1, 1] = math.nan
    assert [(s.first_row, s.last_row) for s in find_segments(clean, model, torque="tau")] == \
        [(s.first_row, s.last_row) for s in reference]
    hold_row = (reference[1].first_row + reference[1].last_row) // 2
    clean.columns["tau"][hold_row - 1, 0] = math.nan
    pieces = find_segments(clean, model, torque="tau")
    assert all(not (s.first_row <= hold_row <= s.last_row) for s in pieces)
    assert [(s.first_row, s.last_row) for s in pieces] == \
        [(s.first_row, s.last_row) for k, s in enumerate(reference) if k != 1]


# ----------------------------------------------------------------- experiment
def test_the_experiment_stays_in_the_certified_range_and_spans_the_stribeck_curve(tmp_path):
    spec = load_spec(example="paper-2dof")
    plan = experiment_plan(spec, "paper-2dof")
    path = tmp_path / "experiment.yaml"
    path.write_text(plan.text())
    exp = load_spec(path)
    assert uncertified_trajectory(exp) == []
    assert [s.load_scale for s in exp.simulation.scenarios] == [0.5, 0.75, 1.0]
    for j, joint in enumerate(exp.simulation.trajectory.joints):
        ext = trajectory_extent(joint, exp.simulation.duration_s)
        assert ext["max_acceleration_rad_s2"] <= spec.scheduling.max_acceleration_rad_s2[j]
        assert ext["max_speed_rad_s"] <= spec.scheduling.speed[j].breakpoints_rad_s[-1]
        qs = spec.friction.joints[j].qs_rad_s
        assert plan.speeds_rad_s[0, j] == pytest.approx(0.5 * qs)
        assert plan.speeds_rad_s[-1, j] > 50 * qs
        # By hand, for the fastest level: up its ramp, the hold, and the first half of the
        # reversal (a cosine from v to -v over two ramps) -- v (T/2 + hold + 2 T / pi).
        v = plan.speeds_rad_s[-1, j]
        ramp = math.ceil(math.pi * plan.speeds_rad_s[-1].max() / (2 * 0.95 * 2.0) * 1000) / 1000
        assert plan.excursion_rad[j] == pytest.approx(v * (ramp / 2 + 1.2 + 2 * ramp / math.pi), abs=1e-9)
        assert ext["q_max_rad"] - joint.q0_rad == pytest.approx(plan.excursion_rad[j], abs=1e-9)
    # The payloads reach the plant: nominal loads times the scenario's scale.
    from design.assembly.scenarios import build_scenario
    sc = build_scenario(exp, exp.simulation.scenarios[0])
    np.testing.assert_allclose(sc.nominal_load_Nm, 0.5 * np.array(spec.simulation.loads.nominal_Nm))


@pytest.mark.parametrize(("args", "message"), [
    (["--load-scales", "1,1"], "at least two different payloads"),
    # paper-2dof: 1.5 x 20 Nm + 3 x 1 Nm of noise reaches joint 1's 30 Nm threshold.
    (["--load-scales", "0.5,1.5"], "joint 1 would carry 30 Nm (+- 3 Nm of noise), up to its overload"),
    (["--load-scales", "1,x"], "expected numbers separated by commas"),
    (["--levels", "2"], "3 to 40 speed levels"),
    (["--hold", "0.1"], "expected 0.5 to 60 s"),
])
def test_experiment_options_are_checked(tmp_path, capsys, args, message):
    out = tmp_path / "e.yaml"
    assert main(["experiment", "--out", str(out), *args]) == 2
    assert message in capsys.readouterr().err
    assert not out.exists()


@needs_robots
def test_a_sweep_beyond_a_urdf_joint_limit_is_refused(tmp_path, capsys):
    # Panda joint 2 (+-1.763 rad in its URDF): 0.57 rad/s held 3 s per direction goes past it.
    out = tmp_path / "e.yaml"
    assert main(["experiment", "--example", "panda", "--hold", "3", "--out", str(out)]) == 2
    assert "joint 2: the sweep moves it from 0 to 2.321 rad: expected within its URDF limits " \
        "-1.763 to 1.763 rad" in capsys.readouterr().err
    assert not out.exists()
    # The default hold stays inside every limit.
    assert main(["experiment", "--example", "panda", "--out", str(out)]) == 0


# ------------------------------------------------------------------ end to end
@pytest.fixture(scope="module")
def experiment_logs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("identify")
    out = tmp / "experiment.yaml"
    assert main(["experiment", "--out", str(out), "--levels", "6", "--hold", "1.0",
                 "--load-scales", "0.5,1", "--seed", "7"]) == 0
    exp = load_spec(out)
    logs = [simulate_to_log(exp, tmp / f"{sc.name}.csv", sc.name, "pid")[0]
            for sc in exp.simulation.scenarios]
    return tmp, logs


def test_identify_writes_a_spec_with_the_fit_and_its_bounds(experiment_logs, capsys):
    import json

    tmp, logs = experiment_logs
    out = tmp / "identified.yaml"
    assert main(["identify", *map(str, logs), "--example", "paper-2dof", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert "95 %" in printed and "model-error bounds" in printed and "strongest correlation" in printed
    record = json.loads((tmp / "identified.identification.json").read_text())
    assert (tmp / "identified.residuals.png").stat().st_size > 10_000
    truth = load_spec(example="paper-2dof").friction.joints
    identified = load_spec(out)
    for jf, tj, fj in zip(record["joints"], truth, identified.friction.joints, strict=True):
        assert jf["points"] == 6 * 2 * 2
        corr = np.array(jf["correlation"]["matrix"])
        np.testing.assert_allclose(np.diag(corr), 1.0, atol=1e-12)
        np.testing.assert_allclose(corr, corr.T, atol=1e-12)
        assert np.all(np.linalg.eigvalsh(corr) > -1e-12)
        for name in NAMES:
            est, sd = jf["estimate"][name], jf["standard_error"][name]
            # Within 4 standard errors of the truth (a 6e-5 chance per parameter if calibrated).
            assert abs(est - getattr(tj, name)) <= 4 * sd, (jf["joint"], name, est, sd)
            assert getattr(fj, name) == pytest.approx(est, rel=1e-5)
        assert fj.sigma0_Nm_rad == tj.sigma0_Nm_rad  # not identified: kept
    bounds = record["model_error_bounds"]
    assert identified.lmi.model_error_bounds.friction == bounds["friction"]
    assert identified.lmi.model_error_bounds.load_friction == bounds["load_friction"]
    assert identified.campaign.plant_error_bounds.friction == bounds["friction"]
    assert identified.controller.mismatch.friction == 0.0
    # Each bound is the worst joint's error of the group's torque (the corners
    # test above checks what that error means), rounded up at 3 digits.
    for group in ("friction", "load_friction"):
        worst = max(jf["model_error"][group]["relative"] for jf in record["joints"])
        assert worst <= bounds[group] <= worst * 1.01
    # The rest of the spec is the robot's.
    assert identified.robot == load_spec(example="paper-2dof").robot


def test_identify_refuses_logs_it_cannot_use_and_writes_nothing(experiment_logs, capsys, tmp_path):
    _, logs = experiment_logs
    out = tmp_path / "fragment.yaml"
    assert main(["identify", str(logs[0]), "--out", str(out)]) == 2
    assert "every segment carries the same load" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())
    no_load = tmp_path / "no-load.csv"
    lines = logs[0].read_text().splitlines()
    header = lines[1].split(",")
    keep = [i for i, name in enumerate(header) if not name.startswith("load")]
    no_load.write_text("\n".join([lines[0]] + [",".join(row.split(",")[i] for i in keep)
                                                for row in lines[1:]]) + "\n")
    assert main(["identify", str(no_load), str(logs[1]), "--out", str(out)]) == 2
    assert "no column load1_Nm" in capsys.readouterr().err
    assert not out.exists()
    assert main(["identify", str(logs[0]), "--out", str(tmp_path / "fragment.txt")]) == 2
    assert "expected a file ending in .yaml" in capsys.readouterr().err


def test_logs_with_only_the_measured_torque_are_fitted_the_same(experiment_logs, tmp_path):
    from design.identification import identify_logs

    _, logs = experiment_logs
    spec = load_spec(example="paper-2dof")
    renamed = []
    for log in logs:
        lines = log.read_text().splitlines()
        lines[1] = ",".join(name.replace("tau", "tau_motor", 1) if name.startswith("tau") and
                            not name.startswith("tau_pid") else name for name in lines[1].split(","))
        renamed.append(tmp_path / log.name)
        renamed[-1].write_text("\n".join(lines) + "\n")
    commanded, measured = identify_logs(spec, logs), identify_logs(spec, renamed)
    assert (commanded.torque, measured.torque) == ("tau", "tau_motor")
    for a, b in zip(commanded.joints, measured.joints, strict=True):
        assert a.estimate == b.estimate and a.standard_error == b.standard_error
