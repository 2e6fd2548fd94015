"""Crashes and concurrency leave consistent records.

SIGKILL at the moments that matter (between the gains file and the design
record; between a temporary file and its rename; in the middle of a
campaign), damaged and foreign records, two writers in one folder: every
later command either works on consistent records or refuses with exit 2
and a message -- never a traceback, never a report of mixed records.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import yaml

from design.cli import main
from design.records import RecordError, check_gains_pair, remove_stale_parts
from design.spec import load_spec

ROOT = Path(__file__).resolve().parents[2]


def _small(tmp: Path, name: str = "small", seed: int | None = None) -> Path:
    doc = {
        "schema_version": 1,
        "extends": "paper-2dof",
        "name": name,
        "scheduling": {
            "configuration": [{"joint": 2, "breakpoints_rad": [-3.1415926535, 0.0, 3.1415926535]}],
            "speed": [{"joint": 1, "breakpoints_rad_s": [0.05, 1.5]},
                      {"joint": 2, "breakpoints_rad_s": [0.05, 1.5]}],
        },
        "campaign": {"runs": 4, "duration_s": 2.0,
                     "faults": {"onset_s": {"lo": 0.8, "hi": 1.0},
                                "duration_s": {"lo": 0.5, "hi": 0.8}}},
    }
    if seed is not None:
        doc["campaign"]["seed"] = seed
    base = load_spec(example="paper-2dof").to_mapping()
    doc["simulation"] = {"scenarios": [s for s in base["simulation"]["scenarios"]
                                        if s["name"] == "paper-overloads"]}
    path = tmp / f"{name}.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def _killed(code: str, cwd: Path) -> subprocess.CompletedProcess:
    """Run ``code`` in a fresh interpreter that kills itself (SIGKILL) where it says."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=600, check=False)


def _killed_after_gains_write(module: str, argv: list[str], cwd: Path) -> subprocess.CompletedProcess:
    """``loadwatch argv`` killed (SIGKILL) right after ``module`` writes gains.json."""
    return _killed(f"""
        import os, signal
        import {module} as writer
        write = writer.atomic_write_bytes
        def write_then_die(path, data):
            write(path, data)
            if path.name == "gains.json":
                os.kill(os.getpid(), signal.SIGKILL)
        writer.atomic_write_bytes = write_then_die
        from design.cli import main
        main({argv!r})
    """, cwd)


@pytest.fixture(scope="module")
def synthesized(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("records")
    spec = _small(tmp)
    out = tmp / "out"
    assert main(["synthesize", str(spec), "--out", str(out), "--quiet", "--workers", "1"]) == 0
    return spec, out


@pytest.fixture(scope="module")
def validated(synthesized):
    spec, out = synthesized
    val = out.parent / "validated"
    val.mkdir()
    for name in ("gains.json", "design.json"):
        (val / name).write_bytes((out / name).read_bytes())
    assert main(["validate", str(spec), "--out", str(val), "--quiet"]) in (0, 1)
    return spec, val


def test_a_kill_between_gains_and_design_record_is_refused_later(synthesized, tmp_path, capsys):
    """Killed after the new gains.json and before the new design.json: the old
    design record names another gains file, and every reader refuses the pair."""
    spec, out = synthesized
    work = tmp_path / "out"
    work.mkdir()
    for name in ("gains.json", "design.json"):
        (work / name).write_bytes((out / name).read_bytes())
    old_design = (work / "design.json").read_bytes()
    # Another design of the same spec layout (a tighter decay rate): new gains.
    doc = yaml.safe_load(spec.read_text())
    doc["lmi"] = {**load_spec(example="paper-2dof").to_mapping()["lmi"], "decay_rate_rad_s": 8.0}
    other = tmp_path / "other.yaml"
    other.write_text(yaml.safe_dump(doc))
    proc = _killed_after_gains_write("design.synthesis.export", [
        "synthesize", str(other), "--out", str(work), "--quiet", "--workers", "1"], tmp_path)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    assert (work / "design.json").read_bytes() == old_design
    assert (work / "gains.json").read_bytes() != (out / "gains.json").read_bytes()
    with pytest.raises(RecordError, match="not the gains file design.json was written with"):
        check_gains_pair(work)
    capsys.readouterr()
    assert main(["export-c", str(work), "--out", str(tmp_path / "c")]) == 2
    assert main(["report", str(work)]) == 2
    assert main(["validate", str(other), "--out", str(work), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert err.count("re-run loadwatch synthesize") == 3 and "Traceback" not in err
    assert not (tmp_path / "c").exists() and not (work / "report.html").exists()


def test_a_kill_inside_learn_is_mended_by_learning_again(synthesized, tmp_path, capsys):
    """Killed after learn's new gains.json and before its design.json: readers
    refuse the pair and say to re-run the learning (not the synthesis, whose
    gains are intact under the new scales); ``loadwatch learn`` accepts it
    and writes the pair an uninterrupted learning writes, byte for byte."""
    spec, _ = synthesized
    doc = yaml.safe_load(spec.read_text())
    doc["campaign"] = {**doc["campaign"], "seed": 7,
                       "learned_thresholds": {"training_runs": 20, "seed": 8}}
    learned_spec = tmp_path / "learned.yaml"
    learned_spec.write_text(yaml.safe_dump(doc))
    clean, work = tmp_path / "clean", tmp_path / "killed"
    assert main(["synthesize", str(learned_spec), "--out", str(clean), "--quiet",
                 "--workers", "1"]) == 0
    work.mkdir()
    for file in ("gains.json", "design.json"):
        (work / file).write_bytes((clean / file).read_bytes())
    assert main(["learn", str(learned_spec), "--out", str(clean), "--quiet", "--workers", "1"]) == 0
    old_design = (work / "design.json").read_bytes()
    synthesized_gains = (work / "gains.json").read_bytes()
    proc = _killed_after_gains_write("design.pipeline", [
        "learn", str(learned_spec), "--out", str(work), "--quiet", "--workers", "1"], tmp_path)
    assert proc.returncode == -signal.SIGKILL, proc.stderr
    assert (work / "design.json").read_bytes() == old_design
    assert (work / "gains.json").read_bytes() == (clean / "gains.json").read_bytes()
    with pytest.raises(RecordError, match="interrupted loadwatch learn"):
        check_gains_pair(work)
    check_gains_pair(work, relearning=True)
    capsys.readouterr()
    assert main(["report", str(work)]) == 2
    assert main(["export-c", str(work), "--out", str(tmp_path / "c")]) == 2
    err = capsys.readouterr().err
    assert err.count("re-run loadwatch learn") == 2 and "Traceback" not in err
    assert main(["learn", str(learned_spec), "--out", str(work), "--quiet", "--workers", "1",
                 "--resume"]) == 0
    check_gains_pair(work)
    for file in ("gains.json", "design.json"):
        assert (work / file).read_bytes() == (clean / file).read_bytes(), file
    # The synthesis's own gains beside a learned record: learning again mends it.
    (work / "gains.json").write_bytes(synthesized_gains)
    with pytest.raises(RecordError, match="the synthesis's, without the learned threshold scales"):
        check_gains_pair(work)
    check_gains_pair(work, relearning=True)
    # Gains of another synthesis under the same learned section are still the
    # synthesis's to mend.
    gains = json.loads((work / "gains.json").read_text())
    gains["cells"][0]["time_scale_rad_s"] *= 2.0
    (work / "gains.json").write_text(json.dumps(gains))
    with pytest.raises(RecordError, match="re-run loadwatch synthesize"):
        check_gains_pair(work, relearning=True)


def test_a_kill_before_a_rename_leaves_a_part_file_the_next_write_removes(synthesized, tmp_path):
    _, out = synthesized
    work = tmp_path / "out"
    work.mkdir()
    proc = _killed(f"""
        import os, signal
        import design.records as records
        def die(src, dst):
            os.kill(os.getpid(), signal.SIGKILL)
        records.os.replace = die
        records.atomic_write_bytes(records.Path({str(work / 'x.json')!r}), b"{{}}")
    """, tmp_path)
    assert proc.returncode == -signal.SIGKILL
    parts = list(work.glob(".*.part"))
    assert len(parts) == 1 and not (work / "x.json").exists()
    # A live writer's temporary file is kept; a dead one's goes.
    live = work / f".y.json.{os.getpid()}.abc.part"
    live.write_bytes(b"")
    assert remove_stale_parts(work) == parts
    assert live.exists() and not parts[0].exists()


def test_synthesis_workers_exit_when_the_parent_is_killed(synthesized, tmp_path):
    """SIGKILL of a synthesis with two pool workers: no worker survives it by
    more than a second (they used to finish their LMIs for minutes)."""
    spec, _ = synthesized
    doc = yaml.safe_load(spec.read_text())
    doc["name"] = "big"
    doc["scheduling"] = load_spec(example="paper-2dof").to_mapping()["scheduling"]
    big = tmp_path / "big.yaml"
    big.write_text(yaml.safe_dump(doc))
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "design.cli", "synthesize", str(big), "--out",
                             str(tmp_path / "out"), "--quiet", "--workers", "2"], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    children: set[int] = set()
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and len(children) < 2:
        time.sleep(0.2)
        children = _children(proc.pid)
    assert len(children) >= 2, "the pool never started"
    time.sleep(1.0)  # the workers are solving
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and any(_alive(pid) for pid in children):
        time.sleep(0.1)
    survivors = [pid for pid in children if _alive(pid)]
    for pid in survivors:
        os.kill(pid, signal.SIGKILL)
    assert not survivors


def _children(pid: int) -> set[int]:
    out = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            out.add(int(stat.parent.name))
    return out


def _alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


def _campaign(spec: Path, out: Path, *extra: str) -> int:
    return main(["run", str(spec), "--out", str(out), "--quiet", "--workers", "1", *extra])


def test_resume_checks_every_run_line(tmp_path, capsys):
    """Runs of another campaign (another seed) appended under a matching
    header, damaged lines and indices out of range are dropped and redone:
    the resumed campaign equals a clean one."""
    spec = _small(tmp_path, seed=1)
    clean = tmp_path / "clean"
    assert _campaign(spec, clean) in (0, 1)
    reference = json.loads((clean / "campaign.json").read_text())
    (tmp_path / "o").mkdir()
    other_spec = _small(tmp_path / "o", seed=2)
    other = tmp_path / "other"
    assert _campaign(other_spec, other) in (0, 1)
    lines = (clean / "campaign-runs.jsonl").read_text().splitlines()
    foreign = (other / "campaign-runs.jsonl").read_text().splitlines()[1:]
    damaged = [lines[0], foreign[0], lines[2][: len(lines[2]) // 2], "[1, 2]",
               json.dumps({**json.loads(lines[3]), "index": 99}), "{\"index\": true}", foreign[1]]
    (clean / "campaign-runs.jsonl").write_text("\n".join(damaged) + "\n")
    (clean / "campaign.json").unlink()
    capsys.readouterr()
    assert _campaign(spec, clean, "--resume") in (0, 1)
    err = capsys.readouterr().err
    assert "6 run line(s)" in err and "Traceback" not in err
    resumed = json.loads((clean / "campaign.json").read_text())
    for key in ("observers", "runs", "false_alarm_target"):
        assert resumed[key] == reference[key], key
    # A damaged header is a usage error, not a traceback.
    (clean / "campaign-runs.jsonl").write_text("{not json\n")
    assert _campaign(spec, clean, "--resume") == 2
    assert "damaged header" in capsys.readouterr().err


def test_report_refuses_records_of_different_specs(tmp_path, capsys):
    spec_a, spec_b = _small(tmp_path, "alpha"), _small(tmp_path, "beta")
    out = tmp_path / "out"
    assert main(["synthesize", str(spec_a), "--out", str(out), "--quiet", "--workers", "1"]) == 0
    assert main(["validate", str(spec_b), "--out", str(tmp_path / "b"), "--quiet"]) in (0, 1)
    (out / "sim.json").write_bytes((tmp_path / "b" / "sim.json").read_bytes())
    (out / "traces.json").write_bytes((tmp_path / "b" / "traces.json").read_bytes())
    capsys.readouterr()
    assert main(["report", str(out)]) == 2
    err = capsys.readouterr().err
    assert "records of different specs" in err and "design.json" in err and "sim.json" in err
    assert not (out / "report.html").exists()


@pytest.mark.parametrize("name", ["sim.json", "traces.json", "design.json"])
@pytest.mark.parametrize("damage", ["truncated", "not an object", "wrong kind", "missing key"])
def test_a_damaged_record_is_a_usage_error(validated, tmp_path, capsys, name, damage):
    _, out = validated
    work = tmp_path / "out"
    work.mkdir()
    for f in ("gains.json", "design.json", "sim.json", "traces.json"):
        (work / f).write_bytes((out / f).read_bytes())
    path = work / name
    text = path.read_text()
    record = json.loads(text)
    if damage == "truncated":
        path.write_text(text[: len(text) // 2])
    elif damage == "not an object":
        path.write_text("[]")
    elif damage == "wrong kind":
        record["kind"] = "loadwatch.other"
        record.pop("runs", None)
        path.write_text(json.dumps(record))
    else:
        record.pop("runs" if name == "traces.json" else "spec")
        path.write_text(json.dumps(record))
    capsys.readouterr()
    assert main(["report", str(work)]) == 2
    err = capsys.readouterr().err
    assert name in err and "Traceback" not in err and "internal error" not in err


def test_a_sim_record_scored_by_the_old_rules_is_refused(validated, tmp_path, capsys):
    """A schema-1 sim.json counted 0 ms "detections" under alarms already up: not reported on."""
    _, out = validated
    work = tmp_path / "out"
    work.mkdir()
    for f in ("gains.json", "design.json", "sim.json", "traces.json"):
        (work / f).write_bytes((out / f).read_bytes())
    record = json.loads((work / "sim.json").read_text())
    assert record["schema_version"] == 4
    record["schema_version"] = 1
    (work / "sim.json").write_text(json.dumps(record))
    capsys.readouterr()
    assert main(["report", str(work)]) == 2
    err = capsys.readouterr().err
    assert "sim.json: schema_version 1, expected 4" in err and "Traceback" not in err
    assert not (work / "report.html").exists()


def test_a_long_lived_worker_runs_the_pi_observer_once_gains_come(synthesized):
    """A Dask worker keeps its models between tasks; keyed by the spec alone it
    ran a campaign with gains on the monitors of an earlier one without."""
    from design.spec import load_spec as load
    from design.validation.campaign import campaign_id, dask_run
    from observers import load_gains

    spec_path, out = synthesized
    spec = load(spec_path)
    gains = load_gains(out / "gains.json")
    without = dask_run(spec.to_mapping(), None, 0, campaign_id(spec, None))
    with_gains = dask_run(spec.to_mapping(), gains, 0, campaign_id(spec, gains))
    assert sorted(without["observers"]) == ["dob", "momentum"]
    assert sorted(with_gains["observers"]) == ["dob", "kalman", "momentum", "pi"]
