"""A robot log replayed through the designed monitors reproduces the run it records.

The reference is the closed loop itself: the same scenario run by
``run_closed_loop`` with the monitors of the same gains file.  A simulated
log holds the samples the loop's controller formed, so the replay must give
the loop's estimates to 1e-12 and its alarms, observability and incidents
exactly; its scores must be those ``validate`` wrote in sim.json for that
run.
"""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest
from bags import write_bag

from design.assembly.monitors import build_monitors
from design.assembly.plant import build_controller, build_numeric_models
from design.assembly.scenarios import build_scenario
from design.cli import main
from design.logs import LogError, read_log, write_log
from design.spec import load_spec
from design.validation.recording import simulate_to_log
from design.validation.replay import replay_log
from observers import load_gains, verify_gains
from sim.closed_loop import run_closed_loop
from sim.replay import LoggedSamples, replay_rows

SCENARIO, CONTROLLER = "paper-overloads", "pid"


@pytest.fixture(scope="module")
def setup(cli_runs, tmp_path_factory):
    spec = load_spec(example="paper-2dof")
    out = cli_runs["paper-2dof"][2]
    gains = load_gains(out / "gains.json")
    table = verify_gains(gains)
    models = build_numeric_models(spec)
    scen = build_scenario(spec, next(s for s in spec.simulation.scenarios if s.name == SCENARIO))
    ref = run_closed_loop(models.plant, build_controller(spec, CONTROLLER, models.terms),
                          build_monitors(spec, table), scen, controller_name=CONTROLLER)
    tmp = tmp_path_factory.mktemp("replay")
    path, _ = simulate_to_log(spec, tmp / "run.csv", SCENARIO, CONTROLLER)
    return SimpleNamespace(spec=spec, gains=gains, gains_path=out / "gains.json", table=table,
                           models=models, ref=ref, path=path, sim_record=cli_runs["paper-2dof"][3])


def test_replayed_samples_give_the_loops_estimates_and_alarms(setup):
    spec, table, models, ref, path = setup.spec, setup.table, setup.models, setup.ref, setup.path
    log = read_log(path, n_joints=2, sample_time_s=spec.controller.sample_time_s)
    c = log.columns
    monitors = build_monitors(spec, table)
    samples = LoggedSamples(models.terms, 2)
    # In two blocks, as chunks arrive: the monitors carry their state across.
    cut = 7001
    first = replay_rows(samples, monitors, c["q"][:cut], c["qd"][:cut], c["qdd_d"][:cut],
                        c["tau_pid"][:cut], None)
    second = replay_rows(samples, monitors, c["q"][cut:], c["qd"][cut:], c["qdd_d"][cut:],
                         c["tau_pid"][cut:], None)
    for name in ("dob", "pi", "momentum", "kalman"):
        r = ref.monitors[name]
        est = np.vstack([first[name].estimate, second[name].estimate])
        scale = max(1.0, float(np.abs(r.estimate).max()))
        assert np.abs(est - r.estimate).max() <= 1e-12 * scale, name
        assert np.array_equal(np.vstack([first[name].alarm, second[name].alarm]), r.alarm)
        assert np.array_equal(np.vstack([first[name].observable, second[name].observable]), r.observable)
        assert np.array_equal(np.concatenate([first[name].incident, second[name].incident]), r.incident)
        assert not first[name].rejected.any() and not second[name].rejected.any()
    assert ref.monitors["pi"].alarm.any()  # the comparison covers alarms


def test_the_commanded_torque_route_gives_the_same_alarms(setup, tmp_path):
    """A log with tau instead of tau_pid: eq 2 solved for u reproduces tau_pid to round-off."""
    spec, table, models, ref = setup.spec, setup.table, setup.models, setup.ref
    c = read_log(setup.path).columns
    trace = replay_rows(LoggedSamples(models.terms, 2), build_monitors(spec, table), c["q"], c["qd"],
                        c["qdd_d"], None, c["tau"])
    # tau - h - g - tau_FSS solved by H gives tau_pid to a few ulps of |u| (double precision,
    # H well conditioned); the observers' integrating states carry that into the
    # estimates: measured 8e-14 of their scale, here held to 1e-11.
    for name in ("dob", "pi"):
        r = ref.monitors[name]
        assert np.abs(trace[name].estimate - r.estimate).max() <= 1e-11 * float(np.abs(r.estimate).max())
        assert np.array_equal(trace[name].alarm, r.alarm)


def test_replay_writes_the_alarms_and_the_scores_of_validate(setup, tmp_path):
    ref, sim_record = setup.ref, setup.sim_record
    rec = replay_log(setup.spec, setup.path, setup.gains, tmp_path, chunk_rows=4096).record
    assert rec["kind"] == "loadwatch.replay" and rec["log"]["rows"] == ref.t.size
    assert rec["observers"] == ["dob", "pi", "momentum", "kalman"]
    for name in ("dob", "pi"):
        alarm = ref.monitors[name].alarm
        rises = sorted((float(ref.t[k]), j + 1) for j in range(2)
                       for k in np.flatnonzero(alarm[:, j] & ~np.vstack([[False] * 2, alarm[:-1]])[:, j]))
        got = [(a["start_s"], a["joint"]) for a in rec["monitors"][name]["alarms"]]
        assert got == rises  # every alarm, once, across chunk boundaries
        # Scored as validate scored the same run (sim.json of the CLI's validate).
        run = next(r for r in sim_record["runs"] if r["scenario"] == SCENARIO
                   and r["controller"] == CONTROLLER and r["observer"] == name)
        mine = rec["scores"][name]
        assert [(e["joint"], e["status"]) for e in mine["events"]] == \
               [(e["joint"], e["status"]) for e in run["events"]]
        # sim.json keeps 6 significant digits
        assert [e["detected_s"] for e in mine["events"]] == \
               pytest.approx([e["detected_s"] for e in run["events"]], abs=1e-9)
        assert mine["false_alarms"] == run["false_alarms"]
    assert (tmp_path / "figures" / "replay-pi.png").stat().st_size > 10_000


def test_a_gap_restarts_the_monitors_and_a_bad_sample_is_counted(setup, tmp_path):
    spec, gains, table, models = setup.spec, setup.gains, setup.table, setup.models
    log = read_log(setup.path)
    keep = np.r_[0:5000, 5300:log.t_s.size]
    cols = {k: v[keep] for k, v in log.columns.items()}
    cols["q"] = cols["q"].copy()
    cols["q"][8000, 1] = np.nan
    meta = {k: v for k, v in log.metadata.items() if k != "spec_sha256"}  # not the scenario's run any more
    cut = write_log(tmp_path / "cut.csv", log.t_s[keep], cols, meta)
    rec = replay_log(spec, cut, gains, tmp_path / "out").record
    assert rec["log"]["segments"] == 2 and rec["scores"] is None
    assert {f["kind"] for f in rec["log"]["flags"]} == {"gap", "non_finite"}
    for name in rec["observers"]:
        assert rec["monitors"][name]["rejected_samples"] == 1
        assert rec["monitors"][name]["first_rejected_row"] == 8001
    # After the gap the monitors start afresh: as new monitors on the second segment alone.
    c = read_log(cut).columns
    both = replay_rows(LoggedSamples(models.terms, 2), build_monitors(spec, table), c["q"][:7000],
                       c["qd"][:7000], c["qdd_d"][:7000], c["tau_pid"][:7000], None, {5000})
    fresh = replay_rows(LoggedSamples(models.terms, 2), build_monitors(spec, table), c["q"][5000:7000],
                        c["qd"][5000:7000], c["qdd_d"][5000:7000], c["tau_pid"][5000:7000], None)
    for name in ("dob", "pi"):
        assert np.array_equal(both[name].estimate[5000:], fresh[name].estimate)


def test_a_log_without_what_the_monitors_need_is_refused(setup, tmp_path, capsys):
    log = read_log(setup.path)
    bare = write_log(tmp_path / "bare.csv", log.t_s, {"q": log.columns["q"], "qd": log.columns["qd"]},
                     {"version": 1})
    with pytest.raises(LogError, match=r"the monitors need qdd_d and tau_pid \(or tau\)"):
        replay_log(setup.spec, bare, setup.gains, tmp_path / "out")
    assert main(["replay", str(bare), "--gains", str(tmp_path / "nope.json"), "--out", str(tmp_path)]) == 2
    assert "nope.json" in capsys.readouterr().err
    assert not (tmp_path / "out" / "replay.json").exists()


def test_the_command_maps_a_robots_column_names_and_units(setup, tmp_path, capsys):
    """A robot's own log: other names for the positions, in degrees."""
    log = read_log(setup.path)
    cols = dict(log.columns, q=np.degrees(log.columns["q"]))
    robot = write_log(tmp_path / "robot.csv", log.t_s, cols, log.metadata)
    robot.write_text(robot.read_text().replace("q1_rad,q2_rad", "pos_0,pos_1", 1))
    out, gains = str(tmp_path / "out"), str(setup.gains_path)
    assert main(["replay", str(robot), "--gains", gains, "--out", out]) == 2
    assert "missing column 'q1_rad'" in capsys.readouterr().err
    code = main(["replay", str(robot), "--gains", gains, "--out", out, "--quiet",
                 "--map", "q1_rad=pos_0", "--map", "q2_rad=pos_1", "--scale", "q=0.017453292519943295"])
    assert code == 0, capsys.readouterr().err
    assert "pi against the log's ground truth: 4/4 events detected, 0 false alarm(s)" in capsys.readouterr().out
    assert main(["replay", str(robot), "--gains", gains, "--out", out, "--map", "q1_rad"]) == 2
    assert "--map: 'q1_rad': expected KEY=VALUE" in capsys.readouterr().err


def test_the_report_shows_the_replay_and_a_files_name_stays_text(setup, tmp_path):
    """The log's name is data: escaped in the HTML, defused in the Markdown."""
    from design.pipeline import replay_stage

    hostile = tmp_path / "<img src=x onerror=alert(1)>.csv"
    hostile.write_bytes(setup.path.read_bytes())
    out = tmp_path / "out"
    replay_stage(setup.spec, hostile, out, gains=setup.gains, show_progress=False)
    html = (out / "report.html").read_text()
    md = (out / "report.md").read_text()
    assert 'id="replay"' in html and "## Replay of a robot log" in md
    assert "<img src=x" not in html and "&lt;img src=x onerror=alert(1)&gt;.csv" in html
    assert "<img src=x" not in md
    assert html.count('src="data:image/png;base64,') >= 2  # the PI's and the DOB's replay figures
    # A folder holding another spec's records is refused before anything is written.
    other = tmp_path / "other"
    other.mkdir()
    (other / "sim.json").write_text((setup.gains_path.parent / "sim.json").read_text()
                                    .replace(setup.spec.sha256, "0" * 64))
    with pytest.raises(Exception, match="sim.json in .* is of another spec"):
        replay_stage(setup.spec, setup.path, other, gains=setup.gains, show_progress=False)
    assert not (other / "replay.json").exists()


def test_a_ros2_bag_replays_as_its_csv_twin(setup, tmp_path, capsys):
    """The simulated run as a ROS 2 bag (JointState + Float64MultiArray topics): the same alarms."""
    log = read_log(setup.path)
    bag = tmp_path / "bag"
    write_bag(bag, log.t_s, log.columns)
    out = tmp_path / "out"
    code = main(["replay", str(bag), "--gains", str(setup.gains_path), "--out", str(out), "--quiet",
                 "--topic", "qdd_d=/qdd_d", "--topic", "tau_pid=/tau_pid", "--joints", "shoulder,elbow"])
    assert code == 0, capsys.readouterr().err
    rec = json.loads((out / "replay.json").read_text())
    twin = replay_log(setup.spec, setup.path, setup.gains, tmp_path / "csv").record
    for name in rec["observers"]:
        mine, theirs = rec["monitors"][name]["alarms"], twin["monitors"][name]["alarms"]
        assert [a["joint"] for a in mine] == [a["joint"] for a in theirs] and mine
        # The bag's stamps start 1 s later (a robot's clock is not the run's).
        assert [a["start_s"] for a in mine] == pytest.approx([a["start_s"] + 1.0 for a in theirs], abs=1e-9)
    assert rec["scores"] is None  # a bag carries no ground truth


@pytest.mark.parametrize("seed", range(6))
def test_alarms_and_figure_points_do_not_depend_on_the_chunks(seed):
    """Random alarm, band and class sequences cut into chunks of every size: the same
    alarms (start, end, peak, classes, band timeline) as in one piece, and no alarmed
    sample left unshaded in the figure's points."""
    from design.validation.replay import _Alarms, _FigureRows
    from sim.closed_loop import MonitorLog

    rng = np.random.default_rng(seed)
    N, n = 997, 2
    alarm = np.repeat(rng.random((N // 7 + 1, n)) < 0.3, 7, axis=0)[:N]
    observable = np.repeat(rng.random((N // 5 + 1, n)) < 0.7, 5, axis=0)[:N]
    trace = MonitorLog(estimate=rng.normal(size=(N, n)), limit=np.full((N, n), 0.5), alarm=alarm,
                         observable=observable, incident=rng.integers(0, 3, N).astype(np.int8),
                         certified=None, rejected=np.zeros(N, dtype=bool))
    t = np.arange(N) * 0.001

    def run(size):
        alarms, fig = _Alarms(n), _FigureRows(10)
        for a in range(0, N, size):
            part = MonitorLog(*(x[a:a + size] if x is not None else None for x in
                                (trace.estimate, trace.limit, trace.alarm, trace.observable,
                                 trace.incident, trace.certified, trace.rejected)))
            alarms.add(a, t[a:a + size], part)
            fig.add(a, t[a:a + size], part)
        return alarms.finish(float(t[-1])), fig.arrays()

    whole, whole_fig = run(N)
    assert len(whole) > 10
    for size in (1, 3, 7, 64, 500):
        got, fig = run(size)
        assert got == whole, size
        for j in range(n):  # the point standing for each alarmed row is shaded
            idx = np.searchsorted(fig["t"], t[alarm[:, j]], side="right") - 1
            assert fig["alarm"][idx, j].all(), size


def test_the_compiled_replay_is_the_numpy_replay(setup, tmp_path):
    """The exported C observers and the model's generated code, block by block, against the
    numpy runtime: estimates to 1e-12 of their scale, alarms, bands, classes and the
    rejection of a hostile sample identical; the records alike."""
    from design.assembly.plant import build_compiled_replay

    log = read_log(setup.path)
    c = {k: v.copy() for k, v in log.columns.items()}
    c["qd"][9000, 0] = np.nan  # a hostile sample: both drop it
    fast = build_compiled_replay(setup.spec, setup.gains)
    assert fast is not None
    cut = 4321
    got = [fast.rows(c["q"][a:b], c["qd"][a:b], c["qdd_d"][a:b], c["tau_pid"][a:b], {0} if a == 0 else set())
           for a, b in ((0, cut), (cut, log.t_s.size))]
    ref = replay_rows(LoggedSamples(setup.models.terms, 2), build_monitors(setup.spec, setup.table),
                      c["q"], c["qd"], c["qdd_d"], c["tau_pid"], None)
    for name, r in ref.items():
        est = np.vstack([g[name].estimate for g in got])
        assert np.abs(est - r.estimate).max() <= 1e-12 * max(1.0, float(np.abs(r.estimate).max())), name
        for field in ("alarm", "observable"):
            assert np.array_equal(np.vstack([getattr(g[name], field) for g in got]), getattr(r, field))
        for field in ("incident", "rejected"):
            assert np.array_equal(np.concatenate([getattr(g[name], field) for g in got]), getattr(r, field))
        assert r.rejected.sum() == 1
        if r.certified is not None:
            assert np.array_equal(np.concatenate([g[name].certified for g in got]), r.certified)
    a = replay_log(setup.spec, setup.path, setup.gains, tmp_path / "c").record
    b = replay_log(setup.spec, setup.path, setup.gains, tmp_path / "n", compiled=False).record
    assert (a["runtime"], b["runtime"]) == ("compiled", "numpy")
    for name in a["observers"]:
        strip = [{k: v for k, v in x.items() if k != "peak_ratio"} for x in a["monitors"][name]["alarms"]]
        assert strip == [{k: v for k, v in x.items() if k != "peak_ratio"} for x in b["monitors"][name]["alarms"]]
        assert [x["peak_ratio"] for x in a["monitors"][name]["alarms"]] == \
               pytest.approx([x["peak_ratio"] for x in b["monitors"][name]["alarms"]], rel=1e-12)
