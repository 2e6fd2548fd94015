"""A robot log replayed through the designed monitors (``loadwatch replay``).

The log is read in chunks (:class:`design.logs.LogReader`: constant memory
for a log of any length) and every period becomes the controller sample the
robot's monitors would have seen (:class:`sim.replay.LoggedSamples`); the
monitors -- the DOB, the PI observer, the momentum observer and the Kalman
filter, configured from the gains file alone -- restart where the log has a
gap.  The record, ``replay.json``, lists per monitor every alarm (joint,
start, end, peak of |estimate| / threshold, the class the detector gave at
its start and end, the joint's observable / unobservable timeline during
it) and the samples it rejected; figures show estimates and thresholds per
joint with the alarms shaded.  A simulated log (``loadwatch simulate
--log``) carries its ground truth: the replay then scores its alarms as
``validate`` scores a run.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from design import __version__
from design.assembly.contact import apparent_contact_load
from design.assembly.monitors import BASELINE_OBSERVERS, build_monitors
from design.assembly.plant import build_compiled_replay, build_numeric_models
from design.assembly.scenarios import build_scenario
from design.logs import LogError, LogReader
from design.records import atomic_write_json
from design.report.figures import replay_figure
from design.spec import DesignSpec
from design.validation.validate import NOISE_WINDOW_S
from observers import Incident, verify_gains
from sim.closed_loop import MonitorLog, Scenario, SimResult
from sim.faults import CollisionFault
from sim.metrics import evaluate_monitor
from sim.replay import COMPILED_MONITORS, LoggedSamples, replay_rows

__all__ = ["REPLAY_SCHEMA_VERSION", "ReplayOutcome", "replay_log"]

REPLAY_SCHEMA_VERSION = 1
TRACE_STRIDE_S = 0.01  # the figures' finest resolution
MAX_FIGURE_POINTS = 20_000  # per series: a longer log is drawn coarser, in bounded memory


@dataclass
class ReplayOutcome:
    """What :func:`replay_log` wrote and found."""

    record: dict[str, Any]
    files: list[Path]


@dataclass
class _Open:
    joint: int
    start_s: float
    first_class: str
    peak: float
    timeline: list[list[Any]] = field(default_factory=list)
    last_observable: bool = True


def _class(code: int) -> str:
    return Incident(int(code)).name.lower()


class _FigureRows:
    """Every ``stride``-th row of one monitor for its figure, in bounded memory.

    A kept row carries whether the alarm was up on any row it stands for;
    past :data:`MAX_FIGURE_POINTS` rows the stride doubles (pairs merge).
    The points are compact arrays of their own (no view keeps a chunk alive).
    """

    def __init__(self, stride: int) -> None:
        self.stride = stride
        self.t = np.empty(0)
        self.estimate: np.ndarray | None = None
        self.limit: np.ndarray | None = None
        self.alarm: np.ndarray | None = None

    def add(self, row0: int, t: np.ndarray, tr: MonitorLog) -> None:
        if self.estimate is None:
            n = tr.estimate.shape[1]
            self.estimate, self.limit = np.empty((0, n)), np.empty((0, n))
            self.alarm = np.empty((0, n), dtype=bool)
        assert self.limit is not None and self.alarm is not None
        rows = np.arange(row0, row0 + t.size)
        starts = np.flatnonzero(rows % self.stride == 0)
        head = starts[0] if starts.size else t.size
        if head and self.alarm.shape[0]:  # rows before this chunk's first kept row belong to the last point
            self.alarm[-1] |= tr.alarm[:head].any(axis=0)
        if starts.size:
            self.t = np.concatenate([self.t, t[starts]])
            self.estimate = np.concatenate([self.estimate, tr.estimate[starts]])
            self.limit = np.concatenate([self.limit, tr.limit[starts]])
            self.alarm = np.concatenate([self.alarm, np.logical_or.reduceat(tr.alarm, starts, axis=0)])
        while self.t.size > MAX_FIGURE_POINTS:
            pairs = self.alarm[0::2].copy()
            pairs[: self.alarm[1::2].shape[0]] |= self.alarm[1::2]
            self.t, self.alarm = self.t[::2].copy(), pairs
            self.estimate, self.limit = self.estimate[::2].copy(), self.limit[::2].copy()
            self.stride *= 2

    def arrays(self) -> dict[str, np.ndarray]:
        return {"t": self.t, "estimate": self.estimate, "limit": self.limit, "alarm": self.alarm}


class _Alarms:
    """One monitor's alarm intervals per joint, followed across chunks."""

    def __init__(self, n: int) -> None:
        self.n = n
        self.open: dict[int, _Open] = {}
        self.closed: list[dict[str, Any]] = []
        self.rejected = 0
        self.first_rejected: int | None = None
        self.samples = 0
        self.unobservable = np.zeros(n, dtype=np.int64)
        self.last_class = "none"  # the detector's class at the last row seen

    def add(self, row0: int, t: np.ndarray, tr: MonitorLog) -> None:
        """The rows ``row0 + 1 ..`` (1-based) of the log, as the monitor gave them."""
        self.samples += t.size
        self.unobservable += (~tr.observable).sum(axis=0)
        bad = np.flatnonzero(tr.rejected)
        self.rejected += int(bad.size)
        if bad.size and self.first_rejected is None:
            self.first_rejected = row0 + int(bad[0]) + 1
        safe = np.where(tr.limit > 0, tr.limit, 1.0)
        ratio = np.where(tr.limit > 0, np.abs(tr.estimate) / safe, 0.0)
        for j in range(self.n):
            a = tr.alarm[:, j].astype(np.int8)
            if j in self.open and not a[0]:  # it fell on this chunk's first row
                self._close(self.open.pop(j), float(t[0]), self.last_class)
            edges = np.flatnonzero(np.diff(np.concatenate([[0], a, [0]])))
            for s, e in zip(edges[::2], edges[1::2], strict=True):
                obs = tr.observable[s:e, j]
                inc = self.open.pop(j, None) if s == 0 else None
                if inc is None:
                    inc = _Open(j + 1, float(t[s]), _class(tr.incident[s]), 0.0,
                                [[float(t[s]), "observable" if obs[0] else "unobservable"]], bool(obs[0]))
                elif bool(obs[0]) != inc.last_observable:  # the band changed on the chunk's first row
                    inc.timeline.append([float(t[0]), "observable" if obs[0] else "unobservable"])
                peak = ratio[s:e, j][np.isfinite(ratio[s:e, j])]
                if peak.size:
                    inc.peak = max(inc.peak, float(peak.max()))
                for c in np.flatnonzero(np.diff(obs.astype(np.int8))) + 1:
                    inc.timeline.append([float(t[s + c]), "observable" if obs[c] else "unobservable"])
                inc.last_observable = bool(obs[-1])
                if e < t.size:
                    self._close(inc, float(t[e]), _class(tr.incident[e - 1]))
                else:
                    self.open[j] = inc
        self.last_class = _class(tr.incident[-1])

    def _close(self, inc: _Open, end_s: float, final_class: str) -> None:
        self.closed.append({"joint": inc.joint, "start_s": inc.start_s, "end_s": end_s,
                            "duration_s": end_s - inc.start_s, "peak_ratio": inc.peak,
                            "first_class": inc.first_class, "final_class": final_class,
                            "band_timeline": inc.timeline, "open_at_end": False})

    def finish(self, end_s: float) -> list[dict[str, Any]]:
        """Every alarm, in time order; one still up at the end of the log ends there."""
        for j in sorted(self.open):
            self._close(self.open.pop(j), end_s, self.last_class)
            self.closed[-1]["open_at_end"] = True
        return sorted(self.closed, key=lambda r: (r["start_s"], r["joint"]))


def replay_log(spec: DesignSpec, log_path: str | Path, gains: dict[str, Any], out_dir: str | Path, *,
               rename: dict[str, str] | None = None, scale: dict[str, float] | None = None,
               topics: dict[str, str] | None = None, joint_names: list[str] | None = None,
               chunk_rows: int = 65536, compiled: bool = True, progress: Any = None) -> ReplayOutcome:
    """Replay ``log_path`` through the monitors ``gains`` configures; write ``replay.json`` and figures.

    The monitors run compiled (the exported C observers and the model's
    generated code, :func:`design.assembly.plant.build_compiled_replay`)
    where a C compiler exists and the log has ``tau_pid``, else in the numpy
    runtime (``compiled=False`` forces it); both give the same alarms and
    estimates to round-off (``tests/design/test_replay.py``).

    Raises
    ------
    LogError
        A log that cannot be read (see :mod:`design.logs.read`), or one
        without what the monitors need.
    """
    out_dir = Path(out_dir)
    start = time.perf_counter()
    table = verify_gains(gains)
    n, ts = spec.n_joints, spec.controller.sample_time_s
    reader = LogReader(log_path, n_joints=n, sample_time_s=ts, rename=rename, scale=scale,
                       chunk_rows=chunk_rows, topics=topics, joint_names=joint_names)
    have = set(reader.quantities)
    need = (["qdd_d"] if "qdd_d" not in have else []) + ([] if {"tau_pid", "tau"} & have
                                                         else ["tau_pid (or tau)"])
    if need:
        raise LogError(f"log {reader.path.name}: the monitors need {' and '.join(need)} for every "
                       "joint (README: Robot logs)")
    monitors = build_monitors(spec, table)
    models = build_numeric_models(spec)
    samples = LoggedSamples(models.terms, n)
    names = [m.name for m in monitors]
    fast = (build_compiled_replay(spec, gains) if compiled and models.compiled and "tau_pid" in have
            else None)
    if fast is not None:
        assert list(COMPILED_MONITORS) == names
    alarms = {name: _Alarms(n) for name in names}
    stride = max(1, int(round(TRACE_STRIDE_S / ts)))
    drawn = [x for x in names if x not in BASELINE_OBSERVERS]
    figure_rows = {name: _FigureRows(stride) for name in drawn}
    scenario = _scored_scenario(spec, reader)
    kept: dict[str, list[Any]] = {"chunks": [], **{name: [] for name in names}}
    last_t = math.nan
    for chunk in reader.chunks():
        c = chunk.columns
        if fast is not None:
            traces = fast.rows(c["q"], c["qd"], c["qdd_d"], c["tau_pid"], set(chunk.segment_starts))
        else:
            traces = replay_rows(samples, monitors, c["q"], c["qd"], c["qdd_d"], c.get("tau_pid"),
                                 None if "tau_pid" in c else c["tau"], set(chunk.segment_starts))
        for name, tr in traces.items():
            alarms[name].add(chunk.start_row, chunk.t_s, tr)
            if name in figure_rows:
                figure_rows[name].add(chunk.start_row, chunk.t_s, tr)
            if scenario is not None:  # a simulated run: short, kept whole for scoring
                kept[name].append(tr)
        if scenario is not None:
            kept["chunks"].append(chunk)
        last_t = float(chunk.t_s[-1])
        if progress is not None:
            progress(chunk.start_row + chunk.t_s.size)
        # Before the reader builds the next chunk: one chunk in memory at a time.
        chunk = c = traces = tr = None  # type: ignore[assignment]
    assert reader.sample_time_s is not None
    record: dict[str, Any] = {
        "schema_version": REPLAY_SCHEMA_VERSION,
        "kind": "loadwatch.replay",
        "package_version": __version__,
        "spec_name": spec.name,
        "spec_sha256": spec.sha256,
        "spec": spec.to_mapping(),
        "log": {"file": reader.path.name, "rows": reader.rows, "sample_time_s": reader.sample_time_s,
                "duration_s": reader.rows * reader.sample_time_s,
                "flags": [f.as_dict() for f in reader.flags],
                "segments": 1 + sum(f.kind == "gap" for f in reader.flags),
                "ignored_columns": reader.ignored_columns,
                "metadata": reader.metadata,
                "torque_input": "tau_pid" if "tau_pid" in have else "tau (eq 2 solved for u)"},
        "observers": names,
        "baselines": [x for x in names if x in BASELINE_OBSERVERS],
        "runtime": "compiled" if fast is not None else "numpy",
        "monitors": {name: {"baseline": name in BASELINE_OBSERVERS,
                            "alarms": alarms[name].finish(last_t),
                            "rejected_samples": alarms[name].rejected,
                            "first_rejected_row": alarms[name].first_rejected,
                            "unobservable_fraction": [float(v) / max(alarms[name].samples, 1)
                                                      for v in alarms[name].unobservable]}
                     for name in names},
        "scores": _scores(spec, scenario, reader, kept, names) if scenario is not None else None,
    }
    files = []
    figures = []
    for name in drawn:
        path = out_dir / "figures" / f"replay-{name}.png"
        replay_figure(figure_rows[name].arrays(), path,
                      f"{name}: load estimate and threshold per joint, alarms shaded")
        figures.append(f"figures/replay-{name}.png")
        files.append(path)
    record["figures"] = figures
    record["wall_time_s"] = time.perf_counter() - start
    atomic_write_json(out_dir / "replay.json", record, digits=None)  # a robot's clock reads 1.7e9 s
    return ReplayOutcome(record, [out_dir / "replay.json", *files])


def _scored_scenario(spec: DesignSpec, reader: LogReader) -> Scenario | None:
    """The scenario of a log this spec simulated (``loadwatch simulate --log``), else None.

    Only then is the ground truth the scenario's own: its faults, nominal
    loads and trajectory, which the scores need.
    """
    meta = reader.metadata
    needed = {"truth_q", "truth_qd", "truth_load_nominal", "tau_pid"}
    if meta.get("spec_sha256") != spec.sha256 or not needed <= set(reader.quantities):
        return None
    by_name = {s.name: s for s in spec.simulation.scenarios}
    if meta.get("scenario") not in by_name:
        return None
    return build_scenario(spec, by_name[meta["scenario"]])


def _scores(spec: DesignSpec, scenario: Scenario, reader: LogReader, kept: dict[str, list[Any]],
            names: list[str]) -> dict[str, Any]:
    """The replayed alarms against the log's ground truth, scored as ``validate`` scores a run."""
    chunks = kept["chunks"]
    col = {q: np.concatenate([c.columns[q] for c in chunks]) for q in chunks[0].columns}
    sig = scenario.signals()
    if sig["t"].size != reader.rows or not np.array_equal(col["truth_load_nominal"], sig["tau_L_clean"]):
        return {"scored": False, "why": "the log's ground truth is not its scenario's (edited, or cut)"}
    result = SimResult(scenario=scenario, controller=str(reader.metadata.get("controller", "")),
                       signals=sig, q=col["truth_q"], qd=col["truth_qd"],
                       tau=col.get("tau", np.full_like(col["q"], np.nan)), tau_pid=col["tau_pid"],
                       tau_F=np.full_like(col["q"], np.nan))
    for name in names:
        parts = kept[name]
        result.monitors[name] = MonitorLog(**{
            f.name: None if getattr(parts[0], f.name) is None
            else np.concatenate([getattr(x, f.name) for x in parts]) for f in fields(MonitorLog)})
    contact = (apparent_contact_load(spec)(result.q, result.qd, sig["force"])
               if any(isinstance(f, CollisionFault) for f in scenario.faults) else None)
    out: dict[str, Any] = {"scored": True, "scenario": scenario.name}
    for name in names:
        m = evaluate_monitor(result, name, recovery_s=spec.checks.recovery_s,
                             noise_window_s=NOISE_WINDOW_S, contact_load=contact)
        out[name] = {k: m[k] for k in ("events", "false_alarms", "false_alarms_per_joint",
                                       "false_alarm_list", "estimate_noise_std_Nm",
                                       "estimate_bias_rms_Nm", "uncertified_fraction")}
    return out
