"""Campaigns (workers, resume, Dask) and reports (determinism, sections, browser)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

from design.cli import main
from design.report.render import FOOTER_MARK, render_report
from design.spec import load_spec

SECTIONS = ["Summary", "Spec", "Model", "Synthesis", "Verification", "Closed loop", "Campaign", "Sanity flags"]


def small_spec(tmp: Path, runs: int = 6, **friction2) -> Path:
    """paper-2dof with a coarse partition, two scenarios and a short campaign."""
    doc = {
        "schema_version": 1,
        "extends": "paper-2dof",
        "name": "small",
        "scheduling": {
            "configuration": [{"joint": 2, "breakpoints_rad": [-3.1415926535, 0.0, 3.1415926535]}],
            "speed": [{"joint": 1, "breakpoints_rad_s": [0.05, 1.5]},
                      {"joint": 2, "breakpoints_rad_s": [0.05, 1.5]}],
        },
        "campaign": {
            "runs": runs,
            "duration_s": 3.0,
            "faults": {"onset_s": {"lo": 1.0, "hi": 1.5}, "duration_s": {"lo": 0.5, "hi": 1.0}},
        },
    }
    base = load_spec(example="paper-2dof").to_mapping()
    doc["simulation"] = {"scenarios": [s for s in base["simulation"]["scenarios"]
                                        if s["name"] in ("paper-overloads", "healthy")]}
    if friction2:
        joints = base["friction"]["joints"]
        joints[1].update(friction2)
        doc["friction"] = {"joints": joints}
    path = tmp / "small.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("small")
    spec = small_spec(tmp)
    out = tmp / "out"
    code = main(["run", str(spec), "--out", str(out), "--quiet", "--workers", "2"])
    return code, spec, out


@pytest.fixture(scope="module")
def infeasible_run(tmp_path_factory):
    """Joint 2 without load-dependent friction: its load is unobservable."""
    tmp = tmp_path_factory.mktemp("infeasible")
    spec = small_spec(tmp, runs=2, F_CL=0.0, F_SCL=0.0)
    out = tmp / "out"
    code = main(["run", str(spec), "--out", str(out), "--quiet", "--workers", "1"])
    return code, spec, out


def _strip_footer(text: str) -> str:
    return text.split(FOOTER_MARK)[0]


# ------------------------------------------------------------------ run and report
def test_run_produces_every_record_and_the_report(small_run):
    code, _, out = small_run
    assert code == 0
    for name in ("design.json", "gains.json", "sim.json", "traces.json", "campaign.json",
                 "campaign-runs.csv", "campaign-runs.jsonl", "report.html", "report.md"):
        assert (out / name).is_file(), name
    html = (out / "report.html").read_text()
    for section in SECTIONS:
        assert f">{section}</h2>" in html
    # Self-contained: figures embedded, nothing fetched from anywhere.
    assert html.count("data:image/png;base64,") >= 8
    assert "http://" not in html and "https://" not in html
    md = (out / "report.md").read_text()
    for section in SECTIONS:
        assert f"## {section}" in md
    for link in [line.split("](")[1].rstrip(")") for line in md.splitlines() if line.startswith("![")]:
        assert (out / link).is_file()


def _markdown_tables(md: str) -> list[list[str]]:
    """The report's tables, each as its lines, after checking every row has the header's
    number of cells (a ``|`` inside a cell's text would split it; escaped pipes apart)."""
    import re

    tables, current = [], []
    for line in [*md.splitlines(), ""]:
        if line.startswith("|"):
            current.append(line)
        elif current:
            tables.append(current)
            current = []

    def cells(row: str) -> int:
        return len(re.findall(r"(?<!\\)\|", row)) - 1

    for table in tables:
        assert set(table[1].replace("|", "").replace(" ", "")) <= set("-:"), table[1]
        for row in table[1:]:
            assert cells(row) == cells(table[0]), row
    return tables


def test_every_markdown_table_row_has_its_headers_cells(small_run):
    _, _, out = small_run
    md = (out / "report.md").read_text()
    tables = _markdown_tables(md)
    # Among them the certificate's, whose norm sits inside a cell.
    assert any("\\|\\|M' M^-1\\|\\|" in row for table in tables for row in table)
    assert any(table[0].startswith("| check | value | limit |") for table in tables)


def test_report_is_deterministic(small_run, tmp_path):
    _, _, out = small_run
    first = render_report(out, command="a")
    again = render_report(out, command="b")
    assert _strip_footer(first.html) == _strip_footer(again.html)
    assert _strip_footer(first.markdown) == _strip_footer(again.markdown)
    assert first.html != again.html  # the footer does carry the command
    # Same records elsewhere: same bytes.
    copy = tmp_path / "copy"
    copy.mkdir()
    for name in ("design.json", "sim.json", "traces.json", "campaign.json"):
        shutil.copy(out / name, copy / name)
    assert _strip_footer(render_report(copy).html) == _strip_footer(first.html)
    assert [f.png for f in render_report(copy).figures] == [f.png for f in first.figures]


def test_a_baseline_is_shown_but_does_not_decide_the_verdict(small_run, tmp_path):
    """The momentum observer's threshold design failing its false-alarm target
    shows as FAIL in the summary, marked as a baseline; the verdict stays the
    design's (PASS), while the same failure of the DOB turns it to FAIL."""
    code, _, out = small_run
    assert code == 0
    for name, verdict in (("momentum", "PASS"), ("dob", "FAIL")):
        work = tmp_path / name
        shutil.copytree(out, work)
        rec = json.loads((work / "campaign.json").read_text())
        rec["observers"][name]["threshold_design"]["scale_per_joint"][0] = None
        (work / "campaign.json").write_text(json.dumps(rec))
        md = render_report(work).markdown
        assert md.split("## Summary")[1].split("|")[0].strip() == f"**{verdict}**"
        row = next(line for line in md.splitlines()
                   if line.startswith(f"| {name}: thresholds meet the false-alarm target"))
        assert "| FAIL |" in row
        assert ("(baseline, not in the verdict)" in row) == (name == "momentum")


def test_the_report_lists_each_runs_first_false_alarms_and_counts_the_rest(small_run, tmp_path):
    """A run with 25 false alarms: its first 10 listed, "15 more (sim.json)" after them."""
    from design.report.render import FALSE_ALARM_ROWS_PER_RUN

    _, _, out = small_run
    work = tmp_path / "many"
    shutil.copytree(out, work)
    rec = json.loads((work / "sim.json").read_text())
    run = rec["runs"][0]
    run["false_alarm_list"] = [{"joint": 1, "t_s": 1.0 + 0.5 * k, "during": "no_fault",
                                "true_load_rel": 0.0, "true_load_to_threshold": 0.5}
                               for k in range(25)]
    (work / "sim.json").write_text(json.dumps(rec))
    report = render_report(work)
    who = f"| {run['scenario']} | {run['controller']} | {run['observer']} |"
    rows = [line for line in report.markdown.splitlines()
            if line.startswith(who) and "| no_fault |" in line]
    assert len(rows) == FALSE_ALARM_ROWS_PER_RUN == 10
    assert [line.split("|")[5].strip() for line in rows] == [f"{1.0 + 0.5 * k:g} s" for k in range(10)]
    assert f"{who} … | 15 more (sim.json) | | |" in report.markdown
    assert "15 more (sim.json)" in report.html


def test_early_ramp_alarms_are_flagged_with_the_estimates_bias(small_run):
    """Two ramp alarms on joint 2 of one monitor, at 0.88 and 0.9 of the
    threshold, in runs whose bias there is 1.5 Nm against a noise of 0.1 Nm
    (medians 1.5 and 0.1): the flag gives the range, the medians, the bias as
    a share of the constant threshold, and that the bias made the alarm early.
    With the bias at the noise's level that last clause goes; a baseline's
    alarms and alarms of other kinds raise no flag."""
    from design.report.render import sanity_flags

    _, _, out = small_run
    rec = json.loads((out / "sim.json").read_text())
    spec = rec["spec"]
    tau = spec["detector"]["threshold"]["tau_Lmax_Nm"][1]
    for run in rec["runs"]:
        run["false_alarm_list"] = []
    pi = [r for r in rec["runs"] if r["observer"] == "pi"][:2]
    baseline = next(r for r in rec["runs"] if r["baseline"])
    for run, ratio, bias in zip(pi, (0.88, 0.9), (1.4, 1.6), strict=True):
        run["false_alarm_list"] = [
            {"joint": 2, "t_s": 6.0, "during": "ramp_below_threshold", "true_load_rel": 0.5,
             "true_load_to_threshold": ratio},
            {"joint": 1, "t_s": 3.0, "during": "no_fault", "true_load_rel": 0.0,
             "true_load_to_threshold": 0.6}]
        run["estimate_bias_rms_Nm"][1] = bias
        run["estimate_noise_std_Nm"][1] = 0.1
    baseline["false_alarm_list"] = [{"joint": 1, "t_s": 6.0, "during": "ramp_below_threshold",
                                     "true_load_rel": 0.5, "true_load_to_threshold": 0.8}]
    flags = [f for f in sanity_flags(spec, None, rec) if "ramp alarm" in f]
    assert flags == [
        "pi: 2 ramp alarm(s) on joint 2 rose while the true load was 0.88-0.9 of the threshold, "
        "before it reached the threshold, and count as false alarms. In those runs the "
        "estimate's bias on joint 2 (RMS of its smoothed error) is 1.5 Nm "
        f"({100 * 1.5 / tau:.2g} % of its {tau:g} Nm threshold) and its noise 0.1 Nm (medians); "
        "an alarm this early is consistent with that bias, model error (see the estimate-error "
        "figure), which no threshold removes: the ramp's detectable instant moves with the "
        "threshold."]
    for run in pi:
        run["estimate_bias_rms_Nm"][1] = 0.2
    flags = [f for f in sanity_flags(spec, None, rec) if "ramp alarm" in f]
    assert len(flags) == 1 and flags[0].endswith("and its noise 0.1 Nm (medians).")
    # A joint without settled samples has no bias or noise figure: the flag says only what is known.
    for run in pi:
        run["estimate_bias_rms_Nm"][1] = run["estimate_noise_std_Nm"][1] = None
        run["false_alarm_list"][0]["true_load_to_threshold"] = None
    flags = [f for f in sanity_flags(spec, None, rec) if "ramp alarm" in f]
    assert flags == ["pi: 2 ramp alarm(s) on joint 2 rose, before it reached the threshold, and "
                     "count as false alarms."]


def test_the_report_shows_what_a_perfect_estimator_would_detect(small_run):
    """campaign.json's true_load_reference, in the step table of the report:
    one row, its counts those of the record, after every observer's; its
    thresholds the healthy runs' highest true-load peaks."""
    _, _, out = small_run
    rec = json.loads((out / "campaign.json").read_text())
    ref = rec["true_load_reference"]
    runs = [json.loads(line) for line in (out / "campaign-runs.jsonl").read_text().splitlines()[1:]]
    peaks = np.array([r["true_load"]["peak"] for r in runs if r["fault"] is None])
    np.testing.assert_allclose(ref["threshold_Nm"], peaks.max(axis=0), rtol=1e-5)  # 6 digits
    md = (out / "report.md").read_text()
    if ref["by_magnitude"]:
        row = next(line for line in md.splitlines()
                   if line.startswith("| true load, one threshold per joint |"))
        cells = [c.strip() for c in row.strip("|").split("|")][1:]
        assert cells == [f"{b['detection_rate']:.4g} ({b['detected']} of {b['runs']})"
                         for b in ref["by_magnitude"]]
    assert "True load, one threshold per joint: a perfect estimator" in md


def test_report_command_rerenders_from_records(small_run):
    _, _, out = small_run
    before = (out / "report.md").read_text()
    (out / "report.md").unlink()
    assert main(["report", str(out)]) == 0
    assert _strip_footer((out / "report.md").read_text()) == _strip_footer(before)


def test_infeasible_design_still_gets_a_full_report(infeasible_run):
    code, _, out = infeasible_run
    assert code == 3
    html = (out / "report.html").read_text()
    for section in SECTIONS:
        assert f">{section}</h2>" in html
    assert "FAIL" in html
    assert "Cells without a verified gain" in html
    assert "not observable" in html  # the diagnosis reaches the reader
    design = json.loads((out / "design.json").read_text())
    assert design["summary"]["statuses"]["infeasible"] > 0


def test_report_of_an_empty_directory_is_a_usage_error(tmp_path, capsys):
    assert main(["report", str(tmp_path)]) == 2
    assert "no design.json" in capsys.readouterr().err


@pytest.mark.skipif(shutil.which("chromium") is None, reason="Debian's chromium is not installed")
def test_report_renders_in_a_headless_browser(small_run, tmp_path):
    _, _, out = small_run
    cmd = [
        "chromium", "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
        "--no-first-run", "--disable-background-networking", "--disable-component-update",
        "--disable-sync", f"--user-data-dir={tmp_path / 'profile'}", "--virtual-time-budget=5000",
        "--dump-dom", (out / "report.html").resolve().as_uri(),
    ]
    dom = subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=True).stdout
    total = int(dom.split('data-images-total="')[1].split('"')[0])
    loaded = int(dom.split('data-images-loaded="')[1].split('"')[0])
    assert total >= 8 and loaded == total  # every embedded figure decoded
    shot = tmp_path / "shot.png"
    subprocess.run(cmd[:-2] + [f"--screenshot={shot}", "--window-size=1280,2000",
                               (out / "report.html").resolve().as_uri()],
                   capture_output=True, timeout=120, check=True)
    assert shot.stat().st_size > 50_000


# ------------------------------------------------------------------ hostile record text
_SCRIPT = "<script>document.body.setAttribute('data-pwned', 'script')</script>"
_ATTRIBUTE = "\"><img src=x onerror=\"document.body.setAttribute('data-pwned', 'attr')\">"


def _hostile_copy(out: Path, dest: Path) -> Path:
    """The run's records with markup in every free text a spec or a record carries."""
    dest.mkdir()
    for name in ("design.json", "sim.json", "traces.json", "campaign.json"):
        rec = json.loads((out / name).read_text())
        if "spec" in rec:
            rec["spec"]["name"] = "small" + _SCRIPT
            rec["spec"]["description"] = _SCRIPT + _ATTRIBUTE
            for scen in rec["spec"]["simulation"]["scenarios"]:
                scen["description"] = _ATTRIBUTE + "<b>bold</b>"
            # A contact site's link name (URDF robots) is text from the spec too.
            rec["spec"]["simulation"]["scenarios"][0]["faults"].append(
                {"kind": "collision", "start_s": 1.0, "end_s": 1.1, "force_N": [1.0, 2.0],
                 "link": "link" + _SCRIPT, "point_m": [0.1, 0.0, 0.0]})
        for cell in rec.get("cells", [])[:3]:
            cell["diagnosis"] = _SCRIPT + " | a pipe"
            cell["status"] = "infeasible"
        (dest / name).write_text(json.dumps(rec))
    return dest


def test_record_text_never_becomes_markup(small_run, tmp_path):
    _, _, out = small_run
    hostile = _hostile_copy(out, tmp_path / "hostile")
    report = render_report(hostile, command=_SCRIPT)
    for payload in (_SCRIPT, _ATTRIBUTE, "<b>bold</b>", "<img src=x"):
        assert payload not in report.html
        assert payload not in report.markdown
    assert "&lt;script&gt;document.body.setAttribute(&#39;data-pwned&#39;" in report.html
    assert "N on link&lt;script&gt;" in report.html  # the contact site, as text
    assert "at (0.1, 0, 0) m in its frame" in report.html
    assert "small&lt;script>document" in report.markdown  # shown as text, not as a tag
    assert "\\| a pipe" in report.markdown
    _markdown_tables(report.markdown)  # nor splits a table's cell
    assert report.html.count("<script>") == 1  # the page's own script only
    # The page allows exactly its own style and script, and fetches nothing.
    csp = report.html.split('http-equiv="Content-Security-Policy" content="')[1].split('"')[0]
    assert csp.startswith("default-src &#39;none&#39;; img-src data:; style-src &#39;sha256-")
    assert "unsafe-inline" not in csp and "http" not in csp


def _dom(path: Path, profile: Path) -> str:
    cmd = [
        "chromium", "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic",
        "--no-first-run", "--disable-background-networking", "--disable-component-update",
        "--disable-sync", f"--user-data-dir={profile}", "--virtual-time-budget=5000",
        "--dump-dom", path.resolve().as_uri(),
    ]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=120, check=True).stdout


@pytest.mark.skipif(shutil.which("chromium") is None, reason="Debian's chromium is not installed")
def test_hostile_text_does_not_run_in_a_browser_and_the_policy_blocks_injected_script(
    small_run, tmp_path
):
    _, _, out = small_run
    hostile = _hostile_copy(out, tmp_path / "hostile")
    main(["report", str(hostile)])
    dom = _dom(hostile / "report.html", tmp_path / "p1")
    assert "data-pwned" not in dom.split("<body")[1].split(">")[0]
    assert 'data-images-total="' in dom  # the page's own script ran
    # Were markup ever to slip through, the policy would still refuse to run it.
    page = (hostile / "report.html").read_text()
    injected = tmp_path / "injected.html"
    injected.write_text(page.replace("<main>", "<main>" + _SCRIPT + _ATTRIBUTE, 1))
    dom = _dom(injected, tmp_path / "p2")
    body = dom.split("<body")[1].split(">")[0]
    assert "data-pwned" not in body and 'data-images-total="' in body


# ------------------------------------------------------------------ campaigns
def _runs(path: Path) -> dict[int, dict]:
    lines = path.read_text().splitlines()[1:]
    out = {}
    for line in lines:
        rec = json.loads(line)
        rec.pop("wall_time_s")
        out[rec["index"]] = rec
    return out


@pytest.fixture(scope="module")
def campaign_setup(small_run):
    from design.spec import load_spec as load

    _, spec_path, out = small_run
    spec = load(spec_path)
    gains = json.loads((out / "gains.json").read_text())
    return spec, gains, _runs(out / "campaign-runs.jsonl")


def test_campaign_is_independent_of_the_number_of_workers(campaign_setup, tmp_path):
    from design.validation.campaign import run_campaign

    spec, gains, parallel = campaign_setup
    serial = run_campaign(spec, tmp_path, gains=gains, workers=1)
    assert serial.completed == spec.campaign.runs
    assert _runs(tmp_path / "campaign-runs.jsonl") == parallel


def test_a_diverged_run_is_counted_apart_and_scored_nowhere(campaign_setup):
    """A run whose closed loop diverged moves no rate: aggregated beside the finite runs it
    leaves every score theirs and is counted apart (its peaks here alarm at every scale, so
    scoring it would show).  With every faulty or every healthy run diverged there is no ROC
    to compare, and the record says so by leaving the comparison out."""
    import copy

    from design.validation.campaign import aggregate

    spec, _, runs = campaign_setup
    finite = [runs[i] for i in sorted(runs)]
    assert all(r["diverged_at_s"] is None for r in finite)  # the small campaign's loops hold
    broken = copy.deepcopy(next(r for r in finite if r["fault"] is None))
    broken.update(index=len(finite), diverged_at_s=0.004)
    for obs in broken["observers"].values():
        obs["fa_peak"] = [1e9] * spec.n_joints
    scored = aggregate(spec, [*finite, broken], True)
    alone = aggregate(spec, finite, True)
    assert scored["diverged"] == {"runs": 1, "first_s": 0.004, "indices": [len(finite)]}
    assert alone["diverged"] == {"runs": 0, "first_s": None, "indices": []}
    assert scored["runs"] == len(finite) + 1 and alone["runs"] == len(finite)
    for key in ("healthy_runs", "faulty_runs", "observers", "true_load_reference", "dominance"):
        assert scored[key] == alone[key], key
    for lost in ("healthy", "faulty"):
        runs_left = [dict(r, diverged_at_s=0.5) if (r["fault"] is None) == (lost == "healthy") else r
                     for r in finite]
        rec = aggregate(spec, runs_left, True)
        assert rec[f"{lost}_runs"] == 0 and rec["diverged"]["runs"] == sum(
            (r["fault"] is None) == (lost == "healthy") for r in finite)
        assert "dominance" not in rec


def test_campaign_records_roc_and_threshold_design(small_run):
    _, _, out = small_run
    rec = json.loads((out / "campaign.json").read_text())
    assert rec["runs"] == 6 and rec["healthy_runs"] + rec["faulty_runs"] == 6
    for name in ("dob", "pi"):
        roc = rec["observers"][name]["roc"]
        fa = roc["false_alarm_rate"]
        assert len(fa) == len(rec["threshold_scales"])
        assert all(a >= b for a, b in zip(fa, fa[1:], strict=False))  # monotone in the scale
        chosen = rec["observers"][name]["threshold_design"]["scale_per_joint"]
        for j, s in enumerate(chosen):
            if s is not None:
                k = rec["threshold_scales"].index(s)
                assert roc["false_alarm_rate_per_joint"][j][k] <= rec["false_alarm_target"]
        oos = rec["observers"][name]["threshold_design"]["out_of_sample"]
        assert oos["healthy_runs"] == rec["healthy_runs"]
        assert 0 <= oos["runs_with_a_false_alarm"] <= rec["healthy_runs"]
    # The PI observer against each of the others, the baselines included.
    assert sorted(rec["dominance"]) == ["dob", "kalman", "momentum"]
    assert all(isinstance(d["dominates"], bool) for d in rec["dominance"].values())
    # The healthy runs' estimate noise, recomputed from the run lines.
    lines = [json.loads(x) for x in (out / "campaign-runs.jsonl").read_text().splitlines()[1:]]
    healthy = [r for r in lines if r["fault"] is None]
    assert len(healthy) == rec["healthy_runs"] > 0
    for name in ("dob", "pi", "momentum", "kalman"):
        summary = rec["observers"][name]["healthy_estimate"]["estimate_noise_std_Nm"]
        for j in range(2):
            values = [r["observers"][name]["estimate_noise_std_Nm"][j] for r in healthy]
            assert all(v is not None and v > 0.0 for v in values), (name, j, values)  # settled samples in every run
            assert summary[j]["runs"] == len(values)
            assert summary[j]["p50"] == pytest.approx(float(np.median(values)), rel=1e-5)  # 6 digits kept
    # Healthy peaks: the constant threshold's ratio peak is a second route to the
    # same sustained estimate (over every sample, the settling time included).
    limit = rec["spec"]["detector"]["threshold"]["tau_Lmax_Nm"]
    for name in ("dob", "pi"):
        levels = rec["observers"][name]["healthy_peaks"]
        assert levels["runs"] == len(healthy)
        for j in range(2):
            for r in healthy:
                hp = r["observers"][name]["healthy_peaks"]
                assert hp["peak_Nm"][j] <= r["observers"][name]["fa_peak"][j] * limit[j] * (1 + 1e-12)
                assert hp["peak_Nm"][j] == max(hp["steady_peak_Nm"][j], hp["transient_peak_Nm"][j])
            values = np.array([r["observers"][name]["healthy_peaks"]["peak_Nm"][j] for r in healthy])
            level = levels["joints"][j]["peak_Nm"]
            # Fewer runs than 1 / target: no run may exceed it, so it is the largest peak.
            assert levels["allowed_exceedances"] == 0
            assert level == pytest.approx(float(values.max()), rel=1e-5)  # 6 digits kept


def test_campaign_resumes_after_being_killed(small_run, tmp_path):
    """Kill a campaign mid-way; --resume completes it to what a serial run gives."""
    from design.spec import load_spec as load
    from design.validation.campaign import run_campaign

    _, _, out = small_run
    spec_path = small_spec(tmp_path, runs=80)
    spec = load(spec_path)
    gains_text = (out / "gains.json").read_text().replace(
        json.loads((out / "gains.json").read_text())["spec_sha256"], spec.sha256)
    run_dir = tmp_path / "killed"
    run_dir.mkdir()
    (run_dir / "gains.json").write_text(gains_text)
    cmd = [sys.executable, "-m", "design.cli", "validate", str(spec_path), "--out", str(run_dir),
           "--campaign", "--workers", "1", "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                            start_new_session=True)
    runs_file = run_dir / "campaign-runs.jsonl"
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None:
        if runs_file.is_file() and len(runs_file.read_text().splitlines()) >= 6:  # header + 5 runs
            break
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    partial = _runs(runs_file)
    assert 5 <= len(partial) < spec.campaign.runs
    assert not (run_dir / "campaign.json").exists()
    code = main(["validate", str(spec_path), "--out", str(run_dir), "--campaign", "--resume",
                 "--workers", "1", "--quiet"])
    assert code == 0
    reference_dir = tmp_path / "serial"
    run_campaign(spec, reference_dir, gains=json.loads(gains_text), workers=1)
    assert _runs(runs_file) == _runs(reference_dir / "campaign-runs.jsonl")
    assert (run_dir / "campaign.json").is_file()


def test_campaign_on_a_dask_local_cluster_equals_the_local_run(campaign_setup, tmp_path):
    distributed = pytest.importorskip("distributed")
    from design.validation.campaign import run_campaign

    spec, gains, reference = campaign_setup
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster:
        run_campaign(spec, tmp_path, gains=gains, dask_scheduler=cluster.scheduler_address)
    assert _runs(tmp_path / "campaign-runs.jsonl") == reference


def test_resume_refuses_another_campaigns_runs(campaign_setup, small_run, tmp_path):
    from design.errors import UsageError
    from design.validation.campaign import run_campaign

    spec, gains, _ = campaign_setup
    _, _, out = small_run
    shutil.copy(out / "campaign-runs.jsonl", tmp_path / "campaign-runs.jsonl")
    with pytest.raises(UsageError, match="belongs to another campaign"):
        run_campaign(spec, tmp_path, gains=None, workers=1, resume=True)
    del gains


def test_resume_refuses_runs_scored_by_another_schema(campaign_setup, small_run, tmp_path):
    """Runs written by the old scoring (schema 1: a 0 ms "detection" under an alarm already up)
    are not mixed with runs of the current rules."""
    from design.errors import UsageError
    from design.validation.campaign import CAMPAIGN_SCHEMA_VERSION, run_campaign

    spec, gains, _ = campaign_setup
    _, _, out = small_run
    lines = (out / "campaign-runs.jsonl").read_text().splitlines()
    head = json.loads(lines[0])
    assert head["schema_version"] == CAMPAIGN_SCHEMA_VERSION == 8
    head["schema_version"] = 1
    (tmp_path / "campaign-runs.jsonl").write_text("\n".join([json.dumps(head), *lines[1:]]) + "\n")
    with pytest.raises(UsageError, match="campaign schema 1, not 8"):
        run_campaign(spec, tmp_path, gains=gains, workers=1, resume=True)
