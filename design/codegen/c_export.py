"""C export of the runtime observers: ``observer.h`` and ``observer.c`` (C99).

``loadwatch export-c DIR --out OUTDIR`` turns ``DIR/gains.json`` into a
dependency-free observer for a robot controller: the PI observer's gain table
and cell lookup with hysteresis, the low-velocity band, the disturbance
observer, the threshold rule (scaled per threshold cell when the file has
learned scales) and the overload detector.  Numbers are written
with ``repr`` (shortest round trip), so the C tables hold exactly the doubles
of the gains file, and the code mirrors the numpy runtime operation for
operation.
"""

from __future__ import annotations

import math
import re
from pathlib import Path
from typing import Any

import jinja2
import numpy as np

from design.errors import UsageError
from design.records import SAFE_NAME_TEXT, atomic_write_bytes, check_gains_pair, is_safe_name
from observers import LowVelocityBand
from observers.core import INERTIA_FLOOR, PIVOT_RATIO, SAMPLE_LIMIT, SYMMETRY_TOLERANCE
from observers.gains import MONITOR_NAMES, VerifiedGains
from observers.pi import ArtifactError, PIObserver, load_gains

__all__ = ["closed_loop_source", "export_c", "observer_sources", "replay_source"]


# Text of a gains file that reaches the C sources: a spec name in comments and
# the spec hash in a string literal.  Only a safe name and hex digits can:
# nothing in them closes a comment, ends a string or starts a line.
_SHA256 = re.compile(r"[0-9a-f]{64}")


def _text_for_c(gains: dict[str, Any]) -> tuple[str, str]:
    name, digest = gains.get("spec_name"), gains.get("spec_sha256")
    if not is_safe_name(name):
        raise ArtifactError(f"spec_name: got {str(name)[:40]!r}; expected {SAFE_NAME_TEXT}, "
                            "as a spec's name is")
    if not (isinstance(digest, str) and _SHA256.fullmatch(digest)):
        raise ArtifactError(f"spec_sha256: got {str(digest)[:72]!r}; expected 64 lowercase hex "
                            "digits")
    return name, digest


def _c(x: float) -> str:
    text = repr(float(x))
    if not math.isfinite(float(x)):
        raise ValueError(f"non-finite constant {x!r} in the C export")
    return text if any(ch in text for ch in ".e") else text + ".0"


def _list(values: Any) -> str:
    return ", ".join(_c(v) for v in np.ravel(values))


def observer_sources(gains: dict[str, Any], verified: VerifiedGains | None = None) -> dict[str, str]:
    """``{"observer.h": ..., "observer.c": ...}`` for a gains file's content.

    ``verified`` is the table :func:`~observers.verify_gains` returned for
    ``gains``, if the caller has it; otherwise the file is verified here.

    Raises
    ------
    ArtifactError
        If the gains file fails the runtime's verification (types, ranges,
        coverage, stability: the size of every table is bounded there), or
        its spec name or hash is not of the alphabet that may appear in C
        source.
    """
    # The runtime's verification; the learned scales are read from its table,
    # the doubles numpy's monitors run.
    table = PIObserver(verified if verified is not None else gains).table
    spec_name, spec_sha256 = _text_for_c(gains)
    n = int(gains["n_joints"])
    ts = float(gains["sample_time_s"])
    obs = gains["observer"]
    det = gains["detector"]
    part = gains["partition"]
    lg = obs["load_gain"]
    qs = np.asarray(lg["qs_rad_s"], dtype=float)
    band = obs["band"]
    dwell = LowVelocityBand.from_seconds(band["enter_rad_s"], band["exit_rad_s"],
                                         band["exit_dwell_s"], ts).dwell
    dob_alpha = 1.0 - np.exp(-np.asarray(obs["dob_kd_rad_s"], dtype=float) * ts)
    thr = det["threshold"]
    envelope = thr["kind"] == "envelope"
    if envelope:
        b = thr["bounds"]
        base = np.asarray(thr["base_Nm"], dtype=float)
        floor = base / (1.0 - b["load_friction"])
        eps = (max(b["inertia"], b["mass"]), b["mass"], b["friction"])
        value = np.zeros(n)
    else:
        floor = np.zeros(n)
        eps = (0.0, 0.0, 0.0)
        value = np.asarray(thr["tau_Lmax_Nm"], dtype=float)
    pi_alpha = np.full(n, 1.0 - np.exp(-det["envelope_filter_rate_rad_s"] * ts))
    ko = np.asarray(obs["momentum_ko_rad_s"], dtype=float)
    # As observers.MomentumObserver computes them: e^(-K_O T) and 1 - e^(-K_O T).
    momentum_decay = np.exp(-ko * ts)
    momentum_alpha = 1.0 - np.exp(-ko * ts)

    config_axes = [a["breakpoints_rad"] for a in part["configuration"]]
    speed_axes = [a["breakpoints_rad_s"] for a in part["speed"]]
    codes = [2 * (len(bp) - 1) + 1 for bp in speed_axes]
    speed_strides = [1] * n
    for j in range(n - 2, -1, -1):
        speed_strides[j] = speed_strides[j + 1] * codes[j + 1]
    speed_total = speed_strides[0] * codes[0]
    counts = [len(bp) - 1 for bp in config_axes]
    config_strides = [speed_total] * max(1, len(counts))
    for a in range(len(counts) - 2, -1, -1):
        config_strides[a] = config_strides[a + 1] * counts[a + 1]
    pattern_stride = config_strides[0] * counts[0] if counts else speed_total
    workspace = part.get("structure", "cells") == "workspace"
    strides = (pattern_stride, config_strides, speed_strides)
    pi_table = _gain_table(gains["cells"], n, workspace, speed_axes, strides)
    kalman_table = _gain_table(gains["kalman"]["cells"], n, workspace, speed_axes, strides)
    # exp(x) for x below log(2^-60 F_CL / F_SCL) cannot change F_CL + F_SCL exp(x).
    exp_cut = []
    for f_cl, f_scl in zip(lg["F_CL"], lg["F_SCL"], strict=True):
        if f_scl == 0.0:
            exp_cut.append("1e308")  # the exp never matters
        elif f_cl <= 0.0:
            exp_cut.append("-1e308")  # it always does
        else:
            exp_cut.append(_c(math.log(f_cl / f_scl) - 60.0 * math.log(2.0)))
    # lw_load_gain's arithmetic at |v| = floor: x = |v| * (-1/qs), then the cut.
    floor_level = []
    for f_cl, f_scl, inv, cut, speed in zip(lg["F_CL"], lg["F_SCL"], (-1.0 / qs).tolist(),
                                            exp_cut, obs["schedule_floor_rad_s"], strict=True):
        x = float(speed) * inv
        floor_level.append(f_cl if x < float(cut) else f_cl + f_scl * math.exp(x))
    ctx = {
        "spec_name": spec_name,
        "spec_sha256": spec_sha256,
        "n": n,
        "ts": _c(ts),
        "cells": gains["cells"],
        "kalman_cells": gains["kalman"]["cells"],
        "F_CL": _list(lg["F_CL"]),
        "F_SCL": _list(lg["F_SCL"]),
        "neg_inv_qs": _list(-1.0 / qs),
        "schedule_floor": _list(obs["schedule_floor_rad_s"]),
        "band_enter": _list(band["enter_rad_s"]),
        "band_exit": _list(band["exit_rad_s"]),
        "band_dwell": dwell,
        "dob_alpha": _list(dob_alpha),
        "envelope": envelope,
        "threshold_value": _list(value),
        "envelope_floor": _list(floor),
        "eps_inertial": _c(eps[0]),
        "eps_mass": _c(eps[1]),
        "eps_friction": _c(eps[2]),
        "envelope_alpha_dob": _list(dob_alpha),
        "envelope_alpha_pi": _list(pi_alpha),
        "envelope_alpha_momentum": _list(momentum_alpha),
        "momentum_ko": _list(ko),
        "momentum_decay": _list(momentum_decay),
        "release_ratio": _c(det["release_ratio"]),
        "persistence": int(det["persistence_samples"]),
        "collision_window": int(det["collision_window_samples"]),
        "hysteresis": _c(part["hysteresis"]),
        "config_axes": [[_c(v) for v in a] for a in config_axes],
        "speed_axes": [[_c(v) for v in a] for a in speed_axes],
        "config_ptrs": ", ".join(f"lw_config_bp_{a}" for a in range(len(config_axes))) or "0",
        "config_lens": ", ".join(str(len(a)) for a in config_axes) or "0",
        "speed_ptrs": ", ".join(f"lw_speed_bp_{j}" for j in range(n)),
        "speed_lens": ", ".join(str(len(a)) for a in speed_axes),
        "config_strides": ", ".join(str(s) for s in config_strides[: len(counts)]) or "0",
        "speed_strides": ", ".join(str(s) for s in speed_strides),
        "pattern_stride": pattern_stride,
        "workspace": int(workspace),
        # A workspace design's position box: lower bound and span per joint.
        "position_lower": _list([lo for lo, _ in part["positions_rad"]] if workspace else [0.0] * n),
        "position_span": _list([hi - lo for lo, hi in part["positions_rad"]] if workspace else [0.0] * n),
        "pi_table": pi_table,
        "kalman_table": kalman_table,
        "learned": _learned_tables(table),
        "exp_cut": ", ".join(exp_cut),
        "floor_level": _list(floor_level),
        # The runtime's sample checks, so that C rejects exactly what numpy does.
        "sample_limit": _c(SAMPLE_LIMIT),
        "symmetry_tolerance": _c(SYMMETRY_TOLERANCE),
        "pivot_ratio": _c(PIVOT_RATIO),
        "inertia_floor": _c(INERTIA_FLOOR),
    }
    env = _templates()
    return {
        "observer.h": env.get_template("observer.h.j2").render(**ctx),
        "observer.c": env.get_template("observer.c.j2").render(**ctx),
    }


def _learned_tables(table: VerifiedGains) -> dict[str, Any] | None:
    """The learned threshold scales' C text (None without them).

    The scales are the verified table's doubles, the very ones
    :func:`observers.monitors_from_gains` hands to
    :class:`~observers.CellScaledThreshold`: per monitor, joint after joint,
    each joint's cells in :class:`~observers.ThresholdCells` order, so that
    joint ``j``'s cell ``c`` is entry ``offset[j] + c``.
    """
    if table.learned_scales is None:
        return None
    offsets, start = [], 0
    for row in table.learned_scales[MONITOR_NAMES[0]]:
        offsets.append(start)
        start += len(row)
    return {
        "size": start,
        "offsets": ", ".join(str(o) for o in offsets),
        "speed_counts": ", ".join(str(len(bp) - 1) for bp in table.speed_breakpoints),
        # Per configuration axis: its number of intervals (the mixed radix).
        "config_counts": [len(bp) - 1 for bp in table.config_breakpoints],
        # Six to a line, each joint's row starting a line.
        "scales": {name: ",\n".join("  " + _list(row[i : i + 6])
                                     for row in table.learned_scales[name]
                                     for i in range(0, len(row), 6))
                   for name in MONITOR_NAMES},
    }


def _gain_table(cells: list[dict[str, Any]], n: int, workspace: bool, speed_axes: list[Any],
                strides: tuple[int, list[int], list[int]]) -> dict[str, Any]:
    """One gain table's C text: lookup, cell indices, packed step matrices, certified flags.

    An empty table (a baseline designed nowhere) gets one zero cell that
    its lookup never selects: C has no empty arrays.
    """
    pattern_stride, config_strides, speed_strides = strides
    # A workspace design's one gain serves every state: no lookup table.
    lookup = np.full(1 if workspace else pattern_stride * (1 << n), -1, dtype=int)
    steps, indices, certified = [], [], []
    for slot, cell in enumerate(cells):
        key = sum(1 << (j - 1) for j in cell["observable"]) * pattern_stride
        key += sum(i * s for i, s in zip(cell["config_index"], config_strides, strict=False))
        for sp in cell["speed"]:
            j = sp["joint"] - 1
            m = len(speed_axes[j]) - 1
            code = 1 + sp["index"] + (0 if sp["sign"] > 0 else m)
            key += code * speed_strides[j]
        lookup[0 if workspace else key] = slot
        steps.append(np.asarray(cell["step_matrix"], dtype=float))
        indices.append(int(cell["index"]))
        certified.append(1 if cell["status"] == "verified" else 0)
    if len(cells) > 32767:
        raise ArtifactError("more than 32767 cells: the C lookup table uses 16-bit entries")
    # Columns that are non-zero in some cell, per row (isotropic gains leave
    # each row of the 3n x 6n step matrix n - 1 zeros per block).
    used = np.any(np.array(steps) != 0.0, axis=0) if steps else np.ones((3 * n, 6 * n), bool)
    counts_nz = used.sum(axis=1)
    nnz = max(1, int(counts_nz.max()))
    cols = [list(np.flatnonzero(row)) + [0] * (nnz - int(c)) for row, c in zip(used, counts_nz, strict=True)]
    if not steps:
        steps, indices, certified = [np.zeros((3 * n, 6 * n))], [-1], [0]
    # Padding entries (past a row's count) are zeros the product never reads.
    packed = [[[G[r, c] if k < counts_nz[r] else 0.0 for k, c in enumerate(cols[r])]
               for r in range(3 * n)] for G in steps]
    # The product row by row with its columns as constants, summed left to
    # right from 0.0 as the loop over the packed entries would (so the same
    # double): straight-line code, no index table.
    product = []
    for r in range(3 * n):
        terms = "".join(f" + g[{r}][{k}] * z[{int(c)}]" for k, c in enumerate(cols[r][: counts_nz[r]]))
        product.append(f"out[{r}] = 0.0{terms};")
    return {
        "count": len(steps),
        "lookup_size": int(lookup.size),
        "lookup_text": ",\n".join("  " + ", ".join(str(int(v)) for v in lookup[i : i + 24])
                                  for i in range(0, lookup.size, 24)),
        "cell_indices": ", ".join(str(i) for i in indices),
        "certified": ", ".join(str(c) for c in certified),
        "step_text": ",\n".join("  {" + ",\n   ".join("{" + _list(row) + "}" for row in G) + "}"
                                for G in packed),
        "product": product,
        "nnz": nnz,
    }


def _templates() -> jinja2.Environment:
    return jinja2.Environment(
        loader=jinja2.PackageLoader("design.codegen", "templates"),
        undefined=jinja2.StrictUndefined,
        keep_trailing_newline=True,
        trim_blocks=True,
        lstrip_blocks=True,
    )


def closed_loop_source(force_dim: int = 2) -> str:
    """C driver that runs a whole sampled closed loop in one call (``closed_loop.c``).

    It links with CasADi's code for the plant and the controller's model terms
    and with :func:`observer_sources`; :class:`sim.fast.CompiledLoop` calls it.
    ``force_dim`` is the number of contact-force entries per sample (2 in a
    plane; 3 per contact site of a URDF robot).
    """
    if not (isinstance(force_dim, int) and 2 <= force_dim <= 3 * 64):
        raise ValueError(f"force_dim: got {force_dim!r}; expected 2 (a plane) or 3 per contact site")
    return _templates().get_template("closed_loop.c.j2").render(force_dim=int(force_dim))


def replay_source() -> str:
    """C driver that replays blocks of logged rows through the exported observers (``replay.c``).

    It links with CasADi's code for the controller's model terms and with
    :func:`observer_sources`; :class:`sim.replay.CompiledReplay` calls it.
    """
    return _templates().get_template("replay.c.j2").render()


def export_c(run_dir: Path, out_dir: Path) -> list[Path]:
    """Write ``observer.h`` and ``observer.c`` for ``run_dir/gains.json`` into ``out_dir``."""
    gains_path = Path(run_dir) / "gains.json"
    if not gains_path.is_file():
        raise UsageError(f"{str(gains_path)!r} not found: run `loadwatch synthesize` first")
    check_gains_pair(Path(run_dir))
    sources = observer_sources(load_gains(gains_path))
    files = []
    for name, text in sources.items():
        path = Path(out_dir) / name
        atomic_write_bytes(path, text.encode())
        files.append(path)
    return files
