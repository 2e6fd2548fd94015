"""Write a synthesis result: ``gains.json`` for the runtime, ``design.json`` as the record.

``gains.json`` carries only verified cells, with floats written exactly
(``repr`` round trip), so the runtime reproduces the design bit for bit.
Both files are written atomically (temporary file, then rename).
"""

from __future__ import annotations

import hashlib
import math
import platform
from pathlib import Path
from typing import Any

import clarabel
import control
import cvxpy
import numpy as np

from design import __version__
from design.assembly.monitors import runtime_settings
from design.records import atomic_write_bytes, json_bytes
from design.synthesis.cells import CellDesign, SynthesisResult
from design.synthesis.kalman import cell_centre_inertia
from design.synthesis.lmi import chain_matrices
from design.synthesis.systems import (
    bandwidth_rad_s,
    cell_error_system,
    dob_load_to_estimate,
    load_to_estimate,
    momentum_load_to_estimate,
)
from observers.gains import GAINS_SCHEMA_VERSION

__all__ = ["DESIGN_SCHEMA_VERSION", "design_record", "gains_record", "write_design"]

DESIGN_SCHEMA_VERSION = 1


def _solver_versions() -> dict[str, str]:
    return {"name": "CLARABEL", "clarabel": getattr(clarabel, "__version__", "unknown"),
            "cvxpy": cvxpy.__version__}


def _cell_common(d: CellDesign) -> dict[str, Any]:
    c = d.cell
    return {
        "index": c.index,
        "key": c.key(),
        "observable": [j + 1 for j in c.observable],
        "config_index": list(c.config_index),
        "config_rad": [list(iv) for iv in c.config],
        "speed": [
            {"joint": j + 1, "sign": s, "index": i, "range_rad_s": [lo, hi]}
            for j, (s, lo, hi), i in zip(c.observable, c.speed, c.speed_index, strict=True)
        ],
        "status": d.status,
    }


def _step_matrix(d: CellDesign) -> np.ndarray:
    """``[A_d, B_d, L_d]``, acting on ``[xi; u; y - C xi]``.

    The innovation is formed first: with absolute positions in ``xi`` and
    ``y`` a matrix acting on ``[xi; u; y]`` would subtract large, nearly equal
    products and lose digits in the load estimate.
    """
    disc = d.discrete
    return np.hstack([disc["A_d"], disc["B_d"], disc["L_d"]])


def gains_record(result: SynthesisResult) -> dict[str, Any]:
    """The runtime's gains file (verified cells only)."""
    spec = result.spec
    lpv = result.lpv
    assert spec.scheduling is not None and spec.lmi is not None
    cells, uncertified = [], []
    for d in result.cells:
        if not d.exported:
            # Listed so that the file covers its partition: a missing cell is
            # then a removed one, and the runtime refuses the file.
            common = _cell_common(d)
            uncertified.append({k: common[k] for k in ("index", "key", "observable", "config_index",
                                                       "speed", "status")})
            continue
        rec = _cell_common(d)
        rec.update(
            {
                "objective_Nm": d.objective,
                "step_matrix": _step_matrix(d).tolist(),
                "gain_torque_coordinates": d.gain.tolist(),
                "margins": {
                    "lmi_max_eig": d.verification["lmi_max_eig"],
                    "P_min_eig": d.verification["P_min_eig"],
                    "spectral_radius": d.verification["spectral_radius"],
                    "contraction_with_rate": d.verification["contraction_with_rate"],
                },
                "rate_bound_1_s": d.polytope.rate_bound,
                "time_scale_rad_s": d.scaling["time_scale_rad_s"],
                "solver": {
                    "status": d.solution.status,
                    "iterations": d.solution.iterations,
                    "solve_time_s": d.solution.solve_time_s,
                    "shared_with": d.shared_with,
                },
            }
        )
        cells.append(rec)
    settings = runtime_settings(spec)  # what the runtime monitors are built from
    return {
        "schema_version": GAINS_SCHEMA_VERSION,
        "kind": "loadwatch.gains",
        "spec_name": spec.name,
        "spec_sha256": spec.sha256,
        "package_version": __version__,
        "sample_time_s": spec.controller.sample_time_s,
        "n_joints": spec.n_joints,
        "formulation": spec.lmi.formulation,
        "observer": {**settings["observer"],
                     "schedule_floor_rad_s": lpv.schedule_floor.tolist()},
        "partition": {
            "configuration": [{"joint": j + 2, "breakpoints_rad": list(bp)}
                              for j, bp in enumerate(result.partition.config_breakpoints)],
            "speed": [{"joint": j + 1, "breakpoints_rad_s": list(bp)}
                      for j, bp in enumerate(result.partition.speed_breakpoints)],
            "hysteresis": result.partition.hysteresis,
            **({"structure": "workspace",
                # The joint-position box the design's bounds were sampled over:
                # the runtime is in range only inside it (and below the top speeds).
                "positions_rad": result.cells[0].scaling["workspace"]["covered_set"]["positions_rad"]}
               if _workspace(result) else {}),
        },
        "detector": settings["detector"],
        # Threshold scales learned from healthy runs (design.validation.learning), if any.
        "learned_thresholds": None,
        "solver": _solver_versions(),
        "cells": cells,
        "uncertified": uncertified,
        "kalman": _kalman_table(result),
    }


_KALMAN_TEXT = (
    "the baseline: per cell, the steady-state Kalman predictor gain (control.dlqe) of the "
    "torque-coordinate chain frozen at the cell's centre, with the mean-square design's noise "
    "model and decay rate (design.synthesis.kalman); no certificate over the cell: a cell "
    "failing the discrete checks runs uncertified (status failed_verification)"
)


def _kalman_table(result: SynthesisResult) -> dict[str, Any]:
    """The scheduled Kalman filter's cells, in the layout of the PI observer's."""
    cells, uncertified = [], []
    for k in result.kalman:
        common = _cell_common(k.design)
        common["status"] = k.status
        if not k.discrete:  # not designed, or unstable: the runtime holds there
            uncertified.append({key: common[key] for key in ("index", "key", "observable",
                                                             "config_index", "speed", "status")})
            continue
        disc = k.discrete
        cells.append({
            **common,
            "step_matrix": np.hstack([disc["A_d"], disc["B_d"], disc["L_d"]]).tolist(),
            "margins": {"spectral_radius": k.verification["spectral_radius"],
                        "contraction_with_rate": k.verification["contraction_with_rate"]},
            "failures": list(k.verification["failures"]),
            "rate_bound_1_s": k.design.polytope.rate_bound,
            "time_scale_rad_s": k.design.scaling["time_scale_rad_s"],
            "centre_config_rad": k.centre_config_rad,
            "load_rms_at_centre_Nm": k.load_rms_Nm,
        })
    return {"design": _KALMAN_TEXT, "cells": cells, "uncertified": uncertified}


def _workspace(result: SynthesisResult) -> bool:
    assert result.spec.scheduling is not None
    return result.spec.scheduling.structure == "workspace"


def _switching_certificates(result: SynthesisResult) -> list[dict[str, Any]]:
    """Which stability certificate holds where (the design record's statement)."""
    assert result.spec.lmi is not None
    if _workspace(result):
        return [
            {
                "cells": "every state of the covered set (design.json: workspace.covered_set)",
                "certificate": "robust exponential stability in torque coordinates: one Lyapunov "
                "matrix and one gain for every configuration, speed and set of observable joints, "
                "with the decay rate kept while the coordinates turn at up to the rate bound "
                "(||M' M^-1|| <= delta); the bounds are sampled over the joints' ranges and "
                "checked again at fresh random states, not proven",
            },
            {
                "cells": "a joint entering or leaving the low-velocity band",
                "certificate": "none: its column of M changes from F_L,s to 1 (its load is held "
                "and its friction estimated as a disturbance), a jump no common quadratic "
                "function covers",
            },
        ]
    common = result.spec.lmi.lyapunov == "common"
    out = [
        {
            "cells": "each cell: its intervals widened on both sides by the lookup hysteresis "
            f"({100 * result.partition.hysteresis:g} % of each interval's width), every state "
            "the runtime keeps its gain at (config_rad, range_rad_s)",
            "certificate": "robust exponential stability in torque coordinates: one Lyapunov "
            "matrix for every state in the cell, with the decay rate kept while the "
            "coordinates turn at up to the cell's rate bound (||M' M^-1|| <= delta)",
        },
        {
            "cells": "cells with the same observable joints and velocity signs",
            "certificate": (
                "one Lyapunov matrix per group (lyapunov: common): quadratic stability under "
                "arbitrary switching between the group's cells (the torque coordinates are "
                "continuous across their borders)"
                if common
                else "per-cell Lyapunov matrices only: switching between neighbours is not "
                "certified, it is slowed by the lookup hysteresis "
                f"({100 * result.partition.hysteresis:g} % of a cell's width)"
            ),
        },
        {
            "cells": "across a velocity reversal",
            "certificate": "none: F_L changes sign through the low-velocity band, where the "
            "load estimate is held and the torque coordinates are undefined; no common "
            "Lyapunov matrix exists across the sign change",
        },
    ]
    return out


_POLYTOPE_TEXT = {
    "adjugate": "H^-1 F_L = (1/det H) adj(H0 + cos(q2) H1) diag(F_L): multi-affine in "
    "(1/det H, cos q2, |F_L,i|); noise input and output map likewise in (1/det H, cos q2) "
    "and (cos q2, 1/|F_L,s,i|)",
    "workspace": "one vertex over the whole covered set: the noise input enters as beta I, "
    "beta >= ||H^-1 diag(nu)||; the turning rate as delta >= sum_a v_top,a ||H^-1 dH/dq_a||; "
    "the output map through lambda >= ||H||: each 1.1 x its largest value over scrambled Sobol "
    "points of the joints' position ranges (design.synthesis.workspace), checked again by the "
    "verification at fresh random states",
    "norm_bounded": "H = H0 + sum_m cos(psi_m) H_m: the output map diag(1/F_L,s) H is "
    "multi-affine in (cos psi_m, 1/|F_L,s,i|); the noise input H^-1 diag(nu) enters as beta I, "
    "beta = 1.05 x the largest ||H^-1 diag(nu)||_2 on a 41-point grid per configuration angle "
    "of the cell (checked again at random interior points by the verification)",
}


def design_record(result: SynthesisResult, command: str = "") -> dict[str, Any]:
    """The full design record (every cell, exported or not)."""
    spec = result.spec
    assert spec.lmi is not None and spec.scheduling is not None
    cells = []
    for d in result.cells:
        rec = _cell_common(d)
        poly = d.polytope
        if poly.parametrisation == "workspace":
            polytope: dict[str, Any] = {
                "parametrisation": poly.parametrisation,
                "load_gain": [list(r) for r in poly.load_gain],
                "scheduled_gain": [r[0] for r in poly.scheduled_gain],
                "vertices": 1,
                "noise_gain_bound": poly.noise_gain,
                "model_error_level_Nm": poly.nu.tolist(),
                **{k: v for k, v in d.scaling["workspace"].items() if k != "covered_set"},
            }
        else:
            polytope = {
                "parametrisation": poly.parametrisation,
                "theta_inv_det_H": list(poly.theta),
                "cosines": {name: list(r) for name, r in
                            zip(result.lpv.cosine_names(), poly.cosines, strict=True)},
                "load_gain": [list(r) for r in poly.load_gain],
                "vertices": len(poly.vertex_params),
                "noise_gain_bound": poly.noise_gain,
                "model_error_level_Nm": poly.nu.tolist(),
            }
        rec.update(
            {
                "objective_Nm": d.objective,
                "diagnosis": d.diagnosis,
                "polytope": polytope,
                "solver": None if d.solution is None else {
                    "status": d.solution.status,
                    "iterations": d.solution.iterations,
                    "solve_time_s": d.solution.solve_time_s,
                    "wall_time_s": d.solution.wall_time_s,
                    "shared_with": d.shared_with,
                    # How far lmi.minimum_variance_gain moved the solver's Y (0: not at all).
                    "gain_step": d.solution.gain_step,
                },
                "verification": d.verification,
                "scaling": d.scaling,
            }
        )
        if d.exported:
            cl = np.linalg.eigvals(_continuous_closed_loop(d))
            rec["poles_continuous_rad_s"] = [[float(z.real), float(z.imag)] for z in cl]
            zd = np.linalg.eigvals(d.discrete["transition"])
            rec["poles_discrete"] = [[float(z.real), float(z.imag)] for z in zd]
            rec["rate_bound_1_s"] = poly.rate_bound
        cells.append(rec)
    statuses: dict[str, int] = {}
    for d in result.cells:
        statuses[d.status] = statuses.get(d.status, 0) + 1
    # Load-error bounds: the empty pattern's cells bound the disturbances' error.
    objectives = [d.objective for d in result.cells
                  if d.exported and d.objective is not None and d.cell.observable]
    return {
        "schema_version": DESIGN_SCHEMA_VERSION,
        "kind": "loadwatch.design",
        "package_version": __version__,
        "spec_name": spec.name,
        "spec_sha256": spec.sha256,
        "spec": spec.to_mapping(),
        "sample_time_s": spec.controller.sample_time_s,
        "options": {
            "formulation": spec.lmi.formulation,
            "decay_rate_rad_s": spec.lmi.decay_rate_rad_s,
            "pole_disk_radius_rad_s": spec.lmi.pole_disk_radius_rad_s,
            "lyapunov": spec.lmi.lyapunov,
            "margin": spec.lmi.margin,
            "model_error_bounds": spec.lmi.model_error_bounds.to_mapping(),
        },
        "model": {
            "n_joints": spec.n_joints,
            "scheduling_variables": ([] if _workspace(result) else
                                     [f"q{j + 2}" for j in range(spec.n_joints - 1)])
            + [f"qd{j + 1}" for j in range(spec.n_joints)],
            "A": "[[0, I, 0], [0, 0, -H(q)^-1 F_L(q')], [0, 0, 0]] (eq 11)",
            "torque_coordinates": "xi = (e_q, e_v, M e_tau~), M = H^-1 diag(F_L,s, 1_band), "
            "F_L,s = F_L(max(|q'|, 5 qs)): the error chain is the same in every cell",
            "polytope": " / ".join(_POLYTOPE_TEXT[kind] for kind in
                                   sorted({d.polytope.parametrisation for d in result.cells})),
        },
        "summary": {
            "cells": len(result.cells),
            "statuses": statuses,
            "unique_problems": result.unique_problems,
            "objective_range_Nm": [min(objectives), max(objectives)] if objectives else None,
            "all_verified": result.feasible,
        },
        "switching_certificates": _switching_certificates(result),
        **({"workspace": {"structure": "workspace",
                          "covered_set": result.cells[0].scaling["workspace"]["covered_set"]}}
           if _workspace(result) else {}),
        "solver": _solver_versions(),
        "frequency_responses": _frequency_responses(result),
        "kalman": _kalman_record(result),
        "cells": cells,
        "footer": {"command": command, "wall_time_s": result.wall_time_s,
                   "workers": result.workers, "cluster": result.cluster,
                   "python": platform.python_version()},
    }


def _kalman_record(result: SynthesisResult) -> dict[str, Any]:
    """The scheduled Kalman filter per cell: what the checks found, its poles and noise."""
    statuses: dict[str, int] = {}
    cells = []
    for k in result.kalman:
        statuses[k.status] = statuses.get(k.status, 0) + 1
        rec: dict[str, Any] = {"index": k.design.cell.index, "key": k.design.cell.key(),
                               "status": k.status}
        if k.verification:
            contraction = k.verification["contraction_with_rate"]
            rec.update({
                "failures": list(k.verification["failures"]),
                "spectral_radius": k.verification["spectral_radius"],
                "contraction_with_rate": contraction if math.isfinite(contraction) else None,
                "runs": bool(k.discrete),  # an unstable gain is held, not run
            })
        if k.discrete:
            z = np.linalg.eigvals(k.discrete["transition"])
            rec.update({
                "slowest_pole_rad_s": float(-math.log(np.abs(z).max()) / result.spec.controller.sample_time_s),
                "centre_config_rad": k.centre_config_rad,
                "load_rms_at_centre_Nm": k.load_rms_Nm,
            })
        cells.append(rec)
    rms = [v for k in result.kalman for v in k.load_rms_Nm]
    return {
        "design": _KALMAN_TEXT,
        "summary": {"cells": len(cells), "statuses": statuses,
                    "load_rms_at_centre_Nm_range": [min(rms), max(rms)] if rms else None},
        "cells": cells,
    }


def _frequency_responses(result: SynthesisResult) -> dict[str, Any] | None:
    """|load -> estimate| and step responses of representative cells and of the baselines.

    With one gain per joint in torque coordinates (``L~ = l (x) I``) a cell's
    transfer from the load to its estimate does not depend on the state
    (``M`` cancels): it is computed with the coordinates frozen at ``H = I``,
    ``F~ = 1``.  The representative cells are those of the lowest, median and
    highest bandwidth; the DOB and the momentum observer are the first-order
    filters of :mod:`design.synthesis.systems`, per joint.
    """
    spec = result.spec
    n, ts = spec.n_joints, spec.controller.sample_time_s
    # Cells that share a solved problem share its gain: each gain once; the
    # empty pattern's cells estimate no load.
    verified = [d for d in result.cells
                if d.status == "verified" and d.shared_with is None and d.cell.observable]
    if not verified:
        return None
    w = np.logspace(-1, math.log10(math.pi / ts), 160, endpoint=False)
    steps = np.arange(0, int(round(0.25 / ts)) + 1)

    def response(sys: Any) -> dict[str, Any]:
        mag = np.asarray(control.frequency_response(sys, w).magnitude).reshape(-1)
        step = control.step_response(sys, T=steps * ts)
        return {"magnitude": mag.tolist(), "step": np.asarray(step.outputs).reshape(-1).tolist()}

    systems = []
    for d in verified:
        err = cell_error_system(_step_matrix(d), n, ts, np.eye(n), np.ones(n))
        sys = load_to_estimate(err)[0, 0]
        systems.append((bandwidth_rad_s(sys), d, sys))
    systems.sort(key=lambda item: (math.inf if item[0] is None else item[0], item[1].cell.index))
    picks = sorted({0, len(systems) // 2, len(systems) - 1})
    ko = spec.observers.momentum_ko_rad_s
    # The Kalman gain is not one per joint: its response depends on the state.
    # At the centre of the same cells, with the scheduled gain of their slowest speed.
    kalman = {k.design.cell.index: k for k in result.kalman if k.discrete}
    kalman_curves = []
    for i in picks:
        d = systems[i][1]
        k = kalman.get(d.cell.index)
        if k is None:
            continue
        _, H = cell_centre_inertia(d, result.lpv)
        f = np.ones(n)
        for slot, j in enumerate(d.cell.observable):
            f[j] = d.polytope.signs[slot] * d.polytope.scheduled_gain[slot][1]
        step = np.hstack([k.discrete["A_d"], k.discrete["B_d"], k.discrete["L_d"]])
        sys = load_to_estimate(cell_error_system(step, n, ts, H, f))[0, 0]
        kalman_curves.append({"cell": d.cell.key(), "bandwidth_rad_s": bandwidth_rad_s(sys),
                              **response(sys)})
    return {
        "frequencies_rad_s": w.tolist(),
        "step_times_s": (steps * ts).tolist(),
        "pi": [{"cell": systems[i][1].cell.key(), "bandwidth_rad_s": systems[i][0],
                **response(systems[i][2])} for i in picks],
        "dob": [{"joint": j + 1, "bandwidth_rad_s": bandwidth_rad_s(sys), **response(sys)}
                for j, sys in enumerate(dob_load_to_estimate(k, ts) for k in spec.observers.dob.kd_rad_s)],
        "momentum": [{"joint": j + 1, "bandwidth_rad_s": bandwidth_rad_s(sys), **response(sys)}
                     for j, sys in enumerate(momentum_load_to_estimate(k, ts) for k in ko)],
        "kalman": kalman_curves,
        "bandwidth_rad_s_range": [systems[0][0], systems[-1][0]],
        "how": "python-control: each verified cell's error system (design.synthesis.systems), "
               "load -> estimate of joint 1 (the same for every joint: one gain per joint in "
               "torque coordinates); cells of the lowest, median and highest bandwidth; the "
               "Kalman filter's, whose gain is not one per joint, at those cells' centres",
    }


def _continuous_closed_loop(d: CellDesign) -> np.ndarray:
    """``A - L~ C`` of the torque-coordinate chain (the cell's error poles)."""
    n = d.lmi.n
    A, _, C, _ = chain_matrices(n)
    return A - d.gain @ C


def write_design(result: SynthesisResult, out_dir: Path, command: str = "",
                 record: dict[str, Any] | None = None) -> list[Path]:
    """Write ``gains.json`` (exact floats) and ``design.json``; returns the paths.

    ``record`` is :func:`design_record`'s for ``result`` if the caller has it
    (it is built here otherwise); it gets the gains file's hash.

    Each file is written atomically, the gains file first; ``design.json``
    holds the gains file's SHA-256 (``gains_sha256``), so a pair torn by a
    kill between the two renames -- a new gains file beside an old design
    record -- is recognised and refused (:func:`design.records.check_gains_pair`).
    The same hash is kept as ``synthesized_gains_sha256``, which learning
    leaves as it is: a pair torn by an interrupted ``loadwatch learn`` is
    told apart from one torn by synthesis.
    """
    out_dir = Path(out_dir)
    gains_path = out_dir / "gains.json"
    design_path = out_dir / "design.json"
    gains_bytes = json_bytes(gains_record(result), digits=None)
    record = design_record(result, command) if record is None else record
    record["gains_sha256"] = hashlib.sha256(gains_bytes).hexdigest()
    record["synthesized_gains_sha256"] = record["gains_sha256"]
    design_bytes = json_bytes(record, digits=8)
    atomic_write_bytes(gains_path, gains_bytes)
    atomic_write_bytes(design_path, design_bytes)
    return [gains_path, design_path]
