"""Figures in the style of the paper's Figures 2-7, drawn from stored traces.

Every function takes plain traces (lists or arrays keyed by signal name, as
stored in ``traces.json``), never a live simulation, so a report can be
redrawn from the records alone.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ["OBSERVER_STYLE", "friction_fit_figure", "loads_figure", "observer_style", "tracking_figure",
           "trajectory_figure"]

#: Colour and legend label of each observer, in every figure.
# (Orange shades the low-velocity band, red marks faults.)
OBSERVER_STYLE = {"dob": ("tab:blue", "DOB (eq 14)"), "pi": ("tab:green", "PI observer (eq 11)"),
                  "momentum": ("tab:purple", "momentum observer (baseline)"),
                  "kalman": ("tab:brown", "scheduled Kalman filter (baseline)")}


def observer_style(name: str) -> tuple[str, str]:
    """``(colour, label)`` of observer ``name`` (an unknown one: grey, its name)."""
    return OBSERVER_STYLE.get(name, ("tab:gray", name))
_CONTROLLER_LABEL = {"pd": "high-gain PD", "pid": "PID"}
_META = {"Software": None}  # no version string: same traces, same bytes


def _below_title(fig: Any) -> None:
    """``tight_layout`` leaving 0.4 in at the top for the figure title (tall figures overlap it)."""
    fig.tight_layout(rect=(0.0, 0.0, 1.0, 1.0 - 0.4 / fig.get_figheight()))


def _save(fig: Any, target: Path | Any) -> None:
    """Write a PNG to a path or a binary file object, with fixed metadata."""
    if isinstance(target, Path):
        target.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(target, format="png", dpi=100, metadata=_META)
    plt.close(fig)


def _arr(trace: Mapping[str, Any], key: str) -> np.ndarray:
    return np.asarray(trace[key], dtype=float)


def _shade(ax: Any, t: np.ndarray, mask: np.ndarray, **kw: Any) -> None:
    if mask.any():
        ax.fill_between(t, 0, 1, where=mask, transform=ax.get_xaxis_transform(), lw=0, **kw)


def trajectory_figure(trace: Mapping[str, Any], path: Path, title: str) -> None:
    """Realised joint positions and velocities (the paper's Figure 2)."""
    t = _arr(trace, "t")
    q, qd = _arr(trace, "q"), _arr(trace, "qd")
    n = q.shape[1]
    fig, axes = plt.subplots(n, 1, figsize=(8, 2.4 * n), sharex=True, squeeze=False)
    for j in range(n):
        ax = axes[j, 0]
        ax.plot(t, q[:, j], color="tab:blue", label="position (rad)")
        ax.plot(t, qd[:, j], color="tab:orange", ls="--", label="velocity (rad/s)")
        ax.axhline(0, color="0.7", lw=0.6)
        ax.set_ylabel(f"joint {j + 1}")
        ax.grid(alpha=0.3)
        if j == 0:
            ax.legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle(title, fontsize=10)
    _below_title(fig)
    _save(fig, path)


def loads_figure(
    traces: Mapping[str, Mapping[str, Any]], path: Path, title: str, observers: Sequence[str],
    baselines: Sequence[str] = (),
) -> None:
    """True loads, estimates and thresholds per joint and controller (Figures 3, 5, 7).

    Shaded: the joint is in the low-velocity band (unobservable); ticks at
    the top, one row per observer in its colour: its alarms.  Baselines are
    drawn first, thin and translucent, so that the designed observers stay
    visible over them.
    """
    order = [o for o in observers if o in baselines] + [o for o in observers if o not in baselines]
    controllers = list(traces)
    first = traces[controllers[0]]
    n = _arr(first, "tau_L").shape[1]
    fig, axes = plt.subplots(
        n, len(controllers), figsize=(6.2 * len(controllers), 2.6 * n), sharex=True, squeeze=False
    )
    for c, name in enumerate(controllers):
        tr = traces[name]
        t = _arr(tr, "t")
        tau_L = _arr(tr, "tau_L")
        for j in range(n):
            ax = axes[j, c]
            ax.plot(t, tau_L[:, j], color="0.6", lw=0.5, label="true load")
            for obs in order:
                color, label = observer_style(obs)
                faint = {"lw": 0.6, "alpha": 0.55} if obs in baselines else {"lw": 1.0}
                est = _arr(tr, f"{obs}.estimate")[:, j]
                lim = _arr(tr, f"{obs}.limit")[:, j]
                ax.plot(t, est, color=color, label=f"{label} estimate", **faint)
                ax.plot(t, lim, color=color, lw=0.8, ls="--", label=f"{label} threshold")
                alarm = _arr(tr, f"{obs}.alarm")[:, j] > 0.5
                if alarm.any():
                    row = 0.97 - 0.04 * observers.index(obs)
                    ax.plot(t[alarm], np.full(alarm.sum(), row), "|", color=color,
                            transform=ax.get_xaxis_transform(), ms=4)
            observable = _arr(tr, f"{observers[0]}.observable")[:, j] > 0.5
            _shade(ax, t, ~observable, color="tab:orange", alpha=0.15)
            ax.set_ylabel(f"load joint {j + 1} (Nm)")
            ax.grid(alpha=0.3)
            if j == 0:
                ax.set_title(_CONTROLLER_LABEL.get(name, name), fontsize=10)
        axes[-1, c].set_xlabel("time (s)")
    fig.suptitle(title, fontsize=10)
    # The legend below the panels, where it hides no estimate or alarm.
    handles, labels = axes[0, 0].get_legend_handles_labels()
    ncol = min(2 * len(controllers), len(labels))  # two columns per panel fit their width
    fig.legend(handles, labels, loc="lower center", ncol=ncol, fontsize=7, frameon=False)
    h = fig.get_figheight()
    fig.tight_layout(rect=(0.0, (0.25 + 0.17 * math.ceil(len(labels) / ncol)) / h, 1.0, 1.0 - 0.4 / h))
    _save(fig, path)


def tracking_figure(traces: Mapping[str, Mapping[str, Any]], path: Path, title: str) -> None:
    """Position tracking errors per joint, PD beside PID (Figures 4 and 6)."""
    controllers = list(traces)
    n = _arr(traces[controllers[0]], "err").shape[1]
    fig, axes = plt.subplots(
        n, len(controllers), figsize=(6.2 * len(controllers), 2.3 * n), sharex=True, squeeze=False
    )
    for c, name in enumerate(controllers):
        tr = traces[name]
        t, err = _arr(tr, "t"), _arr(tr, "err")
        for j in range(n):
            ax = axes[j, c]
            ax.plot(t, err[:, j], color="tab:blue", lw=0.9)
            ax.axhline(0, color="0.7", lw=0.6)
            ax.ticklabel_format(axis="y", style="sci", scilimits=(-2, 2))
            ax.set_ylabel(f"error joint {j + 1} (rad)")
            ax.grid(alpha=0.3)
            if j == 0:
                ax.set_title(_CONTROLLER_LABEL.get(name, name), fontsize=10)
        axes[-1, c].set_xlabel("time (s)")
    fig.suptitle(title, fontsize=10)
    _below_title(fig)
    _save(fig, path)


def replay_figure(rows: Mapping[str, Any], path: Path, title: str) -> None:
    """A replayed log: one monitor's load estimate and threshold per joint, alarms shaded.

    ``rows``: ``t`` (s) and per sample ``estimate``, ``limit`` (Nm) and
    ``alarm``, ``(N, n)``.
    """
    t = _arr(rows, "t")
    est, lim = _arr(rows, "estimate"), _arr(rows, "limit")
    alarm = np.asarray(rows["alarm"], dtype=bool)
    n = est.shape[1]
    fig, axes = plt.subplots(n, 1, figsize=(9, 2.3 * n), sharex=True, squeeze=False)
    for j in range(n):
        ax = axes[j, 0]
        _shade(ax, t, alarm[:, j], color="tab:red", alpha=0.15)
        ax.plot(t, est[:, j], color="tab:blue", lw=0.7, label="load estimate (Nm)")
        ax.plot(t, lim[:, j], color="k", lw=0.8, ls="--", label="threshold (Nm)")
        ax.plot(t, -lim[:, j], color="k", lw=0.5, ls=":")
        ax.set_ylabel(f"joint {j + 1} (Nm)")
        ax.grid(alpha=0.3)
    axes[0, 0].legend(loc="upper right", fontsize=8)
    axes[-1, 0].set_xlabel("time (s)")
    fig.suptitle(title, fontsize=10)
    _below_title(fig)
    _save(fig, path)


def friction_fit_figure(joints: Sequence[Mapping[str, Any]], target: Path | Any, title: str) -> None:
    """An identified friction law per joint: the Stribeck curves per payload, and the residuals.

    ``joints``: the ``joints`` of an identification record (``points_data``
    with ``velocity_rad_s``, ``load_Nm``, ``torque_Nm``, ``fitted_Nm``,
    ``residual_Nm``, ``noise_std_Nm``; ``estimate`` with the parameters of
    eqs 6-8).  Left: the segment torques and the fitted law ``tau_F(v, tau_L)``
    per payload on a log-speed axis, both directions folded (``|tau_F|``
    against ``|v|``).  Right: residuals against speed within two standard
    deviations of the fitted noise model, so a shape the law cannot follow
    shows as a pattern, not noise.
    """
    n = len(joints)
    fig, axes = plt.subplots(n, 2, figsize=(10, 2.8 * n), squeeze=False)
    for j, jf in enumerate(joints):
        d = {k: np.asarray(v, dtype=float) for k, v in jf["points_data"].items()}
        p = jf["estimate"]
        v, load = d["velocity_rad_s"], d["load_Nm"]
        loads = np.unique(np.round(load, 9))
        colors = plt.cm.viridis(np.linspace(0.1, 0.85, max(len(loads), 1)))
        speed = np.abs(v)
        grid = np.geomspace(speed.min() / 1.5, speed.max() * 1.5, 200)
        ax, rx = axes[j, 0], axes[j, 1]
        for L, c in zip(loads, colors, strict=True):
            on = np.isclose(load, L)
            stribeck = np.exp(-grid / p["qs_rad_s"])
            law = (p["Fc_Nm"] + p["F_CL"] * L + (p["Fs_Nm"] - p["Fc_Nm"] + p["F_SCL"] * L) * stribeck
                   + p["Fv_Nms_rad"] * grid)
            ax.plot(grid, law, color=c, lw=1.0, label=f"load {L:.3g} Nm")
            for sign, marker in ((1, "o"), (-1, "s")):
                sel = on & (np.sign(v) == sign)
                style = dict(marker=marker, ms=4, ls="none", color=c, mfc="none" if sign < 0 else c)
                ax.plot(speed[sel], sign * d["torque_Nm"][sel], **style)
                rx.plot(speed[sel], d["residual_Nm"][sel], **style)
        ax.axvline(p["qs_rad_s"], color="tab:gray", ls=":", lw=0.8)
        rx.axhline(0.0, color="k", lw=0.6)
        order = np.argsort(speed)
        band = 2 * d["noise_std_Nm"][order]
        rx.fill_between(speed[order], -band, band, color="tab:gray", alpha=0.15, lw=0)
        for a in (ax, rx):
            a.set_xscale("log")
            a.grid(alpha=0.3, which="both")
        ax.set_ylabel(f"joint {jf['joint']}: |tau_F| (Nm)")
        rx.set_ylabel("residual (Nm)")
        ax.legend(loc="upper left", fontsize=7)
    axes[0, 0].set_title("fitted law (lines), segments (filled: v > 0, open: v < 0), qs dotted",
                         fontsize=8)
    axes[0, 1].set_title("residuals (Nm); shaded: two standard deviations of the fitted noise",
                         fontsize=8)
    for a in axes[-1]:
        a.set_xlabel("|v| (rad/s)")
    fig.suptitle(title, fontsize=10)
    _below_title(fig)
    _save(fig, target)
