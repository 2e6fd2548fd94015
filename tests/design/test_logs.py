"""Robot logs: the format round-trips bit for bit, and every kind of bad data is named.

A simulated run written as CSV and as Parquet reads back identical to the
arrays of the run itself (a second route: the SimResult's own signals).
Each bad-data case of the format gets an error that names the column and
the row, or a flag with its count; a property test mutates logs at random
and requires one of the two, never another exception.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from bags import write_bag
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from design.cli import main
from design.logs import LogError, column_name, log_from_run, read_log, write_log
from design.spec import load_spec
from design.validation.recording import simulate_to_log

TS = 0.001


def _synthetic(N: int = 3000, n: int = 2) -> tuple[np.ndarray, dict[str, np.ndarray], dict]:
    """A consistent log: q = sin(w t), q' = w cos(w t), so the unit check passes."""
    t = np.arange(N) * TS
    w = 2.0 + np.arange(n)
    q = np.sin(t[:, None] * w) + 0.1 * np.arange(n)
    qd = np.cos(t[:, None] * w) * w
    cols = {"q": q, "qd": qd, "qdd_d": -np.sin(t[:, None] * w) * w**2, "tau_pid": np.zeros((N, n)),
            "tau": np.ones((N, n))}
    return t, cols, {"format": "loadwatch-log", "version": 1, "n_joints": n, "sample_time_s": TS}


def _csv(tmp_path: Path, t, cols, meta, name: str = "log.csv") -> Path:
    return write_log(tmp_path / name, t, cols, meta)


def _edit_line(path: Path, data_row: int, edit) -> None:
    """Apply ``edit(cells) -> cells`` to 1-based data row ``data_row`` of a CSV log."""
    lines = path.read_text().splitlines()
    k = 1 + data_row  # metadata line, header, then data
    lines[k] = ",".join(edit(lines[k].split(",")))
    path.write_text("\n".join(lines) + "\n")


# ----------------------------------------------------------------- round trip
@pytest.fixture(scope="module")
def simulated(tmp_path_factory):
    spec = load_spec(example="paper-2dof")
    tmp = tmp_path_factory.mktemp("logs")
    csv_path, result = simulate_to_log(spec, tmp / "run.csv", "paper-overloads", "pid")
    pq_path, _ = simulate_to_log(spec, tmp / "run.parquet", "paper-overloads", "pid")
    return spec, result, csv_path, pq_path


@pytest.mark.parametrize("which", ["csv", "parquet"])
def test_a_simulated_log_reads_back_bit_for_bit(simulated, which):
    spec, result, csv_path, pq_path = simulated
    path = csv_path if which == "csv" else pq_path
    log = read_log(path, n_joints=2, sample_time_s=spec.controller.sample_time_s, chunk_rows=777)
    t, cols, meta = log_from_run(result)
    assert np.array_equal(log.t_s, t)
    assert set(log.columns) == set(cols)
    for k, v in cols.items():
        assert np.array_equal(log.columns[k], v), k
    # The measurements are what the controller was given: truth + the run's noise.
    assert np.array_equal(log.columns["q"] - log.columns["truth_q"] ,
                          (result.q + result.signals["q_noise"]) - result.q)
    assert np.array_equal(log.columns["tau_pid"], result.tau_pid)
    # Fault windows, joint by joint, from the scenario's own faults.
    for f in result.scenario.faults:
        inside = (t >= f.start_s) & (t < f.end_s)
        assert log.columns["truth_fault"][inside, f.joint - 1].all()
    assert log.columns["truth_fault"][t < 2.0].sum() == 0  # the first onset is at 2 s
    assert log.metadata["spec_sha256"] == spec.sha256 and log.metadata["n_joints"] == 2
    assert log.flags == [] and log.segments == [(0, t.size)] and log.ignored_columns == []


def test_chunks_do_not_change_what_is_read(simulated):
    _, _, csv_path, _ = simulated
    a, b = read_log(csv_path, chunk_rows=1), read_log(csv_path, chunk_rows=100_000)
    assert all(np.array_equal(a.columns[k], b.columns[k]) for k in a.columns)


def test_simulate_command_writes_a_log_and_refuses_bad_arguments(tmp_path, capsys):
    out = tmp_path / "healthy.csv"
    assert main(["simulate", "--scenario", "healthy", "--controller", "pd", "--log", str(out)]) == 0
    assert read_log(out).metadata["scenario"] == "healthy"
    assert main(["simulate", "--scenario", "nope", "--log", str(tmp_path / "x.csv")]) == 2
    err = capsys.readouterr().err
    assert "--scenario: 'nope': expected one of" in err and "paper-overloads" in err
    assert main(["simulate", "--log", str(tmp_path / "x.txt")]) == 2
    assert "expected a file ending in .csv or .parquet" in capsys.readouterr().err
    assert not (tmp_path / "x.csv").exists() and not (tmp_path / "x.txt").exists()


# ------------------------------------------------------------------- bad data
def test_a_missing_or_misnamed_column_is_named_with_the_close_ones(tmp_path):
    t, cols, meta = _synthetic()
    path = _csv(tmp_path, t, cols, meta)
    text = path.read_text().replace("qd2_rad_s", "qd2_rads", 1)
    path.write_text(text)
    with pytest.raises(LogError, match=r"missing column 'qd2_rad_s' .*close: qd2_rads"):
        read_log(path)
    # The same file is read once the name is mapped.
    log = read_log(path, rename={"qd2_rad_s": "qd2_rads"})
    assert np.array_equal(log.columns["qd"], cols["qd"])


def test_a_joint_count_other_than_the_designs_is_refused(tmp_path):
    t, cols, meta = _synthetic(n=3)
    meta["n_joints"] = 3
    path = _csv(tmp_path, t, cols, meta)
    with pytest.raises(LogError, match=r"3 joints \(q1_rad \.\. q3_rad\): expected 2"):
        read_log(path, n_joints=2)


def test_a_cell_that_is_not_a_number_is_named_by_line_and_column(tmp_path):
    t, cols, meta = _synthetic()
    path = _csv(tmp_path, t, cols, meta)
    _edit_line(path, 1200, lambda c: [c[0], "abc", *c[2:]])
    with pytest.raises(LogError, match=r"line 1202 of the file, column 'q1_rad': 'abc': expected a number"):
        read_log(path, chunk_rows=500)
    _edit_line(path, 1200, lambda c: c[:3])
    with pytest.raises(LogError, match=r"line 1202 of the file: 3 cells, expected"):
        read_log(path)


def test_non_finite_values_are_flagged_and_counted_not_dropped(tmp_path):
    t, cols, meta = _synthetic()
    cols["q"][[100, 101, 2500], 1] = np.nan
    cols["tau_pid"][7, 0] = np.inf
    log = read_log(_csv(tmp_path, t, cols, meta), chunk_rows=1000)
    flags = {f.column: f for f in log.flags}
    assert set(flags) == {"q2_rad", "tau_pid1_rad_s2"}
    assert (flags["q2_rad"].first_row, flags["q2_rad"].rows) == (101, 3)
    assert (flags["tau_pid1_rad_s2"].first_row, flags["tau_pid1_rad_s2"].rows) == (8, 1)
    assert log.t_s.size == t.size and np.isnan(log.columns["q"][100, 1])


@pytest.mark.parametrize(("row", "new_t", "message"), [
    (500, 0.4985, r"row 501: 0\.4985 s after 0\.499 s: expected strictly increasing"),
    (500, 0.499, r"row 501: 0\.499 s after 0\.499 s: expected strictly increasing"),
    (500, 0.5003, r"row 501: a step of 0\.0013 s: expected the sample time 0\.001 s"),
])
def test_time_stamps_that_go_back_stand_still_or_stray_are_refused(tmp_path, row, new_t, message):
    t, cols, meta = _synthetic()
    t = t.copy()
    t[row] = new_t
    with pytest.raises(LogError, match=message):
        read_log(_csv(tmp_path, t, cols, meta), chunk_rows=300)


def test_a_gap_is_flagged_and_starts_a_segment(tmp_path):
    t, cols, meta = _synthetic()
    keep = np.r_[0:1000, 1050:3000]  # 50 samples lost
    log = read_log(_csv(tmp_path, t[keep], {k: v[keep] for k, v in cols.items()}, meta),
                   chunk_rows=400)
    (gap,) = log.flags
    assert gap.kind == "gap" and gap.first_row == 1001 and gap.rows == 50
    assert log.segments == [(0, 1000), (1000, keep.size)]


def test_degrees_for_radians_is_caught_and_a_scale_reads_them(tmp_path):
    t, cols, meta = _synthetic()
    deg = dict(cols, q=np.degrees(cols["q"]))
    path = _csv(tmp_path, t, deg, meta)
    with pytest.raises(LogError, match=r"column 'q1_rad', rows 1\.\.3000: the position changes 57\.3 "
                                       r"times as fast .*degrees\? scale q by pi/180"):
        read_log(path)
    log = read_log(path, scale={"q": math.pi / 180})
    assert np.allclose(log.columns["q"], cols["q"], rtol=1e-15, atol=1e-15)
    fast = dict(cols, qd=np.degrees(cols["qd"]))
    with pytest.raises(LogError, match=r"column 'qd1_rad_s', rows 1\.\.3000: \d+ samples above 50 rad/s"):
        read_log(_csv(tmp_path, t, fast, meta, "fast.csv"))


def test_files_that_are_not_logs_are_refused(tmp_path):
    with pytest.raises(LogError, match=r"expected a file ending in \.csv or \.parquet"):
        read_log(tmp_path / "log.txt")
    with pytest.raises(LogError, match="no such file"):
        read_log(tmp_path / "log.csv")
    (tmp_path / "bad.parquet").write_bytes(b"not parquet")
    with pytest.raises(LogError, match="not a readable Parquet file"):
        read_log(tmp_path / "bad.parquet")
    (tmp_path / "empty.csv").write_text("t_s,q1_rad,qd1_rad_s\n")
    with pytest.raises(LogError, match="no data rows"):
        read_log(tmp_path / "empty.csv")
    with pytest.raises(LogError, match=r"scale\.q: 0: expected a finite non-zero factor"):
        read_log(tmp_path / "empty.csv", scale={"q": 0})


_MUTATIONS = st.lists(st.tuples(st.sampled_from(["nan", "inf", "swap", "drop", "dup", "text", "scale"]),
                                st.integers(0, 599), st.integers(0, 4)), min_size=1, max_size=4)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(_MUTATIONS)
def test_a_mutated_log_is_refused_by_name_or_read_with_every_bad_value_counted(tmp_path, mutations):
    """Whatever is done to a log, reading it ends in a LogError naming the file, or in
    data whose non-finite values are each counted in a flag -- nothing else."""
    t, cols, meta = _synthetic(N=600, n=2)
    names = ["t_s"] + [column_name(q, j) for q in cols for j in (1, 2)]
    table = np.column_stack([t, *[cols[q][:, j - 1] for q in cols for j in (1, 2)]]).astype(object)
    rows = [list(r) for r in table]
    for kind, r, c in mutations:
        r %= len(rows)
        col = 1 + c % (len(names) - 1) if kind != "swap" else 0
        if kind == "nan":
            rows[r][col] = float("nan")
        elif kind == "inf":
            rows[r][col] = float("-inf")
        elif kind == "swap" and r + 1 < len(rows):
            rows[r][0], rows[r + 1][0] = rows[r + 1][0], rows[r][0]
        elif kind == "drop" and len(rows) > 2:
            rows.pop(r)
        elif kind == "dup":
            rows.insert(r, list(rows[r]))
        elif kind == "text":
            rows[r][col] = "x"
        elif kind == "scale":
            for row in rows:
                if isinstance(row[col], float):
                    row[col] *= 57.29577951308232
    path = tmp_path / "mutated.csv"
    path.write_text(",".join(names) + "\n" + "\n".join(",".join(repr(v) if isinstance(v, float) else str(v)
                                                               for v in row) for row in rows) + "\n")
    try:
        log = read_log(path, sample_time_s=TS, chunk_rows=128)
    except LogError as exc:
        assert "log mutated.csv" in str(exc)
        # Non-finite values are flagged, never a reason to refuse the log.
        assert {k for k, _, _ in mutations} - {"nan", "inf"}, str(exc)
        return
    counted = sum(f.rows for f in log.flags if f.kind == "non_finite")
    actual = sum(int((~np.isfinite(v)).sum()) for v in log.columns.values())
    assert counted == actual


# ------------------------------------------------------------------ ROS 2 bags
def test_a_ros2_bag_reads_as_the_log_it_carries(tmp_path):
    t, cols, _ = _synthetic(N=1500)
    bag = tmp_path / "run"
    write_bag(bag, t, cols, skip_tau_pid_at={700})
    topics = {"qdd_d": "/qdd_d", "tau_pid": "/tau_pid"}
    log = read_log(bag, topics=topics, chunk_rows=256)
    assert log.n_joints == 2 and log.metadata["joint_names"] == ["shoulder", "elbow"]
    assert np.array_equal(log.columns["q"], cols["q"]) and np.array_equal(log.columns["qd"], cols["qd"])
    assert np.array_equal(log.columns["qdd_d"], cols["qdd_d"])
    # The sample whose tau_pid message is missing is NaN and counted, never filled in.
    assert [(f.column, f.first_row, f.rows) for f in log.flags] == [("tau_pid1_rad_s2", 701, 1),
                                                                    ("tau_pid2_rad_s2", 701, 1)]
    assert np.isnan(log.columns["tau_pid"][700]).all()
    assert np.abs(log.t_s - (t + 1.0)).max() < 1e-9
    # Another joint order, by name.
    swapped = read_log(bag, topics=topics, joint_names=["elbow", "shoulder"])
    assert np.array_equal(swapped.columns["q"], cols["q"][:, ::-1])
    with pytest.raises(LogError, match=r"topic '/torque' \(tau\) is not in the bag; its topics are "
                                       r"/joint_states, /qdd_d, /tau_pid"):
        read_log(bag, topics={"tau": "/torque"})
    with pytest.raises(LogError, match=r"topic '/qdd_d' \(joint_states\) holds std_msgs/msg/Float64MultiArray"):
        read_log(bag, topics={"joint_states": "/qdd_d"})
    with pytest.raises(LogError, match=r"joint 'wrist' is not in the joint states"):
        read_log(bag, joint_names=["wrist", "elbow"])


def test_quoted_cells_a_bom_and_blank_lines_read_and_a_duplicated_column_is_refused(tmp_path):
    t, cols, meta = _synthetic(N=400)
    path = _csv(tmp_path, t, cols, meta)
    lines = path.read_text().splitlines()
    quoted = [lines[0], lines[1], *(",".join(f'"{c}"' for c in x.split(",")) for x in lines[2:])]
    quoted.insert(100, "")
    (tmp_path / "q.csv").write_text("\ufeff" + "\n".join(quoted) + "\n", encoding="utf-8")
    log = read_log(tmp_path / "q.csv", chunk_rows=64)
    assert np.array_equal(log.columns["q"], cols["q"]) and log.t_s.size == 400
    header = lines[1].split(",")
    header[3] = "q1_rad"  # twice
    (tmp_path / "d.csv").write_text("\n".join([lines[0], ",".join(header), *lines[2:]]) + "\n")
    with pytest.raises(LogError, match=r"column 'q1_rad' appears twice in the header"):
        read_log(tmp_path / "d.csv")
    with pytest.raises(LogError, match=r"rename: 'position1': expected a column of the format"):
        read_log(path, rename={"position1": "q1_rad"})


@pytest.mark.parametrize("seed", range(40))
def test_noisy_measurements_at_rest_are_not_taken_for_degrees(tmp_path, seed):
    """A joint at rest: position noise 2e-4 rad, independent velocity noise 0.3 rad/s."""
    rng = np.random.default_rng(seed)
    t, cols, meta = _synthetic(N=2000)
    cols["q"] = 0.3 + 2e-4 * rng.standard_normal(cols["q"].shape)
    cols["qd"] = 0.3 * rng.standard_normal(cols["qd"].shape)
    cols["qd"][17, 0] = -np.inf  # and one non-finite velocity: flagged, not fatal
    cols["qd"][18, 1] = 75.0     # and one glitch above any joint's speed: the monitors' to reject
    log = read_log(_csv(tmp_path, t, cols, meta), chunk_rows=500)
    assert [(f.column, f.rows) for f in log.flags] == [("qd1_rad_s", 1)]
