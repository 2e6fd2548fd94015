"""Thresholds learned from healthy Monte Carlo runs: ``tau_Lmax,i(q, q', tau)`` of eq 10 per cell.

The spec's threshold rule (eq 10: constant, or the model-error envelope) is
scaled per joint ``i`` and threshold cell ``c`` (the schedule's configuration
cell, the sign of ``q'_i`` and the interval of ``|q'_i|``:
:class:`observers.ThresholdCells`) by a factor ``s_i[c]`` set from healthy
runs drawn as the campaign draws them (plant error, loads, noise), from a
seed of their own.

What is fitted.  For each training run, joint and visited cell, the block
maximum ``M`` of the sustained ratio ``|tauhat_L,i| / rule_i`` (sustained
over the detector's persistence window, as the detector sees it) over the
run's observable samples in that cell.  Maxima of many weakly dependent
samples of a light-tailed (Gaussian-driven) estimate follow a Gumbel law
(the extreme-value limit with shape 0), fitted per cell by its moments::

    beta_c = sqrt(6) std(M_c) / pi,      mu_c = mean(M_c) - 0.5772 beta_c.

A run raises a false alarm on joint ``i`` when its maximum exceeds the
scale in *some* cell, so the cells are not set one by one (their maxima are
strongly correlated: the run's load scale and plant error move them all).
Instead each run's *standardised* maximum over its visited cells,
``Z = max_c (M_c - mu_c) / beta_c``, is itself fitted by a Gumbel law, its
quantile ``z*`` at ``1 - false_alarm_target`` is bounded from above by a
bootstrap over the runs at the spec's ``confidence``, and

.. math::

    s_i[c] = \\mu_c + \\beta_c z^*,

so that every cell sits at the same standardised level.  The fits' own
error is in ``Z``: each run is standardised by the fits on the other half of
the runs (cross-fitting), whose error exceeds that of the final fits on all
runs.  A cell visited by fewer than :data:`MIN_VISITS` runs is judged on the
runs' whole maxima (a run's maximum bounds its maximum in any cell: the
cautious choice), and its scale is the whole maxima's location and scale at
the same level ``z*``, as is that of a cell no run visited.

What is approximated: the Gumbel law is the limit for the maximum of many
weakly dependent samples within a run, while across runs the maxima also
move with the run's draws (load scale, plant error), which two moments
only summarise; the campaign's own runs, from another seed, are what score
the learned thresholds -- never these.
"""

from __future__ import annotations

import hashlib
import json
import math
from typing import Any

import numpy as np

from observers import ThresholdCells, VerifiedGains
from observers.gains import MAX_LEARNED_SCALE, MIN_LEARNED_SCALE, MONITOR_NAMES

__all__ = ["BOOTSTRAP_RESAMPLES", "MIN_VISITS", "learn_scales", "same_scales", "scales_digest"]

#: Runs that must visit a cell for it to be fitted on its own maxima.
MIN_VISITS = 20
#: Bootstrap resamples of the runs for the upper bound on ``z*``.
BOOTSTRAP_RESAMPLES = 2000
_EULER_GAMMA = 0.5772156649015329


def scales_digest(scales: dict[str, list[list[float]]]) -> str:
    """SHA-256 of learned scales as a gains file holds them (exact floats)."""
    return hashlib.sha256(json.dumps(scales, sort_keys=True).encode()).hexdigest()


def same_scales(recorded: Any, scales: dict[str, list[list[float]]]) -> bool:
    """Whether a record's scales are ``scales`` (``design.json`` keeps 8 significant digits)."""
    try:
        return all(np.allclose(np.concatenate(recorded[name]), np.concatenate(rows), rtol=1e-7,
                               atol=0.0) for name, rows in scales.items())
    except (KeyError, TypeError, ValueError):
        return False


def _gumbel_moments(values: np.ndarray, axis: int = -1) -> tuple[np.ndarray, np.ndarray]:
    """Gumbel location and scale by the method of moments along ``axis`` (sample std, ddof 1)."""
    beta = np.sqrt(6.0) * values.std(axis=axis, ddof=1) / math.pi
    return values.mean(axis=axis) - _EULER_GAMMA * beta, beta


def _gumbel_quantile(mu: np.ndarray, beta: np.ndarray, level: float) -> np.ndarray:
    return mu - beta * math.log(-math.log(level))


def learn_scales(runs: list[dict[str, Any]], table: VerifiedGains, *, false_alarm_target: float,
                 confidence: float, seed: int) -> dict[str, Any]:
    """Learn every monitor's scales from healthy training runs (see the module docstring).

    Parameters
    ----------
    runs:
        Healthy campaign runs (:func:`design.validation.campaign.simulate_run`
        records with ``cell_peaks``), from the training seed.
    table:
        The verified gains whose partition defines the threshold cells.
    false_alarm_target:
        Per run and joint.
    confidence:
        Of the bootstrap upper bound on the standardised quantile ``z*``.
    seed:
        Of the bootstrap's resampling.

    Returns
    -------
    dict
        ``scales`` (per monitor, per joint, per cell: the gains file's
        ``learned_thresholds.scales``) and ``fits`` (per monitor and joint:
        ``z_star``, its point estimate, the pooled scale a constant threshold
        would need by the same method, the cells fitted on their own, and the
        training runs over the learned thresholds).
    """
    healthy = [r for r in runs if r["healthy"]]
    if len(healthy) < MIN_VISITS:
        raise ValueError(f"learned thresholds need at least {MIN_VISITS} healthy training runs, "
                         f"got {len(healthy)}")
    cells = ThresholdCells(table.config_breakpoints, table.speed_breakpoints)
    level = 1.0 - false_alarm_target
    scales: dict[str, list[list[float]]] = {}
    fits: dict[str, list[dict[str, Any]]] = {}
    for m, name in enumerate(MONITOR_NAMES):
        records = [r["observers"].get(name) for r in healthy]
        if any(rec is None or "cell_peaks" not in rec for rec in records):
            raise ValueError(f"training runs without the {name} monitor's cell peaks")
        scales[name], fits[name] = [], []
        for j in range(table.n):
            rng = np.random.default_rng([seed, m, j])  # one stream per monitor and joint
            rows, fit = _learn_joint(records, j, cells.count(j), level, confidence, rng,
                                     f"monitor {name}")
            scales[name].append(rows)
            fits[name].append(fit)
    return {"scales": scales, "fits": fits}


def _fits(maxima: np.ndarray, whole: np.ndarray, own: np.ndarray
          ) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Per cell Gumbel location and scale (cells not ``own``: the whole maxima's), on these runs."""
    mu0, beta0 = (float(v) for v in _gumbel_moments(whole))
    beta0 = max(beta0, 1e-9 * max(abs(mu0), 1.0))
    mu = np.full(maxima.shape[1], mu0)
    beta = np.full(maxima.shape[1], beta0)
    for c in np.flatnonzero(own):
        values = maxima[np.isfinite(maxima[:, c]), c]
        if values.size >= 2:  # else, in this part of the runs, the whole maxima stand in
            m, b = _gumbel_moments(values)
            mu[c], beta[c] = float(m), max(float(b), 1e-9 * max(abs(float(m)), 1.0))
    return mu, beta, mu0, beta0


def _standardised(maxima: np.ndarray, whole: np.ndarray, own: np.ndarray, mu: np.ndarray,
                  beta: np.ndarray, mu0: float, beta0: float) -> np.ndarray:
    """Each run's largest standardised maximum over the cells it visited.

    A cell without a fit of its own is judged on the run's whole maximum.
    """
    standard = np.where(own, (maxima - mu) / beta, np.nan)
    pooled_cells = np.isfinite(maxima) & ~own
    if pooled_cells.any():
        standard = np.where(pooled_cells, ((whole - mu0) / beta0)[:, None], standard)
    return np.max(np.where(np.isfinite(standard), standard, -np.inf), axis=1)


def _cross_fitted(maxima: np.ndarray, whole: np.ndarray, own: np.ndarray) -> np.ndarray:
    """The runs' standardised maxima, each run standardised by fits on the other half.

    Alternate runs form two halves; a run's maxima are standardised by the
    location and scale fitted without it, so the estimation error of the
    fits is in the spread of ``Z`` (half the runs make the fits noisier than
    the final ones on all runs: the bound errs on the cautious side).
    """
    z = np.empty(maxima.shape[0])
    half = np.arange(maxima.shape[0]) % 2
    for fold in (0, 1):
        out = half == fold
        mu, beta, mu0, beta0 = _fits(maxima[~out], whole[~out], own)
        z[out] = _standardised(maxima[out], whole[out], own, mu, beta, mu0, beta0)
    return z


def _level(z: np.ndarray, level: float, confidence: float, rng: np.random.Generator
           ) -> tuple[float, float]:
    """The Gumbel quantile of ``z`` at ``level``: point estimate and bootstrap bound."""
    mu_z, beta_z = _gumbel_moments(z)
    point = float(_gumbel_quantile(mu_z, beta_z, level))
    boot = z[rng.integers(0, z.size, size=(BOOTSTRAP_RESAMPLES, z.size))]
    mu_b, beta_b = _gumbel_moments(boot, axis=1)
    return point, float(np.quantile(_gumbel_quantile(mu_b, beta_b, level), confidence))


def _learn_joint(records: list[dict[str, Any]], j: int, count: int, level: float,
                 confidence: float, rng: np.random.Generator,
                 label: str) -> tuple[list[float], dict[str, Any]]:
    """One joint's scales per cell and the facts of its fit."""
    maxima = np.full((len(records), count), np.nan)  # (runs, cells): NaN where the run never was
    for r, rec in enumerate(records):
        for cell, peak in rec["cell_peaks"][j]:
            maxima[r, int(cell)] = peak
    seen = np.isfinite(maxima).any(axis=1)  # runs observable on this joint at all
    if seen.sum() < MIN_VISITS:
        raise ValueError(f"{label}, joint {j + 1}: {int(seen.sum())} training runs were observable "
                         f"on the joint; expected at least {MIN_VISITS}")
    maxima = maxima[seen]
    # The run's maximum over all its cells.
    whole = np.array([rec["fa_peak"][j] for rec, s in zip(records, seen, strict=True) if s])
    R = int(seen.sum())
    visits = np.isfinite(maxima).sum(axis=0)
    own = visits >= MIN_VISITS
    z_point, z_star = _level(_cross_fitted(maxima, whole, own), level, confidence, rng)
    mu, beta, mu0, beta0 = _fits(maxima, whole, own)
    raw = mu + beta * z_star
    rows = np.clip(raw, MIN_LEARNED_SCALE, MAX_LEARNED_SCALE)
    # The same method on the whole-run maxima alone: the one constant scale it would set.
    one = np.zeros(1, dtype=bool)
    _, z_whole = _level(_cross_fitted(whole[:, None], whole, one), level, confidence, rng)
    pooled = float(mu0 + beta0 * z_whole)
    # In sample: training runs some cell's maximum of which is over the cell's scale.
    over = np.where(np.isfinite(maxima), maxima > rows[None, :], False).any(axis=1)
    visited = visits > 0
    return rows.tolist(), {
        "z_star": z_star, "z_point": z_point, "pooled_scale": pooled,
        "cells": count, "cells_fitted": int(own.sum()), "cells_visited": int(visited.sum()),
        "cells_clipped": int(np.sum(raw != rows)),
        "scale_min": float(rows[visited].min()) if visited.any() else None,
        "scale_max": float(rows[visited].max()) if visited.any() else None,
        # Mean over the visited cells, each weighted by the runs that visited it.
        "scale_mean_visited": float((rows * visits).sum() / visits.sum()) if visited.any() else None,
        "training_runs_over_in_sample": int(over.sum()), "training_runs": R,
        "visits_per_cell": visits.tolist(),  # training runs observable in each cell
    }
