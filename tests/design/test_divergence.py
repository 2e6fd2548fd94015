"""A simulation that diverged is a failure with its instant, never a quiet pass.

Once the plant's state overflows, every monitor rejects the samples it is
handed and raises no alarm: scored as usual, a diverged healthy run read
PASS with 0 false alarms.
"""

from __future__ import annotations

import json

import pytest

from design.cli import EXIT_FAILED, main
from design.errors import UsageError

# paper-2dof with a PD whose derivative gain the 1 kHz sample cannot hold:
# kd T = 90, so the sampled error grows about 90-fold per sample and leaves
# 1e6 within a handful of samples; the PID keeps the paper's stable gains.
DIVERGING = """
extends: paper-2dof
name: paper-2dof-diverging
controller:
  gains:
    pd: {kp_1_s2: [4.0e7, 4.0e7], kd_1_s: [9.0e4, 9.0e4]}
simulation:
  duration_s: 4.0
  scenarios:
    - {name: healthy, faults: []}
    - name: jam
      faults: [{kind: step, joint: 1, start_s: 2.0, end_s: 3.0, magnitude: 1.0}]
campaign:
  runs: 4
  faults: {onset_s: {lo: 0.2, hi: 0.5}}
"""


@pytest.fixture(scope="module")
def diverging(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("diverging")
    spec = tmp / "diverging.yaml"
    spec.write_text(DIVERGING)
    out = tmp / "out"
    return spec, out


def test_a_diverged_run_fails_with_its_instant_and_no_other_score(diverging, capsys):
    spec, out = diverging
    code = main(["validate", str(spec), "--out", str(out), "--quiet"])
    printed = capsys.readouterr()
    assert code == EXIT_FAILED
    assert "Traceback" not in printed.err
    rec = json.loads((out / "sim.json").read_text())
    assert rec["passed"] is False
    pd = [r for r in rec["runs"] if r["controller"] == "pd"]
    pid = [r for r in rec["runs"] if r["controller"] == "pid"]
    assert len(pd) == len(pid) == 4  # 2 scenarios x (DOB, momentum)
    for r in pd:
        # A few samples: the growth of about 90x per 1 ms sample from a 1e-3 start.
        assert 0.001 <= r["diverged_at_s"] <= 0.01
        (check,) = r["checks"]  # the only check: nothing else can be judged
        assert check["name"] == "closed_loop_finite" and check["passed"] is False
        assert check["value"] == r["diverged_at_s"] and r["passed"] is False
    for r in pid:
        assert r["diverged_at_s"] is None
        assert r["checks"][0]["name"] == "closed_loop_finite" and r["checks"][0]["passed"] is True
        assert len(r["checks"]) > 1
    jam = next(r for r in pid if r["scenario"] == "jam" and r["observer"] == "dob")
    assert jam["passed"] is True  # the stable loop is scored as ever
    summary = {c["name"]: c for c in rec["checks"]}
    finite = summary["closed_loop_finite"]
    judged_pd = [r for r in pd if not r["baseline"]]
    assert finite["failed_runs"] == len(judged_pd) == 2 and finite["passed"] is False
    assert finite["worst"] == min(r["diverged_at_s"] for r in judged_pd)
    # The summary's other checks count only the runs that could be judged.
    assert summary["false_alarms"]["runs"] == len([r for r in pid if not r["baseline"]])
    # Delays and noise of the comparison come from the finite runs alone.
    dob = next(c for c in rec["observer_comparison"] if c["observer"] == "dob")
    assert dob["events"] == 1 and dob["detected"] == 1
    assert "diverged in 2 of 4 judged runs" in printed.out and "FAIL (diverged at" in printed.out


def test_the_report_says_where_the_loop_diverged(diverging, capsys):
    spec, out = diverging
    if not (out / "sim.json").is_file():
        main(["validate", str(spec), "--out", str(out), "--quiet"])
    capsys.readouterr()
    assert main(["report", str(out)]) == 0
    md = (out / "report.md").read_text()
    row = next(line for line in md.splitlines() if line.startswith("| closed_loop_finite |"))
    assert "diverged in 2 of 4 judged runs, first at" in row and "| FAIL |" in row
    assert md.count("FAIL (diverged at") == 4
    assert "**FAIL**" in md


def test_learning_refuses_training_runs_whose_loop_diverged(monkeypatch, tmp_path):
    import design.pipeline as pipeline
    from design.spec import load_spec

    spec = load_spec(example="paper-2dof-learned")
    runs = [{"index": i, "healthy": True, "diverged_at_s": 0.5 if i == 3 else None,
             "observers": {}} for i in range(5)]
    monkeypatch.setattr(pipeline, "run_training", lambda *args, **kwargs: runs)
    with pytest.raises(UsageError, match=r"diverged in 1 of 5 training runs \(run 3 at 0\.500 s\)"):
        pipeline.learn_thresholds(spec, tmp_path, gains={}, show_progress=False)


def test_a_campaign_of_diverged_runs_scores_nothing_and_fails(diverging, capsys):
    """The campaign's controller is the diverging PD: every run is counted apart, nothing is
    scored, ``validate --campaign`` fails (not only its printout), and the report still renders."""
    import csv

    spec, _ = diverging
    out = spec.parent / "campaign"
    code = main(["validate", str(spec), "--out", str(out), "--campaign", "--quiet", "--workers", "1"])
    printed = capsys.readouterr().out
    assert code == EXIT_FAILED
    rec = json.loads((out / "campaign.json").read_text())
    assert rec["runs"] == 4 and rec["healthy_runs"] == rec["faulty_runs"] == 0
    assert rec["diverged"]["runs"] == 4 and rec["diverged"]["indices"] == [0, 1, 2, 3]
    assert 0.001 <= rec["diverged"]["first_s"] <= 0.01
    assert rec["observers"] == {} and "dominance" not in rec
    with open(out / "campaign-runs.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert rows and all(0.001 <= float(r["diverged_at_s"]) <= 0.01 for r in rows)
    assert "the closed loop diverged in 4 runs" in printed
    assert main(["report", str(out)]) == 0
    md = (out / "report.md").read_text()
    row = next(line for line in md.splitlines() if line.startswith("| campaign: closed loop finite |"))
    assert "diverged in 4 of 4 runs" in row and "| FAIL |" in row
    assert "4 whose closed loop diverged" in md


def test_both_loops_reject_the_same_samples_of_a_diverging_run(tmp_path):
    """The compiled loop records each monitor's rejected samples as the Python loop does, and
    a diverged run is dated by the first of them or of the state leaving the limit."""
    import numpy as np

    from design.assembly.monitors import build_monitors
    from design.assembly.plant import build_compiled_loop, build_controller, build_numeric_models
    from design.assembly.scenarios import build_scenario
    from design.spec import load_spec
    from observers import SAMPLE_LIMIT
    from sim.closed_loop import run_closed_loop
    from sim.metrics import diverged_at

    path = tmp_path / "diverging.yaml"
    path.write_text(DIVERGING)
    assert main(["synthesize", str(path), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    gains = json.loads((tmp_path / "out" / "gains.json").read_text())
    spec = load_spec(path)
    models = build_numeric_models(spec)
    ctrl = build_controller(spec, "pd", models.terms)
    scenario = build_scenario(spec, spec.simulation.scenarios[0])
    ref = run_closed_loop(models.plant, ctrl, build_monitors(spec, gains), scenario)
    loop = build_compiled_loop(spec, gains)
    if loop is None:
        pytest.skip("no C compiler")
    got = loop.run(scenario, (ctrl.kp, ctrl.kd, None))
    for name, log in ref.monitors.items():
        assert log.rejected.any(), name
        assert np.array_equal(got.monitors[name].rejected, log.rejected), name
    # The state's own limit, independently: the first sample with a non-finite or too large value.
    state = np.hstack([ref.q, ref.qd])
    k_state = next(k for k in range(len(state))
                   if not all(np.isfinite(v) and abs(v) <= SAMPLE_LIMIT for v in state[k]))
    k_rejected = min(int(np.argmax(log.rejected)) for log in ref.monitors.values())
    assert k_rejected <= k_state  # the torques the monitors read leave the range first
    ts = spec.controller.sample_time_s
    assert diverged_at(ref) == diverged_at(got) == pytest.approx(min(k_state, k_rejected) * ts)
