"""Shared runtime pieces: the controller's sample, the load gain F_L, the band.

Only the standard library and numpy are used here: this is code that ships to
a robot controller.

The monitors step at the controller's rate (1 kHz) from Python, on two or
three joints.  At that size a numpy call costs far more than its arithmetic
(about a microsecond, against tens of nanoseconds for a float operation), so
the per-sample code works on Python floats and lists: it reads each input
array once (``tolist``), computes joint by joint, and writes each output
array once -- or, for outputs nobody may read (:class:`PerSampleArray`),
builds it when it is read.  The arrays of the public API are kept as they
were: arrays updated in place stay the same objects, arrays that were new
every sample still are.

Every sample is hostile until checked (:class:`SampleReader`): a
:class:`ControllerSample` keeps all its fields in one block, and the span of
it that holds the fields a monitor reads is read in one call; if that span's
norm is finite and within half :data:`SAMPLE_LIMIT` (one ``math.hypot``
call) only the inertia matrix is left to check (:func:`inertia_fault`), else
the fields a monitor reads are judged one by one (:class:`SampleFault`).  The
inertia matrix travels as its row-major values (a flat list of ``n * n``), as
it lies in the block and in observer.c: nesting it into rows every sample
would cost more than the products that use it.
"""

from __future__ import annotations

import enum
import math
import operator
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

_INF = math.inf
_hypot = math.hypot

__all__ = [
    "INERTIA_FLOOR",
    "PIVOT_RATIO",
    "SAMPLE_FIELDS",
    "SAMPLE_LIMIT",
    "SYMMETRY_TOLERANCE",
    "ControllerSample",
    "LoadGain",
    "LowVelocityBand",
    "SampleFault",
    "SampleReader",
    "as_vector",
    "filter_settings",
    "read_sample",
]


def as_vector(values: object, n: int, name: str) -> FloatArray:
    """A finite float vector of length ``n``, or a ``ValueError`` that says why."""
    arr = np.asarray(values, dtype=float).reshape(-1)
    if arr.shape != (n,):
        raise ValueError(f"{name}: expected shape ({n},), got {np.shape(values)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: expected finite values, got {arr.tolist()}")
    return arr


def floats(values: object) -> list:
    """``values`` as Python numbers (nested lists for a matrix), read in one call.

    An array is read with ``tolist``; anything else array-like goes through
    ``numpy.asarray`` first, as the numpy expressions it replaces accepted it.
    """
    if isinstance(values, np.ndarray):
        return values.tolist()
    return np.asarray(values, dtype=float).tolist()


def flags(values: object) -> list:
    """``values`` as Python booleans, read in one call (see :func:`floats`)."""
    if isinstance(values, np.ndarray):
        return values.tolist()
    return np.asarray(values, dtype=bool).tolist()


def matvec(matrix: list[float], x: list[float]) -> list[float]:
    """``A x`` on Python floats, for a square ``A`` given by its row-major values.

    ``matrix`` is the flat list of ``len(x) ** 2`` values (as a sample's
    inertia travels).  Each row is summed left to right, as observer.c does.
    Two joints, the common case, are written out: a Python loop costs more
    than the four products.
    """
    n = len(x)
    if n == 2:
        x0, x1 = x
        a, b, c, d = matrix
        return [a * x0 + b * x1, c * x0 + d * x1]
    out = []
    for start in range(0, n * n, n):
        acc = 0.0
        # Not strict: each row is as long as x by construction, and a strict
        # zip costs more than a joint's products.
        for a, b in zip(matrix[start : start + n], x):
            acc += a * b
        out.append(acc)
    return out


def divide(a: float, b: float) -> float:
    """``a / b``, with numpy's result (an infinity or NaN, and its warning) for ``b == 0``.

    Python raises on a division by zero where the numpy code this replaces
    went on with IEEE values; a robot's control loop must not get an
    exception from a degenerate sample.
    """
    if b:
        return a / b
    return float(np.divide(np.float64(a), np.float64(b)))


class PerSampleArray:
    """An array attribute that is new every sample, built from its values when first read.

    For an attribute ``name``, the step stores the sample's values as a list
    in ``_name_values`` and sets ``_name_array`` to None; the first read
    after that builds the array, and later reads return that same array until
    the next sample.  Callers see what an array built by the step would give
    them -- a new array each sample, which keeps its values when the next one
    comes -- but nothing is built for an output nobody reads this sample.
    Assigning the attribute stores the given array as it is.

    With ``by_value``, for outputs of few distinct values (flags: ``2^n``),
    the array is copied from one kept per distinct value: copying a small
    array costs about half of building one from a list.  With ``build``,
    the step stores what the values follow from, and ``build`` of it gives
    the values when the array is first read.
    """

    def __init__(self, dtype: type, *, by_value: bool = False,
                 build: Callable[[Any], list[Any]] | None = None) -> None:
        self.dtype = dtype
        self._build = build
        # Prototype arrays by their values (shared by every instance: only
        # their copies are handed out).
        self._prototypes: dict[tuple[Any, ...], Any] | None = {} if by_value else None

    def __set_name__(self, owner: type, name: str) -> None:
        self.name = name
        self.values = f"_{name}_values"
        self.array = f"_{name}_array"

    def __get__(self, obj: object, owner: type | None = None) -> Any:
        if obj is None:
            return self
        state = obj.__dict__
        arr = state[self.array]
        if arr is None:
            values = state[self.values]
            if self._build is not None:
                values = self._build(values)
            if self._prototypes is None:
                arr = np.array(values, dtype=self.dtype)
            else:
                proto = self._prototypes.get(key := tuple(values))
                if proto is None:
                    proto = self._prototypes[key] = np.array(values, dtype=self.dtype)
                arr = proto.copy()
            state[self.array] = arr
        return arr

    def __set__(self, obj: object, value: object) -> None:
        obj.__dict__[self.array] = value


class SampleFault(enum.IntEnum):
    """Why a monitor rejected a controller sample (``NONE``: it was used).

    A rejected sample is dropped whole: no estimate, threshold, band or
    detector state moves, the decision is held and every joint reports
    :attr:`observers.JointStatus.INVALID` for that sample.  The next good
    sample continues from the last good state, as if the bad one never came.
    """

    NONE = 0
    NON_FINITE = 1  # a NaN or an infinity in some field
    OUT_OF_RANGE = 2  # a magnitude above SAMPLE_LIMIT
    INERTIA = 3  # H(q) not symmetric positive definite (or too close to singular)
    NUMERIC = 4  # the estimator's arithmetic overflowed: it restarted, as after reset()


# What no robot's controller produces (rad, rad/s, rad/s^2, Nm, kg m^2): a
# value beyond it is a corrupted sample, not a measurement.  Far above any
# real joint, and far enough below the float range that nothing derived from
# accepted values can overflow.
SAMPLE_LIMIT = 1e6
# H(q) must be symmetric: |H_ij - H_ji| at most this fraction of |H_ii| + |H_jj|
# (rounding in a controller's H = J^T M J stays far below it; a triangle left
# unfilled, or the wrong matrix, does not).
SYMMETRY_TOLERANCE = 1e-9
# Every pivot of H(q)'s LDL^T factorisation must exceed this
# fraction of its diagonal entry: a mass matrix is positive definite, and one
# this close to singular turns F_L^-1 H tau_PID and H^-1 F_L tau into noise.
PIVOT_RATIO = 1e-9
# ... and at least this (kg m^2): the reflected rotor inertia alone puts a real
# joint's far above it, and it bounds H^-1 so that H^-1 F_L tau of accepted
# values stays finite.
INERTIA_FLOOR = 1e-6
# A sample whose norm is at most this is finite and within SAMPLE_LIMIT (SampleReader).
_HALF_LIMIT = 0.5 * SAMPLE_LIMIT

# The controller sample's fields, and those each part of a monitor reads.
SAMPLE_FIELDS = ("q", "qdot", "qdd_d", "tau_pid", "u", "inertia", "coriolis", "gravity",
                 "static_friction", "coriolis_transposed")


def _sample_field(name: str) -> property:
    """A field of :class:`ControllerSample`: read the buffer, assign by copying into it."""
    slot = f"_{name}"

    def assign(self: ControllerSample, value: object) -> None:
        buf = getattr(self, slot)
        arr = np.asarray(value, dtype=float)
        if arr.shape != buf.shape:
            raise ValueError(f"ControllerSample.{name}: expected shape {buf.shape}, "
                             f"got {np.shape(value)}")
        buf[...] = arr

    return property(operator.attrgetter(slot), assign,
                    doc=f"``{name}`` (a buffer of fixed shape; assigning copies into it).")


class ControllerSample:
    """What the computed-torque controller knows at one sample (eq 2).

    The controller fills it in place every sample; observers read it.  With
    ``e = q_d - q``: ``tau_pid`` is the linear term, ``u = q''_d + tau_pid``
    the commanded acceleration (the input ``u`` of eq 11), and ``inertia``,
    ``coriolis`` (``C(q,q') q'``), ``gravity`` and ``static_friction``
    (``tau_FSS``) the model terms the controller evaluated, with
    ``coriolis_transposed`` (``C(q,q')^T q'``, the gradient of the kinetic
    energy in ``q``) for the momentum observer.

    Every field is a float64 buffer of fixed shape (``(n,)``; ``(n, n)`` for
    ``inertia``) owned by the sample.  Assigning a field (``sample.q = q``)
    copies the values into its buffer, after checking the shape: a wrong
    length raises ``ValueError`` instead of broadcasting, and a monitor that
    holds pointers to the buffers (the compiled one) never reads an old
    array.
    """

    __slots__ = ("_block", "n", *(f"_{f}" for f in SAMPLE_FIELDS))

    q = _sample_field("q")
    qdot = _sample_field("qdot")
    qdd_d = _sample_field("qdd_d")
    tau_pid = _sample_field("tau_pid")
    u = _sample_field("u")
    inertia = _sample_field("inertia")
    coriolis = _sample_field("coriolis")
    gravity = _sample_field("gravity")
    static_friction = _sample_field("static_friction")
    coriolis_transposed = _sample_field("coriolis_transposed")

    def __init__(self, n: int) -> None:
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"n: expected a number of joints >= 1, got {n!r}")
        self.n = int(n)
        # One block holds every field, in SAMPLE_FIELDS order (each field a
        # contiguous view): a monitor reads and checks the whole sample in one
        # call before it looks at fields one by one.
        self._block = np.zeros(sum(n * n if f == "inertia" else n for f in SAMPLE_FIELDS))
        start = 0
        for f in SAMPLE_FIELDS:
            size = n * n if f == "inertia" else n
            view = self._block[start : start + size]
            setattr(self, f"_{f}", view.reshape(n, n) if f == "inertia" else view)
            start += size
        self._inertia[...] = np.eye(n)


def read_sample(sample: object, n: int, names: tuple[str, ...]) -> list[list[float]]:
    """The fields ``names`` of a controller sample as Python floats (``inertia`` row-major, flat).

    A :class:`ControllerSample` of ``n`` joints is read with ``tolist``; any
    other object's fields go through ``numpy.asarray`` and must have ``n``
    values (``n x n`` for ``inertia``).

    Raises
    ------
    ValueError
        Naming the field, on a wrong number of joints or a wrong shape: that
        is a wiring error, found at the first sample, not a bad measurement.
    """
    if type(sample) is ControllerSample:
        if sample.n != n:
            raise ValueError(f"ControllerSample: expected {n} joints, got {sample.n}")
        return [getattr(sample, f).reshape(-1).tolist() for f in names]
    out = []
    for f in names:
        arr = np.asarray(getattr(sample, f), dtype=float)
        shape = (n, n) if f == "inertia" else (n,)
        if arr.shape != shape:
            raise ValueError(f"sample.{f}: expected shape {shape}, got {arr.shape}")
        out.append(arr.reshape(-1).tolist())
    return out


def values_fault(values: list[float]) -> int:
    """:class:`SampleFault` of a flat list of a sample's values, by magnitude.

    ``NON_FINITE`` if any value is a NaN or an infinity, else
    ``OUT_OF_RANGE`` if any magnitude exceeds :data:`SAMPLE_LIMIT`, else
    ``NONE``.  observer.c's ``lw_sample_fault`` decides the same way.
    """
    # A sum with an infinity or a NaN in it is not finite; a sum of finite
    # values that is not finite overflowed, so some value was out of range.
    if not math.isfinite(sum(values)):
        return _NON_FINITE if not all(map(math.isfinite, values)) else _OUT_OF_RANGE
    # All finite here: the extremes decide (two C-level passes, no abs per value).
    if values and (max(values) > SAMPLE_LIMIT or min(values) < -SAMPLE_LIMIT):
        return _OUT_OF_RANGE
    return _NONE


def inertia_fault(H: list[float]) -> int:
    """``SampleFault.INERTIA`` unless ``H`` is a safely positive definite mass matrix, else ``NONE``.

    ``H`` is given by its row-major values (a flat list of ``n * n``).  It
    must be symmetric: each pair ``H_ij``, ``H_ji`` within
    :data:`SYMMETRY_TOLERANCE` of ``|H_ii| + |H_jj|`` (a bound on ``2 |H_ij|``
    for a positive definite matrix).  Then its LDL^T factorisation from the
    lower triangle (Sylvester's criterion): every pivot ``D_i`` must exceed
    :data:`PIVOT_RATIO` times ``|H_ii|`` and :data:`INERTIA_FLOOR`.  ``H``
    must be finite (check :func:`values_fault` first).  The operations and
    their order are observer.c's ``lw_inertia_fault`` (which reuses the
    factorisation for its solve): ``W_ij = L_ij D_j`` accumulated left to
    right, ``L_ij = W_ij (1 / D_j)``, ``D_i = H_ii - sum_m W_im L_im``.
    """
    if len(H) == 4:  # two joints: the same operations, unrolled
        a, b, c, d = H
        if not abs(c - b) <= SYMMETRY_TOLERANCE * (abs(d) + abs(a)):
            return _INERTIA
        if not (a > PIVOT_RATIO * abs(a) and a >= INERTIA_FLOOR):
            return _INERTIA
        pivot = d - c * (c * (1.0 / a))
        return _NONE if pivot > PIVOT_RATIO * abs(d) and pivot >= INERTIA_FLOOR else _INERTIA
    n = math.isqrt(len(H))
    for i in range(1, n):
        h_ii = abs(H[i * n + i])
        for j in range(i):
            if not abs(H[i * n + j] - H[j * n + i]) <= SYMMETRY_TOLERANCE * (h_ii + abs(H[j * n + j])):
                return _INERTIA
    L = [0.0] * (n * n)  # L_ij below the diagonal, 1 / D_i on it
    for i in range(n):
        row = i * n
        w = [0.0] * i
        for j in range(i):
            acc = H[row + j]
            for m in range(j):
                acc = acc - w[m] * L[j * n + m]
            w[j] = acc
            L[row + j] = acc * L[j * n + j]
        pivot = H[row + i]
        for m in range(i):
            pivot = pivot - w[m] * L[row + m]
        if not (pivot > PIVOT_RATIO * abs(H[row + i]) and pivot >= INERTIA_FLOOR):
            return _INERTIA
        L[row + i] = 1.0 / pivot
    return _NONE


class SampleReader:
    """Reads the fields a monitor uses from each sample and checks them, in few calls.

    Parameters
    ----------
    names:
        The fields to read; they are read in :data:`SAMPLE_FIELDS` order
        (``names`` keeps that order).
    n:
        Number of joints.
    """

    def __init__(self, names: Any, n: int) -> None:
        wanted = set(names)
        unknown = wanted - set(SAMPLE_FIELDS)
        if unknown:
            raise ValueError(f"names: unknown sample fields {sorted(unknown)}")
        self.names = tuple(f for f in SAMPLE_FIELDS if f in wanted)
        self.n = int(n)
        self._inertia = self.names.index("inertia") if "inertia" in wanted else -1
        # Where each field lies in a ControllerSample's block.
        offsets, start = {}, 0
        for f in SAMPLE_FIELDS:
            size = self.n * self.n if f == "inertia" else self.n
            offsets[f] = slice(start, start + size)
            start += size
        # The span of the block that holds the fields read, and the fields'
        # pieces of it (the inertia matrix as its row-major values): one C
        # call reads them all.
        lo = min(offsets[f].start for f in self.names)
        self._span = slice(lo, max(offsets[f].stop for f in self.names))
        pieces = [slice(offsets[f].start - lo, offsets[f].stop - lo) for f in self.names]
        get_pieces = operator.itemgetter(*pieces)
        # The last ControllerSample read and its span (a view): a monitor
        # reads the same sample object every step, and a view costs about as
        # much as reading the span.
        self._sample: ControllerSample | None = None
        self._view: FloatArray | None = None
        self._pieces = get_pieces if len(pieces) > 1 else (lambda flat: (get_pieces(flat),))
        vectors = [i for i, f in enumerate(self.names) if f != "inertia"]
        pick = operator.itemgetter(*vectors) if vectors else None
        self._vectors = ((lambda v: ()) if pick is None else
                         pick if len(vectors) > 1 else (lambda v: (pick(v),)))

    def read(self, sample: object) -> list[list[float]]:
        """The fields' values as Python floats (see :func:`read_sample`)."""
        if type(sample) is ControllerSample and sample.n == self.n:
            return list(self._pieces(sample._block[self._span].tolist()))
        return read_sample(sample, self.n, self.names)

    def read_checked(self, sample: object) -> tuple[Any, int]:
        """:meth:`read` and :meth:`fault` at once.

        A :class:`ControllerSample` is read in one call (the span of its
        block that holds the fields read); if the norm of that span is finite
        and at most half :data:`SAMPLE_LIMIT` -- nearly always -- only the
        inertia matrix is left to check, else the fields read are judged one
        by one (:meth:`fault`), so that a bad value in a field no part reads
        does not count.
        """
        if sample is not self._sample:
            if type(sample) is not ControllerSample or sample.n != self.n:
                values = self.read(sample)
                return values, self.fault(values)
            self._sample, self._view = sample, sample._block[self._span]
        flat = self._view.tolist()  # type: ignore[union-attr]
        values = self._pieces(flat)  # a tuple of the fields' lists
        h = self._inertia
        # The Euclidean norm bounds every magnitude (and is a NaN or an infinity
        # with any value that is one): within half the limit -- a margin far
        # beyond hypot's rounding -- the whole sample is finite and in range,
        # decided in one C call.  Anything else is judged exactly, field by field.
        if _hypot(*flat) <= _HALF_LIMIT:
            return values, (inertia_fault(values[h]) if h >= 0 else _NONE)
        return values, self.fault(values)

    def fault(self, values: Any) -> int:
        """:class:`SampleFault` of values :meth:`read` returned.

        ``NON_FINITE`` first, then ``OUT_OF_RANGE`` (:func:`values_fault`),
        then ``INERTIA`` (:func:`inertia_fault`) if ``inertia`` is read.
        """
        h = self._inertia
        H = values[h] if h >= 0 else []
        fault = values_fault(sum(self._vectors(values), list(H)))  # one flat list
        if fault:
            return fault
        return inertia_fault(H) if h >= 0 else _NONE


_NONE, _NON_FINITE, _OUT_OF_RANGE, _INERTIA, _NUMERIC = (int(f) for f in SampleFault)


class LoadGain:
    """Diagonal of F_L(q') of eq 8: ``(F_CL + F_SCL exp(-|v|/qs)) sgn(v)``.

    It is zero at ``v = 0`` and changes sign with ``v``: the load acts on the
    motion only through friction, so it cannot be observed at standstill.
    """

    def __init__(self, F_CL: object, F_SCL: object, qs_rad_s: object) -> None:
        n = np.asarray(F_CL, dtype=float).size
        self.F_CL = as_vector(F_CL, n, "F_CL")
        self.F_SCL = as_vector(F_SCL, n, "F_SCL")
        self.qs = as_vector(qs_rad_s, n, "qs_rad_s")
        if np.any(self.F_CL < 0) or np.any(self.F_SCL < 0) or np.any(self.qs <= 0):
            raise ValueError("LoadGain: expected F_CL >= 0, F_SCL >= 0, qs > 0")
        self._neg_inv_qs = -1.0 / self.qs
        # Per joint (F_CL, F_SCL, -1/qs) as Python floats, for values().
        self._terms = list(zip(self.F_CL.tolist(), self.F_SCL.tolist(), self._neg_inv_qs.tolist(),
                              strict=True))

    @property
    def n(self) -> int:
        """Number of joints."""
        return int(self.F_CL.size)

    def __call__(self, qdot: FloatArray) -> FloatArray:
        """F_L,i(q'_i) for all joints."""
        return (self.F_CL + self.F_SCL * np.exp(np.abs(qdot) * self._neg_inv_qs)) * np.sign(qdot)

    def values(self, qdot: list[float]) -> list[float]:
        """F_L,i(q'_i) (eq 8) of Python floats, as Python floats: the per-sample form.

        ``(v > 0) - (v < 0)`` is ``sgn(v)``; for a NaN speed the level is NaN
        already, so the gain is NaN as with ``numpy.sign``.
        """
        exp = math.exp
        gain = []
        # A loop, not a comprehension: on Python 3.11 a comprehension is a
        # function call, which costs more than two joints' arithmetic.  The
        # zip is not strict (a strict one costs as much as the arithmetic):
        # the sample reader gave qdot the joints' count.
        for (c, s, k), v in zip(self._terms, qdot):
            gain.append((c + s * exp(abs(v) * k)) * ((v > 0.0) - (v < 0.0)))
        return gain

    def value(self, j: int, v: float) -> float:
        """F_L,j(v) of one joint, as :meth:`values` computes it."""
        c, s, k = self._terms[j]
        return (c + s * math.exp(abs(v) * k)) * ((v > 0.0) - (v < 0.0))


def filter_settings(rates_rad_s: object, name: str, sample_time_s: float, load_gain: LoadGain,
                    band: LowVelocityBand) -> tuple[FloatArray, float]:
    """A first-order load observer's bandwidths (one per joint, > 0) and sample time (> 0).

    Shared by the DOB and the momentum observer; ``band`` must have the load
    gain's number of joints.

    Raises
    ------
    ValueError
        Naming ``name``, ``sample_time_s`` or ``band``.
    """
    n = load_gain.n
    rates = as_vector(rates_rad_s, n, name)
    if np.any(rates <= 0):
        raise ValueError(f"{name}: expected > 0, got {rates.tolist()}")
    if not (np.isfinite(sample_time_s) and sample_time_s > 0):
        raise ValueError(f"sample_time_s: expected > 0, got {sample_time_s!r}")
    if band.enter.size != n:
        raise ValueError(f"band: expected {n} joints, got {band.enter.size}")
    return rates, float(sample_time_s)


class LowVelocityBand:
    """Per-joint observability from the joint speed, with hysteresis and dwell.

    A joint becomes *unobservable* as soon as ``|q'| < enter``.  It becomes
    *observable* again only after ``|q'| > exit`` has held for
    ``dwell_samples`` consecutive samples: a single noisy sample outside the
    band must not let an estimate update with a vanishing ``F_L`` and then
    freeze at a wrong value when the joint falls back into the band.
    Non-finite speeds count as unobservable.  Joints start unobservable.

    Parameters
    ----------
    enter_rad_s, exit_rad_s:
        Per-joint speeds, ``exit > enter >= 0``.
    dwell_samples:
        Consecutive samples above ``exit`` needed to leave the band (>= 1).

    Attributes
    ----------
    observable:
        Per joint, outside the band: a new array every sample (built when
        first read), the one of the last sample while no new one comes.
    """

    observable = PerSampleArray(bool, by_value=True)

    def __init__(self, enter_rad_s: object, exit_rad_s: object, dwell_samples: int) -> None:
        n = np.asarray(enter_rad_s, dtype=float).size
        self.enter = as_vector(enter_rad_s, n, "enter_rad_s")
        self.exit = as_vector(exit_rad_s, n, "exit_rad_s")
        if not np.all(self.exit > self.enter) or np.any(self.enter < 0):
            raise ValueError("LowVelocityBand: expected exit > enter >= 0 for every joint")
        if int(dwell_samples) < 1:
            raise ValueError(f"dwell_samples: expected >= 1, got {dwell_samples!r}")
        self.dwell = int(dwell_samples)
        # The state is the list; the array (PerSampleArray) is built from it.
        self._observable_values, self._observable_array = [False] * n, None
        self._speeds = list(zip(self.enter.tolist(), self.exit.tolist(), strict=True))
        self._run = [0] * n  # consecutive samples above exit, per joint
        self._no_load_gain = LoadGain([0.0] * n, [0.0] * n, [1.0] * n)  # for advance()

    @classmethod
    def from_seconds(
        cls, enter_rad_s: object, exit_rad_s: object, dwell_s: float, sample_time_s: float
    ) -> LowVelocityBand:
        """Build with the dwell given in seconds (rounded up to whole samples)."""
        samples = max(1, math.ceil(dwell_s / sample_time_s - 1e-9))
        return cls(enter_rad_s, exit_rad_s, samples)

    def reset(self) -> None:
        """Back to the initial state: every joint unobservable."""
        self.observable[:] = False  # the current array too, as its holders saw before
        self._observable_values = [False] * len(self._run)
        self._run = [0] * len(self._run)

    def update(self, qdot: FloatArray) -> BoolArray:
        """Advance one sample with the measured velocities; returns ``observable``."""
        self.advance(floats(qdot))
        return self.observable

    def advance(self, qdot: list[float]) -> list[bool]:
        """:meth:`update` on Python floats; returns ``observable`` as a list too.

        ``observable`` becomes a new array (as ``update`` always made one),
        built when first read; the previous one is left as it was.  The band
        of :meth:`advance_with_gain` (one state machine), with a load gain of
        zero: the estimators call that method, not this one.
        """
        return self.advance_with_gain(qdot, self._no_load_gain)[0]

    def advance_with_gain(self, qdot: list[float],
                          load_gain: LoadGain) -> tuple[list[bool], list[float]]:
        """:meth:`advance` and ``load_gain.values(qdot)`` in one pass over the joints.

        The per-sample start of every load observer: the same values as the
        two calls, for the cost of one loop (on a few joints a loop and a
        call cost as much as the arithmetic).  Returns ``(observable, gain)``.
        """
        observable = self._observable_values[:]  # a new list: callers keep the last one
        run = self._run
        dwell = self.dwell
        inf = _INF
        exp = math.exp
        terms = load_gain._terms
        gain = []
        for j, (enter, exit_) in enumerate(self._speeds):
            v = qdot[j]
            # A comparison with NaN is false and ``< inf`` excludes infinities:
            # a non-finite speed is never above exit, nor outside the band.
            speed = abs(v)
            if exit_ < speed < inf:
                run[j] += 1
                # out of it after dwell samples above exit (speed >= enter: stays out)
                observable[j] = observable[j] or run[j] >= dwell
            else:
                run[j] = 0
                if observable[j]:
                    observable[j] = enter <= speed < inf  # into the band at once below enter
            c, s, k = terms[j]
            gain.append((c + s * exp(speed * k)) * ((v > 0.0) - (v < 0.0)))  # as in values()
        self._observable_values, self._observable_array = observable, None
        return observable, gain
