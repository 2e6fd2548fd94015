"""The log format: one row per controller period, one column per quantity and joint.

A log holds what a computed-torque controller knows each period (eq 2:
``tau = H(q) u + h(q, q') + tau_FSS(q')`` with ``u = q''_d + tau_PID``):

==================  ========  =====================================================
column              unit      meaning
==================  ========  =====================================================
``t_s``             s         time of the sample, strictly increasing
``q{j}_rad``        rad       measured position of joint ``j`` (1-based)
``qd{j}_rad_s``     rad/s     measured velocity
``qdd_d{j}_rad_s2`` rad/s^2   reference acceleration the controller fed forward
``tau_pid{j}_rad_s2`` rad/s^2 the PD/PID term of ``u`` (an acceleration, eq 2)
``tau{j}_Nm``       N m       commanded joint torque
``tau_motor{j}_Nm`` N m       measured motor torque (optional)
``temp{j}_C``       deg C     joint temperature (optional)
``load{j}_Nm``      N m       known joint load: the payload's share an experiment
                              prescribes (optional; ``loadwatch identify`` needs it)
==================  ========  =====================================================

``t_s``, ``q`` and ``qd`` are required; the monitors need ``qdd_d`` and
``tau_pid`` as well (the DOB of eq 14 reads ``tau_PID``, the envelope
threshold of eq 10 ``q''_d``).  A simulated run adds its ground truth in
columns that start with ``truth_`` (never read as measurements):
``truth_q{j}_rad``, ``truth_qd{j}_rad_s`` (the state without measurement
noise), ``truth_load{j}_Nm`` (the load applied), ``truth_load_nominal{j}_Nm``
(the load without its noise, eq 7 with the fault's multiplier) and
``truth_fault{j}`` (1 while a fault's window covers joint ``j``).

A CSV log starts with one comment line, ``# loadwatch-log {json}``, whose
JSON holds the metadata (format version, joints, sample time, spec,
scenario, controller, faults); a Parquet log keeps the same JSON in its
schema metadata under ``loadwatch-log``.  Floats are written with 17
significant digits, so a log reads back bit for bit.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path
from typing import Any

import numpy as np

from design.errors import UsageError
from design.records import atomic_write_bytes
from sim.closed_loop import SimResult
from sim.faults import CollisionFault, affected_joints

__all__ = ["LOG_FORMAT_VERSION", "QUANTITIES", "TRUTH_QUANTITIES", "column_name", "log_from_run",
           "write_log"]

LOG_FORMAT_VERSION = 1
METADATA_KEY = "loadwatch-log"

#: Per-joint quantities a controller logs: unit suffix and meaning.
QUANTITIES: dict[str, tuple[str, str]] = {
    "q": ("rad", "measured position"),
    "qd": ("rad_s", "measured velocity"),
    "qdd_d": ("rad_s2", "reference acceleration fed forward"),
    "tau_pid": ("rad_s2", "PD/PID term of the computed-torque input u (eq 2)"),
    "tau": ("Nm", "commanded joint torque"),
    "tau_motor": ("Nm", "measured motor torque"),
    "temp": ("C", "joint temperature"),
    "load": ("Nm", "known joint load (the payload an experiment prescribes)"),
}
#: Ground truth of a simulated run.
TRUTH_QUANTITIES: dict[str, tuple[str, str]] = {
    "truth_q": ("rad", "true position (no measurement noise)"),
    "truth_qd": ("rad_s", "true velocity (no measurement noise)"),
    "truth_load": ("Nm", "joint load applied"),
    "truth_load_nominal": ("Nm", "joint load without its noise (eq 7 with the fault's multiplier)"),
    "truth_fault": ("", "1 while a fault's window covers the joint"),
}
REQUIRED = ("q", "qd")


def column_name(quantity: str, joint: int) -> str:
    """The column of ``quantity`` for 1-based ``joint``: ``q1_rad``, ``truth_fault2``."""
    unit = {**QUANTITIES, **TRUTH_QUANTITIES}[quantity][0]
    return f"{quantity}{joint}_{unit}" if unit else f"{quantity}{joint}"


def _fault_record(f: Any) -> dict[str, Any]:
    rec = {"kind": type(f).__name__.removesuffix("Fault").lower(), "start_s": f.start_s,
           "end_s": f.end_s}
    for key in ("joint", "magnitude", "rise_s"):
        if hasattr(f, key):
            rec[key] = getattr(f, key)
    if isinstance(f, CollisionFault):
        rec["force_N"] = [float(v) for v in np.atleast_1d(f.force_N)]
    return rec


def log_from_run(result: SimResult, metadata: dict[str, Any] | None = None
                 ) -> tuple[np.ndarray, dict[str, np.ndarray], dict[str, Any]]:
    """The log of a simulated run: ``(t_s, {quantity: (N, n) array}, metadata)``.

    The measurements are what the controller was given (true state plus the
    run's measurement noise, the same sums the loop formed), so a replay of
    the log feeds the monitors the very samples the run did.
    """
    sig = result.signals
    t = np.asarray(sig["t"], dtype=float)
    n = result.q.shape[1]
    fault = np.zeros((t.size, n))
    for f in result.scenario.faults:
        active = (t >= f.start_s) & (t < f.end_s)
        fault[np.ix_(active, list(affected_joints(f, n)))] = 1.0
    columns = {
        "q": result.q + sig["q_noise"],
        "qd": result.qd + sig["qd_noise"],
        "qdd_d": np.asarray(sig["qdd_d"], dtype=float),
        "tau_pid": result.tau_pid,
        "tau": result.tau,
        # What the operator knows: the scenario's payload, not its noise or a fault.
        "load": np.broadcast_to(np.asarray(result.scenario.nominal_load_Nm, dtype=float), (t.size, n)),
        "truth_q": result.q,
        "truth_qd": result.qd,
        "truth_load": np.asarray(sig["tau_L"], dtype=float),
        "truth_load_nominal": np.asarray(sig["tau_L_clean"], dtype=float),
        "truth_fault": fault,
    }
    meta = {
        "format": METADATA_KEY, "version": LOG_FORMAT_VERSION, "n_joints": n,
        "sample_time_s": result.scenario.sample_time_s, "scenario": result.scenario.name,
        "controller": result.controller, "seed": result.scenario.seed,
        "faults": [_fault_record(f) for f in result.scenario.faults],
        **(metadata or {}),
    }
    return t, columns, meta


def _table(t: np.ndarray, columns: dict[str, np.ndarray]) -> tuple[list[str], np.ndarray]:
    names, blocks = ["t_s"], [t[:, None]]
    for quantity, values in columns.items():
        values = np.asarray(values, dtype=float)
        if values.ndim != 2 or values.shape[0] != t.size:
            raise ValueError(f"{quantity}: expected ({t.size}, n) values, got {values.shape}")
        names += [column_name(quantity, j + 1) for j in range(values.shape[1])]
        blocks.append(values)
    return names, np.hstack(blocks)


def write_log(path: str | Path, t: np.ndarray, columns: dict[str, np.ndarray],
              metadata: dict[str, Any]) -> Path:
    """Write a log as CSV (``.csv``) or Parquet (``.parquet``), atomically (no partial file).

    Raises
    ------
    UsageError
        For another suffix, or Parquet without pyarrow.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".csv", ".parquet"):
        raise UsageError(f"--log: {str(path)!r}: expected a file ending in .csv or .parquet")
    names, table = _table(np.asarray(t, dtype=float), columns)
    meta_text = json.dumps(metadata, sort_keys=True, allow_nan=False)
    if suffix == ".csv":
        buf = io.StringIO()
        buf.write(f"# {METADATA_KEY} {meta_text}\n")
        csv.writer(buf, lineterminator="\n").writerow(names)
        # 17 significant digits: every double reads back unchanged.
        np.savetxt(buf, table, fmt="%.17g", delimiter=",")
        data = buf.getvalue().encode("utf-8")
    else:
        pa, pq = pyarrow_modules("--log")
        schema = pa.schema([pa.field(name, pa.float64()) for name in names],
                           metadata={METADATA_KEY: meta_text})
        sink = io.BytesIO()
        # Row groups of 64 k rows: a reader decodes one at a time, so memory does not grow with the log.
        pq.write_table(pa.Table.from_arrays([pa.array(table[:, i]) for i in range(table.shape[1])],
                                            schema=schema), sink, row_group_size=65536)
        data = sink.getvalue()
    atomic_write_bytes(path, data)
    return path


def pyarrow_modules(field: str) -> tuple[Any, Any]:
    """``(pyarrow, pyarrow.parquet)``, or a usage error naming ``field`` without them."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError as exc:
        raise UsageError(f"{field}: Parquet logs need pyarrow: pip install 'loadwatch[logs]' "
                         "(from a checkout: pip install '.[logs]')") from exc
    return pa, pq
