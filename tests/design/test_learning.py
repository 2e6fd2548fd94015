"""Thresholds learned per cell from healthy runs (design.validation.learning), end to end.

The fit is checked on synthetic block maxima whose law is known by
construction: a single Gumbel cell against the textbook quantile, cells of
known baselines against fresh draws of the same law (the run-level false-alarm
rate the target asks for), and a rarely visited cell against the pooled
moments recomputed here.  The campaign side: a run scored at learned scales
counts exactly the detector's own alarms, and leaves the spec rule's scores as
they were without them.
"""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from equivalence import learned_section  # tests/observers, on the test path (pyproject)

from design.errors import SpecError, UsageError
from design.spec import load_spec, spec_from_mapping
from design.validation.learning import MIN_VISITS, learn_scales
from observers import ThresholdCells, verify_gains
from observers.gains import ArtifactError

GAMMA = 0.5772156649015329


class _Table:
    """The part of a VerifiedGains the fit reads: one joint, ``cells`` speed intervals."""

    def __init__(self, cells: int) -> None:
        self.n = 1
        self.config_breakpoints = ()
        # 2 signs x (cells / 2) intervals on the joint's own speed axis.
        self.speed_breakpoints = (tuple(float(v) for v in range(cells // 2 + 1)),)


def _runs(maxima: np.ndarray) -> list[dict]:
    """Healthy run records with the given per-cell block maxima (NaN: not visited)."""
    runs = []
    for row in maxima:
        seen = np.flatnonzero(np.isfinite(row))
        peaks = [[int(c), float(row[c])] for c in seen]
        whole = float(np.nanmax(row)) if seen.size else 0.0
        rec = {"fa_peak": [whole], "cell_peaks": [peaks]}
        runs.append({"healthy": True, "observers": {name: rec for name in
                                                    ("dob", "pi", "momentum", "kalman")}})
    return runs


def test_one_gumbel_cell_gives_the_textbook_quantile():
    """Maxima ~ Gumbel(mu = 1, beta = 0.1): the 99 % quantile is mu - beta ln(-ln 0.99) = 1.460."""
    rng = np.random.default_rng(11)
    maxima = rng.gumbel(1.0, 0.1, size=(4000, 2))
    maxima[:, 1] = np.nan  # one cell only
    out = learn_scales(_runs(maxima), _Table(2), false_alarm_target=0.01, confidence=0.5, seed=3)
    truth = 1.0 - 0.1 * math.log(-math.log(0.99))
    scale = out["scales"]["pi"][0][0]
    assert scale == pytest.approx(truth, rel=0.01)
    # The upper confidence bound lies above the point estimate.
    fit = out["fits"]["pi"][0]
    assert fit["z_star"] >= fit["z_point"] - 0.05
    assert fit["cells_fitted"] == fit["cells_visited"] == 1


def test_cells_of_known_baselines_meet_the_run_level_target_on_fresh_draws():
    """Eight cells, baselines 0.6..1.0, a run-wide factor U(0.9, 1.1) and Gumbel noise.

    On 40 000 fresh runs of the same law the share of runs over their learned
    scale in some cell is near the 5 % target: 1 % to 6 % (a single training
    set may miss the target, see the next test; the 90 % bootstrap bound and
    the cross-fitting make it cautious), the scales follow the
    baselines, and the low cells sit below the one constant scale a pooled
    fit needs.
    """
    baselines = np.linspace(0.6, 1.0, 8)

    def draw(rng, runs):
        factor = rng.uniform(0.9, 1.1, size=(runs, 1))
        m = factor * baselines + rng.gumbel(0.0, 0.02, size=(runs, 8))
        m[rng.uniform(size=m.shape) < 0.2] = np.nan  # a run visits 80 % of the cells
        return m

    train = draw(np.random.default_rng(1), 600)
    out = learn_scales(_runs(train), _Table(8), false_alarm_target=0.05, confidence=0.9, seed=2)
    scales = np.array(out["scales"]["dob"][0])
    assert np.all(np.diff(scales) > 0)
    fresh = draw(np.random.default_rng(99), 40_000)
    alarmed = np.nanmax(np.where(np.isfinite(fresh), fresh - scales, -np.inf), axis=1) > 0
    assert 0.01 <= alarmed.mean() <= 0.06
    pooled = out["fits"]["dob"][0]["pooled_scale"]
    # The constant must clear the highest cell (baseline 1.0); the lowest cell's
    # baseline is 0.6, so even at the run factor's extremes its scale is below
    # 0.6 * 1.1 / (1.0 * 0.9) = 0.73 of the constant; the highest cell needs what
    # the constant needs, to the run factor's +-10 %.
    assert scales[0] < 0.75 * pooled
    assert scales[-1] == pytest.approx(pooled, rel=0.1)


def test_over_repeated_training_sets_the_rate_is_the_target_on_average():
    """Eight independent Gumbel cells, 600 runs, 5 % target, ten training sets.

    What the bound does and does not promise: averaged over training sets
    the fresh-run rate is at or below the target; a single set's rate may
    exceed it (the final fits' own error is not bounded per set), here by
    at most 60 %.
    """
    rates = []
    for seed in range(10):
        rng = np.random.default_rng(seed)
        base = np.linspace(0.6, 1.0, 8)
        train = base + rng.gumbel(0.0, 0.02, size=(600, 8))
        out = learn_scales(_runs(train), _Table(8), false_alarm_target=0.05, confidence=0.9,
                           seed=seed)
        fresh = base + np.random.default_rng(1000 + seed).gumbel(0.0, 0.02, size=(20_000, 8))
        rates.append(float((fresh > np.array(out["scales"]["pi"][0])).any(axis=1).mean()))
    assert np.mean(rates) <= 0.05
    assert max(rates) <= 0.08


def test_a_rarely_visited_cell_is_set_by_the_whole_maxima_at_the_common_level():
    rng = np.random.default_rng(5)
    maxima = rng.gumbel(1.0, 0.05, size=(200, 4))
    maxima[MIN_VISITS - 1:, 3] = np.nan  # cell 3: one visit short of a fit of its own
    maxima[:, 2] = np.nan  # cell 2: never visited
    out = learn_scales(_runs(maxima), _Table(4), false_alarm_target=0.01, confidence=0.9, seed=4)
    fit = out["fits"]["pi"][0]
    assert (fit["cells_fitted"], fit["cells_visited"]) == (2, 3)
    assert fit["visits_per_cell"] == [200, 200, 0, MIN_VISITS - 1]
    # Method of moments (sample standard deviation) on the runs' whole maxima, recomputed here.
    whole = np.nanmax(maxima, axis=1)
    beta0 = math.sqrt(6.0) * whole.std(ddof=1) / math.pi
    mu0 = whole.mean() - GAMMA * beta0
    scales = out["scales"]["pi"][0]
    z_star = fit["z_star"]
    assert scales[2] == pytest.approx(mu0 + beta0 * z_star, rel=1e-12)
    assert scales[3] == pytest.approx(mu0 + beta0 * z_star, rel=1e-12)
    for c in (0, 1):
        beta = math.sqrt(6.0) * maxima[:, c].std(ddof=1) / math.pi
        assert scales[c] == pytest.approx(maxima[:, c].mean() - GAMMA * beta + beta * z_star,
                                          rel=1e-12)


def test_too_few_training_runs_is_an_error_not_a_guess():
    maxima = np.random.default_rng(0).gumbel(1.0, 0.1, size=(MIN_VISITS - 1, 2))
    with pytest.raises(ValueError, match="at least 20 healthy training runs"):
        learn_scales(_runs(maxima), _Table(2), false_alarm_target=0.01, confidence=0.9, seed=0)
    maxima = np.random.default_rng(0).gumbel(1.0, 0.1, size=(40, 2))
    maxima[MIN_VISITS - 1:] = np.nan  # the rest never observable on the joint
    with pytest.raises(ValueError, match="joint 1: 19 training runs were observable"):
        learn_scales(_runs(maxima), _Table(2), false_alarm_target=0.01, confidence=0.9, seed=0)


def test_threshold_cells_match_a_direct_search():
    """ThresholdCells against np.digitize on wrapped angles and speed magnitudes."""
    config = [[-math.pi, -1.0, 0.5, math.pi], [-math.pi, 0.0, math.pi]]
    speed = [[0.1, 0.5, 1.0], [0.1, 0.4, 0.8, 2.0], [0.2, 3.0]]
    cells = ThresholdCells(config, speed)
    rng = np.random.default_rng(8)
    q = rng.uniform(-8.0, 8.0, size=(500, 3))
    qd = rng.uniform(-3.0, 3.0, size=(500, 3))
    qd[:5] = 0.0  # standstill reads as the negative sign
    got = cells.locate_all(q, qd)
    for k in range(500):
        wrapped = [(q[k, a + 1] + math.pi) % (2 * math.pi) - math.pi for a in range(2)]
        cfg = [min(max(int(np.digitize(w, bp)) - 1, 0), len(bp) - 2) for w, bp in zip(wrapped, config)]
        code = cfg[0] * 2 + cfg[1]
        for j in range(3):
            m = len(speed[j]) - 1
            i = min(max(int(np.digitize(abs(qd[k, j]), speed[j])) - 1, 0), m - 1)
            sign = 0 if qd[k, j] > 0 else 1
            assert got[k, j] == (code * 2 + sign) * m + i
        assert got[k].tolist() == cells.locate(q[k].tolist(), qd[k].tolist())
    assert [cells.count(j) for j in range(3)] == [6 * 2 * 2, 6 * 2 * 3, 6 * 2 * 1]


def test_the_training_seed_must_not_be_the_campaign_seed():
    mapping = load_spec(example="paper-2dof").to_mapping()
    mapping["campaign"]["learned_thresholds"] = {"training_runs": 50, "seed": mapping["campaign"]["seed"]}
    with pytest.raises(SpecError, match="campaign.learned_thresholds.seed"):
        spec_from_mapping(mapping)
    mapping["campaign"]["learned_thresholds"]["seed"] = mapping["campaign"]["seed"] + 1
    assert spec_from_mapping(mapping).campaign.learned_thresholds.training_runs == 50


def test_gains_files_with_bad_learned_scales_are_refused(cli_runs):
    gains = json.loads((cli_runs["paper-2dof"][2] / "gains.json").read_text())
    table = verify_gains(gains)
    counts = [ThresholdCells(table.config_breakpoints, table.speed_breakpoints).count(j)
              for j in range(table.n)]
    good = learned_section(counts, lambda c: [1.0] * c)
    assert verify_gains({**gains, "learned_thresholds": good}).learned_scales["pi"][1] == (1.0,) * counts[1]
    short = json.loads(json.dumps(good))
    short["scales"]["pi"][0].pop()
    with pytest.raises(ArtifactError, match=r"learned_thresholds.scales.pi\[0\]"):
        verify_gains({**gains, "learned_thresholds": short})
    zero = json.loads(json.dumps(good))
    zero["scales"]["dob"][1][3] = 0.0
    with pytest.raises(ArtifactError, match=r"learned_thresholds.scales.dob\[1\]\[3\]"):
        verify_gains({**gains, "learned_thresholds": zero})
    missing = json.loads(json.dumps(good))
    del missing["scales"]["kalman"]
    with pytest.raises(ArtifactError, match="learned_thresholds.scales"):
        verify_gains({**gains, "learned_thresholds": missing})
    old = {k: v for k, v in gains.items() if k != "learned_thresholds"}
    with pytest.raises(ArtifactError, match="schema_version: got 5"):
        verify_gains({**old, "schema_version": 5})


def test_learn_without_the_section_is_a_usage_error(cli_runs):
    from design.pipeline import learn_thresholds

    spec = load_spec(example="paper-2dof")
    gains = json.loads((cli_runs["paper-2dof"][2] / "gains.json").read_text())
    with pytest.raises(UsageError, match="campaign.learned_thresholds"):
        learn_thresholds(spec, cli_runs["paper-2dof"][2], gains=gains, show_progress=False)


def test_a_run_at_learned_scales_scores_the_detectors_own_alarms(cli_runs):
    """Joint 1's scales at 0.5 (the healthy estimate crosses them), joint 2's at 3 (it never does).

    The run's learned score says a false alarm exactly where the detector's
    own log has one; its scores of the spec's rule are those of the same run
    without learned scales; the constant scales are scored as the detector
    would run the rule at them.
    """
    from design.assembly.plant import build_numeric_models
    from design.validation.campaign import draw_run, simulate_closed_loop, simulate_run

    spec = load_spec(example="paper-2dof")
    gains = json.loads((cli_runs["paper-2dof"][2] / "gains.json").read_text())
    table = verify_gains(gains)
    cells = ThresholdCells(table.config_breakpoints, table.speed_breakpoints)
    # Joint 1's cells all at 0.5, joint 2's at 3 (the draw is called joint by joint).
    level = iter([0.5, 3.0] * 4)
    learned = {**gains, "learned_thresholds": learned_section(
        [cells.count(0), cells.count(1)], lambda c: [next(level)] * c)}
    index = next(i for i in range(50) if draw_run(spec, i).healthy)
    models = build_numeric_models(spec)
    constants = {name: [0.6, 0.6] for name in ("dob", "pi", "momentum", "kalman")}
    rec = simulate_run(spec, models, verify_gains(learned), index, constant_scales=constants)
    plain = simulate_run(spec, models, table, index)
    _, result = simulate_closed_loop(spec, models, verify_gains(learned), index)
    for name in ("dob", "pi"):
        log = result.monitors[name]
        alarmed = log.alarm.any(axis=0)
        assert alarmed.tolist() == [True, False]
        peaks = np.array(rec["observers"][name]["learned"]["fa_peak"])
        assert (peaks > 1.0).tolist() == alarmed.tolist()
        np.testing.assert_allclose(rec["observers"][name]["fa_peak"],
                                   plain["observers"][name]["fa_peak"], rtol=1e-12)
        # At constant scales 0.6 the sustained ratio is the rule's over 0.6.
        np.testing.assert_allclose(rec["observers"][name]["constant_same_fit"]["fa_peak"],
                                   np.array(plain["observers"][name]["fa_peak"]) / 0.6, rtol=1e-12)
        # At multiplier 1 the learned rule's step scores are those at the thresholds the
        # detector ran; a campaign run keeps no cell peaks (only training runs need them).
        assert "cell_peaks" not in rec["observers"][name]


def test_cell_peaks_credit_each_persistence_window_to_every_cell_it_touches():
    """Brute force over every window of 3 observable samples, and the no-alarm property.

    With every cell's scale at its peak, the detector's rule (an alarm when
    the ratio exceeds the sample's own cell scale at each of the last 3
    observable samples) never fires, though windows span cell changes.
    """
    from design.validation.campaign import _cell_peaks, _sustained

    rng = np.random.default_rng(21)
    N, p = 4000, 3
    ratio = rng.uniform(0.0, 1.0, size=(N, 1))
    cells = (np.arange(N) // 7 % 5).reshape(-1, 1)  # a cell change every 7 samples
    cells[rng.uniform(size=N) < 0.1] = 5  # and single-sample visits of cell 5
    observable = (rng.uniform(size=(N, 1)) > 0.2)
    r_p = _sustained(np.where(observable, ratio, 0.0), p, observable)
    got = dict(map(tuple, _cell_peaks(r_p, observable, cells, p)[0]))
    seen = np.flatnonzero(observable[:, 0])
    expected: dict[int, float] = {}
    for k in range(p - 1, seen.size):
        window = seen[k - p + 1 : k + 1]
        low = float(ratio[window, 0].min())
        for c in set(cells[window, 0].tolist()):
            expected[c] = max(expected.get(c, -np.inf), low)
    for k in range(min(p - 1, seen.size)):  # the first windows are not full: nothing rises there
        expected[int(cells[seen[k], 0])] = max(expected.get(int(cells[seen[k], 0]), -np.inf), 0.0)
    assert got.keys() == expected.keys()
    for c in got:
        assert got[c] == expected[c]
    scale = np.array([got[c] for c in range(6)])
    over = ratio[seen, 0] > scale[cells[seen, 0]]
    runs = np.convolve(over, np.ones(p), mode="valid")
    assert not (runs >= p).any()
    # The window's minimum alone (credited to its last sample's cell) would not be enough.
    last_only = np.full(6, -np.inf)
    for k in range(p - 1, seen.size):
        c = int(cells[seen[k], 0])
        last_only[c] = max(last_only[c], float(ratio[seen[k - p + 1 : k + 1], 0].min()))
    over = ratio[seen, 0] > last_only[cells[seen, 0]]
    assert (np.convolve(over, np.ones(p), mode="valid") >= p).any()
