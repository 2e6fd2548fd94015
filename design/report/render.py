"""The design report: ``report.html`` (self-contained) and ``report.md`` from the records.

Everything comes from the JSON records in a run directory -- ``design.json``,
``sim.json`` (with ``traces.json`` for its figures) and ``campaign.json`` --
so a report can be re-rendered at any time without re-running anything.  The
output is deterministic: fixed section order, a fixed number format and
figures drawn from the records with fixed metadata; versions, the command line
and timings go to a footer (between ``<!-- footer -->`` markers), which
comparisons skip.  A missing record gives a section that says so; a failed
design still gets every section, explaining why.
"""

from __future__ import annotations

import base64
import hashlib
import io
import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jinja2
import matplotlib
from markupsafe import Markup

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from design import __version__  # noqa: E402
from design.records import (  # noqa: E402
    RecordError,
    atomic_write_bytes,
    check_gains_pair,
    read_json,
    read_record,
)
from design.report.figures import (  # noqa: E402
    loads_figure,
    observer_style,
    tracking_figure,
    trajectory_figure,
)

__all__ = ["FOOTER_MARK", "Report", "render_report", "sanity_flags"]

FOOTER_MARK = "<!-- footer -->"
_META = {"Software": None}


def num(value: Any, unit: str = "", digits: int = 4) -> str:
    """The report's number format: ``digits`` significant digits, unit appended."""
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        text = str(value)
    elif isinstance(value, float):
        if not math.isfinite(value):
            return "–"
        text = f"{value:.{digits}g}"
    else:
        text = str(value)
    return f"{text} {unit}".strip()


def ms(value: float | None) -> str:
    """Seconds shown in milliseconds."""
    return "–" if value is None else f"{1e3 * value:.0f} ms"


@dataclass
class Figure:
    """One figure of the report."""

    key: str
    caption: str
    png: bytes

    @property
    def data_uri(self) -> str:
        """``data:image/png;base64,...`` for the self-contained HTML."""
        return "data:image/png;base64," + base64.b64encode(self.png).decode()


def _png(draw: Callable[[Any], None]) -> bytes:
    buf = io.BytesIO()
    draw(buf)
    return buf.getvalue()


def _fig_bytes(fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100, metadata=_META)
    plt.close(fig)
    return buf.getvalue()


# ------------------------------------------------------------------ figures
def partition_map(design: dict[str, Any]) -> bytes | None:
    """The full-pattern cells as a map: configuration cells x speed cells, coloured by objective.

    With more than 24 speed rows (three joints and more) the velocity signs
    are merged: a row is a combination of speed ranges, coloured by its
    largest objective over the signs, marked if any of them has no gain.
    """
    cells = [c for c in design["cells"] if len(c["observable"]) == design["model"]["n_joints"]]
    if not cells:
        return None

    def signed(c: dict[str, Any]) -> tuple[Any, ...]:
        return tuple((s["sign"], s["index"]) for s in c["speed"])

    merge = len({signed(c) for c in cells}) > 24
    row_key = (lambda c: tuple(s["index"] for s in c["speed"])) if merge else signed
    cols = sorted({tuple(c["config_index"]) for c in cells})
    rows = sorted({row_key(c) for c in cells})
    grid = np.full((len(rows), len(cols)), np.nan)
    failed = set()
    for c in cells:
        i, j = rows.index(row_key(c)), cols.index(tuple(c["config_index"]))
        if c["status"] == "verified" and c["objective_Nm"] is not None:
            grid[i, j] = np.fmax(grid[i, j], c["objective_Nm"])
        else:
            failed.add((i, j))
    fig, ax = plt.subplots(figsize=(max(8, 0.3 * len(cols) + 3), 0.32 * len(rows) + 2.0))
    im = ax.imshow(grid, aspect="auto", cmap="viridis", origin="lower")
    for i, j in sorted(failed):
        ax.plot(j, i, "x", color="red", ms=9, mew=2)
    names = [f"q{a + 2}" for a in range(len(cols[0]))]
    first = [next(x for x in cells if tuple(x["config_index"]) == col) for col in cols]
    xlabels = ["  ".join(f"{nm}[{lo:.2f},{hi:.2f}]" for nm, (lo, hi) in zip(names, c["config_rad"], strict=True))
               for c in first]
    ax.set_xticks(range(len(cols)), xlabels, rotation=60 if len(names) > 1 else 30, ha="right",
                  fontsize=7 if len(cols) <= 16 else 6)
    labels = []
    for r in rows:
        cell = next(x for x in cells if row_key(x) == r)
        labels.append("  ".join(
            (f"|v{s['joint']}|" if merge else f"v{s['joint']}{'+' if s['sign'] > 0 else '-'}")
            + f"[{s['range_rad_s'][0]:g},{s['range_rad_s'][1]:g}]"
            for s in cell["speed"]))
    ax.set_yticks(range(len(rows)), labels, fontsize=7)
    ax.set_xlabel("configuration cell (rad)")
    label = f"{design['options']['formulation']} objective (Nm)" + (", max over signs" if merge else "")
    fig.colorbar(im, ax=ax, label=label)
    ax.set_title("Partition, all joints observable (red x: no verified gain)", fontsize=10)
    fig.tight_layout()
    return _fig_bytes(fig)


def poles_figure(design: dict[str, Any]) -> bytes | None:
    """Continuous error poles of every verified cell, coloured by its load-error bound; the
    empty pattern's cells (their bound is the disturbances') in grey."""
    pts, col, band = [], [], []
    for c in design["cells"]:
        if c["status"] == "verified" and "poles_continuous_rad_s" in c:
            for re_, im_ in c["poles_continuous_rad_s"]:
                if c["observable"]:
                    pts.append((re_, im_))
                    col.append(c["objective_Nm"])
                else:
                    band.append((re_, im_))
    if not pts and not band:
        return None
    opt = design["options"]
    r, alpha = opt["pole_disk_radius_rad_s"], opt["decay_rate_rad_s"]
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    if band:
        b = np.array(band)
        ax.scatter(b[:, 0], b[:, 1], color="0.6", s=10, marker="x", label="every joint in the band")
    p = np.array(pts) if pts else np.zeros((0, 2))
    sc = ax.scatter(p[:, 0], p[:, 1], c=col, s=10, cmap="viridis")
    th = np.linspace(0, 2 * np.pi, 200)
    ax.plot(-r + r * np.cos(th), r * np.sin(th), color="0.5", lw=0.8, label=f"disk |s + {r:g}| < {r:g}")
    ax.axvline(-alpha, color="tab:red", lw=0.8, ls="--", label=f"decay {alpha:g} rad/s")
    ax.set_xlabel("Re (rad/s)")
    ax.set_ylabel("Im (rad/s)")
    ax.set_aspect("equal", adjustable="datalim")
    ax.legend(fontsize=7, loc="upper left")
    if pts:
        fig.colorbar(sc, ax=ax, label="load-error bound (Nm)")
    ax.set_title("Error-dynamics poles per cell (torque coordinates)", fontsize=10)
    fig.tight_layout()
    return _fig_bytes(fig)


def response_figure(design: dict[str, Any]) -> bytes | None:
    """|load -> estimate| and the step response of the PI observer's representative cells,
    the DOB, the momentum observer and the Kalman filter (joint 1), from the design
    record's python-control results."""
    fr = design.get("frequency_responses")
    if not fr:
        return None
    w = np.array(fr["frequencies_rad_s"])
    t = 1e3 * np.array(fr["step_times_s"])
    fig, (ax_f, ax_s) = plt.subplots(1, 2, figsize=(10.0, 3.8))
    curves = [("pi", c, f"PI cell {c['cell']}") for c in fr["pi"]]
    curves += [(name, fr[name][0], f"{observer_style(name)[1]} filter, joint 1") for name in ("dob", "momentum")]
    curves += [("kalman", c, f"Kalman, centre of cell {c['cell']}") for c in fr.get("kalman", [])[:1]]
    shades = iter((0.55, 0.8, 1.0))
    for name, c, label in curves:
        color = observer_style(name)[0]
        alpha = next(shades) if name == "pi" else 1.0
        bw = c["bandwidth_rad_s"]
        text = f"{label}: {bw:.3g} rad/s" if bw is not None else label
        ls = {"momentum": "--", "kalman": "-."}.get(name, "-")  # on the DOB's line when both have one bandwidth
        ax_f.semilogx(w, 20 * np.log10(np.maximum(c["magnitude"], 1e-12)), color=color, alpha=alpha,
                      ls=ls, label=text)
        ax_s.plot(t, c["step"], color=color, alpha=alpha, ls=ls)
    ax_f.axhline(-3.0, color="0.5", lw=0.6, ls=":")
    ax_f.set_xlabel("frequency (rad/s)")
    ax_f.set_ylabel("|load -> estimate| (dB)")
    ax_f.set_ylim(-40, 10)
    ax_f.grid(alpha=0.3, which="both")
    ax_f.legend(fontsize=6.5, loc="lower left")
    ax_f.set_title("Frequency response (bandwidth at -3 dB)", fontsize=10)
    ax_s.set_xlabel("time after a load step (ms)")
    ax_s.set_ylabel("estimate / load step")
    ax_s.grid(alpha=0.3)
    ax_s.set_title("Step response", fontsize=10)
    fig.tight_layout()
    return _fig_bytes(fig)


def roc_figure(campaign: dict[str, Any]) -> bytes:
    """Detection rate against false-alarm rate as the threshold scale varies."""
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    grid = np.array(campaign["threshold_scales"])
    for name, obs in campaign["observers"].items():
        color, label = observer_style(name)
        roc = obs["roc"]
        fa, dr = np.array(roc["false_alarm_rate"]), np.array(roc["detection_rate"])
        ax.plot(fa, dr, "-o", ms=2.5, color=color, label=label)
        chosen = [s for s in obs["threshold_design"]["scale_per_joint"] if s is not None]
        if chosen:
            k = int(np.argmin(np.abs(grid - max(chosen))))
            ax.plot(fa[k], dr[k], "*", ms=12, color=color)
    ax.set_xlabel("false-alarm rate (healthy runs)")
    ax.set_ylabel("detection rate (faulty runs)")
    ax.set_xlim(-0.02, 1.02)
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    ax.set_title("ROC over the threshold scale (star: designed threshold)", fontsize=10)
    fig.tight_layout()
    return _fig_bytes(fig)


def delay_figure(campaign: dict[str, Any]) -> bytes | None:
    """Empirical distribution of detection delays at the designed thresholds."""
    series = []
    for name, obs in campaign["observers"].items():
        for kind, delays in sorted(obs["threshold_design"].get("delays_s", {}).items()):
            if delays:
                series.append((name, kind, np.sort(np.array(delays))))
    if not series:
        return None
    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    dashes = {"step": "-", "ramp": "--", "collision": ":"}
    measured = {"ramp": "from detectable"}
    for name, kind, d in series:
        ax.step(1e3 * d, np.arange(1, d.size + 1) / d.size, where="post",
                color=observer_style(name)[0], ls=dashes.get(kind, "-."),
                label=f"{name} {kind} ({measured.get(kind, 'from onset')})")
    ax.set_xscale("log")
    ax.set_xlabel("detection delay (ms)")
    ax.set_ylabel("fraction of detected faults")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    ax.set_title("Detection delays at the designed thresholds", fontsize=10)
    fig.tight_layout()
    return _fig_bytes(fig)


def learned_scales_figure(design: dict[str, Any]) -> bytes | None:
    """The learned threshold scale of every visited cell, per joint and observer."""
    learned = design.get("learned_thresholds")
    if not learned:
        return None
    names = list(learned["scales"])
    n = len(learned["scales"][names[0]])
    fig, axes = plt.subplots(n, 1, figsize=(8, 2.3 * n), squeeze=False)
    for j in range(n):
        ax = axes[j, 0]
        # One position per cell any observer's training runs visited: the same
        # cell at the same place in every observer's series.
        visited = np.flatnonzero(np.any([np.asarray(learned["fits"][name][j]["visits_per_cell"]) > 0
                                         for name in names], axis=0))
        where = {int(c): i for i, c in enumerate(visited)}
        for k, name in enumerate(names):
            color, label = observer_style(name)
            fit = learned["fits"][name][j]
            cells = np.flatnonzero(np.asarray(fit["visits_per_cell"]) > 0)
            scales = np.asarray(learned["scales"][name][j])[cells]
            x = np.array([where[int(c)] for c in cells]) + (k - (len(names) - 1) / 2) * 0.12
            ax.plot(x, scales, "o", ms=3, color=color, label=label)
            ax.axhline(fit["pooled_scale"], color=color, ls="--", lw=0.8)
        ax.set_ylabel(f"joint {j + 1}\nscale (x rule)")
        ax.grid(alpha=0.3)
        if j == 0:
            ax.legend(fontsize=7, ncol=2)
    axes[-1, 0].set_xlabel("visited threshold cell (configuration, sign and speed of the joint; "
                           "in index order, the same cell at the same place for every observer)")
    fig.suptitle("Learned threshold scales per cell (dashed: the constant scale the same fit sets)",
                 fontsize=10)
    fig.tight_layout()
    return _fig_bytes(fig)


def learned_roc_figure(campaign: dict[str, Any], band: tuple[float, float] = (0.5, 1.0)) -> bytes | None:
    """Learned per-cell thresholds against the same fit's constants, as a multiplier varies.

    Per observer, the false-alarm share of the healthy runs against the share
    of step overloads in ``band`` detected, both rules scaled by the same
    multipliers; circles at multiplier 1 (what the detector ran).
    """
    # The two observers of the method; the baselines' curves would crowd the figure.
    curves = [(name, o["learned"]) for name, o in campaign["observers"].items()
              if name in ("dob", "pi") and "learned" in o and "constant_same_fit" in o["learned"]]
    if not curves:
        return None

    def points(perf: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, int]:
        fa, dr, one = [], [], 0
        for k, c in enumerate(perf["curve"]):
            rates = [b["detection_rate"] for b in c["step_detection_by_magnitude"]
                     if abs(b["magnitude"][0] - band[0]) < 1e-9 and abs(b["magnitude"][1] - band[1]) < 1e-9]
            if not rates:
                return np.zeros(0), np.zeros(0), 0
            fa.append(c["runs_with_a_false_alarm"] / max(perf["healthy_runs"], 1))
            dr.append(rates[0])
            if abs(c["multiplier"] - 1.0) < 1e-9:
                one = k
        return np.array(fa), np.array(dr), one

    fig, ax = plt.subplots(figsize=(6.5, 4.2))
    for name, learned in curves:
        color, label = observer_style(name)
        for perf, ls, what in ((learned, "-", "learned per cell"),
                               (learned["constant_same_fit"], "--", "constant, same fit")):
            fa, dr, one = points(perf)
            if fa.size:
                ax.plot(100 * fa, dr, ls, marker=".", ms=4, color=color, label=f"{label}, {what}")
                ax.plot(100 * fa[one], dr[one], "o", ms=7, mfc="none", color=color)
    ax.set_xlabel("healthy runs with a false alarm (%)")
    ax.set_ylabel(f"steps of +{100 * band[0]:.0f}–{100 * band[1]:.0f} % detected")
    ax.set_xscale("symlog", linthresh=0.1)
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=6.5, loc="lower right")
    ax.set_title("Learned thresholds against one constant per joint (circles: as trained)",
                 fontsize=10)
    fig.tight_layout()
    return _fig_bytes(fig)


def estimate_error_figure(sim: dict[str, Any]) -> bytes | None:
    """Noise and bias of each observer's load estimate, per joint, side by side."""
    comp = sim.get("observer_comparison") or []
    if not comp:
        return None
    n = len(comp[0]["estimate_noise_std_Nm"])
    fig, ax = plt.subplots(figsize=(6.5, 3.6))
    width = 0.8 / (2 * len(comp))
    x = np.arange(n)
    for k, c in enumerate(comp):
        color = observer_style(c["observer"])[0]
        noise = [np.nan if v is None else v for v in c["estimate_noise_std_Nm"]]
        bias = [np.nan if v is None else v for v in c["estimate_bias_rms_Nm"]]
        ax.bar(x + (2 * k - len(comp) + 0.5) * width, noise, width, color=color,
               label=f"{c['observer']}: noise (std)")
        ax.bar(x + (2 * k - len(comp) + 1.5) * width, bias, width, color=color, alpha=0.45,
               hatch="//", edgecolor=color, label=f"{c['observer']}: bias (RMS)")
    ax.set_xticks(x, [f"joint {j + 1}" for j in range(n)])
    ax.set_ylabel("load-estimate error (Nm)")
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=7, ncol=2)
    window = 1e3 * sim.get("noise_window_s", 0.0)
    ax.set_title(f"Estimate noise (above a {window:.0f} ms moving average) and bias (below it)",
                 fontsize=10)
    fig.tight_layout()
    return _fig_bytes(fig)


# ------------------------------------------------------------------ checks and flags
def sanity_flags(spec: dict[str, Any], design: dict[str, Any] | None,
                 sim: dict[str, Any] | None = None) -> list[str]:
    """Places where the spec's own claims or choices do not hold up."""
    flags = []
    kd = spec["observers"]["dob"]["kd_rad_s"]
    cut = [k / (2 * math.pi) for k in kd]
    flags.append(
        "DOB bandwidth k_d = " + ", ".join(f"{k:g}" for k in kd) + " rad/s is a first-order cutoff of "
        + ", ".join(f"{c:.2g}" for c in cut) + " Hz (k_d / 2 pi); the paper calls k_d = 25 'around "
        "10 Hz', which would need k_d = 63 rad/s."
    )
    mm = spec["controller"]["mismatch"]
    for section, bounds in (("lmi.model_error_bounds", (spec.get("lmi") or {}).get("model_error_bounds")),
                            ("detector.threshold.bounds", spec["detector"]["threshold"].get("bounds"))):
        if bounds:
            short = [g for g in ("inertia", "mass", "friction", "load_friction") if bounds[g] < abs(mm[g])]
            if short:
                flags.append(f"{section} is smaller than the simulated model error in "
                             + ", ".join(f"{g} ({bounds[g]:g} < |{mm[g]:g}|)" for g in short)
                             + ": the design is not guaranteed for what is simulated.")
    ts = spec["controller"]["sample_time_s"]
    for name, gains in spec["controller"]["gains"].items():
        if gains:
            w = max(math.sqrt(kp) for kp in gains["kp_1_s2"])
            if w * ts > 0.2:
                flags.append(f"controller {name}: error bandwidth about {w:.3g} rad/s is a large "
                             f"fraction of the sample rate (w T = {w * ts:.2g}); the continuous design may not hold.")
    fr = spec["friction"]["joints"]
    band = spec["observers"]["band"]
    for i, (j, enter) in enumerate(zip(fr, band["enter_rad_s"], strict=False)):
        if enter < 2 * j["qs_rad_s"]:
            flags.append(f"joint {i + 1}: the band's enter speed {enter:g} rad/s is below 2 qs = "
                         f"{2 * j['qs_rad_s']:g} rad/s: estimates start in the Stribeck region, "
                         "where eq 8 fits friction least.")
    if design is not None:
        st = design["summary"]["statuses"]
        bad = sum(v for k, v in st.items() if k != "verified")
        if bad:
            flags.append(f"{bad} of {design['summary']['cells']} cells have no verified gain: the PI "
                         "observer holds its estimate there (see Synthesis).")
    if sim is not None:
        diverged = [r for r in sim["runs"] if r["diverged_at_s"] is not None]
        if diverged:
            first = min(diverged, key=lambda r: r["diverged_at_s"])
            flags.append(f"the closed loop diverged in {len({(r['scenario'], r['controller']) for r in diverged})} "
                         f"simulation(s), first at {first['diverged_at_s']:.3g} s ({first['scenario']} / "
                         f"{first['controller']}): from there the monitors dropped every sample and held "
                         "their last decisions, so those runs' events, false alarms, noise and bias are "
                         "not shown (sim.json keeps them).")
        sim = {**sim, "runs": scored_runs(sim)}
        for observer in sorted({r["observer"] for r in sim["runs"]}):
            off = [(r["scenario"], r["controller"], r["uncertified_fraction"]) for r in sim["runs"]
                   if r["observer"] == observer and r.get("uncertified_fraction")]
            if off:
                worst = max(off, key=lambda x: x[2])
                who = {"pi": "the PI observer", "kalman": "the Kalman filter (a baseline)"}.get(
                    observer, observer)
                flags.append(f"{who} ran without a certified gain in {len(off)} run(s), at most "
                             f"{100 * worst[2]:.3g} % of the samples ({worst[0]} / {worst[1]}): its "
                             "estimates there carry no certificate.")
        flags.extend(_early_ramp_alarm_flags(spec, sim))
        masked = sum(e["status"] == "masked" for r in sim["runs"] if not r["baseline"]
                     for e in r["events"])
        if masked:
            flags.append(f"{masked} event(s) were masked: their joint was already in alarm when they "
                         "began (or, for a ramp, before its load reached the threshold), so they were "
                         "not detected by an alarm of their own (see Closed loop, false alarms).")
    return flags


def _early_ramp_alarm_flags(spec: dict[str, Any], sim: dict[str, Any]) -> list[str]:
    """Per monitor of the verdict and joint: ramp alarms that rose before the
    true load reached the threshold, beside the estimate's bias and noise there.

    Such an alarm is a false alarm by the score's rule; when the bias is what
    put the estimate over the threshold (three times the noise or more), the
    flag says so: it is model error, and raising the threshold moves the
    ramp's detectable instant with it.
    """
    threshold = spec["detector"]["threshold"]
    constant = threshold["kind"] == "constant" and not (
        (spec.get("campaign") or {}).get("learned_thresholds"))
    flags = []
    for observer in sorted({r["observer"] for r in sim["runs"] if not r["baseline"]}):
        early: dict[int, list[tuple[float, dict[str, Any]]]] = {}
        for run in sim["runs"]:
            if run["observer"] != observer:
                continue
            for fa in run["false_alarm_list"]:
                if fa["during"] == "ramp_below_threshold":
                    early.setdefault(fa["joint"] - 1, []).append((fa["true_load_to_threshold"], run))
        for j, alarms in sorted(early.items()):
            ratios = [ratio for ratio, _ in alarms if ratio is not None]
            runs = list({id(run): run for _, run in alarms}.values())
            # A joint without settled samples in a run has no bias or noise figure there.
            biases = [b for run in runs if (b := run["estimate_bias_rms_Nm"][j]) is not None]
            noises = [v for run in runs if (v := run["estimate_noise_std_Nm"][j]) is not None]
            where = ""
            if ratios:
                lo, hi = f"{min(ratios):.3g}", f"{max(ratios):.3g}"
                where = f" while the true load was {lo if lo == hi else f'{lo}-{hi}'} of the threshold"
            text = (f"{observer}: {len(alarms)} ramp alarm(s) on joint {j + 1} rose{where}, before "
                    "it reached the threshold, and count as false alarms.")
            if biases and noises:
                bias, noise = float(np.median(biases)), float(np.median(noises))
                share = (f" ({100 * bias / threshold['tau_Lmax_Nm'][j]:.2g} % of its "
                         f"{threshold['tau_Lmax_Nm'][j]:g} Nm threshold)" if constant else "")
                text += (f" In those runs the estimate's bias on joint {j + 1} (RMS of its "
                         f"smoothed error) is {bias:.3g} Nm{share} and its noise {noise:.3g} Nm "
                         "(medians)")
                if bias >= 3 * noise:
                    text += ("; an alarm this early is consistent with that bias, model error "
                             "(see the estimate-error figure), which no threshold removes: the "
                             "ramp's detectable instant moves with the threshold.")
                else:
                    text += "."
            flags.append(text)
    return flags


# ------------------------------------------------------------------ the report
@dataclass
class Report:
    """Rendered report and its figures."""

    html: str
    markdown: str
    figures: list[Figure]
    passed: bool
    checked: bool = True  # False: no record with checks (a replay alone has no verdict)


_RECORD_KINDS = {"design.json": "loadwatch.design", "sim.json": "loadwatch.sim",
                 "campaign.json": "loadwatch.campaign", "replay.json": "loadwatch.replay"}
# What the report reads of each record, checked before rendering.
_RECORD_KEYS = {"design.json": ("spec", "spec_sha256", "summary", "cells", "footer"),
                "sim.json": ("spec", "spec_sha256", "checks", "controllers", "observers", "footer"),
                "campaign.json": ("spec", "spec_sha256", "observers", "false_alarm_target"),
                "replay.json": ("spec", "spec_sha256", "log", "observers", "monitors")}
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _load(run_dir: Path, name: str) -> dict[str, Any] | None:
    path = run_dir / name
    if not path.is_file():
        return None
    if name == "traces.json":
        try:
            data = read_json(path)
        except (OSError, UnicodeDecodeError, ValueError, RecursionError) as exc:
            raise RecordError(f"{name}: damaged record ({str(exc)[:80]}); re-run loadwatch "
                              "validate") from exc
        if not (isinstance(data, dict) and isinstance(data.get("runs"), dict)):
            raise RecordError(f"{name}: damaged record (no runs); re-run loadwatch validate")
        return data
    record = read_record(path, _RECORD_KINDS[name])
    missing = [k for k in _RECORD_KEYS[name] if k not in record]
    if missing or not isinstance(record["spec"], dict):
        raise RecordError(f"{name}: damaged record (missing {', '.join(missing) or 'spec'}); "
                          "re-run the command that writes it")
    return record


def _load_records(run_dir: Path) -> dict[str, dict[str, Any] | None]:
    """The run's records, refused unless they belong together.

    Every record names the SHA-256 of the spec it was made from: records of
    different specs in one folder (a run into a folder another spec wrote)
    would make one report of two designs, so they are refused, naming them.
    The gains file must be the one ``design.json`` was written with.
    """
    records = {name: _load(run_dir, name) for name in (*_RECORD_KINDS, "traces.json")}
    specs = {name: r["spec_sha256"] for name, r in records.items()
             if r is not None and name in _RECORD_KINDS}
    if len(set(specs.values())) > 1:
        listing = ", ".join(f"{name} spec {str(h)[:16]}" for name, h in sorted(specs.items()))
        raise RecordError(f"{run_dir}: records of different specs ({listing}): re-run them into "
                          "one folder, or report each folder on its own")
    check_gains_pair(run_dir)
    return records


def _summary_checks(design: dict[str, Any] | None, sim: dict[str, Any] | None,
                    campaign: dict[str, Any] | None) -> list[dict[str, Any]]:
    rows = []
    if design is not None:
        s = design["summary"]
        rows.append({"name": "cells verified", "value": f"{s['statuses'].get('verified', 0)}/{s['cells']}",
                     "limit": f"{s['cells']}/{s['cells']}", "passed": s["all_verified"],
                     "source": "design.json (synthesis, verification)"})
    if sim is not None:
        for c in sim["checks"]:
            if c["name"] == "closed_loop_finite":
                value = ("every run" if c["passed"] else
                         f"diverged in {c['failed_runs']} of {c['runs']} judged runs, first at "
                         f"{num(c['worst'])} s")
                limit = "every run"
            elif c["name"] == "detection_delay_s":
                value, limit = ms(c["worst"]), ms(c["limit"])
            elif c["name"] in ("events_detected", "isolation"):
                # Worst fraction over the runs.
                value, limit = f"{100 * c['worst']:.0f} %", "100 %"
            else:
                value, limit = num(c["worst"]), num(c["limit"])
            rows.append({"name": c["name"], "value": value, "limit": limit,
                         "passed": c["passed"], "source": f"sim.json ({c['source']})"})
    if campaign is not None:
        div = campaign["diverged"]
        rows.append({"name": "campaign: closed loop finite",
                     "value": ("every run" if not div["runs"] else
                               f"diverged in {div['runs']} of {campaign['runs']} runs, first at "
                               f"{num(div['first_s'])} s"),
                     "limit": "every run", "passed": not div["runs"],
                     "source": "campaign.json (each run's plant state; a diverged run is scored nowhere)"})
        for name, obs in sorted(campaign["observers"].items()):
            chosen = obs["threshold_design"]["scale_per_joint"]
            ok = all(c is not None for c in chosen)
            # A baseline is shown with its result but is not part of the verdict.
            rows.append({"name": f"{name}: thresholds meet the false-alarm target"
                                 + (" (baseline, not in the verdict)" if obs["baseline"] else ""),
                         "value": ", ".join(num(c) for c in chosen),
                         "limit": f"FA <= {num(campaign['false_alarm_target'])}",
                         "passed": ok, "verdict": not obs["baseline"],
                         "source": "campaign.json (threshold design)"})
    return rows


#: The report lists each run's first false alarms; a badly tuned spec can
#: raise hundreds per run, and sim.json keeps every one.
FALSE_ALARM_ROWS_PER_RUN = 10


def scored_runs(sim: dict[str, Any] | None) -> list[dict[str, Any]]:
    """The runs of ``sim.json`` whose closed loop stayed finite: the only ones
    whose events, alarms, noise and bias the report shows (a diverged run's
    monitors dropped their samples and held their decisions)."""
    return [r for r in (sim or {}).get("runs", []) if r["diverged_at_s"] is None]


def _false_alarm_rows(sim: dict[str, Any] | None) -> list[tuple[dict[str, Any], dict[str, Any] | None]]:
    """``(run, alarm)`` for each scored run's first :data:`FALSE_ALARM_ROWS_PER_RUN` false
    alarms, then ``(run, None)`` where the run has more (the report counts them)."""
    rows: list[tuple[dict[str, Any], dict[str, Any] | None]] = []
    for run in scored_runs(sim):
        alarms = run["false_alarm_list"]
        rows += [(run, a) for a in alarms[:FALSE_ALARM_ROWS_PER_RUN]]
        if len(alarms) > FALSE_ALARM_ROWS_PER_RUN:
            rows.append((run, None))
    return rows


def render_report(run_dir: Path, *, command: str = "") -> Report:
    """Render the report of ``run_dir`` from its records (nothing is written)."""
    run_dir = Path(run_dir)
    records = _load_records(run_dir)
    design, sim, campaign = records["design.json"], records["sim.json"], records["campaign.json"]
    replay = records["replay.json"]
    traces = records["traces.json"]
    spec = next((r["spec"] for r in (sim, design, campaign, replay) if r is not None and "spec" in r),
                None)
    if spec is None:
        raise FileNotFoundError(f"{run_dir}: no design.json, sim.json, campaign.json or replay.json "
                                "to report on")
    figures: list[Figure] = []

    def add(key: str, caption: str, png: bytes | None) -> None:
        if png is not None:
            figures.append(Figure(key, caption, png))

    if design is not None:
        if "workspace" not in design:  # one gain for every state: no partition to draw
            add("partition", "Cells of the partition with all joints observable, coloured by the "
                "certified objective (load-estimate error bound); red crosses mark cells without "
                "a verified gain.", partition_map(design))
        add("poles", "Error-dynamics poles of every verified cell, with the pole disk and the "
            "decay rate the LMIs impose.", poles_figure(design))
        add("responses", "From the load to its estimate, with the coordinates frozen: the PI "
            "observer's cells of the lowest, median and highest bandwidth (one gain per joint in "
            "torque coordinates, so the same at every state of a cell; the whole observer), "
            "beside the first-order filters of the DOB and the momentum observer -- their "
            "responses only if the signal they filter were the load itself (for the DOB, eq 12's "
            "q'' = q''_d), which the closed loop's error dynamics make slower; computed by "
            "python-control from the exported step matrices.", response_figure(design))
        add("learned-scales", "Learned thresholds: per joint, the scale on the spec's threshold "
            "rule in every threshold cell the training runs visited, per observer; dashed: the "
            "one constant scale the same extreme-value fit sets on the runs' whole maxima.",
            learned_scales_figure(design))
    if sim is not None:
        add("estimate-error", "Load-estimate error split in two, per joint and observer (medians "
            "over the runs): noise, the residual about a centred moving average; bias, that "
            "average minus the true load -- mostly the model error, which no gain removes.",
            estimate_error_figure(sim))
    if sim is not None and traces is not None:
        runs = traces["runs"]
        scen = [s["name"] for s in spec["simulation"]["scenarios"]]
        variants = sim["controllers"]
        first = f"{scen[0]}/{variants[0]}"
        if first in runs:
            add("trajectories", f"Realised joint trajectories, {scen[0]} (paper Figure 2).",
                _png(lambda b: trajectory_figure(runs[first], b, f"{spec['name']}: joint trajectories")))
        for name in scen:
            by_ctrl = {v: runs[f"{name}/{v}"] for v in variants if f"{name}/{v}" in runs}
            if by_ctrl:
                add(f"loads-{name}", f"{name}: true loads, estimates and thresholds per joint; shaded: "
                    "low-velocity band; ticks at the top: each observer's alarms, in its colour "
                    "(paper Figures 3, 5, 7).",
                    _png(lambda b, bc=by_ctrl, nm=name: loads_figure(bc, b, f"{spec['name']} / {nm}",
                                                                     sim["observers"],
                                                                     sim["baselines"])))
                add(f"tracking-{name}", f"{name}: position tracking errors, PD beside PID "
                    "(paper Figures 4, 6).",
                    _png(lambda b, bc=by_ctrl, nm=name: tracking_figure(bc, b, f"{spec['name']} / {nm}")))
    if campaign is not None and campaign["observers"]:  # none: every run diverged, nothing scored
        add("roc", "Detection rate against false-alarm rate over the campaign, as the threshold "
            "scale varies; stars: the designed thresholds.", roc_figure(campaign))
        add("delays", "Distribution of detection delays at the designed thresholds, per observer "
            "and fault kind.", delay_figure(campaign))
        add("learned-roc", "Learned per-cell thresholds (solid) against the constant scale per "
            "joint the same fit sets (dashed), both multiplied by 0.7 to 1.5 on this campaign's "
            "runs, for the DOB and the PI observer: healthy runs with a false alarm against step "
            "overloads of +50–100 % detected; circles: multiplier 1, the thresholds as trained "
            "(all multipliers in campaign.json).", learned_roc_figure(campaign))
    if replay is not None:
        for name in ("dob", "pi"):  # the figure names are the report's own, not the record's
            path = run_dir / "figures" / f"replay-{name}.png"
            if name in replay["observers"] and path.is_file():
                png = path.read_bytes()
                if not png.startswith(_PNG_MAGIC):
                    raise RecordError(f"figures/replay-{name}.png: not a PNG image; re-run loadwatch replay")
                add(f"replay-{name}", f"Replayed log, {name}: the load estimate and the threshold "
                    "(dashed) per joint; shaded: the alarm is up.", png)
    checks = _summary_checks(design, sim, campaign)
    passed = all(c["passed"] for c in checks if c.get("verdict", True)) and bool(checks)
    context = {
        "spec": spec,
        "design": design,
        "sim": sim,
        "campaign": campaign,
        "replay": replay,
        "checks": checks,
        "passed": passed,
        "flags": sanity_flags(spec, design, sim),
        "figures": {f.key: f for f in figures},
        "figure_list": figures,
        "num": num,
        "ms": ms,
        "fa_rows_per_run": FALSE_ALARM_ROWS_PER_RUN,
        "false_alarm_rows": _false_alarm_rows(sim),
        "scored_runs": scored_runs(sim),
        "footer": {
            "version": __version__,
            "command": command,
            "records": [n for n in ("design.json", "sim.json", "campaign.json", "replay.json")
                        if (run_dir / n).is_file()],
            "synthesis_time_s": None if design is None else design["footer"]["wall_time_s"],
            "validation_time_s": None if sim is None else sim["footer"]["wall_time_s"],
        },
        "footer_mark": Markup(FOOTER_MARK),
    }
    html = _environment(autoescape=True).get_template("report.html.j2")
    md = _environment(autoescape=False).get_template("report.md.j2")
    return Report(html.render(**context, **_page_code()), md.render(**context), figures, passed,
                  bool(checks))


def _environment(*, autoescape: bool) -> jinja2.Environment:
    """Templates of the report; record text is data, escaped for HTML or defused for Markdown."""
    env = jinja2.Environment(
        loader=jinja2.PackageLoader("design.report", "templates"),
        autoescape=autoescape,
        finalize=None if autoescape else _markdown_text,
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
    )
    env.filters["num"] = num
    env.filters["ms"] = ms
    env.filters["code"] = _markdown_code_span
    return env


def _markdown_code_span(value: Any) -> Markup:
    """Record text as a Markdown code span outside a table.

    Inside a code span CommonMark reads no backslash escapes, so a ``|`` is
    left as it is (:func:`_markdown_text`'s ``\\|`` would show its backslash);
    a ``<`` that would open a tag is still written ``&lt;``, for renderers
    laxer than CommonMark.  The fence is longer than any run of backticks in
    the text, with a space inside it where the text starts or ends with one,
    and the text has no line break (a blank line would end the span's
    paragraph).
    """
    text = _TAG_START.sub("&lt;", " ".join(str(value).splitlines()))
    fence = "`" * (max((len(run) for run in re.findall(r"`+", text)), default=0) + 1)
    pad = " " if text.startswith("`") or text.endswith("`") else ""
    return Markup(f"{fence}{pad}{text}{pad}{fence}")


_TAG_START = re.compile(r"<(?=[A-Za-z/!?])")


def _markdown_text(value: Any) -> Any:
    """Record text in Markdown: a ``<`` that would open an HTML tag is written
    ``&lt;``, and ``\\`` and ``|`` are escaped.

    Markdown passes raw HTML through to the page; ``<=`` or ``< 1`` stay as
    they are.  A bare ``|`` in a table cell (a norm, ``||M' M^-1||``) would
    split the cell: ``\\|`` is a literal pipe in CommonMark text and in GFM
    table cells, and ``\\\\`` a literal backslash, so text that holds ``\\|``
    itself keeps it.  Code spans outside tables take :func:`_markdown_code_span`.
    """
    if isinstance(value, str) and not isinstance(value, Markup):
        return _TAG_START.sub("&lt;", value).replace("\\", "\\\\").replace("|", "\\|")
    return value


def _page_code() -> dict[str, Any]:
    """The page's own style and script, and a Content-Security-Policy that allows only them.

    The page is self-contained: images are ``data:`` URIs, the style and the
    one script are inline and named by their SHA-256, so no other script or
    style -- injected or not -- runs, and nothing is fetched.
    """
    loader = jinja2.PackageLoader("design.report", "templates")
    env = jinja2.Environment(loader=loader)
    style = loader.get_source(env, "report.css")[0]
    script = loader.get_source(env, "report.js")[0]

    def digest(text: str) -> str:
        return "'sha256-" + base64.b64encode(hashlib.sha256(text.encode()).digest()).decode() + "'"

    csp = (f"default-src 'none'; img-src data:; style-src {digest(style)}; "
           f"script-src {digest(script)}; base-uri 'none'; form-action 'none'")
    return {"style": Markup(style), "script": Markup(script), "csp": csp}


def write_report(run_dir: Path, *, command: str = "") -> tuple[Report, list[Path]]:
    """Render and write ``report.html``, ``report.md`` and ``report-figures/*.png``."""
    run_dir = Path(run_dir)
    report = render_report(run_dir, command=command)
    files = []
    for f in report.figures:
        path = run_dir / "report-figures" / f"{f.key}.png"
        atomic_write_bytes(path, f.png)
        files.append(path)
    atomic_write_bytes(run_dir / "report.html", report.html.encode())
    atomic_write_bytes(run_dir / "report.md", report.markdown.encode())
    return report, [run_dir / "report.html", run_dir / "report.md", *files]
