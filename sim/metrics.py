"""Detection metrics of one closed-loop run, from its log alone.

Definitions (all times are sample instants; a joint's *alarm* is the
detector's eq 10 decision with persistence and hysteresis):

* An *event* is one fault seen from one joint: a step or ramp overload of
  joint ``j``, or a collision (all joints at once, one event).
* ``detectable_from_s`` (overloads): the first observable sample at or after
  the onset at which the true load reaches the threshold the detector uses at
  that sample (``tau_L >= tau_Lmax``, eq 10).  ``None`` if it never does.
  Collisions: the same with the force's apparent load ``-(J^T f)_i / F_L,i``
  on any joint, when the caller gives it (``None`` otherwise); and
  ``distinguishable``: whether a joint-space observer can tell the collision
  from an overload at all -- two joints over the threshold at the same
  sample, or one driven below ``-threshold`` -- during the contact.
* The *reference instant* an event is judged from: its onset for a step or a
  collision (the fault is there in full), ``detectable_from_s`` for a ramp
  (its load grows: an alarm while it is still below the threshold is noise,
  not a detection).
* ``detected_s``: the first sample in ``[reference, end + recovery)`` at which
  an alarm *rises* on the event's joint (any joint, for a collision), or --
  for a collision -- at which the detector's incident class *changes* to a
  collision while an alarm is up (a collision during an overload).  An alarm that was
  already up before the reference instant is not a detection.
* ``status``: ``detected``; ``masked`` (not detected, and the event's joint was
  already in alarm just before the reference instant -- a false alarm in
  progress, an earlier fault: counted apart); ``below_threshold`` (not
  detected, and the true -- or apparent -- load never reached the threshold
  at any sample: by the threshold's own definition there was no overload to
  see); ``missed`` otherwise (a load over the threshold that the band hid
  throughout is missed, not excused).
* Delays, side by side: ``delay_from_onset_s = detected_s - onset_s``;
  ``delay_from_observable_s`` from the first sample at or after the reference
  instant at which the joint is observable (a fault that starts at standstill
  is judged from when it could be seen); ``delay_from_detectable_s`` from
  ``detectable_from_s`` (negative when a step's alarm came before its load
  reached the threshold).  A delay is 0 only when the alarm rose in that sample.
* ``isolated``: at detection, every joint in alarm carries a fault (overload
  events), or the incident is classified a collision before the event's
  window closes (collision events; ``classified_s`` says when).
* The incident's class as the detector gave it while the incident was active
  (from detection -- for a masked event, from the start of the incident in
  progress -- until the detector's incident ends): ``first_class`` and ``final_class`` with the
  times they were first given.
* A *false alarm* is a rising alarm edge on a joint outside every
  ``[reference, end + recovery)`` window of the faults acting on it -- an
  alarm on a ramp before its load is detectable is one.  Each is listed with
  the true load at that sample relative to the threshold and to nominal.
* Estimate noise and bias over settled constant-velocity samples (see
  :func:`evaluate_monitor`): noise is the residual about a centred moving
  average of ``noise_window_s``; bias is that moving average minus the true
  load.
* A run has *diverged* from the first sample at which the simulated plant's
  state (q, q') is not finite or exceeds :data:`observers.SAMPLE_LIMIT`, or a
  monitor rejected the sample it was handed (a torque or a model term the
  loop produced out of range; :func:`diverged_at`): from there the monitors
  drop their samples and hold their last decisions, so none of the run's
  scores says anything about a detector.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from observers import SAMPLE_LIMIT, Incident
from sim.closed_loop import SimResult
from sim.faults import CollisionFault, Fault, RampFault, affected_joints

__all__ = ["EventRecord", "EventStatus", "diverged_at", "estimate_accuracy", "evaluate_monitor",
           "event_window", "moving_average_split"]


class EventStatus:
    """What became of an event (string values, as written to the records)."""

    DETECTED = "detected"
    MASKED = "masked"
    BELOW_THRESHOLD = "below_threshold"
    MISSED = "missed"


@dataclass(frozen=True)
class EventRecord:
    """Outcome of one fault event (see the module docstring for each field)."""

    joint: int | None  # 1-based; None for a collision
    kind: str
    onset_s: float
    end_s: float
    status: str
    reference_s: float | None
    alarm_before_reference: bool
    detected_s: float | None
    observable_from_s: float | None
    detectable_from_s: float | None
    distinguishable: bool | None
    delay_from_onset_s: float | None
    delay_from_observable_s: float | None
    delay_from_detectable_s: float | None
    isolated: bool
    classified_s: float | None
    first_class: str | None
    first_class_s: float | None
    final_class: str | None
    final_class_s: float | None
    incident_end_s: float | None
    load_at_detection_rel: float | None

    def as_dict(self) -> dict[str, Any]:
        """JSON-ready form."""
        return dict(self.__dict__)


def diverged_at(result: SimResult) -> float | None:
    """The instant (s) the simulated closed loop diverged, ``None`` if it never did.

    Diverged: the plant's state (the true ``q`` and ``q'`` of eq 1) is not
    finite or a magnitude exceeds :data:`observers.SAMPLE_LIMIT`, the largest
    value a monitor accepts; or a monitor rejected its sample (the loop's
    torques or model terms, which the monitors also read, usually leave the
    range first).  A simulated sample comes from the model, so a rejected
    one means the loop broke, not a hostile input.  From there the monitors
    hold their last decisions, and what the run raised or did not says
    nothing of a detector.
    """
    state = np.concatenate([result.q, result.qd], axis=1)
    with np.errstate(invalid="ignore"):
        bad = ~(np.abs(state) <= SAMPLE_LIMIT).all(axis=1)  # NaN compares False: bad
    for log in result.monitors.values():
        if log.rejected is not None:
            bad = bad | log.rejected
    k = np.flatnonzero(bad)
    return float(result.t[k[0]]) if k.size else None


def _first(mask: np.ndarray, start: int, stop: int) -> int | None:
    hits = np.flatnonzero(mask[start:stop])
    return int(start + hits[0]) if hits.size else None


def _previous(values: np.ndarray) -> np.ndarray:
    """``values`` shifted one sample later (the first row all false / zero)."""
    out = np.zeros_like(values)
    out[1:] = values[:-1]
    return out


def _detectable(fault: Fault, result: SimResult, monitor: str, onset: int, stop: int,
                contact: np.ndarray | None) -> tuple[int | None, bool | None, bool | None]:
    """When the fault became detectable, whether its load ever reached the threshold, and more.

    Returns ``(k, reaches, distinguishable)``: ``k`` the first observable
    sample in ``[onset, stop)`` with the true load at or over the threshold
    the detector uses there; ``reaches`` whether the load reached it at any
    sample, observable or not (a load the band hid is an overload all the
    same); for a collision, whose load is the apparent one ``contact``
    (``None``: not known, and neither are the answers), ``distinguishable``:
    whether a joint-space observer can tell it from an overload -- two joints
    over the threshold at the same sample, or one driven below
    ``-threshold`` (a torque no load can make).
    """
    log = result.monitors[monitor]
    limit = log.limit[onset:stop]
    observable = log.observable[onset:stop]
    if isinstance(fault, CollisionFault):
        if contact is None:
            return None, None, None
        value = np.where(np.isfinite(contact[onset:stop]), contact[onset:stop], 0.0)
        over = np.abs(value) >= limit
        hits = np.flatnonzero((over & observable).any(axis=1))
        simultaneous = bool((over.sum(axis=1) >= 2).any())
        driving = bool((value <= -limit).any())
        return ((onset + int(hits[0]) if hits.size else None), bool(over.any()),
                simultaneous or driving)
    j = fault.joint - 1
    reach = result.signals["tau_L_clean"][onset:stop, j] >= limit[:, j]
    hits = np.flatnonzero(reach & observable[:, j])
    return (onset + int(hits[0]) if hits.size else None), bool(reach.any()), None


def _class_span(incident: np.ndarray, start: int, t: np.ndarray) -> dict[str, Any]:
    """First and final class of the incident active from ``start`` until it ends."""
    labels = incident[start:]
    ends = np.flatnonzero(labels == Incident.NONE)
    span = labels[: ends[0]] if ends.size else labels
    out: dict[str, Any] = {"first_class": None, "first_class_s": None, "final_class": None,
                           "final_class_s": None,
                           "incident_end_s": float(t[start + ends[0]]) if ends.size else None}
    if span.size == 0:
        return out
    final = int(span[-1])
    # The final label's last stretch: where it was given and not changed again.
    changes = np.flatnonzero(span != final)
    k_final = start + (int(changes[-1]) + 1 if changes.size else 0)
    out.update(first_class=Incident(int(span[0])).name.lower(), first_class_s=float(t[start]),
               final_class=Incident(final).name.lower(), final_class_s=float(t[k_final]))
    return out


def moving_average_split(values: np.ndarray, mask: np.ndarray, window: int
                         ) -> tuple[np.ndarray, np.ndarray]:
    """High-pass residuals and low-pass values of ``values`` on the runs of ``mask``.

    In each contiguous run of ``mask``, the centred moving average of
    ``window`` samples (odd) is taken where the whole window lies inside the
    run; those samples give ``values - average`` (the noise) and ``average``
    (the smooth part).  A centred window passes a straight line unchanged, so
    a linear drift does not enter the residual.

    Returns
    -------
    (residual, smooth)
        Both over the same samples, in time order.
    """
    half = window // 2
    edges = np.flatnonzero(np.diff(np.concatenate([[0], mask.astype(np.int8), [0]])))
    residual, smooth = [], []
    for a, b in zip(edges[::2], edges[1::2], strict=True):
        seg = values[a:b]
        if seg.size < 2 * half + 1:
            continue
        c = np.concatenate([[0.0], np.cumsum(seg)])
        avg = (c[2 * half + 1:] - c[: seg.size - 2 * half]) / (2 * half + 1)
        residual.append(seg[half: seg.size - half] - avg)
        smooth.append(avg)
    if not residual:
        return np.empty(0), np.empty(0)
    return np.concatenate(residual), np.concatenate(smooth)


def event_window(fault: Fault, t: np.ndarray, sample_time_s: float,
                 recovery_s: float) -> tuple[int, int]:
    """Samples ``[onset, stop)`` that belong to ``fault``: from its onset to its end plus ``recovery_s``."""
    onset = int(np.searchsorted(t, fault.start_s - 1e-12))
    stop = min(t.size, int(np.searchsorted(t, fault.end_s - 1e-12)) + int(round(recovery_s / sample_time_s)))
    return onset, stop


def _reference(fault: Fault, onset: int, k_detectable: int | None) -> int | None:
    return k_detectable if isinstance(fault, RampFault) else onset


def evaluate_monitor(
    result: SimResult,
    monitor: str,
    *,
    recovery_s: float,
    settle_s: float = 0.3,
    noise_window_s: float = 0.2,
    contact_load: np.ndarray | None = None,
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
    settle_s:
        For the noise and bias figures: time a joint must have been in a
        constant-velocity phase with an unchanged load before its samples count.
    noise_window_s:
        Width of the centred moving average that splits the estimate error
        into noise (above it) and bias or drift (below it).
    contact_load:
        The apparent joint load of the collision forces, ``(N, n)`` Nm (see
        ``design.assembly.contact``); without it a collision's
        ``detectable_from_s`` and ``distinguishable`` are ``None``.

    Returns
    -------
    dict
        ``events``, ``false_alarms``, ``false_alarms_per_joint``,
        ``false_alarm_list``, ``unobservable_fraction``,
        ``uncertified_fraction``, ``max_tracking_error_rad``,
        ``rmse_load_Nm``, ``estimate_noise_std_Nm``, ``estimate_bias_rms_Nm``,
        ``estimate_bias_max_Nm``, ``noise_window_s``.
    """
    log = result.monitors[monitor]
    t = result.t
    ts = result.scenario.sample_time_s
    n = result.q.shape[1]
    sig = result.signals
    clean = sig["tau_L_clean"]
    nominal = np.asarray(result.scenario.nominal_load_Nm, dtype=float)
    alarm = log.alarm
    rising = alarm & ~_previous(alarm)
    incident = log.incident.astype(np.int64)
    class_change = incident != _previous(incident)
    # Where alarms belong to a fault: [reference, end + recovery) per joint.
    active = np.zeros((t.size, n), dtype=bool)
    early = np.zeros((t.size, n), dtype=bool)  # a ramp's joint before its load is detectable
    events: list[EventRecord] = []
    for f in result.scenario.faults:
        onset, stop = event_window(f, t, ts, recovery_s)
        collision = isinstance(f, CollisionFault)
        joints = list(affected_joints(f, n))
        k_detectable, reaches, distinguishable = _detectable(f, result, monitor, onset, stop,
                                                             contact_load)
        k_ref = _reference(f, onset, k_detectable)
        if k_ref is not None:
            active[k_ref:stop, joints] = True
        if isinstance(f, RampFault):
            early[onset:stop if k_ref is None else k_ref, joints] = True
        if k_ref is None:
            k_det = k_obs = None
            pre_alarm = False
        else:
            pre_alarm = bool(k_ref > 0 and alarm[k_ref - 1, joints].any())
            detects = rising[:, joints].any(axis=1)
            if collision:  # relabelled a collision while in alarm: a collision during an overload
                detects = detects | (class_change & (incident == Incident.COLLISION)
                                     & alarm.any(axis=1))
            k_det = _first(detects, k_ref, stop)
            k_obs = _first(log.observable[:, joints].any(axis=1), k_ref, stop)
        if k_det is not None:
            status = EventStatus.DETECTED
        elif pre_alarm:
            status = EventStatus.MASKED
        elif reaches is False:
            status = EventStatus.BELOW_THRESHOLD
        else:
            status = EventStatus.MISSED
        isolated = False
        k_cls: int | None = None
        load_rel: float | None = None
        if k_det is not None:
            if collision:
                k_cls = _first(log.incident == Incident.COLLISION, k_det, stop)
                isolated = k_cls is not None
            else:
                faulted = np.zeros(n, dtype=bool)
                for g in result.scenario.faults:
                    if g.start_s <= t[k_det] < g.end_s + recovery_s:
                        faulted[list(affected_joints(g, n))] = True
                isolated = bool(np.all(faulted[alarm[k_det]]))
                j = joints[0]
                if nominal[j] > 0:
                    load_rel = float(clean[k_det, j] / nominal[j] - 1.0)
        span_start = k_det
        if status == EventStatus.MASKED:
            # The incident in progress, from where it began.
            before = np.flatnonzero(incident[:k_ref] == Incident.NONE)
            span_start = int(before[-1]) + 1 if before.size else 0
        # No incident to describe: an empty span gives every field as None.
        classes = _class_span(incident, t.size if span_start is None else span_start, t)
        t_det = None if k_det is None else float(t[k_det])
        events.append(
            EventRecord(
                joint=None if collision else joints[0] + 1,
                kind=f.kind,
                onset_s=float(f.start_s),
                end_s=float(f.end_s),
                status=status,
                reference_s=(None if k_ref is None else float(t[k_ref]) if isinstance(f, RampFault)
                             else float(f.start_s)),
                alarm_before_reference=pre_alarm,
                detected_s=t_det,
                observable_from_s=None if k_obs is None else float(t[k_obs]),
                detectable_from_s=None if k_detectable is None else float(t[k_detectable]),
                distinguishable=distinguishable,
                delay_from_onset_s=None if t_det is None else t_det - float(f.start_s),
                delay_from_observable_s=(None if t_det is None or k_obs is None
                                         else t_det - float(t[k_obs])),
                delay_from_detectable_s=(None if t_det is None or k_detectable is None
                                         else t_det - float(t[k_detectable])),
                isolated=isolated,
                classified_s=None if k_cls is None else float(t[k_cls]),
                load_at_detection_rel=load_rel,
                **classes,
            )
        )
    false_edges = rising & ~active
    false_per_joint = false_edges.sum(axis=0)
    false_list = []
    for k, j in zip(*np.nonzero(false_edges), strict=True):
        limit = float(log.limit[k, j])
        false_list.append({
            "joint": int(j) + 1, "t_s": float(t[k]),
            "during": "ramp_below_threshold" if early[k, j] else "no_fault",
            "true_load_to_threshold": float(clean[k, j] / limit) if limit > 0 else None,
            "true_load_rel": float(clean[k, j] / nominal[j] - 1.0) if nominal[j] > 0 else None,
        })

    accuracy = estimate_accuracy(result, monitor, recovery_s=recovery_s, settle_s=settle_s,
                                 noise_window_s=noise_window_s)
    return {
        "events": [e.as_dict() for e in events],
        "false_alarms": int(false_per_joint.sum()),
        "false_alarms_per_joint": [int(v) for v in false_per_joint],
        "false_alarm_list": false_list,
        "unobservable_fraction": [float(v) for v in (~log.observable).mean(axis=0)],
        "uncertified_fraction": (None if log.certified is None
                                 else float(1.0 - log.certified.mean())),
        "max_tracking_error_rad": [float(v) for v in np.abs(result.tracking_error).max(axis=0)],
        **accuracy,
    }


def estimate_accuracy(result: SimResult, monitor: str, *, recovery_s: float, settle_s: float = 0.3,
                      noise_window_s: float = 0.2) -> dict[str, Any]:
    """The load estimate's error, noise and bias per joint in one run.

    Over the samples where a joint is observable and no collision (or its
    ``recovery_s``) is under way: the RMS error against the true load.  Over
    settled samples -- ``settle_s`` into a phase of constant commanded
    velocity and unchanged true load -- the error is split by a centred
    moving average of ``noise_window_s`` (:func:`moving_average_split`) into
    noise (the residual's standard deviation) and bias (the average's RMS and
    largest magnitude).  A joint with no such samples gets ``None``.

    Returns
    -------
    dict
        ``rmse_load_Nm``, ``estimate_noise_std_Nm``, ``estimate_bias_rms_Nm``,
        ``estimate_bias_max_Nm`` (lists per joint) and ``noise_window_s``.
    """
    log = result.monitors[monitor]
    t = result.t
    ts = result.scenario.sample_time_s
    n = result.q.shape[1]
    sig = result.signals
    clean = sig["tau_L_clean"]
    collision_mask = np.zeros(t.size, dtype=bool)
    for f in result.scenario.faults:
        if isinstance(f, CollisionFault):
            collision_mask |= (t >= f.start_s) & (t < f.end_s + recovery_s)
    rmse, noise_std, bias_rms, bias_max = [], [], [], []
    settle_n = max(1, int(round(settle_s / ts)))
    window = 2 * max(1, int(round(noise_window_s / ts / 2))) + 1
    for j in range(n):
        ok = log.observable[:, j] & ~collision_mask
        err = log.estimate[ok, j] - clean[ok, j]
        rmse.append(float(np.sqrt(np.mean(err**2))) if err.size else None)
        steady = (np.abs(sig["qdd_d"][:, j]) == 0.0) & (np.diff(clean[:, j], prepend=clean[0, j]) == 0.0)
        steady &= log.observable[:, j] & ~collision_mask
        # Keep only samples preceded by settle_n steady samples.
        run = np.convolve(steady.astype(np.int64), np.ones(settle_n, dtype=np.int64))[: t.size]
        settled = steady & (run >= settle_n)
        residual, _ = moving_average_split(log.estimate[:, j], settled, window)
        _, smooth_error = moving_average_split(log.estimate[:, j] - clean[:, j], settled, window)
        noise_std.append(float(np.std(residual)) if residual.size > 1 else None)
        bias_rms.append(float(np.sqrt(np.mean(smooth_error**2))) if smooth_error.size else None)
        bias_max.append(float(np.max(np.abs(smooth_error))) if smooth_error.size else None)
    return {
        "rmse_load_Nm": rmse,
        "estimate_noise_std_Nm": noise_std,
        "estimate_bias_rms_Nm": bias_rms,
        "estimate_bias_max_Nm": bias_max,
        "noise_window_s": window * ts,
    }
