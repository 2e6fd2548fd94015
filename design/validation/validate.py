"""Validation in closed-loop simulation: every scenario, controller and observer, scored.

Each scenario of the spec runs with every controller variant (PD, PID) and
every monitor (the DOB of eq 14, and the PI observer of eq 11 when gains are
given); events are scored (detection, delay, isolation, class), false alarms
counted, and the spec's acceptance checks evaluated.  Records (``sim.json``,
``traces.json``) and the paper-style figures are written to the run folder.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from design import __version__
from design.assembly.contact import apparent_contact_load
from design.assembly.monitors import BASELINE_OBSERVERS, build_monitors
from design.assembly.plant import build_compiled_loop, build_controller, build_numeric_models
from design.assembly.scenarios import build_scenario
from design.records import SIM_SCHEMA_VERSION, atomic_write_json
from design.report.figures import loads_figure, tracking_figure, trajectory_figure
from design.spec import ChecksSpec, DesignSpec
from observers import SAMPLE_LIMIT, verify_gains
from sim.closed_loop import SimResult, run_closed_loop
from sim.faults import CollisionFault
from sim.metrics import diverged_at, evaluate_monitor

__all__ = ["SIM_SCHEMA_VERSION", "ValidationOutcome", "evaluate_checks", "validate"]

TRACE_STRIDE_S = 0.01  # traces for figures: one point every 10 ms
NOISE_WINDOW_S = 0.2  # noise above, bias below a centred moving average this wide
#: Which event field each choice of ``checks.delay_measured_from`` reads.
DELAY_FIELDS = {"onset": "delay_from_onset_s", "observable": "delay_from_observable_s"}


@dataclass
class ValidationOutcome:
    """What :func:`validate` produced."""

    record: dict[str, Any]
    files: list[Path]

    @property
    def passed(self) -> bool:
        """Every check of every run of the DOB and the PI observer passed (baselines apart)."""
        return bool(self.record["passed"])


def evaluate_checks(metrics: dict[str, Any], checks: ChecksSpec, *,
                    diverged_at_s: float | None = None) -> list[dict[str, Any]]:
    """The spec's acceptance checks on one run's metrics.

    ``events_detected`` counts detected events against every event that was
    neither masked (its joint already in alarm: counted apart, as ``masked``;
    the alarm that masked it is scored where it belongs) nor below the
    threshold (its true load never reached it: ``below_threshold``).
    ``closed_loop_finite`` fails a run whose simulation diverged
    (``diverged_at_s``, :func:`sim.metrics.diverged_at`), its value
    that instant, and is then the run's only check: its alarms, or their
    absence, say nothing of a detector.  ``detection_delay_s`` is the worst
    delay over step and collision events, measured from what
    ``checks.delay_measured_from`` names
    (an undetected event fails it); ramps are incipient faults whose detection
    time is set by how fast they grow, so they count in ``events_detected``
    but not in the delay.
    """
    events = metrics["events"]
    # First: a diverged simulation fails, whatever its alarms say (its
    # monitors dropped their samples and held their decisions).
    out: list[dict[str, Any]] = [
        {"name": "closed_loop_finite", "value": diverged_at_s, "limit": None,
         "passed": diverged_at_s is None,
         "source": f"the simulated plant's state finite, q and q' within {SAMPLE_LIMIT:g} rad and "
                   "rad/s in magnitude, and every sample accepted by the monitors"}
    ]
    if diverged_at_s is not None:  # no other check can be judged: none is scored, none passes
        return out
    if events:
        detected = sum(e["status"] == "detected" for e in events)
        masked = sum(e["status"] == "masked" for e in events)
        below = sum(e["status"] == "below_threshold" for e in events)
        judged = len(events) - masked - below
        out.append(
            {"name": "events_detected", "value": detected, "limit": judged,
             "masked": masked, "below_threshold": below, "passed": detected == judged,
             "source": "fault events (masked and below-threshold ones apart)"}
        )
    timed = [e for e in events if e["kind"] in ("step", "collision")
             and e["status"] not in ("masked", "below_threshold")]
    if timed:
        key = DELAY_FIELDS[checks.delay_measured_from]
        delays = [e[key] for e in timed]
        worst = None if any(d is None for d in delays) else max(delays)
        out.append(
            {"name": "detection_delay_s", "value": worst, "limit": checks.max_detection_delay_s,
             "passed": worst is not None and worst <= checks.max_detection_delay_s,
             "measured_from": checks.delay_measured_from,
             "source": f"checks.max_detection_delay_s, from {checks.delay_measured_from} "
                       "(step and collision events)"}
        )
    out.append(
        {"name": "false_alarms", "value": metrics["false_alarms"], "limit": checks.max_false_alarms,
         "passed": metrics["false_alarms"] <= checks.max_false_alarms,
         "source": "checks.max_false_alarms"}
    )
    if checks.require_isolation and events:
        judged = [e for e in events if e["status"] not in ("masked", "below_threshold")]
        isolated = sum(bool(e["isolated"]) for e in judged)
        out.append(
            {"name": "isolation", "value": isolated, "limit": len(judged),
             "passed": isolated == len(judged), "source": "checks.require_isolation"}
        )
    return out


def _summarise(runs: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Each check's worst value over all runs (fractions for the counting checks)."""
    by_name: dict[str, list[dict[str, Any]]] = {}
    for run in runs:
        for c in run["checks"]:
            by_name.setdefault(c["name"], []).append(c)
    out = []
    for name, cs in by_name.items():
        limit = cs[0]["limit"]
        if name == "closed_loop_finite":  # the earliest divergence; None: every run finite
            diverged = [c["value"] for c in cs if c["value"] is not None]
            worst = min(diverged) if diverged else None
        elif name in ("events_detected", "isolation"):
            worst: float | None = min((c["value"] / c["limit"] if c["limit"] else 1.0) for c in cs)
            limit = 1.0
        elif name == "detection_delay_s":
            values = [c["value"] for c in cs]
            worst = None if any(v is None for v in values) else max(values)
        else:
            worst = max(c["value"] for c in cs)
        failed = sum(not c["passed"] for c in cs)
        out.append({"name": name, "worst": worst, "limit": limit, "source": cs[0]["source"],
                    "runs": len(cs), "failed_runs": failed, "passed": failed == 0})
    return out


def _traces(result: SimResult, stride: int) -> dict[str, Any]:
    sl = slice(None, None, stride)
    tr: dict[str, Any] = {
        "t": result.t[sl],
        "q": result.q[sl],
        "qd": result.qd[sl],
        "err": result.tracking_error[sl],
        "tau_L": result.signals["tau_L"][sl],
    }
    for name, log in result.monitors.items():
        tr[f"{name}.estimate"] = log.estimate[sl]
        tr[f"{name}.limit"] = log.limit[sl]
        tr[f"{name}.observable"] = log.observable[sl].astype(np.int8)
        tr[f"{name}.alarm"] = log.alarm[sl].astype(np.int8)
    return tr


def _statistic(events: list[dict[str, Any]], key: str, fn: Any) -> float | None:
    values = [e[key] for e in events if e[key] is not None]
    return float(fn(values)) if values else None


def _median_per_joint(runs: list[dict[str, Any]], key: str) -> list[float | None]:
    table = np.array([[np.nan if v is None else v for v in r[key]] for r in runs], dtype=float)
    return [None if np.all(np.isnan(col)) else float(np.nanmedian(col)) for col in table.T]


def _observer_comparison(runs: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """Per observer: delays of detected step events, estimate noise and bias, alarms, events.

    Delays are medians and maxima over the detected *step* events of every
    run whose closed loop stayed finite, from the onset and from
    observability side by side; noise and bias are medians over those runs,
    per joint.
    """
    out = []
    for name in sorted({r["observer"] for r in runs}):
        theirs = [r for r in runs if r["observer"] == name]
        mine = [r for r in theirs if r["diverged_at_s"] is None]
        events = [e for r in mine for e in r["events"]]
        steps = [e for e in events if e["kind"] == "step" and e["status"] == "detected"]
        out.append(
            {
                "observer": name,
                "runs": len(mine),  # scored: the closed loop stayed finite
                "diverged_runs": len(theirs) - len(mine),
                "delay_events": "detected step events",
                "median_delay_from_onset_s": _statistic(steps, "delay_from_onset_s", np.median),
                "max_delay_from_onset_s": _statistic(steps, "delay_from_onset_s", np.max),
                "median_delay_from_observable_s": _statistic(steps, "delay_from_observable_s", np.median),
                "max_delay_from_observable_s": _statistic(steps, "delay_from_observable_s", np.max),
                "estimate_noise_std_Nm": _median_per_joint(mine, "estimate_noise_std_Nm"),
                "estimate_bias_rms_Nm": _median_per_joint(mine, "estimate_bias_rms_Nm"),
                "false_alarms": int(sum(r["false_alarms"] for r in mine)),
                "events": len(events),
                "detected": sum(e["status"] == "detected" for e in events),
                "masked": sum(e["status"] == "masked" for e in events),
                "isolated": sum(bool(e["isolated"]) for e in events),
            }
        )
    return out


def validate(
    spec: DesignSpec,
    out_dir: Path,
    *,
    gains: dict[str, Any] | None = None,
    show_progress: bool = True,
    command: str = "",
) -> ValidationOutcome:
    """Run every scenario with every controller variant and score the monitors.

    The DOB and the momentum observer (the baseline) always run; the PI
    observer runs beside them when ``gains`` are given.  Every run is scored
    against the spec's checks; the verdict (``passed``, the checks summary)
    is over the DOB's and the PI observer's runs, not the baseline's.  Writes ``sim.json`` (the record), ``traces.json`` (decimated
    signals for figures) and PNG figures in the style of the paper's
    Figures 2-7 under ``out_dir/figures``.

    Returns
    -------
    ValidationOutcome
        The record and the files written.
    """
    out_dir = Path(out_dir)
    start = time.perf_counter()
    fast = None
    # Verified once; each run builds its monitors from the table.
    table = verify_gains(gains) if gains is not None else None
    if table is not None:
        build_monitors(spec, table)  # refuse a mismatched gains file before simulating
    models = build_numeric_models(spec)
    contact_load = apparent_contact_load(spec)
    variants = [name for name, _ in spec.controller_variants()]
    tasks = [(s, v) for s in spec.simulation.scenarios for v in variants]
    bar = tqdm(total=len(tasks), desc="validate", unit="run", file=sys.stderr,
               disable=None if show_progress else True)  # None: off unless on a terminal
    ts = spec.controller.sample_time_s
    stride = max(1, int(round(TRACE_STRIDE_S / ts)))
    runs: list[dict[str, Any]] = []
    traces: dict[str, dict[str, Any]] = {}
    timing: list[dict[str, Any]] = []
    if gains is not None and models.compiled:
        fast = build_compiled_loop(spec, gains)
    for scen_spec, variant in tasks:
        bar.set_postfix_str(f"{scen_spec.name} / {variant}")
        scenario = build_scenario(spec, scen_spec)
        t0 = time.perf_counter()
        controller = build_controller(spec, variant, models.terms)
        if fast is not None:
            result = fast.run(
                scenario,
                (controller.kp, controller.kd, controller.ki if variant == "pid" else None),
                controller_name=variant,
            )
        else:
            monitors = build_monitors(spec, table)
            result = run_closed_loop(models.plant, controller, monitors, scenario,
                                     controller_name=variant)
        names = list(result.monitors)
        wall = time.perf_counter() - t0
        timing.append({"scenario": scen_spec.name, "controller": variant, "wall_time_s": wall,
                       "real_time_factor": spec.simulation.duration_s / wall,
                       "loop": "compiled" if fast is not None else "python"})
        contact = (contact_load(result.q, result.qd, result.signals["force"])
                   if any(isinstance(f, CollisionFault) for f in scenario.faults) else None)
        diverged = diverged_at(result)
        for name in names:
            metrics = evaluate_monitor(
                result,
                name,
                recovery_s=spec.checks.recovery_s,
                noise_window_s=NOISE_WINDOW_S,
                contact_load=contact,
            )
            checks = evaluate_checks(metrics, spec.checks, diverged_at_s=diverged)
            runs.append(
                {"scenario": scen_spec.name, "controller": variant, "observer": name,
                 "baseline": name in BASELINE_OBSERVERS, "diverged_at_s": diverged,
                 **metrics, "checks": checks, "passed": all(c["passed"] for c in checks)}
            )
        traces[f"{scen_spec.name}/{variant}"] = _traces(result, stride)
        bar.update(1)
    bar.close()

    observers = [m.name for m in build_monitors(spec, table)]
    figures = _draw_figures(spec, traces, variants, observers, out_dir)
    judged = [r for r in runs if not r["baseline"]]  # the verdict's runs
    summary = _summarise(judged)
    record = {
        "schema_version": SIM_SCHEMA_VERSION,
        "kind": "loadwatch.sim",
        "package_version": __version__,
        "spec_name": spec.name,
        "spec_sha256": spec.sha256,
        "spec": spec.to_mapping(),
        "sample_time_s": ts,
        "plant_step_s": spec.simulation.plant_step_s,
        "duration_s": spec.simulation.duration_s,
        "compiled_model": models.compiled,
        "compiled_loop": fast is not None,
        "observers": observers,
        "controllers": variants,
        "runs": runs,
        "checks": summary,
        "observer_comparison": _observer_comparison(runs),
        "noise_window_s": runs[0]["noise_window_s"] if runs else NOISE_WINDOW_S,
        "gains_spec_sha256": None if gains is None else gains.get("spec_sha256"),
        "baselines": [name for name in observers if name in BASELINE_OBSERVERS],
        "passed": all(r["passed"] for r in judged),
        "figures": [str(p.relative_to(out_dir)) for p in figures],
        "traces": "traces.json",
        "footer": {"command": command, "timing": timing,
                   "wall_time_s": time.perf_counter() - start},
    }
    atomic_write_json(
        out_dir / "traces.json", {"stride_s": stride * ts, "runs": traces}, digits=4, compact=True
    )
    atomic_write_json(out_dir / "sim.json", record)
    return ValidationOutcome(record, [out_dir / "sim.json", out_dir / "traces.json", *figures])


def _draw_figures(
    spec: DesignSpec,
    traces: dict[str, dict[str, Any]],
    variants: list[str],
    observers: list[str],
    out_dir: Path,
) -> list[Path]:
    fig_dir = out_dir / "figures"
    files: list[Path] = []
    first = spec.simulation.scenarios[0].name
    path = fig_dir / f"trajectories-{first}.png"
    trajectory_figure(traces[f"{first}/{variants[0]}"], path, f"{spec.name}: realised joint trajectories ({first})")
    files.append(path)
    for scen in spec.simulation.scenarios:
        by_ctrl = {v: traces[f"{scen.name}/{v}"] for v in variants}
        path = fig_dir / f"loads-{scen.name}.png"
        loads_figure(by_ctrl, path, f"{spec.name} / {scen.name}: joint loads, estimates, thresholds",
                     observers, [o for o in observers if o in BASELINE_OBSERVERS])
        files.append(path)
        path = fig_dir / f"tracking-{scen.name}.png"
        tracking_figure(by_ctrl, path, f"{spec.name} / {scen.name}: position tracking errors")
        files.append(path)
    return files


