r"""A gains file (``gains.json``) verified on load, not trusted.

``loadwatch synthesize`` certifies every cell's gain with the solver's
certificate re-checked in numpy; this module re-checks, with the standard
library and numpy only, what a file can prove about itself before a robot
runs it:

* **types and ranges** of every field (a path to the field, its value and
  what was expected in every message);
* **the partition**: strictly increasing, finite breakpoints; sizes that the
  runtime and the C export can hold;
* **coverage**: every cell of the partition (one for ``structure:
  workspace``, whose gain serves every state) appears exactly once, either
  with a gain (``cells``) or as a cell without one (``uncertified``) -- a
  removed or duplicated cell is refused, not silently run on a neighbour's
  gain or held;
* **stability** of every cell: the spectral radius of its error transition
  ``Phi = A_d - L_d C`` (from the step matrix ``[A_d, B_d, L_d]`` of eq 11's
  discretisation) is below one and equals the radius the file claims, and
  one sample of turning coordinates contracts (``||Phi||_P + r T ||E E^T
  Phi||_P < 1`` in the Lyapunov norm of ``Phi`` scaled by the cell's time
  scale, as the synthesis verified it), with the claimed value reproduced
  (in the Kalman filter's table a gain marked ``failed_verification`` may
  exceed 1: it runs, uncertified, and its claim is still reproduced).

What a file cannot prove -- that its gains are the ones the LMIs gave, that
the model behind them is the robot's -- the spec hash ties to the design
record; the runtime refuses a file designed for another spec on request.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "GAINS_SCHEMA_VERSION",
    "MIN_LOAD_GAIN",
    "MONITOR_NAMES",
    "ArtifactError",
    "GainsCell",
    "VerifiedGains",
    "cell_keys",
    "contraction_with_rate",
    "load_gains",
    "widened_interval",
    "verify_gains",
]

GAINS_SCHEMA_VERSION = 6  # 3: a workspace design's position box, the momentum observer; 4: the Kalman
# table; 5: cells of the empty pattern (every joint in the band); 6: learned threshold scales
MONITOR_NAMES = ("dob", "pi", "momentum", "kalman")  # the monitors a file configures, in order
MIN_LEARNED_SCALE, MAX_LEARNED_SCALE = 1e-3, 1e3  # a learned threshold scale's range
MAX_JOINTS = 12
MAX_BREAKPOINTS = 257  # per axis: 256 intervals
MAX_CELLS = 32767  # observer.c indexes cells with a short
MAX_LOOKUP_ENTRIES = 1 << 22  # observer.c's cell lookup table (8 MiB of shorts)
MAX_GAIN = 1e12  # magnitude of a step-matrix entry
MAX_SAMPLES = 10**7  # persistence and collision window, samples
RADIUS_LIMIT = 1.0 - 1e-9  # as the synthesis verifies
CLAIM_TOLERANCE = 1e-6  # recomputed radius and contraction against the claim
# |F_L| at a cell's top speed at or below which the load has no effect on the
# motion there (eq 8): the synthesis gives such a cell no gain, and a file
# that does would divide the estimate by it.
MIN_LOAD_GAIN = 1e-12
_SHA256 = re.compile(r"[0-9a-f]{64}")


class ArtifactError(ValueError):
    """A gains file that cannot be used, with the reason."""


def load_gains(path: str | Path) -> dict[str, Any]:
    """Read a gains file (JSON) with the standard library (not yet verified)."""
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"),
                          parse_constant=_refuse_constant)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, ValueError, RecursionError) as exc:
        raise ArtifactError(f"{path}: not a readable gains file ({_short(exc)})") from exc
    return data


def _refuse_constant(name: str) -> float:
    raise ValueError(f"{name} is not a number a gains file may hold")


def _short(value: object, limit: int = 80) -> str:
    text = repr(value) if not isinstance(value, BaseException) else str(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


@dataclass(frozen=True)
class GainsCell:
    """One cell with a gain: where it applies and its step matrix ``[A_d, B_d, L_d]``."""

    index: int
    observable: tuple[int, ...]  # 0-based joints outside the band
    config_index: tuple[int, ...]
    speed: tuple[tuple[int, int], ...]  # (sign, interval) per observable joint
    step_matrix: np.ndarray  # (3n, 6n), read-only
    spectral_radius: float
    # False only in a baseline's table: a gain that failed the turning check runs uncertified.
    certified: bool = True

    @property
    def key(self) -> tuple[Any, ...]:
        """Where the cell applies, as the runtime's lookup builds it."""
        return (self.observable, self.config_index, self.speed)


@dataclass(frozen=True)
class VerifiedGains:
    """A gains file's content after :func:`verify_gains` (numbers as tuples)."""

    spec_name: str
    spec_sha256: str
    sample_time_s: float
    n: int
    F_CL: tuple[float, ...]
    F_SCL: tuple[float, ...]
    qs_rad_s: tuple[float, ...]
    schedule_floor_rad_s: tuple[float, ...]
    dob_kd_rad_s: tuple[float, ...]
    momentum_ko_rad_s: tuple[float, ...]
    band_enter_rad_s: tuple[float, ...]
    band_exit_rad_s: tuple[float, ...]
    band_exit_dwell_s: float
    config_breakpoints: tuple[tuple[float, ...], ...]
    speed_breakpoints: tuple[tuple[float, ...], ...]
    hysteresis: float
    structure: str  # "cells" (one gain per cell) or "workspace" (one gain everywhere)
    # A workspace design's joint-position box, (lower, upper) rad per joint (a
    # full turn covers every angle); empty for cells, whose axes cover every angle.
    position_ranges: tuple[tuple[float, float], ...]
    threshold: dict[str, Any]
    release_ratio: float
    persistence_samples: int
    collision_window_samples: int
    envelope_filter_rate_rad_s: float
    cells: tuple[GainsCell, ...]
    uncertified: tuple[tuple[Any, ...], ...]
    # The scheduled Kalman filter (the baseline), over the same partition.
    kalman_cells: tuple[GainsCell, ...] = ()
    kalman_uncertified: tuple[tuple[Any, ...], ...] = ()
    # Learned threshold scales (design.validation.learning): per monitor name,
    # per joint, one scale per threshold cell (observers.detector.ThresholdCells);
    # None when the file has none (the spec's rule runs as it is).
    learned_scales: dict[str, tuple[tuple[float, ...], ...]] | None = None
    # How they were learned (runs, seed, target, confidence, method): what a report shows.
    learned_training: dict[str, Any] | None = None

    def kalman_table(self) -> VerifiedGains:
        """The same file with the Kalman filter's cells in the PI observer's place.

        :class:`~observers.PIObserver` runs it as it runs the PI gains (the
        same step, lookup and hold): the baseline in the runtime's own terms.
        """
        return replace(self, cells=self.kalman_cells, uncertified=self.kalman_uncertified,
                       kalman_cells=(), kalman_uncertified=())

    def runtime_settings(self) -> dict[str, Any]:
        """What the monitors are configured from, apart from the cells and the
        schedule floor: ``observer`` (load gain, DOB and momentum-observer
        bandwidths, band) and
        ``detector``, in the file's layout (to compare with a spec's)."""
        return {
            "observer": {
                "load_gain": {"F_CL": list(self.F_CL), "F_SCL": list(self.F_SCL),
                              "qs_rad_s": list(self.qs_rad_s)},
                "dob_kd_rad_s": list(self.dob_kd_rad_s),
                "momentum_ko_rad_s": list(self.momentum_ko_rad_s),
                "band": {"enter_rad_s": list(self.band_enter_rad_s),
                         "exit_rad_s": list(self.band_exit_rad_s),
                         "exit_dwell_s": self.band_exit_dwell_s},
            },
            "detector": {
                "threshold": self.threshold,
                "release_ratio": self.release_ratio,
                "persistence_samples": self.persistence_samples,
                "collision_window_samples": self.collision_window_samples,
                "envelope_filter_rate_rad_s": self.envelope_filter_rate_rad_s,
            },
        }


class _Reader:
    """Typed access to the file's fields; every refusal names the field."""

    def __init__(self, data: Any) -> None:
        self.data = data

    def fail(self, path: str, value: Any, expected: str) -> ArtifactError:
        return ArtifactError(f"gains file {path}: got {_short(value)}; expected {expected}")

    def get(self, obj: Any, path: str, key: str) -> Any:
        if not isinstance(obj, dict):
            raise self.fail(path, obj, "an object")
        if key not in obj:
            raise ArtifactError(f"gains file {path}.{key}: missing" if path else
                                f"gains file {key}: missing")
        return obj[key]

    def number(self, value: Any, path: str, lo: float = -math.inf, hi: float = math.inf, *,
               lo_open: bool = False, hi_open: bool = False) -> float:
        ok = isinstance(value, (int, float)) and not isinstance(value, bool)
        x = float(value) if ok else math.nan
        ok = ok and math.isfinite(x) and (x > lo if lo_open else x >= lo) and (
            x < hi if hi_open else x <= hi)
        if not ok:
            left = "(" if lo_open else "["
            right = ")" if hi_open else "]"
            raise self.fail(path, value, f"a finite number in {left}{lo:g}, {hi:g}{right}")
        return x

    def integer(self, value: Any, path: str, lo: int, hi: int) -> int:
        if isinstance(value, bool) or not isinstance(value, int) or not lo <= value <= hi:
            raise self.fail(path, value, f"a whole number in [{lo}, {hi}]")
        return value

    def vector(self, value: Any, path: str, n: int, lo: float = -math.inf, hi: float = math.inf, *,
               lo_open: bool = False) -> tuple[float, ...]:
        if not isinstance(value, list) or len(value) != n:
            raise self.fail(path, value, f"a list of {n} numbers")
        return tuple(self.number(v, f"{path}[{i}]", lo, hi, lo_open=lo_open)
                     for i, v in enumerate(value))

    def axis(self, value: Any, path: str, lo: float, hi: float) -> tuple[float, ...]:
        if not isinstance(value, list) or not 2 <= len(value) <= MAX_BREAKPOINTS:
            raise self.fail(path, value, f"a list of 2 to {MAX_BREAKPOINTS} breakpoints")
        bp = tuple(self.number(v, f"{path}[{i}]", lo, hi) for i, v in enumerate(value))
        for i in range(1, len(bp)):
            if not bp[i] > bp[i - 1]:
                raise self.fail(f"{path}[{i}]", bp[i], f"a breakpoint above {bp[i - 1]!r} "
                                "(strictly increasing)")
        return bp


def cell_keys(n: int, config_counts: list[int], speed_counts: list[int]) -> int:
    """Number of cells of a partition: per set of observable joints (the empty one
    too: every joint in the band), every configuration cell times (2 signs x
    intervals) per observable joint."""
    config = math.prod(config_counts)
    total = 0
    for pattern in range(1 << n):
        total += config * math.prod(2 * speed_counts[j] for j in range(n) if pattern >> j & 1)
    return total


def verify_gains(data: Any) -> VerifiedGains:
    """Check a gains file's content and return it parsed (see the module docstring).

    Raises
    ------
    ArtifactError
        On the first problem found, naming the field, its value and what was
        expected.
    """
    r = _Reader(data)
    if not isinstance(data, dict):
        raise r.fail("(top level)", type(data).__name__, "a JSON object")
    version = r.get(data, "", "schema_version")
    if version != GAINS_SCHEMA_VERSION:
        raise ArtifactError(
            f"gains file schema_version: got {_short(version)}; this runtime reads "
            f"{GAINS_SCHEMA_VERSION}: re-run loadwatch synthesize"
        )
    if r.get(data, "", "kind") != "loadwatch.gains":
        raise r.fail("kind", data.get("kind"), "'loadwatch.gains'")
    name = r.get(data, "", "spec_name")
    if not isinstance(name, str) or not name:
        raise r.fail("spec_name", name, "a spec name")
    digest = r.get(data, "", "spec_sha256")
    if not (isinstance(digest, str) and _SHA256.fullmatch(digest)):
        raise r.fail("spec_sha256", digest, "64 lowercase hex digits")
    ts = r.number(r.get(data, "", "sample_time_s"), "sample_time_s", 1e-6, 1.0)
    n = r.integer(r.get(data, "", "n_joints"), "n_joints", 1, MAX_JOINTS)

    obs = r.get(data, "", "observer")
    lg = r.get(obs, "observer", "load_gain")
    F_CL = r.vector(r.get(lg, "observer.load_gain", "F_CL"), "observer.load_gain.F_CL", n, 0.0)
    F_SCL = r.vector(r.get(lg, "observer.load_gain", "F_SCL"), "observer.load_gain.F_SCL", n, 0.0)
    qs = r.vector(r.get(lg, "observer.load_gain", "qs_rad_s"), "observer.load_gain.qs_rad_s", n,
                  1e-6)
    floor = r.vector(r.get(obs, "observer", "schedule_floor_rad_s"),
                     "observer.schedule_floor_rad_s", n, 0.0, lo_open=True)
    kd = r.vector(r.get(obs, "observer", "dob_kd_rad_s"), "observer.dob_kd_rad_s", n, 0.0,
                  lo_open=True)
    ko = r.vector(r.get(obs, "observer", "momentum_ko_rad_s"), "observer.momentum_ko_rad_s", n,
                  0.0, 1e5, lo_open=True)  # the spec's range
    band = r.get(obs, "observer", "band")
    enter = r.vector(r.get(band, "observer.band", "enter_rad_s"), "observer.band.enter_rad_s", n,
                     0.0)
    exit_ = r.vector(r.get(band, "observer.band", "exit_rad_s"), "observer.band.exit_rad_s", n,
                     0.0)
    for j in range(n):
        if not exit_[j] > enter[j]:
            raise r.fail(f"observer.band.exit_rad_s[{j}]", exit_[j],
                         f"a speed above enter_rad_s[{j}] = {enter[j]!r}")
    dwell = r.number(r.get(band, "observer.band", "exit_dwell_s"), "observer.band.exit_dwell_s",
                     0.0, 10.0)

    part = r.get(data, "", "partition")
    structure = part.get("structure", "cells") if isinstance(part, dict) else "cells"
    if structure not in ("cells", "workspace"):
        raise r.fail("partition.structure", structure, "'cells' or 'workspace'")
    workspace = structure == "workspace"
    config_axes = r.get(part, "partition", "configuration")
    speed_axes = r.get(part, "partition", "speed")
    config_count = 0 if workspace else n - 1
    if not isinstance(config_axes, list) or len(config_axes) != config_count:
        raise r.fail("partition.configuration", config_axes,
                     "an empty list (structure: workspace)" if workspace
                     else f"a list of {n - 1} axes (joints 2..n)")
    if not isinstance(speed_axes, list) or len(speed_axes) != n:
        raise r.fail("partition.speed", speed_axes, f"a list of {n} axes")
    config_bp, speed_bp = [], []
    for a, axis in enumerate(config_axes):
        path = f"partition.configuration[{a}]"
        if r.get(axis, path, "joint") != a + 2:
            raise r.fail(f"{path}.joint", axis.get("joint"), str(a + 2))
        # Wrapped angles: [-pi, pi], with room for breakpoints written rounded.
        config_bp.append(r.axis(r.get(axis, path, "breakpoints_rad"), f"{path}.breakpoints_rad",
                                -math.pi - 1e-6, math.pi + 1e-6))
    for j, axis in enumerate(speed_axes):
        path = f"partition.speed[{j}]"
        if r.get(axis, path, "joint") != j + 1:
            raise r.fail(f"{path}.joint", axis.get("joint"), str(j + 1))
        speed_bp.append(r.axis(r.get(axis, path, "breakpoints_rad_s"), f"{path}.breakpoints_rad_s",
                               0.0, 1e4))
        if workspace and len(speed_bp[-1]) != 2:
            raise r.fail(f"{path}.breakpoints_rad_s", list(speed_bp[-1]),
                         "two speeds, [band enter, top] (structure: workspace)")
    hysteresis = r.number(r.get(part, "partition", "hysteresis"), "partition.hysteresis", 0.0, 0.5,
                          hi_open=True)
    position_ranges = _position_ranges(r, part, n) if workspace else ()
    config_counts = [len(bp) - 1 for bp in config_bp]
    speed_counts = [len(bp) - 1 for bp in speed_bp]
    # observer.c's cell lookup table (a workspace design needs none).
    lookup = 1 if workspace else (1 << n) * math.prod(config_counts) * math.prod(
        2 * m + 1 for m in speed_counts)
    if lookup > MAX_LOOKUP_ENTRIES:
        raise r.fail("partition", f"{lookup} lookup entries",
                     f"at most {MAX_LOOKUP_ENTRIES} (fewer breakpoints)")
    # A workspace design has one cell, for every pattern of observable joints and sign.
    expected_cells = 1 if workspace else cell_keys(n, config_counts, speed_counts)

    det = r.get(data, "", "detector")
    thr = r.get(det, "detector", "threshold")
    kind = r.get(thr, "detector.threshold", "kind")
    if kind == "constant":
        threshold = {"kind": "constant", "tau_Lmax_Nm": list(r.vector(
            r.get(thr, "detector.threshold", "tau_Lmax_Nm"), "detector.threshold.tau_Lmax_Nm", n,
            0.0, 1e6, lo_open=True))}
    elif kind == "envelope":
        bounds = r.get(thr, "detector.threshold", "bounds")
        threshold = {
            "kind": "envelope",
            "base_Nm": list(r.vector(r.get(thr, "detector.threshold", "base_Nm"),
                                     "detector.threshold.base_Nm", n, 0.0, 1e6, lo_open=True)),
            "bounds": {k: r.number(r.get(bounds, "detector.threshold.bounds", k),
                                   f"detector.threshold.bounds.{k}", 0.0, 0.5, hi_open=True)
                       for k in ("inertia", "mass", "friction", "load_friction")},
        }
    else:
        raise r.fail("detector.threshold.kind", kind, "'constant' or 'envelope'")
    release = r.number(r.get(det, "detector", "release_ratio"), "detector.release_ratio", 0.0, 1.0,
                       lo_open=True)
    persistence = r.integer(r.get(det, "detector", "persistence_samples"),
                            "detector.persistence_samples", 1, MAX_SAMPLES)
    window = r.integer(r.get(det, "detector", "collision_window_samples"),
                       "detector.collision_window_samples", 0, MAX_SAMPLES)
    rate = r.number(r.get(det, "detector", "envelope_filter_rate_rad_s"),
                    "detector.envelope_filter_rate_rad_s", 0.0, 1e7, lo_open=True)

    def load_gain_at_top(j: int, interval: int) -> float:
        """|F_L,j| (eq 8) at the highest speed the runtime keeps joint ``j``'s
        speed interval for: its smallest there, since it falls with the speed."""
        _, top = widened_interval(speed_bp[j][interval], speed_bp[j][interval + 1],
                                  0.0 if workspace else hysteresis)
        return F_CL[j] + F_SCL[j] * math.exp(-top / qs[j])

    cells, uncertified = _cell_table(r, data, "", n, ts, workspace, config_counts,
                                     speed_counts, expected_cells, load_gain_at_top,
                                     baseline=False)
    kalman = r.get(data, "", "kalman")
    if not isinstance(kalman, dict):
        raise r.fail("kalman", type(kalman).__name__, "an object (the scheduled Kalman filter)")
    kalman_cells, kalman_uncertified = _cell_table(r, kalman, "kalman.", n, ts, workspace,
                                                   config_counts, speed_counts, expected_cells,
                                                   load_gain_at_top, baseline=True)
    learned_scales, learned_training = _learned_thresholds(r, data, n, config_bp, speed_bp)
    return VerifiedGains(
        learned_scales=learned_scales, learned_training=learned_training,
        spec_name=name, spec_sha256=digest, sample_time_s=ts, n=n, F_CL=F_CL, F_SCL=F_SCL,
        qs_rad_s=qs, schedule_floor_rad_s=floor, dob_kd_rad_s=kd, momentum_ko_rad_s=ko,
        band_enter_rad_s=enter,
        band_exit_rad_s=exit_, band_exit_dwell_s=dwell, config_breakpoints=tuple(config_bp),
        speed_breakpoints=tuple(speed_bp), hysteresis=hysteresis, structure=structure,
        position_ranges=position_ranges, threshold=threshold,
        release_ratio=release, persistence_samples=persistence, collision_window_samples=window,
        envelope_filter_rate_rad_s=rate, cells=cells, uncertified=uncertified,
        kalman_cells=kalman_cells, kalman_uncertified=kalman_uncertified,
    )


def _learned_thresholds(r: _Reader, data: dict[str, Any], n: int, config_bp: list[Any],
                        speed_bp: list[Any]) -> tuple[Any, Any]:
    """The file's ``learned_thresholds``: ``null``, or training facts and scales per monitor.

    Every monitor the file configures has, per joint, one scale per threshold
    cell of :class:`observers.detector.ThresholdCells` over the file's
    partition, each finite in [MIN_LEARNED_SCALE, MAX_LEARNED_SCALE].
    """
    section = r.get(data, "", "learned_thresholds")
    if section is None:
        return None, None
    training = r.get(section, "learned_thresholds", "training")
    if not isinstance(training, dict):
        raise r.fail("learned_thresholds.training", training, "an object")
    facts = {
        "runs": r.integer(r.get(training, "learned_thresholds.training", "runs"),
                          "learned_thresholds.training.runs", 20, 10**5),
        "seed": r.integer(r.get(training, "learned_thresholds.training", "seed"),
                          "learned_thresholds.training.seed", 0, 2**63 - 1),
        "false_alarm_target": r.number(
            r.get(training, "learned_thresholds.training", "false_alarm_target"),
            "learned_thresholds.training.false_alarm_target", 0.0, 1.0, lo_open=True,
            hi_open=True),
        "confidence": r.number(r.get(training, "learned_thresholds.training", "confidence"),
                               "learned_thresholds.training.confidence", 0.5, 1.0, hi_open=True),
    }
    scales = r.get(section, "learned_thresholds", "scales")
    if not isinstance(scales, dict) or sorted(scales) != sorted(MONITOR_NAMES):
        raise r.fail("learned_thresholds.scales", sorted(scales) if isinstance(scales, dict)
                     else scales, f"an object with the monitors {list(MONITOR_NAMES)}")
    config_cells = math.prod(len(bp) - 1 for bp in config_bp)
    out: dict[str, tuple[tuple[float, ...], ...]] = {}
    for name in MONITOR_NAMES:
        path = f"learned_thresholds.scales.{name}"
        rows = scales[name]
        if not isinstance(rows, list) or len(rows) != n:
            raise r.fail(path, rows, f"a list of {n} joints' scales")
        out[name] = tuple(
            r.vector(row, f"{path}[{j}]", config_cells * 2 * (len(speed_bp[j]) - 1),
                     MIN_LEARNED_SCALE, MAX_LEARNED_SCALE)
            for j, row in enumerate(rows))
    return out, facts


def widened_interval(lo: float, hi: float, hysteresis: float) -> tuple[float, float]:
    """``[lo, hi]`` widened on both sides by ``hysteresis`` times its width: the
    bounds within which the runtime's lookup keeps an interval once in it
    (``observers.pi``), and so the box a cell's certificate must cover."""
    margin = hysteresis * (hi - lo)
    return lo - margin, hi + margin


def _cell_table(r: _Reader, table: dict[str, Any], prefix: str, n: int, ts: float,
                workspace: bool, config_counts: list[int], speed_counts: list[int],
                expected_cells: int, load_gain_at_top: Callable[[int, int], float], *,
                baseline: bool
                ) -> tuple[tuple[GainsCell, ...], tuple[tuple[Any, ...], ...]]:
    """A table's ``cells`` (with gains) and ``uncertified`` cells, each checked.

    A cell with a gain must let every observable joint's load act on the
    motion: ``|F_L|`` above :data:`MIN_LOAD_GAIN` (eq 8) at the highest speed
    the runtime keeps the cell for (:func:`widened_interval`), as the
    synthesis requires before it solves a cell.  Without that
    the estimate is a torque divided by almost nothing.

    In the PI observer's table (``baseline`` False) every gain is certified:
    its status is ``verified`` and one sample of turning coordinates
    contracts.  A baseline's table (the scheduled Kalman filter) may also
    hold gains that failed that check (status ``failed_verification``): they
    run, uncertified (``GainsCell.certified`` False); every gain, certified
    or not, has a stable error transition and the margins it claims.
    """
    records = r.get(table, prefix[:-1], "cells")
    if not isinstance(records, list) or len(records) > MAX_CELLS:
        raise r.fail(f"{prefix}cells", type(records).__name__ if not isinstance(records, list)
                     else f"{len(records)} cells", f"a list of at most {MAX_CELLS} cells")
    uncertified_records = r.get(table, prefix[:-1], "uncertified")
    if not isinstance(uncertified_records, list) or len(uncertified_records) > expected_cells:
        raise r.fail(f"{prefix}uncertified", type(uncertified_records).__name__, "a list of cells")
    seen: dict[tuple[Any, ...], str] = {}
    indices: set[int] = set()
    cells = []
    C = np.hstack([np.eye(2 * n), np.zeros((2 * n, n))])
    for c, rec in enumerate(records):
        path = f"{prefix}cells[{c}]"
        key = _cell_key(r, rec, path, n, config_counts, speed_counts)
        if workspace and key != (tuple(range(n)), (), ((1, 0),) * n):
            raise r.fail(path, _key_text(key), "the one cell of a workspace design: every joint "
                         "observable, sign +, interval 0")
        if key in seen:
            raise r.fail(f"{path}", _key_text(key), f"a cell not already given by {seen[key]}")
        seen[key] = path
        index = r.integer(r.get(rec, path, "index"), f"{path}.index", 0, 10**9)
        if index in indices:
            raise r.fail(f"{path}.index", index, "an index no other cell has")
        indices.add(index)
        for k, (j, (_, interval)) in enumerate(zip(key[0], key[2], strict=True)):
            gain = load_gain_at_top(j, interval)
            if not gain > MIN_LOAD_GAIN:
                raise r.fail(f"{path}.speed[{k}]", _key_text(key),
                             f"a cell where joint {j + 1}'s load acts on its motion: |F_L| at "
                             f"the cell's top speed (with the lookup hysteresis) above "
                             f"{MIN_LOAD_GAIN:g} (eq 8), not {gain:.3g} (observer.load_gain)")
        status = r.get(rec, path, "status")
        certified = status == "verified"
        if not certified and not (baseline and status == "failed_verification"):
            raise r.fail(f"{path}.status", status,
                         "'verified' or 'failed_verification' (a baseline's gain)" if baseline
                         else "'verified' (only certified gains are exported)")
        G = _step_matrix(r, r.get(rec, path, "step_matrix"), f"{path}.step_matrix", n)
        Phi = G[:, : 3 * n] - G[:, 4 * n :] @ C
        radius = float(np.max(np.abs(np.linalg.eigvals(Phi))))
        margins = r.get(rec, path, "margins")
        claimed = r.number(r.get(margins, f"{path}.margins", "spectral_radius"),
                           f"{path}.margins.spectral_radius", 0.0, RADIUS_LIMIT, hi_open=True)
        if not radius < RADIUS_LIMIT:
            raise r.fail(f"{path}.step_matrix", f"spectral radius {radius:.6f}",
                         "a stable error transition A_d - L_d C (radius < 1)")
        if abs(radius - claimed) > CLAIM_TOLERANCE:
            raise r.fail(f"{path}.margins.spectral_radius", claimed,
                         f"the radius of its step matrix, {radius:.9f}")
        claimed_c = r.number(r.get(margins, f"{path}.margins", "contraction_with_rate"),
                             f"{path}.margins.contraction_with_rate", 0.0,
                             1.0 if certified else 1e9, hi_open=certified)
        w0 = r.number(r.get(rec, path, "time_scale_rad_s"), f"{path}.time_scale_rad_s", 0.0, 1e7,
                      lo_open=True)
        rate_bound = r.number(r.get(rec, path, "rate_bound_1_s"), f"{path}.rate_bound_1_s", 0.0,
                              1e9)
        contraction = contraction_with_rate(Phi, radius, w0, rate_bound, ts, n)
        if (certified and not contraction < 1.0) or not abs(contraction - claimed_c) <= (
                CLAIM_TOLERANCE * max(1.0, claimed_c)):
            raise r.fail(f"{path}.margins.contraction_with_rate", claimed_c,
                         f"the contraction of its step matrix, {contraction:.9f}"
                         + (" (< 1)" if certified else ""))
        G.setflags(write=False)
        cells.append(GainsCell(index, key[0], key[1], key[2], G, radius, certified))
    uncertified = []
    for c, rec in enumerate(uncertified_records):
        path = f"{prefix}uncertified[{c}]"
        key = _cell_key(r, rec, path, n, config_counts, speed_counts)
        if key in seen:
            raise r.fail(path, _key_text(key), f"a cell not already given by {seen[key]}")
        seen[key] = path
        uncertified.append(key)
    if len(seen) != expected_cells:
        raise r.fail(f"{prefix}cells + uncertified", f"{len(seen)} cells",
                     f"every one of the partition's {expected_cells} cells exactly once "
                     "(a cell was removed)")
    return tuple(cells), tuple(uncertified)


def _position_ranges(r: _Reader, part: Any, n: int) -> tuple[tuple[float, float], ...]:
    """``partition.positions_rad`` of a workspace design: ``n`` pairs ``[lower, upper]``
    with ``0 < upper - lower <= 2 pi`` (a full turn: every angle)."""
    path = "partition.positions_rad"
    ranges = r.get(part, "partition", "positions_rad")
    if not isinstance(ranges, list) or len(ranges) != n:
        raise r.fail(path, ranges, f"a list of {n} [lower, upper] pairs (rad)")
    out = []
    for j, pair in enumerate(ranges):
        if not isinstance(pair, list) or len(pair) != 2:
            raise r.fail(f"{path}[{j}]", pair, "a pair [lower, upper] (rad)")
        lo = r.number(pair[0], f"{path}[{j}][0]", -1e3, 1e3)
        hi = r.number(pair[1], f"{path}[{j}][1]", -1e3, 1e3)
        if not 0.0 < hi - lo <= 2 * math.pi + 1e-9:
            raise r.fail(f"{path}[{j}]", pair, "lower < upper, at most a full turn (2 pi) apart")
        out.append((lo, hi))
    return tuple(out)


def _cell_key(r: _Reader, rec: Any, path: str, n: int, config_counts: list[int],
              speed_counts: list[int]) -> tuple[Any, ...]:
    """(observable joints 0-based, configuration intervals, (sign, interval) per joint)."""
    if not isinstance(rec, dict):
        raise r.fail(path, type(rec).__name__, "an object")
    obs = r.get(rec, path, "observable")
    if (not isinstance(obs, list) or len(obs) > n
            or not all(isinstance(j, int) and not isinstance(j, bool) and 1 <= j <= n for j in obs)
            or obs != sorted(set(obs))):
        raise r.fail(f"{path}.observable", obs, f"increasing joint numbers in 1..{n} (none: every "
                     "joint in the band)")
    config = r.get(rec, path, "config_index")
    if not isinstance(config, list) or len(config) != len(config_counts):
        raise r.fail(f"{path}.config_index", config,
                     f"a list of {len(config_counts)} interval indices")
    config_key = tuple(r.integer(i, f"{path}.config_index[{a}]", 0, config_counts[a] - 1)
                       for a, i in enumerate(config))
    speed = r.get(rec, path, "speed")
    if not isinstance(speed, list) or len(speed) != len(obs):
        raise r.fail(f"{path}.speed", speed, f"one entry per observable joint ({len(obs)})")
    speed_key = []
    for k, (j, entry) in enumerate(zip(obs, speed, strict=True)):
        p = f"{path}.speed[{k}]"
        if r.get(entry, p, "joint") != j:
            raise r.fail(f"{p}.joint", entry.get("joint"), str(j))
        sign = r.get(entry, p, "sign")
        if sign not in (1, -1) or isinstance(sign, bool):
            raise r.fail(f"{p}.sign", sign, "1 or -1")
        speed_key.append((int(sign), r.integer(r.get(entry, p, "index"), f"{p}.index", 0,
                                               speed_counts[j - 1] - 1)))
    return (tuple(j - 1 for j in obs), config_key, tuple(speed_key))


def _key_text(key: tuple[Any, ...]) -> str:
    obs, config, speed = key
    joints = "".join(str(j + 1) for j in obs)
    cfg = " ".join(f"q{a + 2}[{i}]" for a, i in enumerate(config))
    sp = " ".join(f"v{j + 1}{'+' if s > 0 else '-'}[{i}]" for j, (s, i) in zip(obs, speed,
                                                                               strict=True))
    return " ".join(t for t in (f"J{joints}", cfg, sp) if t)


def _step_matrix(r: _Reader, value: Any, path: str, n: int) -> np.ndarray:
    rows, cols = 3 * n, 6 * n
    if not isinstance(value, list) or len(value) != rows:
        raise r.fail(path, f"{len(value) if isinstance(value, list) else type(value).__name__} rows",
                     f"{rows} rows of {cols} numbers")
    for i, row in enumerate(value):
        if not isinstance(row, list) or len(row) != cols:
            raise r.fail(f"{path}[{i}]", row if not isinstance(row, list) else f"{len(row)} entries",
                         f"{cols} numbers")
        for k, x in enumerate(row):
            if isinstance(x, bool) or not isinstance(x, (int, float)) or not abs(x) <= MAX_GAIN:
                raise r.fail(f"{path}[{i}][{k}]", x, f"a finite number of magnitude <= {MAX_GAIN:g}")
    return np.array(value, dtype=float)


def contraction_with_rate(Phi: np.ndarray, radius: float, w0: float, rate_bound: float,
                          ts: float, n: int) -> float:
    """``||Phi_s||_P + r T ||E E^T Phi_s||_P`` as the synthesis verifies it.

    One sample of the error transition ``Phi`` (eq 11 discretised) with the
    torque coordinates turning at ``rate_bound`` (1/s) must contract in the
    Lyapunov norm of ``Phi`` itself (``design.synthesis.verify``).

    ``Phi_s`` is ``Phi`` in states scaled by ``(1, w0, w0^2)`` per joint;
    ``P`` solves ``G^T P G - P = -I`` for ``G = Phi_s / ((1 + radius) / 2)``
    (here by its Kronecker form, numpy only).
    """
    D = np.concatenate([np.ones(n), np.full(n, w0), np.full(n, w0**2)])
    Phi_s = Phi * D[None, :] / D[:, None]
    G = Phi_s / (0.5 * (1.0 + radius))
    m = G.shape[0]
    kron = np.kron(G.T, G.T)
    P = np.linalg.solve(np.eye(m * m) - kron, np.eye(m).reshape(-1)).reshape(m, m)
    P = 0.5 * (P + P.T)
    w, V = np.linalg.eigh(P)
    if not w.min() > 0.0:
        return math.inf
    root = (V * np.sqrt(w)) @ V.T
    inv_root = (V / np.sqrt(w)) @ V.T
    E = np.zeros((m, m))
    E[2 * n :, 2 * n :] = np.eye(n)

    def p_norm(M: np.ndarray) -> float:
        return float(np.linalg.norm(root @ M @ inv_root, 2))

    return p_norm(Phi_s) + rate_bound * ts * p_norm(E @ Phi_s)
