"""Helpers that compare the runtime with its reference copy, sample by sample.

numpy only (the runtime-only CI job runs ``tests/observers`` without the
design stack).  The tests import it as ``equivalence`` (``tests/observers``
is on pytest's ``pythonpath``, see pyproject.toml); it loads
``reference_runtime.py`` by path, under a name of its own.

* :func:`synthetic_gains` builds a gains file by hand: a stable predictor
  observer per cell of a small partition, with some cells left out so that
  the "no certified gain" branch runs too.
* :func:`random_stream` makes controller samples of an arm that follows
  random speed profiles through the low-velocity band, across the
  partition's breakpoints and out of it, while loads step to overloads and
  to external (negative, multi-joint) torques.
* :func:`compare` steps a new and a reference monitor on the same samples
  and returns the largest deviations; every discrete output (alarms,
  statuses, incidents, observability, PI flags and cells) must be identical.
"""

from __future__ import annotations

import importlib.util
import itertools
import math
import sys
from pathlib import Path
from typing import Any

import numpy as np

import observers
import observers.gains
from sim.recording import SAMPLE_FIELDS as FIELDS

HERE = Path(__file__).resolve().parent

# The new runtime must agree with the reference to this fraction of the
# quantity's scale (``max(1, max |reference|)`` over the run), the bound the
# C export is held to as well.  What separates the two is rounding only --
# math.exp against numpy's exp, numpy's small matrix products (fused
# multiply-adds in BLAS) against Python's sequential sums, each within an
# ulp.  The DOB and the thresholds stay within a few ulps (1e-16 of the
# scale); the PI observer's feedback, with its gain of about 1e6 from a
# position error to the load, carries such differences to 1e-14..1e-13 of
# the estimate scale on the runs of these tests.
RELATIVE_TOLERANCE = 1e-12


def load_reference() -> Any:
    """``reference_runtime.py`` as a module (loaded once per process)."""
    name = "loadwatch_reference_runtime"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, HERE / "reference_runtime.py")
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        sys.modules[name] = module
        spec.loader.exec_module(module)
    return sys.modules[name]


# ------------------------------------------------------------------ gains
def _chain_step(n: int, L: np.ndarray, ts: float) -> np.ndarray:
    """``[A_d, B_d, L_d]`` of the torque-coordinate chain for a continuous gain ``L``.

    The chain's ``A`` (q' = v, v' = u - xi_tau, xi_tau' = 0) is nilpotent
    (``A^3 = 0``), so ``exp(A T)`` and ``int_0^T exp(A s) ds`` are exact
    three-term sums: no matrix exponential (and no scipy) is needed.
    """
    nx = 3 * n
    A = np.zeros((nx, nx))
    A[:n, n : 2 * n] = np.eye(n)
    A[n : 2 * n, 2 * n :] = -np.eye(n)
    B = np.zeros((nx, n))
    B[n : 2 * n] = np.eye(n)
    A2 = A @ A
    A_d = np.eye(nx) + A * ts + A2 * ts**2 / 2.0
    gamma = np.eye(nx) * ts + A * ts**2 / 2.0 + A2 * ts**3 / 6.0
    C = np.hstack([np.eye(2 * n), np.zeros((2 * n, n))])
    G = np.hstack([A_d, gamma @ B, gamma @ L])
    transition = A_d - gamma @ L @ C
    assert max(abs(np.linalg.eigvals(transition))) < 1.0  # a stable observer
    return G


def _continuous_gain(n: int, rng: np.random.Generator) -> np.ndarray:
    """A stabilising gain: per joint poles at ``-p`` (double) on (v, tau), ``-p`` on q,
    plus small cross-joint terms so that the step matrix is not block-diagonal."""
    L = np.zeros((3 * n, 2 * n))
    for j in range(n):
        p = rng.uniform(20.0, 90.0)
        L[j, j] = p
        L[n + j, n + j] = 2.0 * p
        L[2 * n + j, n + j] = -p * p
        L[2 * n + j, j] = -rng.uniform(0.0, 0.2) * p * p  # position error to the load
    L += rng.normal(0.0, 0.5, L.shape) * (L == 0.0)
    return L


def synthetic_gains(
    n: int,
    *,
    seed: int,
    config_breakpoints: list[float],
    speed_breakpoints: list[float],
    drop_fraction: float = 0.1,
    threshold: dict[str, Any] | None = None,
    learned_scale_seed: int | None = None,
) -> dict[str, Any]:
    """A gains file with a stable gain in (almost) every cell.

    ``drop_fraction`` of the cells are left out (listed as ``uncertified``):
    the runtime then holds the loads there (``has_gain`` false), as it does
    for a cell that failed verification.  Each cell's margins are computed
    as the synthesis states them, with a time scale of 30 rad/s and a rate
    bound of 0.5 1/s.

    Its Kalman table holds other stable gains for every cell, a fifth of
    them marked ``failed_verification`` (a baseline's uncertified gain: the
    runtime runs it, ``gain_certified`` false).

    With ``learned_scale_seed``, every monitor's threshold is scaled per
    threshold cell by factors drawn uniformly in [0.5, 2] from that seed.
    """
    rng = np.random.default_rng(seed)
    ts = 1e-3
    cells, uncertified = [], []
    kalman_cells = []
    kalman_rng = np.random.default_rng(seed + 1000)  # the PI cells' draws stay as they were
    index = 0
    codes = [(s, i) for s in (1, -1) for i in range(len(speed_breakpoints) - 1)]
    n_config = len(config_breakpoints) - 1
    for pattern in [*range(1, 1 << n), 0]:  # 0: every joint in the band
        obs = [j for j in range(n) if pattern >> j & 1]
        configs = itertools.product(range(n_config), repeat=n - 1)
        speeds = list(itertools.product(range(len(codes)), repeat=len(obs)))
        for config in configs:
            for speed in speeds:
                index += 1
                where = {
                    "index": index - 1,
                    "observable": [j + 1 for j in obs],
                    "config_index": [int(c) for c in config],
                    "speed": [{"joint": j + 1, "sign": codes[c][0], "index": codes[c][1]}
                              for j, c in zip(obs, speed, strict=True)],
                }
                G = _chain_step(n, _continuous_gain(n, kalman_rng), ts)
                kalman_cells.append({**where, "status": "failed_verification"
                                     if kalman_rng.uniform() < 0.2 else "verified",
                                     "step_matrix": G.tolist(), **_margins(G, n, ts)})
                if rng.uniform() < drop_fraction:
                    uncertified.append({**where, "status": "infeasible"})
                    continue
                G = _chain_step(n, _continuous_gain(n, rng), ts)
                cells.append({**where, "status": "verified", "step_matrix": G.tolist(),
                              **_margins(G, n, ts)})
    return {
        "schema_version": observers.gains.GAINS_SCHEMA_VERSION,
        "kind": "loadwatch.gains",
        "spec_name": f"synthetic-{n}dof",
        "spec_sha256": "0" * 64,
        "sample_time_s": ts,
        "n_joints": n,
        "observer": {
            "load_gain": {"F_CL": [0.1425 + 0.01 * j for j in range(n)],
                          "F_SCL": [0.0475 - 0.005 * j for j in range(n)],
                          "qs_rad_s": [0.02 + 0.005 * j for j in range(n)]},
            "schedule_floor_rad_s": [0.1 + 0.02 * j for j in range(n)],
            "dob_kd_rad_s": [25.0 + 5.0 * j for j in range(n)],
            "momentum_ko_rad_s": [30.0 + 5.0 * j for j in range(n)],
            "band": {"enter_rad_s": [0.05] * n, "exit_rad_s": [0.1] * n, "exit_dwell_s": 0.02},
        },
        "partition": {
            "configuration": [{"joint": a + 2, "breakpoints_rad": list(config_breakpoints)}
                              for a in range(n - 1)],
            "speed": [{"joint": j + 1, "breakpoints_rad_s": list(speed_breakpoints)}
                      for j in range(n)],
            "hysteresis": 0.02,
        },
        "detector": {
            "threshold": threshold or {"kind": "constant",
                                       "tau_Lmax_Nm": [30.0 - 5.0 * j for j in range(n)]},
            "release_ratio": 0.9,
            "persistence_samples": 3,
            "collision_window_samples": 20,
            "envelope_filter_rate_rad_s": 200.0,
        },
        "learned_thresholds": None if learned_scale_seed is None else _learned_scales(
            n, len(config_breakpoints) - 1, len(speed_breakpoints) - 1, learned_scale_seed),
        "cells": cells,
        "uncertified": uncertified,
        "kalman": {"cells": kalman_cells, "uncertified": []},
    }


def learned_section(counts: list[int], draw: Any) -> dict[str, Any]:
    """A gains file's ``learned_thresholds``: per monitor, joint ``j`` gets ``draw(counts[j])``
    scales (a list), with training facts the gains reader accepts."""
    return {"training": {"runs": 50, "seed": 1, "false_alarm_target": 0.01, "confidence": 0.9},
            "scales": {name: [list(draw(c)) for c in counts]
                       for name in observers.gains.MONITOR_NAMES}}


def _learned_scales(n: int, config_intervals: int, speed_intervals: int,
                    seed: int) -> dict[str, Any]:
    """A ``learned_thresholds`` section with random scales in [0.5, 2] for every cell."""
    rng = np.random.default_rng(seed)
    count = config_intervals ** (n - 1) * 2 * speed_intervals
    return learned_section([count] * n, lambda c: rng.uniform(0.5, 2.0, c).tolist())


_TIME_SCALE, _RATE_BOUND = 30.0, 0.5


def _margins(G: np.ndarray, n: int, ts: float) -> dict[str, Any]:
    """The fields of a cell the runtime re-checks, computed from its step matrix."""
    C = np.hstack([np.eye(2 * n), np.zeros((2 * n, n))])
    Phi = G[:, : 3 * n] - G[:, 4 * n :] @ C
    radius = float(np.max(np.abs(np.linalg.eigvals(Phi))))
    contraction = observers.gains.contraction_with_rate(Phi, radius, _TIME_SCALE, _RATE_BOUND, ts, n)
    return {"margins": {"spectral_radius": radius, "contraction_with_rate": contraction},
            "time_scale_rad_s": _TIME_SCALE, "rate_bound_1_s": _RATE_BOUND}


# ------------------------------------------------------------------ monitors
def monitors(runtime: Any, gains: dict[str, Any], *, envelope: bool) -> list[Any]:
    """``[dob, pi]`` monitors of ``runtime`` (the ``observers`` package or the
    reference module) for a gains file, built as ``design.assemble`` builds them."""
    n = int(gains["n_joints"])
    ts = float(gains["sample_time_s"])
    obs = gains["observer"]
    det = gains["detector"]
    lg = obs["load_gain"]

    def band() -> Any:
        b = obs["band"]
        return runtime.LowVelocityBand.from_seconds(b["enter_rad_s"], b["exit_rad_s"],
                                                    b["exit_dwell_s"], ts)

    def threshold(alpha: np.ndarray) -> Any:
        if not envelope:
            return runtime.ConstantThreshold(det["threshold"]["tau_Lmax_Nm"])
        return runtime.EnvelopeThreshold([10.0 + 2.0 * j for j in range(n)], inertia=0.05,
                                         mass=0.04, friction=0.1, load_friction=0.05,
                                         filter_alpha=alpha)

    def detector() -> Any:
        return runtime.OverloadDetector(n, release_ratio=det["release_ratio"],
                                        persistence_samples=det["persistence_samples"],
                                        collision_window_samples=det["collision_window_samples"])

    load_gain = runtime.LoadGain(lg["F_CL"], lg["F_SCL"], lg["qs_rad_s"])
    dob = runtime.DisturbanceObserver(obs["dob_kd_rad_s"], ts, load_gain, band())
    if runtime is not observers:  # the reference reads the schema of its time
        gains = {**gains, "schema_version": 1}
    pi = runtime.PIObserver(gains, sample_time_s=ts)
    pi_alpha = np.full(n, 1.0 - np.exp(-det["envelope_filter_rate_rad_s"] * ts))
    return [runtime.LoadMonitor("dob", dob, threshold(dob.alpha), detector()),
            runtime.LoadMonitor("pi", pi, threshold(pi_alpha), detector())]


# ------------------------------------------------------------------ samples
def inertia(q: np.ndarray) -> np.ndarray:
    """A smooth, positive definite inertia ``H0 + sum_k cos(q_k) H_k`` (``k >= 2``).

    ``q`` is ``(..., n)``; returns ``(..., n, n)``.
    """
    n = q.shape[-1]
    H = np.diag(np.linspace(3.0, 1.0, n)) + 0.4 * (np.ones((n, n)) - np.eye(n))
    H = np.broadcast_to(H, (*q.shape[:-1], n, n)).copy()
    for k in range(1, n):
        Hk = np.ones((k + 1, k + 1))
        Hk[0, 0] = 2.0
        H[..., : k + 1, : k + 1] += (0.5 / (k + 1)) * np.cos(q[..., k])[..., None, None] * Hk
    return H


def random_stream(n: int, N: int, seed: int, limits: list[float], *, F_CL: list[float],
                  F_SCL: list[float], qs: list[float]) -> dict[str, np.ndarray]:
    """``N`` controller samples of an ``n``-joint arm, seeded.

    Each joint's speed follows random targets -- standstill, inside the band,
    between its enter and exit speeds, inside the partition, beyond it -- each
    held for a random time and approached with a 30 ms time constant, with
    measurement noise that dithers it across the band's thresholds.  The
    loads (Nm, relative to ``limits``) switch between healthy values,
    single-joint overloads, negative single-joint loads and simultaneous
    multi-joint pushes (collisions).  The commanded acceleration and the PID
    term are those of the observers' own model (eqs 11 and 12), so both
    estimators track the loads and the detector sees real alarms.
    """
    rng = np.random.default_rng(seed)
    ts = 1e-3
    speeds = np.array([0.0, 0.0, 0.03, 0.07, 0.12, 0.3, 0.8, 1.2, 1.8])
    lim = np.asarray(limits, dtype=float)
    # Piecewise-constant speed targets and loads.
    target = np.zeros((N, n))
    for j in range(n):
        k = 0
        while k < N:
            hold = int(rng.integers(40, 900))
            target[k : k + hold, j] = rng.choice(speeds) * rng.choice((-1.0, 1.0))
            k += hold
    load = np.zeros((N, n))
    k = 0
    while k < N:
        hold = int(rng.integers(100, 700))
        value = rng.uniform(-0.2, 0.6, n) * lim
        kind = rng.choice(["healthy", "healthy", "overload", "negative", "collision"])
        if kind == "overload":
            value[rng.integers(n)] = rng.uniform(1.1, 2.0) * lim.max()
        elif kind == "negative":
            value[rng.integers(n)] = -rng.uniform(1.1, 2.0) * lim.max()
        elif kind == "collision":
            value = rng.uniform(1.1, 2.0, n) * lim * rng.choice((-1.0, 1.0), n)
        load[k : k + hold] = value
        k += hold
    # First-order approach of the targets, then the positions.
    v = np.zeros((N, n))
    acc = np.zeros((N, n))
    for k in range(N - 1):
        acc[k] = (target[k] - v[k]) / 0.03
        v[k + 1] = v[k] + ts * acc[k]
    acc[-1] = (target[-1] - v[-1]) / 0.03
    q = rng.uniform(-math.pi, math.pi, n) + ts * np.cumsum(v, axis=0)
    H = inertia(q)
    F_L = (np.asarray(F_CL) + np.asarray(F_SCL) * np.exp(-np.abs(v) / np.asarray(qs))) * np.sign(v)
    model = np.linalg.solve(H, (F_L * load)[..., None])[..., 0]  # H^-1 F_L tau_L (eq 11)
    u = acc + model
    qdd_d = acc + rng.normal(0.0, 0.05, (N, n))
    return {
        "q": q + rng.normal(0.0, 1e-5, (N, n)),
        "qdot": v + rng.normal(0.0, 2e-3, (N, n)),
        "qdd_d": qdd_d,
        "tau_pid": u - qdd_d,
        "u": u,
        "inertia": H,
        "coriolis": 0.3 * np.sin(q) * v * v[:, ::-1],
        "gravity": 9.81 * np.cos(np.cumsum(q, axis=1))[:, ::-1] * np.linspace(2.0, 0.5, n),
        "static_friction": 0.2 * np.tanh(v / 0.01),
        "coriolis_transposed": 0.2 * np.cos(q) * v * v[:, ::-1],
    }


def cell_sweep(gains: dict[str, Any], hold: int = 25) -> dict[str, np.ndarray]:
    """Samples that visit the centre of every cell of a gains file in turn.

    Each record's state is held for ``hold`` samples (longer than the band's
    dwell): its observable joints at the middle of their speed interval with
    their sign, the others at rest, the configuration at the middle of its
    intervals.
    """
    n = int(gains["n_joints"])
    part = gains["partition"]
    config_bp = [a["breakpoints_rad"] for a in part["configuration"]]
    speed_bp = [a["breakpoints_rad_s"] for a in part["speed"]]
    rows = []
    for rec in gains["cells"]:
        q = np.zeros(n)
        for a, i in enumerate(rec["config_index"]):
            i = min(max(int(i), 0), len(config_bp[a]) - 2)
            q[a + 1] = 0.5 * (config_bp[a][i] + config_bp[a][i + 1])
        v = np.zeros(n)
        for j, entry in zip(rec["observable"], rec["speed"], strict=False):
            bp = speed_bp[int(j) - 1]
            i = min(max(int(entry["index"]), 0), len(bp) - 2)
            v[int(j) - 1] = (1.0 if entry["sign"] > 0 else -1.0) * 0.5 * (bp[i] + bp[i + 1])
        rows += [(q, v)] * hold
    N = len(rows)
    q = np.array([r[0] for r in rows])
    v = np.array([r[1] for r in rows])
    zeros = np.zeros((N, n))
    return {"q": q, "qdot": v, "qdd_d": zeros, "tau_pid": zeros, "u": zeros, "inertia": inertia(q),
            "coriolis": zeros, "gravity": zeros, "static_friction": zeros, "coriolis_transposed": zeros}


# ------------------------------------------------------------------ comparison
def _pi_flags(est: Any) -> tuple[Any, ...]:
    return (bool(est.valid), bool(est.in_range), bool(est.has_gain), int(est.cell))


def compare(new: Any, ref: Any, data: dict[str, np.ndarray],
            hostile: dict[int, int] | None = None) -> dict[str, float]:
    """Step two monitors on the same samples; returns the largest deviations.

    Deviations are relative to each quantity's scale.  Discrete outputs must
    be identical at every sample (asserted here, with the sample index).

    ``hostile`` maps sample indices to their corruptions (:func:`corrupt`).
    A sample the new monitor must reject (a field it reads was corrupted:
    :func:`expected_fault`) the reference never sees; at each of them the new
    monitor must hold its alarms, report every joint ``INVALID`` and count the
    rejection.  Everywhere else it must match the reference, which ran as if
    the rejected samples never came.
    """
    hostile = hostile or {}
    n = data["q"].shape[1]
    N = data["q"].shape[0]
    new.reset()
    ref.reset()
    sample_new = observers.ControllerSample(n)
    sample_ref = load_reference().ControllerSample(n)
    is_pi = hasattr(ref.estimator, "has_gain")
    rec: dict[str, dict[str, list[Any]]] = {"new": {}, "ref": {}}
    held = new.detector.alarm.tolist()
    rejected = 0
    for k in range(N):
        for f in FIELDS:
            getattr(sample_new, f)[...] = data[f][k]
            if hasattr(sample_ref, f):  # the reference predates the momentum observer's field
                getattr(sample_ref, f)[...] = data[f][k]
        expected = expected_fault(hostile.get(k, []), new.fields)
        if expected:
            alarm = new.step(sample_new)
            assert int(new.sample_fault) == expected, (k, new.sample_fault, expected)
            assert alarm.tolist() == held, f"sample {k}: a rejected sample moved the alarms"
            assert new.detector.status.tolist() == [int(observers.JointStatus.INVALID)] * n
            rejected += 1
            continue
        for key, mon, sample in (("new", new, sample_new), ("ref", ref, sample_ref)):
            alarm = mon.step(sample)
            est = mon.estimator
            row = {
                "alarm": alarm.tolist(),
                "estimate": est.estimate.tolist(),
                "limits": mon.limits.tolist(),
                "gain": est.gain.tolist(),
                "observable": est.observable.tolist(),
                "status": mon.detector.status.tolist(),
                "incident": int(mon.detector.incident),
            }
            if is_pi:
                row["flags"] = _pi_flags(est)
                row["disturbance"] = est.disturbance.tolist()
                row["v_hat"] = est.v_hat.tolist()
                row["q_hat"] = est.q_hat.tolist()
            if hasattr(mon.threshold, "bias"):
                row["bias"] = mon.threshold.bias.tolist()
            for name, value in row.items():
                rec[key].setdefault(name, []).append(value)
        for name in ("alarm", "observable", "status", "incident", "flags"):
            if name in rec["ref"]:
                a, b = rec["new"][name][-1], rec["ref"][name][-1]
                assert a == b, f"sample {k}: {name} {a} != reference {b}"
        held = rec["new"]["alarm"][-1]
    assert new.rejected_samples == rejected, (new.rejected_samples, rejected)
    deviations = {}
    for name in ("estimate", "limits", "gain", "disturbance", "v_hat", "q_hat", "bias"):
        if name not in rec["ref"]:
            continue
        a, b = np.array(rec["new"][name]), np.array(rec["ref"][name])
        finite = np.isfinite(b)
        assert np.array_equal(finite, np.isfinite(a)), f"{name}: non-finite values differ"
        assert np.array_equal(np.isnan(a), np.isnan(b)), f"{name}: NaNs differ"
        assert np.array_equal(a[~finite], b[~finite], equal_nan=True), f"{name}: infinities differ"
        if not finite.any():
            deviations[name] = 0.0
            continue
        scale = max(1.0, float(np.abs(b[finite]).max()))
        deviations[name] = float(np.abs(a[finite] - b[finite]).max() / scale)
    deviations["samples"] = N
    for name in ("alarm", "incident"):
        deviations[f"{name}_samples"] = int(np.count_nonzero(np.array(rec["ref"][name])))
    deviations["collision_samples"] = int(np.count_nonzero(np.array(rec["ref"]["incident"]) == 2))
    deviations["unobservable_samples"] = int(np.count_nonzero(~np.array(rec["ref"]["observable"])))
    if is_pi:
        flags = np.array(rec["ref"]["flags"])
        deviations["out_of_range_samples"] = int(np.count_nonzero(flags[:, 1] == 0))
        deviations["no_gain_samples"] = int(np.count_nonzero(flags[:, 2] == 0))
        deviations["cell_changes"] = int(np.count_nonzero(np.diff(flags[:, 3]) != 0))
        deviations["cells_found"] = sorted(set(flags[:, 3].tolist()) - {-1})
    return deviations


# ------------------------------------------------------------------ hostile samples
def overload_stream(gains: dict[str, Any], N: int, onset: int) -> dict[str, np.ndarray]:
    """Two joints at constant speed (0.9 and -0.7 rad/s) with healthy loads of
    6 and 4 Nm, and a step to 60 Nm on joint 1 at sample ``onset`` (twice its
    30 Nm limit in :func:`synthetic_gains`); commands as in :func:`random_stream`."""
    n = 2
    ts = float(gains["sample_time_s"])
    t = np.arange(N) * ts
    v = np.column_stack([np.full(N, 0.9), np.full(N, -0.7)])
    q = np.column_stack([0.3 + 0.9 * t, -1.0 - 0.7 * t])
    H = inertia(q)
    lg = gains["observer"]["load_gain"]
    F_L = (np.asarray(lg["F_CL"]) + np.asarray(lg["F_SCL"]) * np.exp(
        -np.abs(v) / np.asarray(lg["qs_rad_s"]))) * np.sign(v)
    load = np.tile([6.0, 4.0], (N, 1))
    load[onset:, 0] = 60.0
    u = np.linalg.solve(H, (F_L * load)[..., None])[..., 0]
    zeros = np.zeros((N, n))
    return {"q": q, "qdot": v, "qdd_d": zeros.copy(), "tau_pid": u.copy(), "u": u, "inertia": H,
            "coriolis": zeros.copy(), "gravity": zeros.copy(), "static_friction": zeros.copy(),
            "coriolis_transposed": zeros.copy()}


def corrupt(data: dict[str, np.ndarray], rng: np.random.Generator, k: int
            ) -> list[tuple[str, str]]:
    """Make sample ``k`` hostile in place; returns what was done, as (field, kind) pairs.

    A NaN or an infinity in any field, a magnitude above the runtime's limit
    (just above it, or 1e300), an inertia matrix that is zero, negative,
    singular, indefinite, below the inertia floor, or not symmetric (its upper
    triangle alone, as a mass-matrix routine that fills one triangle leaves
    it, or one entry off by 1e-6 of the diagonal), or several at once.
    :func:`expected_fault` says what a monitor reading given fields must
    report."""
    n = data["q"].shape[1]
    kind = rng.choice(["nan", "inf", "huge", "inertia", "many"])
    if kind == "inertia":
        H = data["inertia"][k]
        skewed = H.copy()
        skewed[0, 1] += 1e-6 * (abs(H[0, 0]) + abs(H[1, 1]))
        H[...] = [np.zeros((n, n)), -np.eye(n), np.ones((n, n)), 1e-7 * H,
                  np.diag([1.0] + [-1.0] * (n - 1)), np.triu(H), skewed][int(rng.integers(7))]
        return [("inertia", "inertia")]
    if kind == "many":
        data["inertia"][k][...] = 0.0
        data["u"][k][0] = 1e300
        data["q"][k][-1] = np.nan
        return [("inertia", "inertia"), ("u", "huge"), ("q", "nan")]
    field = str(rng.choice(FIELDS))
    flat = data[field][k].reshape(-1)
    i = int(rng.integers(flat.size))
    if kind == "huge":
        flat[i] = rng.choice([1e300, -1e300, observers.SAMPLE_LIMIT * (1 + 1e-9), -3e7])
    else:
        flat[i] = np.nan if kind == "nan" else rng.choice([np.inf, -np.inf])
    return [(field, str(kind))]


def expected_fault(corruptions: list[tuple[str, str]], fields: tuple[str, ...]) -> int:
    """The :class:`observers.SampleFault` of a sample corrupted so, for a monitor
    that reads ``fields``: a NaN or an infinity first, then a magnitude, then
    the inertia; a corruption of a field it does not read does not count."""
    kinds = {kind for field, kind in corruptions if field in fields}
    fault = observers.SampleFault
    if kinds & {"nan", "inf"}:
        return int(fault.NON_FINITE)
    if "huge" in kinds:
        return int(fault.OUT_OF_RANGE)
    if "inertia" in kinds:
        return int(fault.INERTIA)
    return int(fault.NONE)


def detections(monitors: list[Any], data: dict[str, np.ndarray], onset: int,
               hostile: dict[int, list[tuple[str, str]]] | None = None) -> list[int | None]:
    """First sample at or after ``onset`` at which each monitor alarms on joint 1.

    ``hostile`` maps samples to their corruptions (:func:`corrupt`).  Asserts,
    at every sample, that each monitor rejected it exactly when a field it
    reads (``monitor.fields``) was corrupted, with the expected fault, holding
    its alarms and reporting every joint ``INVALID``; that no alarm rose
    before the onset (a rejected sample never makes a false alarm); and at
    the end that it counted exactly the samples it rejected.
    """
    hostile = hostile or {}
    N, n = data["q"].shape
    sample = observers.ControllerSample(n)
    invalid = [int(observers.JointStatus.INVALID)] * n
    for m in monitors:
        m.reset()
    first: list[int | None] = [None] * len(monitors)
    held = [m.detector.alarm.tolist() for m in monitors]
    rejected = [0] * len(monitors)
    for k in range(N):
        for f in FIELDS:
            getattr(sample, f)[...] = data[f][k]
        for i, m in enumerate(monitors):
            alarm = m.step(sample).tolist()
            expected = expected_fault(hostile.get(k, []), m.fields)
            assert int(m.sample_fault) == expected, (k, m.name, m.sample_fault, expected)
            if expected:
                rejected[i] += 1
                assert alarm == held[i], (k, m.name)
                assert m.detector.status.tolist() == invalid, (k, m.name)
            held[i] = alarm
            if k < onset:
                assert not any(alarm), (k, m.name, "false alarm before the onset")
            elif first[i] is None and alarm[0]:
                first[i] = k
    for m, count in zip(monitors, rejected, strict=True):
        assert m.rejected_samples == count, (m.name, m.rejected_samples, count)
    return first


def hostile_cases(data: dict[str, np.ndarray], rng: np.random.Generator, lo: int, hi: int
                  ) -> tuple[dict[str, np.ndarray], dict[int, list[tuple[str, str]]]]:
    """A copy of ``data`` with one to three bursts of hostile samples in
    ``[lo, hi)``: single samples mostly, runs of 3 and 20 too."""
    data = {f: a.copy() for f, a in data.items()}
    hostile: dict[int, list[tuple[str, str]]] = {}
    for _ in range(int(rng.integers(1, 4))):
        start = int(rng.integers(lo, hi))
        length = int(rng.choice([1, 1, 1, 3, 20]))
        for k in range(start, min(start + length, hi)):
            if k not in hostile:  # bursts may overlap: one corruption per sample
                hostile[k] = corrupt(data, rng, k)
    return data, hostile


# Samples a gap may cost beyond its own length: the estimators skip the
# rejected samples, so the next good one carries the motion of the whole gap
# (a 20 ms gap at 0.9 rad/s is an 18 mrad position step into the PI
# observer's innovation), and its transient settles in a few samples: 4 at
# worst over the 1000 streams of the property tests, hence a slack of 10.
GAP_SLACK_SAMPLES = 10


def allowed_delay(reference: int, hostile: dict[int, list[tuple[str, str]]], onset: int,
                  detected: int, fields: tuple[str, ...]) -> bool:
    """Detection is later than the clean run's by at most the samples rejected
    (by a monitor reading ``fields``) between the onset and the detection,
    plus :data:`GAP_SLACK_SAMPLES`."""
    late = sum(1 for k, c in hostile.items()
               if onset <= k <= detected and expected_fault(c, fields))
    return detected <= reference + late + GAP_SLACK_SAMPLES
