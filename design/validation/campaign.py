"""Monte Carlo validation campaigns: ROC curves, delay distributions, threshold design.

Each run draws a true plant around the design model, loads, noise levels and
(in a faulty run) one fault -- a step or ramp overload of a random joint, or a
collision force in a random direction -- from ``SeedSequence(seed,
spawn_key=(run,))``, so a run's result depends on its index alone: any number
of workers, a Dask cluster, or a resumed campaign give the same records.

Per run and observer only what threshold curves need is kept.  With
``r_i(k) = |tauhat_L,i(k)| / tau_Lmax,i(k)`` the estimate in units of the
spec's threshold rule, and ``r_p`` its minimum over the detector's persistence
window of observable samples, the alarm at threshold scale ``s`` is the
detector's: it rises when ``r_p > s`` and clears on an observable sample with
``r < release_ratio s`` (at scale 1 the campaign's scores are those
:func:`sim.metrics.evaluate_monitor` reads from the detector's own log):

* healthy runs: the peak of ``r_p`` per joint over observable samples -- a
  false alarm at scale ``s`` if the peak exceeds ``s``;
* faulty runs, for every scale of the grid, by the rules of ``sim.json``: the
  delay of the first new rise on a faulted joint from the reference instant
  (the onset; for a ramp, when its true load reaches ``s`` times the
  threshold), whether the event was masked by an alarm already up, isolation
  (no other joint over ``s`` before it; for a collision, labelled a collision
  by the detector's two rules), and whether the load reached ``s`` times the
  threshold at all (for a collision, its apparent load ``-(J^T f)_i / F_L,i``,
  and whether two joints were over ``s`` at once, or one driven below it).

Runs are appended to ``campaign-runs.jsonl`` as they finish (the first line
identifies the campaign); ``resume`` completes an interrupted campaign.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import io
import json
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from design import __version__
from design.assembly.contact import ApparentLoad, apparent_contact_load
from design.assembly.monitors import BASELINE_OBSERVERS, build_detector, build_monitors
from design.assembly.plant import (
    NumericModels,
    build_compiled_loop,
    build_controller,
    build_numeric_models,
)
from design.assembly.scenarios import build_trajectory
from design.errors import UsageError
from design.model.arm import model_parameters, parameter_vector, plant_parameter_names
from design.records import CAMPAIGN_SCHEMA_VERSION, atomic_write_bytes, atomic_write_json
from design.spec import CampaignSpec, DesignSpec, spec_from_mapping
from design.validation.learning import scales_digest
from design.workers import dask_client, exit_with_parent
from observers import ThresholdCells, VerifiedGains, verify_gains
from sim.closed_loop import Scenario, SimResult, run_closed_loop
from sim.fast import CompiledLoop
from sim.faults import CollisionFault, Fault, RampFault, StepFault, affected_joints
from sim.metrics import diverged_at, estimate_accuracy, event_window

__all__ = ["CAMPAIGN_SCHEMA_VERSION", "TRAINING_RUNS_FILE", "CampaignOutcome", "aggregate",
           "healthy_peaks", "run_campaign", "run_training", "simulate_run"]

#: How the healthy runs' estimate is split into noise and bias (sim.metrics.estimate_accuracy).
_SETTLE_S, _NOISE_WINDOW_S = 0.3, 0.2

RUNS_FILE = "campaign-runs.jsonl"
TRAINING_RUNS_FILE = "training-runs.jsonl"
# Parameters each drawn error scales: a planar arm's per-link values, or a
# URDF robot's scale factors on all link masses and rotational inertias.
_GROUPS = {"inertia": ("inertia_kg_m2", "inertia_scale"), "mass": ("mass_kg", "mass_scale"),
           "friction": ("Fc", "Fs", "Fv"), "load_friction": ("F_CL", "F_SCL")}


def _campaign(spec: DesignSpec) -> CampaignSpec:
    if spec.campaign is None:
        raise UsageError(f"{spec.name}: the spec has no 'campaign' section")
    return spec.campaign


def _draws(spec: DesignSpec, training: bool = False) -> CampaignSpec:
    """What the runs draw from: the campaign, or its learned thresholds' training runs.

    Training runs are drawn as the campaign's healthy runs are, from the
    training seed (:class:`~design.spec.LearnedThresholdsSpec`).
    """
    camp = _campaign(spec)
    if not training:
        return camp
    learned = camp.learned_thresholds
    if learned is None:
        raise UsageError(f"{spec.name}: the spec's campaign has no 'learned_thresholds' section")
    return camp.model_copy(update={"seed": learned.seed, "runs": learned.training_runs,
                                   "healthy_fraction": 1.0})


def scales(camp: CampaignSpec) -> np.ndarray:
    """The threshold-scale grid."""
    g = camp.threshold_scales
    return np.linspace(g.min, g.max, g.count)


def campaign_id(spec: DesignSpec, gains: dict[str, Any] | None,
                constant_scales: dict[str, list[float]] | None = None) -> str:
    """Identity of a campaign: spec (campaign section included), the gains' numbers and
    the constant scales scored beside learned ones.

    What a run's result depends on: the solver's timings and versions in the
    gains file do not (a repeated synthesis writes other timings and the same
    gains), so they are left out.
    """
    h = hashlib.sha256(spec.sha256.encode())
    if gains is not None:
        operative = {k: v for k, v in gains.items() if k not in ("solver", "package_version")}
        operative["cells"] = [{k: v for k, v in c.items() if k != "solver"}
                              for c in gains.get("cells", [])]
        h.update(json.dumps(operative, sort_keys=True).encode())
    if constant_scales is not None:
        h.update(json.dumps(constant_scales, sort_keys=True).encode())
    return h.hexdigest()[:20]


# ---------------------------------------------------------------- one run
@dataclass(frozen=True)
class RunDraw:
    """What a run draws."""

    index: int
    healthy: bool
    plant_error: dict[str, float]
    load_scale: float
    load_noise_scale: float
    measurement_noise_scale: float
    fault: dict[str, Any] | None


def draw_run(spec: DesignSpec, index: int, training: bool = False) -> RunDraw:
    """The draws of run ``index`` (deterministic in the campaign seed and the index).

    ``training``: of the learned thresholds' training runs (:func:`_draws`).
    """
    camp = _draws(spec, training)
    rng = np.random.default_rng(np.random.SeedSequence(camp.seed, spawn_key=(index,)))
    b = camp.plant_error_bounds
    errors = {g: float(rng.uniform(-getattr(b, g), getattr(b, g))) for g in _GROUPS}

    def u(iv: Any) -> float:
        return float(rng.uniform(iv.lo, iv.hi))

    load, noise, meas = u(camp.load_scale), u(camp.load_noise_scale), u(camp.measurement_noise_scale)
    healthy = bool(rng.uniform() < camp.healthy_fraction)
    fault = None
    f = camp.faults
    kinds = ["step", "ramp", "collision"]
    probs = [f.kinds.step, f.kinds.ramp, f.kinds.collision]
    kind = kinds[int(rng.choice(3, p=probs))]
    onset, duration = u(f.onset_s), u(f.duration_s)
    joint = int(rng.integers(1, spec.n_joints + 1))
    magnitude, rise = u(f.magnitude), u(f.ramp_rise_s)
    force, angle = u(f.collision_force_N), float(rng.uniform(-math.pi, math.pi))
    # In space the direction is uniform on the sphere (uniform height, Archimedes).
    height = float(rng.uniform(-1.0, 1.0)) if spec.force_dim == 3 else 0.0
    if not healthy:
        fault = {"kind": kind, "start_s": onset, "end_s": onset + duration}
        if kind == "collision":
            across = math.sqrt(1.0 - height * height)
            fault["force_N"] = [force * across * math.cos(angle), force * across * math.sin(angle)]
            if spec.force_dim == 3:
                fault["force_N"].append(force * height)
        else:
            fault.update({"joint": joint, "magnitude": magnitude})
            if kind == "ramp":
                fault["rise_s"] = min(rise, duration)
    return RunDraw(index, healthy, errors, load, noise, meas, fault)


def _fault_object(fault: dict[str, Any] | None) -> tuple[Fault, ...]:
    if fault is None:
        return ()
    if fault["kind"] == "step":
        return (StepFault(fault["joint"], fault["start_s"], fault["end_s"], fault["magnitude"]),)
    if fault["kind"] == "ramp":
        return (RampFault(fault["joint"], fault["start_s"], fault["end_s"], fault["rise_s"],
                          fault["magnitude"]),)
    return (CollisionFault(fault["start_s"], fault["end_s"], tuple(fault["force_N"])),)


def true_parameters_of(spec: DesignSpec, errors: dict[str, float]) -> np.ndarray:
    """The run's plant parameter vector: ``true = model / (1 + eps)`` per group."""
    model = model_parameters(spec)
    overrides = {}
    for group, names in _GROUPS.items():
        for name in names:
            if getattr(model, name) is not None:
                overrides[name] = np.asarray(getattr(model, name)) / (1.0 + errors[group])
    return parameter_vector(replace(model, **overrides))


def _sustained(ratio: np.ndarray, p: int, observable: np.ndarray) -> np.ndarray:
    """Minimum of each column over its last ``p`` observable samples (the persistence window).

    The detector counts observable samples over the threshold and holds the
    count in the band, so the window skips unobservable samples; those get 0
    (nothing rises there).
    """
    if p <= 1:
        return np.where(observable, ratio, 0.0)
    out = np.zeros_like(ratio)
    for j in range(ratio.shape[1]):
        seen = np.flatnonzero(observable[:, j])
        seq = ratio[seen, j]
        low = seq.copy()
        for lag in range(1, p):
            low[lag:] = np.minimum(low[lag:], seq[:-lag])
            low[:lag] = np.minimum(low[:lag], 0.0)
        out[seen, j] = low
    return out


def simulate_closed_loop(spec: DesignSpec, models: NumericModels,
                         gains: dict[str, Any] | VerifiedGains | None, index: int,
                         loop: CompiledLoop | None = None,
                         training: bool = False) -> tuple[RunDraw, SimResult]:
    """Run ``index``'s draws and its closed-loop simulation (the whole log)."""
    camp = _draws(spec, training)
    draw = draw_run(spec, index, training)
    sim = spec.simulation
    duration = camp.duration_s if camp.duration_s is not None else sim.duration_s
    ts = spec.controller.sample_time_s
    scenario = Scenario(
        name=f"campaign-{index}",
        duration_s=duration,
        sample_time_s=ts,
        trajectory=build_trajectory(spec),
        nominal_load_Nm=np.array(sim.loads.nominal_Nm) * draw.load_scale,
        load_noise_std_Nm=np.array(sim.loads.noise_std_Nm) * draw.load_noise_scale,
        position_noise_std_rad=sim.measurement_noise.position_std_rad * draw.measurement_noise_scale,
        velocity_noise_std_rad_s=sim.measurement_noise.velocity_std_rad_s * draw.measurement_noise_scale,
        faults=_fault_object(draw.fault),
        seed=int(np.random.SeedSequence(camp.seed, spawn_key=(index, 1)).generate_state(1)[0]),
        force_dim=spec.force_entries,
    )
    params = true_parameters_of(spec, draw.plant_error)
    controller = build_controller(spec, camp.controller, models.terms)
    if loop is not None:
        result = loop.run(scenario, (controller.kp, controller.kd,
                                     controller.ki if camp.controller == "pid" else None),
                          parameters=params)
    else:
        models.plant.set_parameters(params)
        result = run_closed_loop(models.plant, controller, build_monitors(spec, gains), scenario)
        models.plant.set_parameters(models.plant.default_parameters)
    return draw, result


def simulate_run(spec: DesignSpec, models: NumericModels,
                 gains: dict[str, Any] | VerifiedGains | None, index: int,
                 loop: CompiledLoop | None = None,
                 contact_load: ApparentLoad | None = None,
                 training: bool = False,
                 constant_scales: dict[str, list[float]] | None = None) -> dict[str, Any]:
    """Simulate run ``index`` and keep its threshold-curve statistics.

    ``loop`` is the compiled closed loop (same results as the Python loop,
    at compiled speed); without it the Python loop runs.  ``contact_load``
    is :func:`~design.assembly.contact.apparent_contact_load` of the spec
    (built here when not given).  ``training``: run ``index`` of the learned
    thresholds' training runs instead of the campaign's.

    A training run keeps ``cell_peaks`` (the block maxima the learned
    thresholds are fitted to, :func:`_cell_peaks`); with learned scales in the gains,
    every run is also scored at them (``learned``), while its other scores
    stay those of the spec's rule; ``constant_scales`` (per monitor and joint)
    are then scored too, as the detector would run the spec's rule at those
    scales (``constant_same_fit``).
    """
    camp = _draws(spec, training)
    t0 = time.perf_counter()
    draw, result = simulate_closed_loop(spec, models, gains, index, loop, training)
    scenario = result.scenario
    grid = scales(camp)
    persistence = build_detector(spec).persistence
    t = result.t
    table = gains if isinstance(gains, VerifiedGains) or gains is None else verify_gains(gains)
    # Each joint's threshold cell at every sample, from the measurements the
    # monitors read (observers.ThresholdCells, as the runtime locates them).
    needed = table is not None and (training or table.learned_scales is not None)
    cells = (None if not needed else
             ThresholdCells(table.config_breakpoints, table.speed_breakpoints).locate_all(
                 result.q + result.signals["q_noise"], result.qd + result.signals["qd_noise"]))
    observers: dict[str, Any] = {}
    for name, log in result.monitors.items():
        learned = None if table is None or table.learned_scales is None else \
            _per_sample_scales(table.learned_scales[name], cells)
        # The scores are the spec's rule's (x the grid's scales); a learned
        # table is scored apart, at its own limits (what the detector ran on).
        rule_log = log if learned is None else replace(log, limit=log.limit / learned)
        ratio, negative, r_p, n_p = _ratios(rule_log, persistence)
        rec: dict[str, Any] = {}
        contact = None
        if draw.fault is None:
            rec["fa_peak"] = [float(v) for v in r_p.max(axis=0)]
            if training and cells is not None:
                rec["cell_peaks"] = _cell_peaks(r_p, log.observable, cells, persistence)
            rec["healthy_peaks"] = healthy_peaks(result, log, persistence, r_p)
            # Noise and bias of the estimate where nothing happens but the motion.
            accuracy = estimate_accuracy(result, name, recovery_s=0.0, settle_s=_SETTLE_S,
                                         noise_window_s=_NOISE_WINDOW_S)
            rec.update({k: accuracy[k] for k in ("estimate_noise_std_Nm", "estimate_bias_rms_Nm",
                                                 "rmse_load_Nm")})
        else:
            fault = scenario.faults[0]
            if isinstance(fault, CollisionFault):
                contact_load = contact_load or apparent_contact_load(spec)
                contact = contact_load(result.q, result.qd, result.signals["force"])
            rec.update(_faulty_run_scores(spec, fault, t, r_p, n_p, ratio, rule_log,
                                          result.signals["tau_L_clean"], grid, contact))
        if learned is not None:
            rec["learned"] = _learned_scores(spec, result, log, persistence, contact)
            if constant_scales is not None:
                at_constant = replace(log, limit=rule_log.limit * np.asarray(constant_scales[name]))
                rec["constant_same_fit"] = _learned_scores(spec, result, at_constant, persistence,
                                                           contact)
        if log.certified is not None:
            rec["uncertified_fraction"] = float(1.0 - log.certified.mean())
        observers[name] = rec
    # Every monitor shares the low-velocity band: its observability is the load's.
    band = next(iter(result.monitors.values())).observable if result.monitors else None
    return {
        "index": index,
        "healthy": draw.healthy,
        "true_load": None if band is None else true_load_peaks(spec, result, band, persistence),
        "plant_error": draw.plant_error,
        "load_scale": draw.load_scale,
        "load_noise_scale": draw.load_noise_scale,
        "measurement_noise_scale": draw.measurement_noise_scale,
        "fault": draw.fault,
        # Not None: the closed loop diverged there, and the run is not scored (aggregate).
        "diverged_at_s": diverged_at(result),
        "observers": observers,
        "wall_time_s": time.perf_counter() - t0,
    }


def _ratios(log: Any, persistence: int) -> tuple[np.ndarray, ...]:
    """``|estimate| / limit`` and its negative part, raw and sustained over the persistence window."""
    ratio = np.where(log.observable, np.abs(log.estimate) / log.limit, 0.0)
    # Friction cannot make the apparent load negative: below -limit is an
    # external force (the detector's collision rule).
    negative = np.where(log.observable, np.maximum(-log.estimate / log.limit, 0.0), 0.0)
    return (ratio, negative, _sustained(ratio, persistence, log.observable),
            _sustained(negative, persistence, log.observable))


def _per_sample_scales(scales: tuple[tuple[float, ...], ...], cells: np.ndarray) -> np.ndarray:
    """The learned scale of each joint at every sample, ``(samples, n)``."""
    return np.column_stack([np.asarray(row)[cells[:, j]] for j, row in enumerate(scales)])


def _cell_peaks(r_p: np.ndarray, observable: np.ndarray, cells: np.ndarray,
                p: int) -> list[list[list[float]]]:
    """Per joint, ``[cell, peak]``: the block maxima the learned thresholds are fitted to.

    ``r_p`` is the sustained ratio of :func:`_sustained` (each observable
    sample's minimum over the last ``p`` observable samples).  The detector
    alarms at an observable sample when the ratio exceeded the limit at each
    of those ``p`` samples, and a window may span cells (a velocity
    reversal, a speed or configuration border).  Each window's minimum is
    credited to every cell the window touches: then scales at or above every
    cell's peak raise no alarm on this run (in the window, the sample holding
    the minimum is at or below its own cell's scale).  Cells the run never
    visited observably are absent.
    """
    out = []
    for j in range(r_p.shape[1]):
        seen = np.flatnonzero(observable[:, j])
        low, cseq = r_p[seen, j], cells[seen, j]
        peaks = np.full(int(cseq.max()) + 1 if cseq.size else 0, -np.inf)
        for lag in range(p):
            # Windows ending at k touch the cell of sample k - lag.
            np.maximum.at(peaks, cseq[: cseq.size - lag], low[lag:])
        out.append([[int(k), float(peaks[k])] for k in np.flatnonzero(np.isfinite(peaks))])
    return out


#: Multipliers on learned (and same-fit constant) thresholds the runs are also
#: scored at: the two rules' ROC curves, compared at equal false-alarm rates.
LEARNED_MULTIPLIERS = np.round(np.linspace(0.7, 1.5, 17), 6)


def _learned_scores(spec: DesignSpec, result: SimResult, log: Any, persistence: int,
                    contact: np.ndarray | None) -> dict[str, Any]:
    """The run scored at the thresholds of ``log`` times each of :data:`LEARNED_MULTIPLIERS`.

    At multiplier 1 these are the learned thresholds the detector ran (or
    the constants of the same fit); the estimate does not depend on the
    threshold, so the other multipliers are what a detector at those limits
    would have done.  ``contact``: a collision's apparent load, as the
    faulty run's scores take it.
    """
    ratio, _, r_p, n_p = _ratios(log, persistence)
    if not result.scenario.faults:
        return {"fa_peak": [float(v) for v in r_p.max(axis=0)]}
    return _faulty_run_scores(spec, result.scenario.faults[0], result.t, r_p, n_p, ratio, log,
                              result.signals["tau_L_clean"], LEARNED_MULTIPLIERS, contact)


def true_load_peaks(spec: DesignSpec, result: SimResult, observable: np.ndarray,
                    persistence: int) -> dict[str, list[float]] | None:
    """The true load's sustained peaks per joint (Nm): what a perfect estimator would read.

    ``|tau_L|`` (the load level, without its white noise: what the scores
    call the true load) where ``observable`` (the monitors' low-velocity
    band) says the joint's load acts on the motion, sustained over the
    persistence window as the detector sees a ratio (:func:`_sustained`).
    A healthy run gives ``peak``; a step or ramp run ``peak_before_onset``
    and ``peak_after_onset`` (over the event's window, as sim.json counts
    it); a collision, whose load is no joint load, gives None.
    """
    held = _sustained(np.abs(result.signals["tau_L_clean"]), persistence, observable)
    if not result.scenario.faults:
        return {"peak": [float(v) for v in held.max(axis=0)]}
    fault = result.scenario.faults[0]
    if isinstance(fault, CollisionFault):
        return None
    onset, stop = event_window(fault, result.t, spec.controller.sample_time_s, spec.checks.recovery_s)
    zero = np.zeros(held.shape[1])
    before = held[:onset].max(axis=0) if onset > 0 else zero
    after = held[onset:stop].max(axis=0) if stop > onset else zero
    return {"peak_before_onset": [float(v) for v in before],
            "peak_after_onset": [float(v) for v in after]}


def healthy_peaks(result: SimResult, log: Any, persistence: int, r_p: np.ndarray) -> dict[str, list[Any]]:
    """Where a healthy run's sustained ``|estimate|`` peaks, per joint.

    The estimate is sustained over the detector's persistence window as the
    detector sees it (:func:`_sustained`), from ``_SETTLE_S`` on.  A sample
    is *steady* when every joint's commanded acceleration is zero (constant
    speed or rest; the estimate may still lag a transient that just ended),
    *transient* otherwise.  The excess is the steady peak over the run's own
    nominal load: what a threshold that knew the payload would still have to
    clear.  A class without samples gives ``None``.
    ``ratio_peak_in_transient`` says whether the sample where ``r_p``, the
    sustained ``|estimate| / threshold``, peaks over the whole run (the run's
    ``fa_peak``) is a transient one.
    """
    est = np.where(log.observable, np.abs(log.estimate), 0.0)
    held = _sustained(est, persistence, log.observable)
    settled = result.t >= _SETTLE_S
    steady = np.all(result.signals["qdd_d"] == 0.0, axis=1)
    nominal = np.asarray(result.scenario.nominal_load_Nm, dtype=float)
    out: dict[str, list[Any]] = {"peak_Nm": [], "steady_peak_Nm": [], "transient_peak_Nm": [],
                                 "peak_in_transient": [], "steady_excess_over_load_Nm": [],
                                 "ratio_peak_in_transient": []}

    def peak(mask: np.ndarray, j: int) -> float | None:
        return float(held[mask, j].max()) if mask.any() else None

    for j in range(held.shape[1]):
        seen = settled & log.observable[:, j]
        overall, calm, moving = peak(seen, j), peak(seen & steady, j), peak(seen & ~steady, j)
        out["peak_Nm"].append(overall)
        out["steady_peak_Nm"].append(calm)
        out["transient_peak_Nm"].append(moving)
        out["peak_in_transient"].append(bool(moving is not None and (calm is None or moving > calm)))
        out["steady_excess_over_load_Nm"].append(None if calm is None else calm - float(nominal[j]))
        out["ratio_peak_in_transient"].append(bool(not steady[int(np.argmax(r_p[:, j]))]))
    return out


def _faulty_run_scores(spec: DesignSpec, fault: Fault, t: np.ndarray, r_p: np.ndarray,
                       n_p: np.ndarray, ratio: np.ndarray, log: Any, clean: np.ndarray,
                       grid: np.ndarray, contact: np.ndarray | None = None) -> dict[str, Any]:
    """Per threshold scale: detection (a new rise), delays, masking and isolation of the fault.

    As in :func:`sim.metrics.evaluate_monitor`, at each scale ``s``: the
    reference instant is the onset (step, collision) or, for a ramp, the first
    observable sample whose true load reaches ``s`` times the threshold; the
    fault is detected at the first sample from there at which the alarm of a
    faulted joint rises; it is masked if such a joint was already in alarm
    just before the reference instant and no new rise came.  The alarm at
    scale ``s`` is the detector's (eq 10 with persistence and hysteresis): it
    rises when ``r_p > s`` and clears on an observable sample with ``r <
    release_ratio s``, held in the band.
    For a collision with its apparent load ``contact`` (``(N, n)`` Nm), at each
    scale: whether a joint-space observer can tell it from an overload at all
    (two joints over ``s`` times the threshold at the same sample, or one
    below ``-s`` times it), and whether any joint's apparent load reached
    ``s`` times the threshold (else it is below the threshold).
    """
    ts = spec.controller.sample_time_s
    n = spec.n_joints
    onset, stop = event_window(fault, t, ts, spec.checks.recovery_s)  # as sim.json counts it
    joints = list(affected_joints(fault, n))
    others = [j for j in range(n) if j not in joints]
    first = max(onset - 1, 0)  # one sample before the onset, for rises at the onset
    up = _alarm_states(r_p[:stop, joints], ratio[:stop, joints], log.observable[:stop, joints],
                       grid, spec.detector.release_ratio)[first:]  # (samples, joints, scales)
    previous = np.zeros_like(up)
    previous[1:] = up[:-1]
    if first == onset - 1:
        previous[0] = up[0]  # the sample before the window is not a rise of its own
    rise = (up & ~previous).any(axis=1)  # (samples, scales)
    over_before = up.any(axis=1)
    if others:
        other_max = np.maximum.accumulate(r_p[onset:stop][:, others].max(axis=1))
    if isinstance(fault, RampFault):
        j = fault.joint - 1
        reach = np.where(log.observable[onset:stop, j], clean[onset:stop, j] / log.limit[onset:stop, j],
                         -np.inf)
        reached = np.fmax.accumulate(reach) if reach.size else reach
        # First sample (from the onset) whose true-load ratio reaches each scale.
        refs = np.searchsorted(reached, grid, side="left")
    else:
        refs = np.zeros(grid.size, dtype=int)
    offset = onset - first  # index of the onset in ``window``
    if isinstance(fault, CollisionFault):
        # Where the detector labels a collision, from the window's first sample.
        collision_from = _collision_labels(up, up & ~previous, n_p[first:stop], grid,
                                           int(round(spec.detector.collision_window_s / ts)))
    span_n = stop - onset
    delays: list[float | None] = []
    detectable_delays: list[float | None] = []
    masked: list[bool] = []
    isolated: list[bool] = []
    classified: list[float | None] = [None] * grid.size  # collisions: labelled one, from onset
    for g, s in enumerate(grid):
        ref = int(refs[g])
        if ref >= span_n:  # a ramp that never reaches this scale
            delays.append(None)
            detectable_delays.append(None)
            masked.append(False)
            isolated.append(False)
            continue
        hits = np.flatnonzero(rise[offset + ref:, g])
        was_up = bool(onset + ref > 0 and over_before[offset + ref - 1, g])
        if not hits.size:
            delays.append(None)
            detectable_delays.append(None)
            masked.append(was_up)
            isolated.append(False)
            continue
        k = ref + int(hits[0])  # from the onset
        masked.append(False)
        delays.append(float(t[onset + k] - fault.start_s))
        detectable_delays.append(float(t[onset + k] - t[onset + ref])
                                 if isinstance(fault, RampFault) else None)
        if isinstance(fault, CollisionFault):
            labelled = np.flatnonzero(collision_from[offset + k:, g])
            isolated.append(bool(labelled.size))
            classified[g] = (float(t[onset + k + int(labelled[0])] - fault.start_s)
                             if labelled.size else None)
        else:
            isolated.append(not others or bool(other_max[k] <= s))
    extra: dict[str, Any] = {}
    if not isinstance(fault, CollisionFault):
        # Observable or not: a load the band hid is an overload all the same.
        j = fault.joint - 1
        peak_load = float(np.max(clean[onset:stop, j] / log.limit[onset:stop, j], initial=-np.inf))
        extra["load_reaches_threshold"] = [bool(peak_load >= s) for s in grid]
    if contact is not None:
        apparent = contact[onset:stop] / log.limit[onset:stop]
        apparent = np.where(np.isfinite(apparent), apparent, 0.0)
        # The second largest |load| per sample: two joints over s at once when it is >= s.
        second = np.sort(np.abs(apparent), axis=1)[:, -2] if n >= 2 and apparent.size else np.zeros(1)
        peak = float(np.abs(apparent).max()) if apparent.size else 0.0
        lowest = float(apparent.min()) if apparent.size else 0.0
        both = float(second.max()) if second.size else 0.0
        extra["distinguishable"] = [bool(both >= s or lowest <= -s) for s in grid]
        extra["contact_reaches_threshold"] = [bool(peak >= s) for s in grid]
        extra["classified_from_onset_s"] = classified
    pre = r_p[:onset]
    return {"delay_from_onset_s": delays, "delay_from_detectable_s": detectable_delays,
            "masked": masked, "isolated": isolated, **extra,
            "fa_peak_before_onset": [float(v) for v in (pre.max(axis=0) if pre.size else np.zeros(n))]}


def _alarm_states(r_p: np.ndarray, ratio: np.ndarray, observable: np.ndarray, grid: np.ndarray,
                  release: float) -> np.ndarray:
    """The detector's alarm at every threshold scale, ``(samples, joints, scales)``.

    Eq 10 with hysteresis: up from the last sample with ``r_p > s`` (persistence
    met) until an observable sample with ``r < release s``; a joint in the band
    holds its decision.  The state at sample ``k`` is decided by which of the
    two came last.
    """
    index = np.arange(r_p.shape[0], dtype=np.int32)[:, None, None]
    raise_at = np.where(r_p[:, :, None] > grid, index, -1)
    clear_at = np.where(observable[:, :, None] & (ratio[:, :, None] < release * grid), index, -1)
    return np.maximum.accumulate(raise_at, axis=0) > np.maximum.accumulate(clear_at, axis=0)


def _collision_labels(up: np.ndarray, rises: np.ndarray, n_p: np.ndarray, grid: np.ndarray,
                      window: int) -> np.ndarray:
    """Samples at which the detector labels a collision, per scale: ``(samples, scales)``.

    Its two rules (see :class:`observers.OverloadDetector`): a second joint's
    alarm rising within ``window`` samples of another's, or an alarmed joint
    whose sustained estimate is below ``-s`` times its threshold (``n_p > s``:
    a torque no load can make).  ``up`` and ``rises`` are the per-joint alarm
    states and their rising edges, ``(samples, joints, scales)``.
    """
    negative = (up & (n_p[:, :, None] > grid)).any(axis=1)
    # Rises of each joint within the last ``window`` samples (a running count).
    counts = np.cumsum(rises, axis=0, dtype=np.int32)
    lagged = np.zeros_like(counts)
    lagged[window + 1:] = counts[: counts.shape[0] - window - 1]
    recent = (counts - lagged) > 0  # (samples, joints, scales)
    several = recent.sum(axis=1) >= 2
    return negative | several


# ---------------------------------------------------------------- workers
_WORKER: dict[str, Any] = {}


def _limit_threads() -> None:
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = "1"
    try:
        from threadpoolctl import threadpool_limits

        # Small-matrix loops under threaded BLAS slow down many times over.
        _WORKER["limits"] = threadpool_limits(limits=1)
    except ImportError:
        pass


def _init_worker(spec_mapping: dict[str, Any], gains: dict[str, Any] | None,
                 training: bool = False,
                 constant_scales: dict[str, list[float]] | None = None) -> None:
    _limit_threads()
    spec = spec_from_mapping(spec_mapping)
    models = build_numeric_models(spec)
    loop = build_compiled_loop(spec, gains) if gains is not None and models.compiled else None
    # Verified once per worker; every run builds its monitors from the table.
    table = verify_gains(gains) if gains is not None else None
    _WORKER.update(spec=spec, gains=table, models=models, loop=loop,
                   contact=apparent_contact_load(spec), training=training,
                   constant_scales=constant_scales)


def _pool_worker(spec_mapping: dict[str, Any], gains: dict[str, Any] | None,
                 training: bool = False,
                 constant_scales: dict[str, list[float]] | None = None) -> None:
    exit_with_parent()  # a killed campaign leaves no simulation running
    _init_worker(spec_mapping, gains, training, constant_scales)


def _worker_run(index: int) -> dict[str, Any]:
    return simulate_run(_WORKER["spec"], _WORKER["models"], _WORKER["gains"], index, _WORKER["loop"],
                        _WORKER["contact"], _WORKER["training"], _WORKER["constant_scales"])


def dask_run(spec_mapping: dict[str, Any], gains: dict[str, Any] | None, index: int,
             ident: str, training: bool = False,
             constant_scales: dict[str, list[float]] | None = None) -> dict[str, Any]:
    """One run on a Dask worker (models built once per worker process and campaign).

    ``ident`` is the campaign's :func:`campaign_id` (spec and gains): a
    long-lived worker that ran another campaign -- another spec, or the same
    spec without gains -- rebuilds its models and monitors.
    """
    key = (ident, training)
    if _WORKER.get("key") != key:
        _init_worker(spec_mapping, gains, training, constant_scales)
        _WORKER["key"] = key
    return _worker_run(index)


# ---------------------------------------------------------------- the campaign
@dataclass
class CampaignOutcome:
    """What :func:`run_campaign` produced."""

    record: dict[str, Any]
    files: list[Path]
    completed: int
    total: int


def _read_runs(path: Path, ident: str, total: int) -> tuple[dict[int, dict[str, Any]], int]:
    """The runs of campaign ``ident`` in ``path``, and how many lines were dropped.

    Every line is checked on its own: a run is kept only if it parses, names
    this campaign (spec, campaign section and gains) and has an index in
    ``[0, total)`` not seen before.  Anything else -- a line torn by a kill,
    a run of another campaign appended by a second writer, a damaged index --
    is dropped, and that run is done again.
    """
    runs: dict[int, dict[str, Any]] = {}
    if not path.is_file():
        return runs, 0
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise UsageError(f"{path}: unreadable ({exc}); run without --resume to start anew") from exc
    if not lines:
        return runs, 0
    try:
        head = json.loads(lines[0])
    except (ValueError, RecursionError):
        head = None
    if not isinstance(head, dict) or "campaign_id" not in head:
        raise UsageError(f"{path}: damaged header line; run without --resume to start anew")
    if head.get("schema_version") != CAMPAIGN_SCHEMA_VERSION:
        raise UsageError(
            f"{path}: runs of campaign schema {head.get('schema_version')!r}, not "
            f"{CAMPAIGN_SCHEMA_VERSION} (scored another way); run without --resume to start anew"
        )
    if head.get("campaign_id") != ident:
        raise UsageError(
            f"{path}: belongs to another campaign ({str(head.get('campaign_id'))[:16]}), not "
            f"{ident[:16]}; run without --resume to start a new one"
        )
    dropped = 0
    for line in lines[1:]:
        try:
            rec = json.loads(line)
        except (ValueError, RecursionError):
            rec = None
        index = rec.get("index") if isinstance(rec, dict) else None
        if (not isinstance(rec, dict) or rec.get("campaign_id") != ident
                or isinstance(index, bool) or not isinstance(index, int)
                or not 0 <= index < total or index in runs):
            dropped += 1
            continue
        runs[index] = rec
    return runs, dropped


@contextlib.contextmanager
def _exclusive(path: Path) -> Iterator[None]:
    """Hold an exclusive lock on ``path`` (created if needed) while writing runs.

    Two campaigns writing one folder would interleave their runs; the second
    is refused instead.
    """
    import fcntl

    with path.open("a+") as lock:
        try:
            fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            raise UsageError(f"{path.parent}: another campaign is writing here; wait for it "
                             "or use another --out") from exc
        try:
            yield
        finally:
            fcntl.flock(lock, fcntl.LOCK_UN)


def run_campaign(
    spec: DesignSpec,
    out_dir: Path,
    *,
    gains: dict[str, Any] | None = None,
    workers: int = 0,
    dask_scheduler: str | None = None,
    resume: bool = False,
    progress: Callable[[int, int], None] | None = None,
    limit: int | None = None,
    constant_scales: dict[str, list[float]] | None = None,
) -> CampaignOutcome:
    """Run (or complete) the spec's campaign; write runs, aggregate and CSV.

    Parameters
    ----------
    spec:
        A spec with a ``campaign`` section.
    out_dir:
        Where ``campaign-runs.jsonl``, ``campaign.json`` and ``campaign-runs.csv`` go.
    gains:
        PI observer gains; without them only the DOB is assessed.
    workers:
        Local processes (0 = one per core; 1 = in this process).
    dask_scheduler:
        Address of a Dask distributed scheduler to run on instead.
    resume:
        Keep the runs already in ``campaign-runs.jsonl`` and do the rest.
    progress:
        Called as ``progress(done, total)``.
    limit:
        Stop after this many new runs (the campaign stays resumable).
    constant_scales:
        With learned scales in ``gains``: per monitor and joint, the one
        constant scale the same fit sets on the training runs' whole maxima
        (``design.json``'s ``learned_thresholds.fits``), scored beside them
        (:func:`aggregate`).
    """
    _campaign(spec)  # refuses a spec without a campaign section
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    ident = campaign_id(spec, gains, constant_scales)
    path = out_dir / RUNS_FILE
    with _exclusive(out_dir / ".campaign.lock"):
        return _run_locked(spec, out_dir, path, ident, gains, workers, dask_scheduler, resume,
                           progress, limit, constant_scales=constant_scales)


def run_training(
    spec: DesignSpec,
    out_dir: Path,
    *,
    gains: dict[str, Any],
    workers: int = 0,
    dask_scheduler: str | None = None,
    resume: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> list[dict[str, Any]]:
    """Run (or complete) the learned thresholds' healthy training runs; return their records.

    As :func:`run_campaign`, with the draws of
    ``campaign.learned_thresholds`` (its seed, healthy runs only), into
    ``TRAINING_RUNS_FILE``; nothing is aggregated.  ``gains`` are the
    synthesised ones: any learned scales in them are not what the runs
    measure (their cell peaks are the spec's rule's).
    """
    camp = _draws(spec, training=True)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    ident = "training-" + campaign_id(spec, gains)
    with _exclusive(out_dir / ".campaign.lock"):
        outcome = _run_locked(spec, out_dir, out_dir / TRAINING_RUNS_FILE, ident, gains, workers,
                              dask_scheduler, resume, progress, None, training=True)
    assert outcome.completed == camp.runs
    return outcome.record["runs"]


def _run_locked(spec: DesignSpec, out_dir: Path, path: Path, ident: str,
                gains: dict[str, Any] | None, workers: int, dask_scheduler: str | None,
                resume: bool, progress: Callable[[int, int], None] | None,
                limit: int | None, training: bool = False,
                constant_scales: dict[str, list[float]] | None = None) -> CampaignOutcome:
    camp = _draws(spec, training)
    done, dropped = _read_runs(path, ident, camp.runs) if resume else ({}, 0)
    if dropped:
        print(f"campaign: {dropped} run line(s) in {path.name} were damaged, of another "
              "campaign or out of range; those runs are done again", file=sys.stderr)
    header = {"campaign_id": ident, "spec_sha256": spec.sha256, "runs": camp.runs,
              "schema_version": CAMPAIGN_SCHEMA_VERSION}
    # Rewrite the valid part (drops a torn last line), then append.
    with path.open("w") as fh:
        fh.write(json.dumps(header, sort_keys=True) + "\n")
        for i in sorted(done):
            fh.write(json.dumps(done[i], sort_keys=True) + "\n")
    todo = [i for i in range(camp.runs) if i not in done]
    if limit is not None:
        todo = todo[:limit]
    start = time.perf_counter()
    total = camp.runs
    count = len(done)
    with path.open("a") as fh:
        for rec in _execute(spec, gains, todo, workers, dask_scheduler, training, constant_scales):
            rec = {**rec, "campaign_id": ident}  # each line says whose run it is
            fh.write(json.dumps(rec, sort_keys=True) + "\n")
            fh.flush()
            done[int(rec["index"])] = rec
            count += 1
            if progress:
                progress(count, total)
    runs = [done[i] for i in sorted(done)]
    if training:  # the runs themselves are the result
        return CampaignOutcome({"runs": runs}, [path], len(runs), total)
    record = aggregate(spec, runs, gains is not None, constant_scales)
    learned = (gains or {}).get("learned_thresholds")
    # Which learned scales the runs were scored at (the report joins them to design.json's fit).
    record["learned_thresholds"] = None if not learned else {
        "training": learned["training"], "scales_sha256": scales_digest(learned["scales"])}
    record["footer"] = {"wall_time_s": time.perf_counter() - start, "new_runs": len(todo),
                        "workers": "dask" if dask_scheduler else (workers or os.cpu_count())}
    files = [path]
    if len(runs) == total:
        atomic_write_json(out_dir / "campaign.json", record)
        atomic_write_bytes(out_dir / "campaign-runs.csv", _csv(runs, scales(camp)).encode())
        files += [out_dir / "campaign.json", out_dir / "campaign-runs.csv"]
    return CampaignOutcome(record, files, len(runs), total)


def _execute(spec: DesignSpec, gains: dict[str, Any] | None, todo: list[int], workers: int,
             dask_scheduler: str | None, training: bool = False,
             constant_scales: dict[str, list[float]] | None = None) -> Iterable[dict[str, Any]]:
    if not todo:
        return
    mapping = spec.to_mapping()
    if dask_scheduler:
        with dask_client(dask_scheduler) as client:
            from distributed import as_completed

            ident = campaign_id(spec, gains, constant_scales)
            futures = client.map(dask_run, [mapping] * len(todo), [gains] * len(todo), todo,
                                 [ident] * len(todo), [training] * len(todo),
                                 [constant_scales] * len(todo), pure=False)
            for fut in as_completed(futures):
                yield fut.result()
        return
    n_workers = workers or (os.cpu_count() or 1)
    if n_workers == 1:
        _init_worker(mapping, gains, training, constant_scales)
        for i in todo:
            yield _worker_run(i)
        return
    from concurrent.futures import ProcessPoolExecutor
    from concurrent.futures import as_completed as done_first

    with ProcessPoolExecutor(max_workers=n_workers, initializer=_pool_worker,
                             initargs=(mapping, gains, training, constant_scales)) as pool:
        futures = [pool.submit(_worker_run, i) for i in todo]
        for fut in done_first(futures):
            yield fut.result()


# ---------------------------------------------------------------- aggregation
def aggregate(spec: DesignSpec, runs: list[dict[str, Any]], has_pi: bool,
              constant_scales: dict[str, list[float]] | None = None) -> dict[str, Any]:
    """ROC curves, delay distributions, isolation, and the designed thresholds.

    A run whose closed loop diverged (``diverged_at_s``,
    :func:`sim.metrics.diverged_at`) is counted (``diverged``) and scored
    nowhere: its monitors dropped their samples and held their decisions, so
    what they raised or did not means nothing.  Runs scored at learned
    scales also give each observer's ``learned`` performance, and, with
    ``constant_scales`` (per observer and joint, the constant scale the
    learning's fit sets), the performance of those constants on the same
    runs (``learned.constant_same_fit``).
    """
    camp = _campaign(spec)
    grid = scales(camp)
    n = spec.n_joints
    diverged = sorted((r for r in runs if r["diverged_at_s"] is not None), key=lambda r: r["index"])
    total = len(runs)
    runs = [r for r in runs if r["diverged_at_s"] is None]  # the scored runs
    healthy = [r for r in runs if r["fault"] is None]
    faulty = [r for r in runs if r["fault"] is not None]
    names = sorted({name for r in runs for name in r["observers"]})
    out: dict[str, Any] = {
        "schema_version": CAMPAIGN_SCHEMA_VERSION,
        "kind": "loadwatch.campaign",
        "package_version": __version__,
        "spec_name": spec.name,
        "spec_sha256": spec.sha256,
        "spec": spec.to_mapping(),
        "runs": total,
        "healthy_runs": len(healthy),
        "faulty_runs": len(faulty),
        "diverged": {"runs": len(diverged),
                     "first_s": min((r["diverged_at_s"] for r in diverged), default=None),
                     "indices": [r["index"] for r in diverged[:20]]},
        "controller": camp.controller,
        "threshold_scales": grid.tolist(),
        "false_alarm_target": camp.false_alarm_target,
        "plant_parameters": list(plant_parameter_names(model_parameters(spec))),
        "observers": {},
    }
    for name in names:
        peaks = np.array([r["observers"][name]["fa_peak"] for r in healthy]).reshape(-1, n)
        fa_joint = _false_alarm_rates(peaks, grid) if len(healthy) else np.zeros((n, grid.size))
        fa_any = (peaks.max(axis=1)[:, None] > grid[None, :]).mean(axis=0) if len(healthy) else np.zeros(grid.size)
        kinds, mags, from_onset, delays, isolated = _fault_tables(faulty, name, grid.size)
        masked = np.array([r["observers"][name]["masked"] for r in faulty], dtype=bool).reshape(-1, grid.size)
        detected = ~np.isnan(from_onset)
        steps = kinds == "step"
        roc = {
            "false_alarm_rate": fa_any.tolist(),
            "false_alarm_rate_per_joint": fa_joint.tolist(),
            "detection_rate": detected.mean(axis=0).tolist() if len(faulty) else [],
            "isolation_rate": (detected & isolated).mean(axis=0).tolist() if len(faulty) else [],
            "masked_rate": masked.mean(axis=0).tolist() if len(faulty) else [],
            "median_step_delay_from_onset_s": [_median(from_onset[steps, k]) for k in range(grid.size)],
        }
        # Threshold design: per joint the smallest scale whose false-alarm
        # rate on the healthy runs is at or below the target.
        chosen = _chosen_scales(fa_joint, grid, camp.false_alarm_target) if len(healthy) else [None] * n
        design = _performance_at(spec, faulty, name, grid, chosen, delays, isolated, kinds, mags)
        design["out_of_sample"] = _out_of_sample_false_alarms(peaks, grid, camp.false_alarm_target)
        off = [r["observers"][name]["uncertified_fraction"] for r in runs
               if "uncertified_fraction" in r["observers"][name]]
        out["observers"][name] = {
            "baseline": name in BASELINE_OBSERVERS,  # compared with, not part of the verdict
            "roc": roc, "threshold_design": {"scale_per_joint": chosen, **design},
            "healthy_estimate": _healthy_accuracy(healthy, name, n),
            "healthy_peaks": _healthy_peak_levels(spec, healthy, name, n, camp.false_alarm_target),
            # Share of samples a scheduled observer (PI, Kalman) ran on no certified gain (None: no cells).
            "uncertified_fraction": None if not off else {
                "mean": float(np.mean(off)), "max": float(np.max(off)),
                "runs_with_any": int(sum(v > 0 for v in off))},
        }
        if runs and all("learned" in r["observers"][name] for r in runs):
            learned = out["observers"][name]["learned"] = _learned_performance(spec, healthy, faulty,
                                                                               name)
            if all("constant_same_fit" in r["observers"][name] for r in runs):
                learned["constant_same_fit"] = _learned_performance(spec, healthy, faulty, name,
                                                                    "constant_same_fit")
                if constant_scales and name in constant_scales:
                    learned["constant_same_fit"]["scale_per_joint"] = constant_scales[name]
    out["true_load_reference"] = true_load_reference(healthy, faulty)
    if has_pi and "pi" in names and healthy and faulty:  # an ROC needs both kinds of run
        # Where the PI observer wins or loses against each of the others.
        # Operating points worth comparing: up to ten times the false-alarm target.
        operating = max(10.0 * camp.false_alarm_target, 0.05)
        out["dominance"] = {other: _dominance(out["observers"]["pi"]["roc"],
                                              out["observers"][other]["roc"], runs, grid, other,
                                              operating)
                            for other in names if other != "pi"}
    return out


def _fault_tables(faulty: list[dict[str, Any]], name: str, scales: int) -> tuple[np.ndarray, ...]:
    """Per faulty run: kind, magnitude, and at each of ``scales`` scales the delay from
    onset, the delay each kind is judged by (a ramp's from detectability) and isolation."""
    kinds = np.array([r["fault"]["kind"] for r in faulty])
    mags = np.array([r["fault"].get("magnitude", np.nan) for r in faulty])

    def table(key: str) -> np.ndarray:
        return np.array([[np.nan if d is None else d for d in r["observers"][name][key]]
                         for r in faulty], dtype=float).reshape(-1, scales)

    from_onset = table("delay_from_onset_s")
    delays = np.where((kinds == "ramp")[:, None], table("delay_from_detectable_s"), from_onset)
    isolated = np.array([r["observers"][name]["isolated"] for r in faulty],
                        dtype=bool).reshape(-1, scales)
    return kinds, mags, from_onset, delays, isolated


def _learned_performance(spec: DesignSpec, healthy: list[dict[str, Any]],
                         faulty: list[dict[str, Any]], name: str,
                         key: str = "learned") -> dict[str, Any]:
    """False alarms, detection, delay and isolation at the learned thresholds the monitor ran.

    The learned scales were fitted on training runs from another seed
    (:mod:`design.validation.learning`), so every number here is out of
    sample; they are the detector's own alarms (scale 1 of the learned rule).
    ``key`` ``"constant_same_fit"``: the same at the constant scales the
    learning's fit set (the detector's rule at those scales).
    """
    n = spec.n_joints
    grid = LEARNED_MULTIPLIERS
    peaks = np.array([r["observers"][name][key]["fa_peak"] for r in healthy]).reshape(-1, n)
    over = peaks > 1.0
    views = [{**r, "observers": {name: r["observers"][name][key]}} for r in faulty]
    kinds, mags, _, delays, isolated = _fault_tables(views, name, grid.size)
    performance = _performance_at(spec, views, name, grid, [1.0] * n, delays, isolated, kinds, mags)
    # The rule's ROC over the multipliers: false alarms of the healthy runs and
    # step detection by magnitude, at every multiplier.
    curve = []
    for m in grid:
        at = _performance_at(spec, views, name, grid, [float(m)] * n, delays, isolated, kinds, mags)
        curve.append({"multiplier": float(m),
                      "runs_with_a_false_alarm": int((peaks > m).any(axis=1).sum()),
                      "step_detection_by_magnitude": [
                          {"magnitude": b["magnitude"], "runs": b["runs"],
                           "detection_rate": b["detection_rate"]} for b in at["by_magnitude"]]})
    return {"healthy_runs": len(healthy), "runs_with_a_false_alarm": int(over.any(axis=1).sum()),
            "false_alarms_per_joint": over.sum(axis=0).tolist(),
            # How near the healthy runs came to an alarm (1 = at the threshold), per joint.
            "peak_ratio_max": peaks.max(axis=0).tolist() if len(healthy) else None,
            **performance, "curve": curve}


def _false_alarm_rates(peaks: np.ndarray, grid: np.ndarray) -> np.ndarray:
    """Per joint and scale, the share of runs whose peak (runs x joints) exceeds the scale."""
    return (peaks[:, :, None] > grid[None, None, :]).mean(axis=0)


def _chosen_scales(rate: np.ndarray, grid: np.ndarray, target: float) -> list[float | None]:
    """Per joint, the smallest scale whose false-alarm ``rate`` (joints x scales) meets ``target``."""
    return [float(grid[ok[0]]) if (ok := np.flatnonzero(rate[j] <= target)).size else None
            for j in range(rate.shape[0])]


def _out_of_sample_false_alarms(peaks: np.ndarray, grid: np.ndarray, target: float) -> dict[str, Any] | None:
    """False alarms at thresholds designed without the runs they are counted on.

    The designed scales are chosen on the healthy runs themselves, where they
    meet the target by construction.  Here the healthy runs are split in two
    (alternate runs in index order); each half is scored at the scales chosen
    on the other half, so every healthy run is counted once, by thresholds
    that never saw it.
    """
    if peaks.shape[0] < 2:
        return None
    runs_alarmed = 0
    joint_alarms = np.zeros(peaks.shape[1], dtype=int)
    scales_by_fold = []
    for fold in (0, 1):
        test = np.arange(peaks.shape[0]) % 2 == fold
        chosen = _chosen_scales(_false_alarm_rates(peaks[~test], grid), grid, target)
        scales_by_fold.append(chosen)
        # No scale met the target on the other half: every run of this half counts as alarmed.
        limit = np.array([np.inf if c is None else c for c in chosen])
        over = peaks[test] > limit[None, :]
        over[:, [c is None for c in chosen]] = True
        runs_alarmed += int(over.any(axis=1).sum())
        joint_alarms += over.sum(axis=0)
    return {"healthy_runs": int(peaks.shape[0]), "runs_with_a_false_alarm": runs_alarmed,
            "false_alarms_per_joint": joint_alarms.tolist(), "scales_per_fold": scales_by_fold}


def _healthy_accuracy(healthy: list[dict[str, Any]], name: str, n: int) -> dict[str, Any]:
    """Median and 90th percentile over the healthy runs of the estimate's noise, bias and error.

    Per joint, from :func:`sim.metrics.estimate_accuracy` of each run; a run
    without settled samples on a joint does not count for it.
    """
    out: dict[str, Any] = {"settle_s": _SETTLE_S, "noise_window_s": _NOISE_WINDOW_S}
    for key in ("estimate_noise_std_Nm", "estimate_bias_rms_Nm", "rmse_load_Nm"):
        per_joint = []
        for j in range(n):
            v = np.array([r["observers"][name][key][j] for r in healthy
                          if r["observers"][name].get(key) and r["observers"][name][key][j] is not None])
            per_joint.append(None if not v.size else {
                "runs": int(v.size), "p50": float(np.median(v)), "p90": float(np.quantile(v, 0.9))})
        out[key] = per_joint
    return out


def clearing_level(values: list[float], target: float) -> float:
    """The smallest level that at most a ``target`` share of ``values`` exceed.

    ``floor(target N)`` values may lie above it: the order statistic, not an
    interpolated quantile (with fewer than ``1 / target`` runs it is the
    largest value).  The campaign's designed scales follow the same rule.
    """
    v = np.sort(np.asarray(values, dtype=float))
    allowed = int(math.floor(target * v.size + 1e-9))
    return float(v[v.size - 1 - min(allowed, v.size - 1)])


def _healthy_peak_levels(spec: DesignSpec, healthy: list[dict[str, Any]], name: str, n: int,
                         target: float) -> dict[str, Any] | None:
    """The levels a threshold must clear for the false-alarm target, and where they come from.

    Per joint, :func:`clearing_level` over the healthy runs of each peak of
    :func:`healthy_peaks`: overall (what a constant threshold must exceed),
    in steady motion and in transients (over the runs that have such
    samples); the share of runs whose peak came in a transient; and the
    steady excess over the run's own load.
    """
    runs = [r["observers"][name]["healthy_peaks"] for r in healthy
            if "healthy_peaks" in r["observers"][name]]
    if not runs:
        return None
    nominal = [float(v) for v in spec.simulation.loads.nominal_Nm]

    def level(key: str, j: int) -> float | None:
        values = [r[key][j] for r in runs if r[key][j] is not None]
        return clearing_level(values, target) if values else None

    return {
        "false_alarm_target": target, "allowed_exceedances": int(math.floor(target * len(runs) + 1e-9)),
        "runs": len(runs), "nominal_load_Nm": nominal,
        "joints": [{
            "peak_Nm": level("peak_Nm", j),
            "steady_peak_Nm": level("steady_peak_Nm", j),
            "transient_peak_Nm": level("transient_peak_Nm", j),
            "share_peaking_in_transients": float(np.mean([r["peak_in_transient"][j] for r in runs])),
            "steady_excess_over_load_Nm": level("steady_excess_over_load_Nm", j),
        } for j in range(n)],
    }


def _median(values: np.ndarray) -> float | None:
    v = values[~np.isnan(values)]
    return float(np.median(v)) if v.size else None


# Step overload magnitudes (relative load increase) of the report's columns.
_STEP_EDGES = (0.1, 0.25, 0.5, 1.0, 1.5, 2.0 + 1e-9)


def true_load_reference(healthy: list[dict[str, Any]],
                        faulty: list[dict[str, Any]]) -> dict[str, Any] | None:
    """What the true load itself tells apart at one threshold per joint, without a false alarm.

    A perfect estimator reads the true load (:func:`true_load_peaks`); its
    threshold per joint is the highest healthy run's sustained peak (Nm), so
    no healthy run alarms -- chosen in sample, which is generous (a
    threshold set for a false-alarm target on fresh runs sits higher).  A
    step or ramp run is detected when its fault joint's peak after the onset
    exceeds that threshold and its peak before did not (above it already:
    masked, as the observers' scores count an alarm already up).  Where the
    campaign's healthy loads (``load_scale``) reach a faulty run's, no
    estimate of the load level tells them apart.  None without healthy runs
    that record it.
    """
    peaks = [r["true_load"]["peak"] for r in healthy if r.get("true_load")]
    if not peaks:
        return None
    threshold = np.max(np.array(peaks, dtype=float), axis=0)
    runs = [r for r in faulty if r.get("true_load") and r["fault"]["kind"] in ("step", "ramp")]
    kinds = np.array([r["fault"]["kind"] for r in runs])
    mags = np.array([r["fault"]["magnitude"] for r in runs], dtype=float)
    joint = [r["fault"]["joint"] - 1 for r in runs]
    masked = np.array([r["true_load"]["peak_before_onset"][j] > threshold[j]
                       for r, j in zip(runs, joint, strict=True)], dtype=bool)
    hit = np.array([r["true_load"]["peak_after_onset"][j] > threshold[j]
                    for r, j in zip(runs, joint, strict=True)], dtype=bool) & ~masked
    by_kind = {kind: {"runs": int((kinds == kind).sum()), "detected": int(hit[kinds == kind].sum()),
                      "masked": int(masked[kinds == kind].sum())}
               for kind in ("step", "ramp") if (kinds == kind).any()}
    by_mag = []
    for lo, hi in zip(_STEP_EDGES[:-1], _STEP_EDGES[1:], strict=True):
        m = (kinds == "step") & (mags >= lo) & (mags < hi)
        if m.any():
            by_mag.append({"kind": "step", "magnitude": [lo, min(hi, 2.0)], "runs": int(m.sum()),
                           "detected": int(hit[m].sum()), "detection_rate": float(hit[m].mean())})
    return {"healthy_runs": len(peaks), "threshold_Nm": threshold.tolist(), "by_kind": by_kind,
            "by_magnitude": by_mag}


def _performance_at(spec: DesignSpec, faulty: list[dict[str, Any]], name: str, grid: np.ndarray,
                    chosen: list[float | None], delays: np.ndarray, isolated: np.ndarray,
                    kinds: np.ndarray, mags: np.ndarray) -> dict[str, Any]:
    """Detection, delay and isolation at the chosen thresholds, per kind and magnitude."""
    if not faulty or any(c is None for c in chosen):
        return {"by_kind": {}, "by_magnitude": [], "delays_s": {}, "delay_measured_from": _MEASURED_FROM}
    # A fault on joint j is judged at joint j's chosen scale; a collision at the largest.
    cols = []
    for r in faulty:
        f = r["fault"]
        s = chosen[f["joint"] - 1] if "joint" in f else max(chosen)
        cols.append(int(np.argmin(np.abs(grid - s))))
    idx = np.arange(len(faulty))
    d = delays[idx, cols]
    iso = isolated[idx, cols]
    by_kind = {}
    delays_by_kind = {}
    for kind in sorted(set(kinds.tolist())):
        m = kinds == kind
        dk = d[m]
        reach = np.array([_reaches(faulty[i]["observers"][name], kind, cols[i]) for i in np.flatnonzero(m)],
                         dtype=bool)
        masked_k = np.array([faulty[i]["observers"][name]["masked"][cols[i]] for i in np.flatnonzero(m)],
                            dtype=bool)
        by_kind[kind] = {
            "runs": int(m.sum()),
            "delay_measured_from": _MEASURED_FROM[kind],
            "masked_runs": int(masked_k.sum()),
            # Runs whose true (collisions: apparent) load reached the threshold at all.
            "detectable_runs": int(reach.sum()),
            "detection_rate_of_detectable": (float(np.mean(~np.isnan(dk[reach]))) if reach.any()
                                             else None),
            "detection_rate": float(np.mean(~np.isnan(dk))),
            "isolation_rate": float(np.mean(~np.isnan(dk) & iso[m])),
            "delay_quantiles_s": _quantiles(dk),
        }
        delays_by_kind[kind] = sorted(float(v) for v in dk[~np.isnan(dk)])
        if kind == "collision":
            by_kind[kind].update(_collision_classes(faulty, name, cols, m, d, iso))
    by_mag = []
    for lo, hi in zip(_STEP_EDGES[:-1], _STEP_EDGES[1:], strict=True):
        m = (kinds == "step") & (mags >= lo) & (mags < hi)
        if m.any():
            by_mag.append({"kind": "step", "magnitude": [lo, min(hi, 2.0)], "runs": int(m.sum()),
                           "detection_rate": float(np.mean(~np.isnan(d[m]))),
                           "isolation_rate": float(np.mean(~np.isnan(d[m]) & iso[m])),
                           "median_delay_from_onset_s": _median(d[m]),
                           "delay_quantiles_s": _quantiles(d[m])})
    return {"by_kind": by_kind, "by_magnitude": by_mag, "delays_s": delays_by_kind,
            "delay_measured_from": _MEASURED_FROM}


def _reaches(rec: dict[str, Any], kind: str, col: int) -> bool:
    """Whether the run's load reached the threshold scale ``col`` (unknown: counted as reached)."""
    key = "contact_reaches_threshold" if kind == "collision" else "load_reaches_threshold"
    return bool(rec[key][col]) if key in rec else True


#: The instant each fault kind's delay counts from (see :func:`_faulty_run_scores`).
_MEASURED_FROM = {"step": "onset", "collision": "onset", "ramp": "detectable"}


def _collision_classes(faulty: list[dict[str, Any]], name: str, cols: list[int], kind_mask: np.ndarray,
                       delays: np.ndarray, classified: np.ndarray) -> dict[str, Any]:
    """Collisions a joint-space observer can tell from an overload, and how many were classified.

    ``ambiguous``: the contact loads one joint only, against its motion (on
    a 2-link arm a force along link 2) -- by joint torques alone it is that
    joint's overload; ``below_threshold``: no joint's apparent load reached
    the threshold.  Each collision is in exactly one of the three groups.
    """
    groups = {"distinguishable": 0, "ambiguous": 0, "below_threshold": 0}
    classified_ok = detected_ambiguous = 0
    when: list[float] = []
    for i in np.flatnonzero(kind_mask):
        o = faulty[i]["observers"][name]
        if "distinguishable" not in o:
            continue
        k = cols[i]
        if not o["contact_reaches_threshold"][k]:
            groups["below_threshold"] += 1
        elif o["distinguishable"][k]:
            groups["distinguishable"] += 1
            ok = bool(not np.isnan(delays[i]) and classified[i])
            classified_ok += ok
            at = o.get("classified_from_onset_s", [None] * (k + 1))[k]
            if ok and at is not None:
                when.append(at)
        else:
            groups["ambiguous"] += 1
            detected_ambiguous += bool(not np.isnan(delays[i]))
    return {**{f"{g}_runs": v for g, v in groups.items()},
            "classified_rate_of_distinguishable": (classified_ok / groups["distinguishable"]
                                                   if groups["distinguishable"] else None),
            "ambiguous_detected": detected_ambiguous,
            # When the detector first called them a collision: it may take a
            # velocity reversal of a long push (the negative-load rule).
            "classified_delay_quantiles_s": _quantiles(np.array(when, dtype=float))}


def _quantiles(values: np.ndarray) -> dict[str, float] | None:
    v = values[~np.isnan(values)]
    if not v.size:
        return None
    q = np.quantile(v, [0.1, 0.5, 0.9, 1.0])
    return {"p10": float(q[0]), "p50": float(q[1]), "p90": float(q[2]), "max": float(q[3])}


_LABEL = {"dob": "the DOB", "momentum": "the momentum observer",
          "kalman": "the scheduled Kalman filter"}


def _dominance(pi: dict[str, Any], rival: dict[str, Any], runs: list[dict[str, Any]],
               grid: np.ndarray, other: str = "dob", operating_max: float = 1.0) -> dict[str, Any]:
    """Does the PI observer's ROC lie on or above observer ``other``'s, and if not, where and why?

    Both curves are compared as detection rate versus false-alarm rate: at
    each false-alarm level the other reaches, the PI's best detection rate at
    a false-alarm rate no higher.  Where the PI falls short, the faulty runs
    that make the difference are found at the two operating points and
    described (how many, their magnitudes, and how late the other detected
    them): at the largest shortfall among the levels a monitor would run at
    (false-alarm rates up to ``operating_max``), or, when it falls short only
    above them, at the largest there -- the note says which.  ``rival`` is
    the other observer's ROC.
    """
    label = _LABEL.get(other, other)
    def best(roc: dict[str, Any], level: float) -> tuple[float, int]:
        fa = np.array(roc["false_alarm_rate"])
        dr = np.array(roc["detection_rate"])
        ok = np.flatnonzero(fa <= level + 1e-12)
        if not ok.size:
            return 0.0, -1
        k = int(ok[np.argmax(dr[ok])])
        return float(dr[k]), k

    levels = sorted(set(rival["false_alarm_rate"]))
    worse = []
    gaps = []
    for lvl in levels:
        (p_dr, p_k), (d_dr, d_k) = best(pi, lvl), best(rival, lvl)
        if p_dr < d_dr - 1e-12:
            worse.append(lvl)
            gaps.append((d_dr - p_dr, lvl, p_k, d_k))
    operating = [g for g in gaps if g[1] <= operating_max + 1e-12]
    pool = operating or gaps
    shortfall, where = (0.0, None) if not pool else (max(pool)[0], max(pool)[1:])
    out: dict[str, Any] = {"dominates": not worse, "false_alarm_levels_where_not": worse,
                           "operating_false_alarm_max": operating_max,
                           "dominates_at_operating_levels": not operating}
    if where is None:
        out["note"] = ""
        return out
    lvl, p_k, d_k = where
    faulty = [r for r in runs if r["fault"] is not None]
    diff = [r for r in faulty
            if r["observers"][other]["delay_from_onset_s"][d_k] is not None
            and r["observers"]["pi"]["delay_from_onset_s"][p_k] is None]
    late = [r["observers"][other]["delay_from_onset_s"][d_k] for r in diff]
    mags = [r["fault"].get("magnitude") for r in diff if r["fault"].get("magnitude") is not None]
    out["largest_shortfall"] = {
        "false_alarm_rate": lvl, "detection_rate_difference": shortfall,
        "runs": len(diff), "of": len(faulty),
        "pi_threshold_scale": float(grid[p_k]), "other_threshold_scale": float(grid[d_k]),
        "other_delays_s": sorted(late), "magnitudes": sorted(mags),
    }
    healthy = [r for r in runs if r["fault"] is None]
    peaks = {name: max((max(r["observers"][name]["fa_peak"]) for r in healthy), default=float("nan"))
             for name in ("pi", other)}
    out["healthy_peak_ratio"] = peaks
    # Where those peaks come from: the share of healthy runs whose highest
    # ratio (over the joints) came in a transient (commanded acceleration).
    transient = {}
    for name in ("pi", other):
        flags = [r["observers"][name]["healthy_peaks"]["ratio_peak_in_transient"][
                     int(np.argmax(r["observers"][name]["fa_peak"]))]
                 for r in healthy if "ratio_peak_in_transient" in r["observers"][name].get("healthy_peaks", {})]
        transient[name] = float(np.mean(flags)) if flags else None
    out["healthy_peaks_in_transients"] = transient
    median_late = float(np.median(late)) if late else float("nan")
    where_text = ("at the false-alarm rates a monitor would run at (up to "
                  f"{operating_max:.3g})" if operating else
                  f"only above the false-alarm rates a monitor would run at (up to {operating_max:.3g})")
    out["note"] = (
        f"largest shortfall {where_text} at a false-alarm rate of {lvl:.3g}: the PI observer detects "
        f"{len(diff)} of {len(faulty)} faulty runs fewer ({shortfall:.3g}) at threshold scales "
        f"{grid[p_k]:.3g} (PI) and {grid[d_k]:.3g} ({label})"
        + (f"; those are overloads of +{100 * min(mags):.0f} to +{100 * max(mags):.0f} %" if mags else "")
        + f", which {label} detected {median_late:.2g} s after onset (median), not at the onset; "
        f"the highest healthy peak of |estimate|/threshold is {peaks['pi']:.3g} for the PI "
        f"observer and {peaks[other]:.3g} for {label}, which sets their zero-false-alarm thresholds"
        + (f"; the run's highest ratio came during a commanded acceleration in "
           f"{100 * transient['pi']:.0f} % of the healthy runs for the PI observer "
           f"and {100 * transient[other]:.0f} % for {label}"
           if transient["pi"] is not None and transient[other] is not None else "")
    )
    return out


def _csv(runs: list[dict[str, Any]], grid: np.ndarray) -> str:
    """One row per run and observer; delays and isolation at the spec's thresholds; where
    the closed loop diverged, when (such a run is scored nowhere)."""
    k = int(np.argmin(np.abs(grid - 1.0)))  # the grid point nearest to scale 1
    buf = io.StringIO()
    fields = ["index", "healthy", "fault_kind", "fault_joint", "fault_magnitude", "fault_start_s",
              "load_scale", "load_noise_scale", "measurement_noise_scale",
              "err_inertia", "err_mass", "err_friction", "err_load_friction", "observer",
              "fa_peak_max", "delay_from_onset_at_scale_1_s", "masked_at_scale_1",
              "isolated_at_scale_1", "diverged_at_s"]
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(fields)
    for r in runs:
        f = r["fault"] or {}
        for name, o in sorted(r["observers"].items()):
            peak = max(o.get("fa_peak", o.get("fa_peak_before_onset", [0.0])))
            delay = iso = masked = ""
            if "delay_from_onset_s" in o:
                delay = o["delay_from_onset_s"]
                iso = o["isolated"]
                masked = o["masked"]
            w.writerow([
                r["index"], r["healthy"], f.get("kind", ""), f.get("joint", ""),
                f"{f['magnitude']:.6g}" if "magnitude" in f else "", f"{f['start_s']:.6g}" if f else "",
                f"{r['load_scale']:.6g}", f"{r['load_noise_scale']:.6g}",
                f"{r['measurement_noise_scale']:.6g}",
                *(f"{r['plant_error'][g]:.6g}" for g in ("inertia", "mass", "friction", "load_friction")),
                name, f"{peak:.6g}",
                "" if delay == "" else ("" if delay[k] is None else f"{delay[k]:.6g}"),
                "" if masked == "" else masked[k],
                "" if iso == "" else iso[k],
                "" if r["diverged_at_s"] is None else f"{r['diverged_at_s']:.6g}",
            ])
    return buf.getvalue()
