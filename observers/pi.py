r"""Gain-scheduled PI observer of eq 11 at run time (standard library + numpy).

The observer estimates ``x = (q, q', tau~)`` from ``y = (q, q')`` and the
controller's commanded acceleration ``u = q''_d + tau_PID``.  ``tau~`` holds
the loads of the observable joints and, for joints in the low-velocity band
(whose loads are held), a torque disturbance that absorbs their unknown
presliding friction.  Its gains come from ``gains.json`` (written by
``loadwatch synthesize``): one certified gain per cell of the scheduling space.

The corrections act in torque coordinates: with the scheduled coupling
``M = H(q)^-1 diag(F_L,s(q'), 1_b)`` at the measured state (``F_L,s`` is
``F_L`` at ``max(|q'|, 5 qs)``), ``xi = (q, q', M tau~)`` obeys the same
chain in every cell, and each sample is

.. math::

    \xi_\tau = M\,\tilde\tau,\qquad
    \hat\xi_{k+1} = G_c\,[\hat\xi_k;\; u_k;\; y_k - C\hat\xi_k],\qquad
    \tilde\tau = \mathrm{diag}(F_{L,s}, 1)^{-1} H\,\xi_\tau,

with ``G_c = [A_d, B_d, L_d]`` precomputed per cell: one matrix-vector
product per sample, into preallocated buffers.  The position estimate is kept
relative to the last measurement, ``dq = q_hat - q``, and the innovation
``y - C xi`` is formed first: the gain from a position error to the load is
about 1e6, so adding small numbers to large absolute angles would put their
last digit (4e-16 rad at 3 rad) into the estimate.  The chain's position
block feeds only itself, so ``G_c`` acts on ``dq`` in place of ``q_hat`` and
returns ``q_hat+ - q``.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np

from observers.core import BoolArray, ControllerSample, FloatArray, LoadGain, LowVelocityBand

__all__ = ["GAINS_SCHEMA_VERSION", "ArtifactError", "PIObserver", "load_gains"]

GAINS_SCHEMA_VERSION = 1
_TWO_PI = 2.0 * math.pi


class ArtifactError(ValueError):
    """A gains file that cannot be used, with the reason."""


def load_gains(path: str | Path) -> dict[str, Any]:
    """Read a gains file (JSON) with the standard library."""
    try:
        return json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ArtifactError(f"{path}: not a readable gains file ({exc})") from exc


def _wrap(angle: float) -> float:
    return (angle + math.pi) % _TWO_PI - math.pi


class _Axis:
    """Interval lookup with hysteresis at the borders."""

    def __init__(self, breakpoints: list[float], hysteresis: float, periodic: bool) -> None:
        self.bp = np.asarray(breakpoints, dtype=float)
        self.width = np.diff(self.bp)
        self.h = hysteresis
        self.periodic = periodic
        self.last = len(self.bp) - 2

    def locate(self, value: float, current: int) -> tuple[int, bool]:
        """``(interval, in_range)``; keeps ``current`` while inside its widened bounds."""
        if current >= 0:
            lo = self.bp[current] - self.h * self.width[current]
            hi = self.bp[current + 1] + self.h * self.width[current]
            if lo <= value <= hi or (
                self.periodic and (lo <= value - _TWO_PI <= hi or lo <= value + _TWO_PI <= hi)
            ):
                return current, True
        i = int(np.searchsorted(self.bp, value, side="right")) - 1
        if 0 <= i <= self.last:
            return i, True
        return (0 if i < 0 else self.last), False


class _Cell:
    __slots__ = ("G", "index", "out", "z")

    def __init__(self, record: dict[str, Any], n: int) -> None:
        self.index = int(record["index"])
        self.G = np.asarray(record["step_matrix"], dtype=float)
        expected = (3 * n, 6 * n)
        if self.G.shape != expected:
            raise ArtifactError(
                f"cell {self.index}: step_matrix shape {self.G.shape}, expected {expected}"
            )
        if not np.all(np.isfinite(self.G)):
            raise ArtifactError(f"cell {self.index}: non-finite gains")
        self.z = np.zeros(6 * n)
        self.out = np.zeros(3 * n)


class PIObserver:
    """Runtime PI observer over the cells of a gains file.

    Parameters
    ----------
    gains:
        The gains file's content (:func:`load_gains`) or its path.
    expected_spec_sha256:
        Refuse a gains file designed for another spec.
    sample_time_s:
        Refuse a gains file designed for another sample time.

    Attributes
    ----------
    estimate:
        Load estimates (Nm), held for joints in the band.
    observable:
        Per joint, outside the low-velocity band.
    gain:
        ``F_L(q')`` used this sample.
    in_range:
        The state lies inside the partition (else the nearest cell is used).
    has_gain:
        A verified gain exists for the current cell (else the estimate is held).
    valid:
        The inputs were finite (else nothing was updated).
    cell:
        Index of the current cell (-1 when no joint is observable).

    Raises
    ------
    ArtifactError
        On a schema version, spec hash, sample time or shape mismatch.
    """

    def __init__(
        self,
        gains: dict[str, Any] | str | Path,
        *,
        expected_spec_sha256: str | None = None,
        sample_time_s: float | None = None,
    ) -> None:
        data = load_gains(gains) if isinstance(gains, (str, Path)) else gains
        if not isinstance(data, dict):
            raise ArtifactError("gains file: expected a JSON object")
        version = data.get("schema_version")
        if version != GAINS_SCHEMA_VERSION:
            raise ArtifactError(
                f"gains file schema_version {version!r}, this runtime reads {GAINS_SCHEMA_VERSION}"
            )
        if expected_spec_sha256 is not None and data.get("spec_sha256") != expected_spec_sha256:
            raise ArtifactError(
                f"gains file was designed for spec {str(data.get('spec_sha256'))[:12]}, "
                f"not {expected_spec_sha256[:12]}: re-run synthesis"
            )
        ts = data.get("sample_time_s")
        if not isinstance(ts, (int, float)) or not ts > 0:
            raise ArtifactError(f"gains file sample_time_s {ts!r}: expected a positive number")
        if sample_time_s is not None and abs(ts - sample_time_s) > 1e-12 * max(ts, sample_time_s):
            raise ArtifactError(
                f"gains file sample time {ts} s differs from the controller's {sample_time_s} s"
            )
        try:
            n = int(data["n_joints"])
            obs = data["observer"]
            self.load_gain = LoadGain(obs["load_gain"]["F_CL"], obs["load_gain"]["F_SCL"],
                                      obs["load_gain"]["qs_rad_s"])
            self.schedule_floor = np.asarray(obs["schedule_floor_rad_s"], dtype=float)
            band = obs["band"]
            self.band = LowVelocityBand.from_seconds(
                band["enter_rad_s"], band["exit_rad_s"], band["exit_dwell_s"], ts
            )
            part = data["partition"]
            h = float(part["hysteresis"])
            self._config_axes = [_Axis(a["breakpoints_rad"], h, True) for a in part["configuration"]]
            self._speed_axes = [_Axis(a["breakpoints_rad_s"], h, False) for a in part["speed"]]
            records = data["cells"]
        except (KeyError, TypeError, ValueError) as exc:
            raise ArtifactError(f"gains file is missing or has a malformed field: {exc}") from exc
        if len(self._speed_axes) != n or len(self._config_axes) != n - 1:
            raise ArtifactError("gains file partition does not match n_joints")
        self.n = n
        self.sample_time_s = float(ts)
        self.spec_sha256 = data.get("spec_sha256")
        self._cells: dict[tuple[Any, ...], _Cell] = {}
        for rec in records:
            if rec.get("status") != "verified":
                raise ArtifactError(f"cell {rec.get('index')}: status {rec.get('status')!r} exported")
            key = (
                tuple(j - 1 for j in rec["observable"]),
                tuple(rec["config_index"]),
                tuple((s["sign"], s["index"]) for s in rec["speed"]),
            )
            self._cells[key] = _Cell(rec, n)
        self._q_ref = np.zeros(n)  # the last measured positions
        self._dq = np.zeros(n)  # q_hat - q_ref
        self.v_hat = np.zeros(n)
        self.estimate = np.zeros(n)
        self.disturbance = np.zeros(n)  # band joints' friction torque, Nm
        self.gain = np.zeros(n)
        self.observable: BoolArray = self.band.observable
        self.in_range = True
        self.has_gain = True
        self.valid = True
        self.cell = -1
        self._config_idx = [-1] * (n - 1)
        self._speed_idx = [-1] * n
        if self.schedule_floor.shape != (n,) or not np.all(self.schedule_floor > 0):
            raise ArtifactError("gains file schedule_floor_rad_s: expected n positive speeds")
        self._f = np.zeros(n)
        self._tau = np.zeros(n)
        self._xi = np.zeros(n)
        self._was_observable = np.zeros(n, dtype=bool)
        self._started = False

    @property
    def q_hat(self) -> FloatArray:
        """Position estimate (rad)."""
        return self._q_ref + self._dq

    def _sync(self, q: FloatArray, qdot: FloatArray) -> None:
        """Motion states onto the measurements."""
        self._q_ref[:] = q
        self._dq[:] = 0.0
        self.v_hat[:] = qdot

    def reset(self) -> None:
        """Forget the state; the next sample re-initialises the motion states."""
        self.estimate[:] = 0.0
        self.disturbance[:] = 0.0
        self._was_observable[:] = False
        self.band.reset()
        self.observable = self.band.observable
        self._config_idx = [-1] * (self.n - 1)
        self._speed_idx = [-1] * self.n
        self._started = False
        self.cell = -1

    def _to_torque(self, inertia: FloatArray) -> None:
        """``xi_tau = H^-1 (F~ tau~)`` into its buffer (``F~`` in ``_f``, ``tau~`` in ``_tau``)."""
        rhs = self._f * self._tau
        if self.n == 2:
            a, b, c, d = inertia[0, 0], inertia[0, 1], inertia[1, 0], inertia[1, 1]
            inv_det = 1.0 / (a * d - b * c)
            self._xi[0] = (d * rhs[0] - b * rhs[1]) * inv_det
            self._xi[1] = (a * rhs[1] - c * rhs[0]) * inv_det
        else:
            self._xi[:] = np.linalg.solve(inertia, rhs)

    def step(self, sample: ControllerSample) -> FloatArray:
        """Advance one sample; returns the load estimate (Nm)."""
        q, qdot, u, H = sample.q, sample.qdot, sample.u, sample.inertia
        self.valid = bool(
            np.all(np.isfinite(q)) and np.all(np.isfinite(qdot)) and np.all(np.isfinite(u))
            and np.all(np.isfinite(H))
        )
        if not self.valid:
            return self.estimate
        self.observable = observable = self.band.update(qdot)
        self.gain = self.load_gain(qdot)
        # F_L at max(|q'|, 5 qs): the scheduled gain of the torque coordinates.
        scheduled = self.load_gain(np.where(np.abs(qdot) < self.schedule_floor,
                                            np.copysign(self.schedule_floor, qdot), qdot))
        # A joint entering the band hands its modelled load friction to its
        # disturbance state; a joint leaving it drops the disturbance.
        entering = self._was_observable & ~observable
        self.disturbance[:] = np.where(
            observable, 0.0, np.where(entering, scheduled * self.estimate, self.disturbance)
        )
        self._was_observable[:] = observable
        if not self._started:
            self._sync(q, qdot)
            self._started = True
        obs = tuple(int(j) for j in np.flatnonzero(observable))
        if not obs:
            # Nothing to estimate: keep the motion states on the measurements.
            self._sync(q, qdot)
            self.cell = -1
            self.in_range = True
            self.has_gain = True
            return self.estimate
        in_range = True
        config = []
        for a, axis in enumerate(self._config_axes):
            i, ok = axis.locate(_wrap(float(q[a + 1])), self._config_idx[a])
            self._config_idx[a] = i
            config.append(i)
            in_range &= ok
        speed = []
        for j in obs:
            i, ok = self._speed_axes[j].locate(abs(float(qdot[j])), self._speed_idx[j])
            self._speed_idx[j] = i
            speed.append((1 if qdot[j] > 0 else -1, i))
            in_range &= ok
        self.in_range = in_range
        cell = self._cells.get((obs, tuple(config), tuple(speed)))
        if cell is None:
            # No certified gain here: hold the loads, keep the motion states on
            # the measurements so that the next certified cell starts clean.
            self.has_gain = False
            self.cell = -1
            self._sync(q, qdot)
            return self.estimate
        self.has_gain = True
        self.cell = cell.index
        np.copyto(self._f, np.where(observable, scheduled, 1.0))
        np.copyto(self._tau, np.where(observable, self.estimate, self.disturbance))
        self._to_torque(H)  # xi_tau = M tau~
        n = self.n
        z = cell.z
        # dq = q_hat - q = (q_ref - q) + dq_pred: the measured step is exact.
        np.subtract(self._q_ref, q, out=z[:n])
        z[:n] += self._dq
        z[n : 2 * n] = self.v_hat
        z[2 * n : 3 * n] = self._xi
        z[3 * n : 4 * n] = u
        np.negative(z[:n], out=z[4 * n : 5 * n])  # q - q_hat
        np.subtract(qdot, self.v_hat, out=z[5 * n :])
        np.dot(cell.G, z, out=cell.out)  # xi+ = [A_d, B_d, L_d] [xi; u; y - C xi]
        self._q_ref[:] = q
        self._dq[:] = cell.out[:n]  # q_hat+ - q
        self.v_hat[:] = cell.out[n : 2 * n]
        new = (H @ cell.out[2 * n :]) / self._f  # tau~ = diag(F~)^-1 H xi_tau
        np.copyto(self.estimate, new, where=observable)
        np.copyto(self.disturbance, new, where=~observable)
        return self.estimate
