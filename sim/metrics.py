"""Detection metrics of one closed-loop run, from its log alone.

Definitions (all times are sample instants):

* An *event* is one fault seen from one joint: a step or ramp overload of
  joint ``j``, or a collision (all joints at once, one event).
* ``detected_s``: first sample in ``[onset, end + recovery)`` at which the
  event's joint is in alarm (any joint, for a collision).
* ``delay_s = detected_s - onset_s``; ``observable_delay_s`` is measured from
  the first sample at or after the onset at which the joint is observable, so
  a fault that starts at standstill is judged from when it could be seen.
* ``isolated``: at detection, every joint in alarm carries a fault (overload
  events), or the incident is classified a collision before the event's
  window closes (collision events; ``classified_s`` says when).
* ``classified_as``: the detector's incident class ``classification_window_s``
  after detection (overloads), or ``collision`` once it says so (collisions).
* A *false alarm* is a rising alarm edge on a joint outside every
  ``[onset, end + recovery)`` window of the faults acting on it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from observers import Incident
from sim.closed_loop import SimResult
from sim.faults import CollisionFault, affected_joints

__all__ = ["EventRecord", "evaluate_monitor"]


@dataclass(frozen=True)
class EventRecord:
    """Outcome of one fault event."""

    joint: int | None  # 1-based; None for a collision
    kind: str
    onset_s: float
    end_s: float
    detected_s: float | None
    delay_s: float | None
    observable_from_s: float | None
    observable_delay_s: float | None
    isolated: bool
    classified_as: str | None
    classified_s: float | None
    load_at_detection_rel: float | None

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return dict(self.__dict__)


def _first(mask: np.ndarray, start: int, stop: int) -> int | None:
    hits = np.flatnonzero(mask[start:stop])
    return int(start + hits[0]) if hits.size else None


def _fault_windows(result: SimResult, recovery_s: float) -> np.ndarray:
    """Boolean (N, n): joint i carries a fault (recovery included) at sample k."""
    t = result.t
    n = result.q.shape[1]
    active = np.zeros((t.size, n), dtype=bool)
    for f in result.scenario.faults:
        window = (t >= f.start_s) & (t < f.end_s + recovery_s)
        for j in affected_joints(f, n):
            active[:, j] |= window
    return active


def _pooled_segment_std(values: np.ndarray, mask: np.ndarray) -> float | None:
    """Standard deviation about each contiguous run's own straight line.

    A linear trend per run is removed first: in a vertical plane the
    gravity-model bias drifts with the configuration during a
    constant-velocity phase, and that drift is not noise.
    """
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    sq, count = 0.0, 0
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        if b - a >= 3:
            seg = values[a:b]
            x = np.arange(seg.size, dtype=float)
            slope, intercept = np.polyfit(x, seg, 1)
            sq += float(np.sum((seg - (slope * x + intercept)) ** 2))
            count += b - a - 2
    return float(np.sqrt(sq / count)) if count else None


def evaluate_monitor(
    result: SimResult,
    monitor: str,
    *,
    recovery_s: float,
    classification_window_s: float = 0.02,
    settle_s: float = 0.3,
) -> dict[str, Any]:
    """Events, false alarms and accuracy figures of one monitor in one run.

    Parameters
    ----------
    result:
        A finished run.
    monitor:
        Name of the monitor in ``result.monitors``.
    recovery_s:
        Time after a fault's end during which its alarms still belong to it.
    classification_window_s:
        The detector's window for grouping alarms into one incident.
    settle_s:
        For the estimate-noise figure: time a joint must have been in a
        constant-velocity phase with an unchanged load before its samples count.

    Returns
    -------
    dict
        ``events``, ``false_alarms``, ``false_alarms_per_joint``,
        ``unobservable_fraction``, ``max_tracking_error_rad``,
        ``rmse_load_Nm``, ``estimate_noise_std_Nm``.
    """
    log = result.monitors[monitor]
    t = result.t
    ts = result.scenario.sample_time_s
    n = result.q.shape[1]
    sig = result.signals
    active = _fault_windows(result, recovery_s)
    recovery_n = int(round(recovery_s / ts))
    window_n = int(round(classification_window_s / ts))
    events: list[EventRecord] = []
    for f in result.scenario.faults:
        onset = int(np.searchsorted(t, f.start_s - 1e-12))
        stop = min(t.size, int(np.searchsorted(t, f.end_s - 1e-12)) + recovery_n)
        collision = isinstance(f, CollisionFault)
        joints = affected_joints(f, n)
        alarm = log.alarm[:, joints].any(axis=1)
        observable = log.observable[:, joints].any(axis=1)
        k_det = _first(alarm, onset, stop)
        k_obs = _first(observable, onset, stop)
        isolated = False
        classified: str | None = None
        k_cls: int | None = None
        load_rel: float | None = None
        if k_det is not None:
            if collision:
                k_cls = _first(log.incident == Incident.COLLISION, k_det, stop)
                isolated = k_cls is not None
                k_look = k_cls if k_cls is not None else min(stop, t.size) - 1
            else:
                isolated = bool(np.all(active[k_det, log.alarm[k_det]]))
                k_look = min(t.size - 1, k_det + window_n)
                j = joints[0]
                nominal = result.scenario.nominal_load_Nm[j]
                if nominal > 0:
                    load_rel = float(sig["tau_L_clean"][k_det, j] / nominal - 1.0)
            classified = Incident(int(log.incident[k_look])).name.lower()
        events.append(
            EventRecord(
                joint=None if collision else joints[0] + 1,
                kind=f.kind,
                onset_s=float(f.start_s),
                end_s=float(f.end_s),
                detected_s=None if k_det is None else float(t[k_det]),
                delay_s=None if k_det is None else float(t[k_det] - f.start_s),
                observable_from_s=None if k_obs is None else float(t[k_obs]),
                observable_delay_s=(
                    None if k_det is None or k_obs is None else float(t[k_det] - t[max(k_obs, onset)])
                ),
                isolated=isolated,
                classified_as=classified,
                classified_s=None if k_cls is None else float(t[k_cls]),
                load_at_detection_rel=load_rel,
            )
        )
    rising = log.alarm & ~np.vstack([np.zeros((1, n), dtype=bool), log.alarm[:-1]])
    false_per_joint = (rising & ~active).sum(axis=0)

    clean = sig["tau_L_clean"]
    collision_mask = np.zeros(t.size, dtype=bool)
    for f in result.scenario.faults:
        if isinstance(f, CollisionFault):
            collision_mask |= (t >= f.start_s) & (t < f.end_s + recovery_s)
    rmse, noise_std = [], []
    settle_n = max(1, int(round(settle_s / ts)))
    for j in range(n):
        ok = log.observable[:, j] & ~collision_mask
        err = log.estimate[ok, j] - clean[ok, j]
        rmse.append(float(np.sqrt(np.mean(err**2))) if err.size else None)
        steady = (np.abs(sig["qdd_d"][:, j]) == 0.0) & (np.diff(clean[:, j], prepend=clean[0, j]) == 0.0)
        steady &= log.observable[:, j] & ~collision_mask
        # Keep only samples preceded by settle_n steady samples.
        run = np.convolve(steady.astype(np.int64), np.ones(settle_n, dtype=np.int64))[: t.size]
        settled = steady & (run >= settle_n)
        noise_std.append(_pooled_segment_std(log.estimate[:, j], settled))
    return {
        "events": [e.as_dict() for e in events],
        "false_alarms": int(false_per_joint.sum()),
        "false_alarms_per_joint": [int(v) for v in false_per_joint],
        "unobservable_fraction": [float(v) for v in (~log.observable).mean(axis=0)],
        "max_tracking_error_rad": [float(v) for v in np.abs(result.tracking_error).max(axis=0)],
        "rmse_load_Nm": rmse,
        "estimate_noise_std_Nm": noise_std,
    }
