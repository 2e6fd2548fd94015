r"""Gain-scheduled PI observer of eq 11 at run time (standard library + numpy).

The observer estimates ``x = (q, q', tau~)`` from ``y = (q, q')`` and the
controller's commanded acceleration ``u = q''_d + tau_PID``.  ``tau~`` holds
the loads of the observable joints and, for joints in the low-velocity band
(whose loads are held), a torque disturbance that absorbs their unknown
presliding friction; with every joint in the band, only those disturbances
(the cells of the empty pattern), so that they are current when a joint
leaves the band.  Its gains come from ``gains.json`` (written by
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

Everything around that product -- the band, ``F_L``, the cell lookup, the
change of coordinates -- works on Python floats joint by joint: on two or
three joints a numpy call costs more than its arithmetic.  The product itself
stays one numpy call on preallocated buffers (a 3n x 6n matrix is where numpy
pays), so it is the same call on the same numbers as before.
"""

from __future__ import annotations

import math
import struct
from bisect import bisect_right
from pathlib import Path
from typing import Any

import numpy as np

from observers.core import (
    BoolArray,
    ControllerSample,
    FloatArray,
    LoadGain,
    LowVelocityBand,
    PerSampleArray,
    SampleFault,
    SampleReader,
    divide,
    matvec,
)
from observers.gains import (
    GAINS_SCHEMA_VERSION,
    ArtifactError,
    GainsCell,
    VerifiedGains,
    load_gains,
    verify_gains,
    widened_interval,
)

__all__ = ["GAINS_SCHEMA_VERSION", "ArtifactError", "PIObserver", "load_gains"]

_TWO_PI = 2.0 * math.pi


class _Axis:
    """Interval lookup with hysteresis at the borders."""

    def __init__(self, breakpoints: list[float], hysteresis: float, periodic: bool) -> None:
        self.bp = np.asarray(breakpoints, dtype=float)
        self.h = hysteresis
        self.periodic = periodic
        self.last = len(self.bp) - 2
        self.count = self.last + 1  # intervals
        # The widened bounds of every interval, once, as Python floats (the
        # same expressions locate() used to evaluate every sample).
        edges = zip(self.bp[:-1].tolist(), self.bp[1:].tolist(), strict=True)
        self.bounds = [widened_interval(lo, hi, self.h) for lo, hi in edges]
        self._bp = self.bp.tolist()

    def locate(self, value: float, current: int) -> tuple[int, bool]:
        """``(interval, in_range)``; keeps ``current`` while inside its widened bounds."""
        if current >= 0:
            lo, hi = self.bounds[current]
            if lo <= value <= hi or (
                self.periodic and (lo <= value - _TWO_PI <= hi or lo <= value + _TWO_PI <= hi)
            ):
                return current, True
        i = bisect_right(self._bp, value) - 1  # numpy.searchsorted(bp, value, "right") - 1
        if 0 <= i <= self.last:
            return i, True
        return (0 if i < 0 else self.last), False


class _Cell:
    __slots__ = ("G", "certified", "index")

    def __init__(self, cell: GainsCell) -> None:
        self.index = cell.index
        self.G = cell.step_matrix
        self.certified = cell.certified


_NUMERIC = int(SampleFault.NUMERIC)
_FAULT_NONE = SampleFault.NONE  # bound once: enum attribute access is slow per sample


class PIObserver:
    """Runtime PI observer over the cells of a gains file.

    Parameters
    ----------
    gains:
        The gains file's content (:func:`load_gains`), its path, or a table
        :func:`~observers.gains.verify_gains` returned; a file is verified
        (types, ranges, coverage of the partition, stability of every cell)
        before anything is built from it.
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
        The state lies inside the partition (else the nearest cell is used);
        for a workspace design, inside its covered set: every speed up to its
        top and every angle in its position range.
    has_gain:
        A gain exists for the current cell (else the estimate is held).
    gain_certified:
        That gain passed the synthesis's checks: always, in the PI
        observer's table; in a baseline's (the Kalman filter's,
        :meth:`VerifiedGains.kalman_table`) a gain that failed them runs
        uncertified.
    certified:
        ``in_range and has_gain and gain_certified``: this sample's estimate
        rests on a certified gain for the state.
    valid:
        The last sample was used.  A sample with a non-finite or absurd value
        or an inertia matrix that is not symmetric positive definite is rejected
        (nothing moves); :attr:`sample_fault` says why, and
        ``rejected_samples`` counts them.
    cell:
        Index of the current cell (-1 where there is no gain).  With every
        joint in the band the cell of the empty pattern estimates the
        band joints' disturbances alone, so they are current when a joint
        leaves the band.

    Raises
    ------
    ArtifactError
        On a gains file that fails verification, or a spec hash or sample
        time other than the expected one.
    """

    gain = PerSampleArray(float)  # F_L(q') of the last sample: a new array every sample
    FIELDS = ("q", "qdot", "u", "inertia")  # the sample fields it reads, as update() takes them

    def __init__(
        self,
        gains: dict[str, Any] | str | Path | VerifiedGains,
        *,
        expected_spec_sha256: str | None = None,
        sample_time_s: float | None = None,
    ) -> None:
        if isinstance(gains, VerifiedGains):
            table = gains
        else:
            table = verify_gains(load_gains(gains) if isinstance(gains, (str, Path)) else gains)
        if expected_spec_sha256 is not None and table.spec_sha256 != expected_spec_sha256:
            raise ArtifactError(
                f"gains file was designed for spec {table.spec_sha256}, "
                f"not {expected_spec_sha256}: re-run synthesis"
            )
        ts = table.sample_time_s
        if sample_time_s is not None and abs(ts - sample_time_s) > 1e-12 * max(ts, sample_time_s):
            raise ArtifactError(
                f"gains file sample time {ts} s differs from the controller's {sample_time_s} s"
            )
        n = table.n
        self.table = table
        self.load_gain = LoadGain(table.F_CL, table.F_SCL, table.qs_rad_s)
        self.schedule_floor = np.array(table.schedule_floor_rad_s)
        self.band = LowVelocityBand.from_seconds(table.band_enter_rad_s, table.band_exit_rad_s,
                                                 table.band_exit_dwell_s, ts)
        h = table.hysteresis
        self._config_axes = [_Axis(list(bp), h, True) for bp in table.config_breakpoints]
        self._speed_axes = [_Axis(list(bp), h, False) for bp in table.speed_breakpoints]
        self.n = n
        self.sample_time_s = float(ts)
        self.spec_sha256 = table.spec_sha256
        self._cells: dict[tuple[Any, ...], _Cell] = {c.key: _Cell(c) for c in table.cells}
        self._lookup = self._cell_codes()
        # A workspace design's one gain serves every state (None if it is not certified).
        self._workspace = table.structure == "workspace"
        self._everywhere = next(iter(self._cells.values()), None)
        self._top_speed = [bp[-1] for bp in table.speed_breakpoints]
        self._position_lower = [lo for lo, _ in table.position_ranges]
        self._position_span = [hi - lo for lo, hi in table.position_ranges]
        self._q_ref = [0.0] * n  # the last measured positions
        self._dq = [0.0] * n  # q_hat - q_ref
        self.v_hat = np.zeros(n)
        self.estimate = np.zeros(n)
        self.disturbance = np.zeros(n)  # band joints' friction torque, Nm
        self.gain = np.zeros(n)
        self.in_range = True
        self.has_gain = True
        self.gain_certified = True
        self.valid = True
        self.sample_fault = SampleFault.NONE
        self.rejected_samples = 0
        self.cell = -1
        self._config_idx = [-1] * (n - 1)
        self._speed_idx = [-1] * n
        self._floor = self.schedule_floor.tolist()
        # The step's buffers: [dq; v_hat; xi_tau; u; y - C xi] and xi+.
        self._z = np.zeros(6 * n)
        # Entries above the diagonal: beyond two joints the solve reads H's
        # lower triangle, the one the sample check factorised (observer.c
        # reuses that LDL^T; on two joints both use Cramer's rule on H).
        self._upper = np.triu_indices(n, 1)
        self._pack_z = struct.Struct(f"={6 * n}d").pack_into  # native float64, as _z
        self._out = np.zeros(3 * n)
        self._was_observable = [False] * n
        self._started = False
        self._reader = SampleReader(self.FIELDS, n)

    def _cell_codes(self) -> dict[int, _Cell]:
        """The cells by an integer code of what the lookup finds, built once.

        A cell's key is (observable joints, configuration intervals, (sign,
        interval) per observable joint), every index within its axis (the
        file was verified); the code packs the configuration intervals and,
        per joint, 0 in the band or ``1 + interval`` (``+``) or ``1 + count +
        interval`` (``-``) in mixed radix, like the lookup key of observer.c.
        """
        codes: dict[int, _Cell] = {}
        for (obs, config, speed), cell in self._cells.items():
            code = 0
            for axis, i in zip(self._config_axes, config, strict=True):
                code = code * axis.count + i
            per_joint = dict(zip(obs, speed, strict=True))
            for j, axis in enumerate(self._speed_axes):
                code *= 2 * axis.count + 1
                if j in per_joint:
                    sign, i = per_joint[j]
                    code += 1 + i + (0 if sign == 1 else axis.count)
            codes[code] = cell
        return codes

    @property
    def certified(self) -> bool:
        """This sample's estimate rests on a certified gain for the state."""
        return self.in_range and self.has_gain and self.gain_certified

    @property
    def q_hat(self) -> FloatArray:
        """Position estimate (rad)."""
        return np.array([r + d for r, d in zip(self._q_ref, self._dq, strict=True)])

    def _sync(self, q: list[float], qdot: list[float]) -> None:
        """Motion states onto the measurements."""
        self._q_ref = q
        self._dq = [0.0] * self.n
        self.v_hat[:] = qdot

    @property
    def observable(self) -> BoolArray:
        """Per joint, outside the low-velocity band: the band's array (a new one every sample)."""
        return self.band.observable

    def reset(self) -> None:
        """Forget the state; the next sample re-initialises the motion states.

        The rejected-sample count restarts too.
        """
        self._restart()
        self.valid = True
        self.sample_fault = SampleFault.NONE
        self.rejected_samples = 0

    def reject(self, fault: int) -> None:
        """Drop this sample: the state is kept, ``valid`` is false, the count grows."""
        self.valid = False
        self.sample_fault = SampleFault(fault)
        self.rejected_samples += 1

    def _restart(self) -> None:
        self.estimate[:] = 0.0
        self.disturbance[:] = 0.0
        self._was_observable = [False] * self.n
        self.band.reset()
        self._config_idx = [-1] * (self.n - 1)
        self._speed_idx = [-1] * self.n
        self._started = False
        self.cell = -1

    def _find_cell(self, q: list[float], qdot: list[float], observable: list[bool]) -> _Cell | None:
        """The cell of this sample, with hysteresis on every axis; sets ``in_range``.

        Most samples stay in their cell: each axis first checks the widened
        bounds of its current interval inline and asks :meth:`_Axis.locate`
        only when the value left them.  The intervals found are packed into
        the code of :meth:`_cell_codes`.
        """
        if self._workspace:
            # In range: every speed up to its top, and every angle, modulo a full
            # turn (H is periodic in it), inside the position box the bounds
            # were sampled over.
            self.in_range = all(abs(v) <= top for v, top in zip(qdot, self._top_speed, strict=True)) \
                and all((angle - lo) % _TWO_PI <= span for angle, lo, span in
                        zip(q, self._position_lower, self._position_span, strict=True))
            return self._everywhere
        in_range = True
        code = 0
        config_idx = self._config_idx
        for a, axis in enumerate(self._config_axes):
            # The angle wrapped to [-pi, pi) (Python's % takes the divisor's sign).
            value = (q[a + 1] + math.pi) % _TWO_PI - math.pi
            i = config_idx[a]
            if i < 0 or not axis.bounds[i][0] <= value <= axis.bounds[i][1]:
                i, ok = axis.locate(value, i)
                config_idx[a] = i
                in_range = in_range and ok
            code = code * axis.count + i
        speed_idx = self._speed_idx
        for j, axis in enumerate(self._speed_axes):
            code *= 2 * axis.count + 1
            if observable[j]:
                v = qdot[j]
                value = abs(v)
                i = speed_idx[j]
                if i < 0 or not axis.bounds[i][0] <= value <= axis.bounds[i][1]:
                    i, ok = axis.locate(value, i)
                    speed_idx[j] = i
                    in_range = in_range and ok
                code += 1 + i + (0 if v > 0 else axis.count)
        self.in_range = in_range
        return self._lookup.get(code)

    def step(self, sample: ControllerSample) -> FloatArray:
        """Advance one sample; returns the load estimate (Nm).

        ``estimate``, ``disturbance`` and ``v_hat`` are updated in place (the
        same arrays every sample); ``gain`` and ``observable`` are new arrays.
        """
        self.advance(sample)
        return self.estimate

    def advance(self, sample: ControllerSample) -> tuple[list[float], list[float], list[bool]]:
        """:meth:`step`, also returning ``estimate``, ``gain`` and ``observable`` as lists.

        Raises
        ------
        ValueError
            If a field of ``sample`` has the wrong shape.
        """
        values, fault = self._reader.read_checked(sample)  # q, qdot, u, inertia
        result = None
        if fault:
            self.reject(fault)
        else:
            q, qdot, u, H = values
            result = self.update(q, qdot, u, H)
        if result is None:
            return self.estimate.tolist(), self.gain.tolist(), self.observable.tolist()
        return result

    def update(self, q: list[float], qdot: list[float], u: list[float],
               H: list[float]) -> tuple[list[float], list[float], list[bool]] | None:
        """One step on a sample already checked (finite, in range, ``H`` symmetric positive definite).

        ``H`` is the inertia matrix by its row-major values (a flat list).

        Returns ``estimate``, ``gain`` and ``observable`` as lists, or None if
        the arithmetic overflowed: the observer then restarts as after
        :meth:`reset` and the sample counts as rejected (``NUMERIC``).
        """
        self.valid = True
        self.sample_fault = _FAULT_NONE
        n = self.n
        observable, gain = self.band.advance_with_gain(qdot, self.load_gain)
        self._gain_values, self._gain_array = gain, None  # the gain array (PerSampleArray)
        estimate = self.estimate.tolist()
        disturbance = self.disturbance.tolist()
        was_observable = self._was_observable
        self._was_observable = observable
        # Per joint: the scheduled gain F~ (1 for band joints) and F~ tau~.
        f = [1.0] * n
        rhs = [0.0] * n
        for j, floor in enumerate(self._floor):
            if observable[j] or was_observable[j]:
                # F_L at max(|q'|, 5 qs): the scheduled gain of the torque
                # coordinates.  At or above the floor it is the gain itself (the
                # same expression of the same speed).
                v = qdot[j]
                if abs(v) < floor:
                    scheduled = self.load_gain.value(j, math.copysign(floor, v))
                else:
                    scheduled = gain[j]
            if observable[j]:
                disturbance[j] = 0.0  # a joint leaving the band drops its disturbance
                f[j] = scheduled
                rhs[j] = scheduled * estimate[j]
            else:
                if was_observable[j]:
                    # A joint entering the band hands its modelled load friction
                    # to its disturbance state.
                    disturbance[j] = scheduled * estimate[j]
                rhs[j] = disturbance[j]  # 1.0 * disturbance
        if not self._started:
            self._sync(q, qdot)
            self._started = True
        cell = self._find_cell(q, qdot, observable)
        if cell is None:
            # No certified gain here: hold the loads, keep the motion states on
            # the measurements, and start them afresh on the next sample's own
            # measurement so that the next certified cell starts clean.
            self.disturbance[:] = disturbance
            self.has_gain = False
            self.gain_certified = False
            self.cell = -1
            self._sync(q, qdot)
            self._started = False
            return estimate, gain, observable
        self.has_gain = True
        self.gain_certified = cell.certified
        self.cell = cell.index
        # xi_tau = M tau~ = H^-1 (F~ tau~): Cramer's rule on two joints, else
        # LAPACK on the symmetric matrix of H's lower triangle (the check
        # allows the triangles to differ by SYMMETRY_TOLERANCE).
        if n == 2:
            a, b, c, d = H
            det = a * d - b * c
            inv_det = 1.0 / det if det else divide(1.0, det)
            xi = [(d * rhs[0] - b * rhs[1]) * inv_det, (a * rhs[1] - c * rhs[0]) * inv_det]
        else:
            Hm = np.array(H).reshape(n, n)
            Hm[self._upper] = Hm.T[self._upper]
            xi = np.linalg.solve(Hm, np.array(rhs)).tolist()
        # z = [dq; v_hat; xi_tau; u; y - C xi], with dq = q_hat - q =
        # (q_ref - q) + dq_pred: the measured step is exact.
        v_hat = self.v_hat.tolist()
        q_ref, dq_pred = self._q_ref, self._dq
        dq = [0.0] * n
        neg_dq = [0.0] * n
        innovation = [0.0] * n
        for j, v in enumerate(v_hat):
            e = (q_ref[j] - q[j]) + dq_pred[j]
            dq[j] = e
            neg_dq[j] = -e  # q - q_hat
            innovation[j] = qdot[j] - v
        # Packed straight into the buffer's memory (struct): half the cost of
        # converting a list, the same doubles.
        self._pack_z(self._z, 0, *dq, *v_hat, *xi, *u, *neg_dq, *innovation)
        cell.G.dot(self._z, out=self._out)  # xi+ = [A_d, B_d, L_d] [xi; u; y - C xi]
        out = self._out.tolist()
        # tau~ = diag(F~)^-1 H xi_tau: the loads of observable joints, the
        # disturbances of the others.
        torque = matvec(H, out[2 * n :])
        values = []
        for i, t in enumerate(torque):  # a loop: a comprehension is a call on Python 3.11
            fi = f[i]
            values.append(t / fi if fi else divide(t, fi))
        if not math.isfinite(sum(out) + sum(values)):
            self._restart()
            self.reject(_NUMERIC)
            return None
        self._q_ref = q
        self._dq = out[:n]  # q_hat+ - q
        # Written element by element: on a few joints that is cheaper than a
        # slice assignment.
        estimate_out, disturbance_out, v_hat_out = self.estimate, self.disturbance, self.v_hat
        for i, value in enumerate(values):
            v_hat_out[i] = out[n + i]
            if observable[i]:
                estimate[i] = estimate_out[i] = value
                disturbance_out[i] = 0.0
            else:
                disturbance_out[i] = value
        return estimate, gain, observable
