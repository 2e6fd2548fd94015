"""Call compiled model code from the simulator without symbolic libraries.

The design layer turns its CasADi functions into C and a shared library; this
module loads such a library with :mod:`ctypes` and calls a function through
CasADi's documented C interface::

    int name(const casadi_real** arg, casadi_real** res,
             casadi_int* iw, casadi_real* w, int mem);

Buffers are allocated once.  A call copies nothing: the caller writes the
input arrays (:attr:`NativeFunction.inputs`) in place, calls
:meth:`NativeFunction.call` and reads :attr:`NativeFunction.outputs`.  This
keeps a call at about a microsecond, where evaluating a symbolic function
object from Python costs tens to hundreds.
"""

from __future__ import annotations

import ctypes
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

_CASADI_INT = ctypes.c_longlong


def _dense_shape(sp: ctypes.Array) -> tuple[int, int]:  # type: ignore[type-arg]
    nrow, ncol = int(sp[0]), int(sp[1])
    # Compressed column storage [nrow, ncol, colind[0..ncol], row[...]], where
    # colind[0] is always 0, or the dense shorthand [nrow, ncol, 1].
    if sp[2] == 1:
        return nrow, ncol
    nnz = int(sp[2 + ncol])
    if nnz != nrow * ncol:
        raise ValueError(f"native function has a sparse argument ({nrow}x{ncol}, nnz={nnz})")
    return nrow, ncol


class NativeFunction:
    """A compiled function with preallocated argument buffers.

    Parameters
    ----------
    library:
        Path of the shared library.
    name:
        Name of the function inside it.

    Attributes
    ----------
    inputs, outputs:
        Column-major float64 buffers, one per argument, of shape
        ``(nrow,)`` for column vectors and ``(nrow, ncol)`` otherwise
        (stored in Fortran order, as CasADi expects).
    """

    def __init__(self, library: str, name: str) -> None:
        self._lib = ctypes.CDLL(library)
        self.name = name
        f = getattr(self._lib, name)
        f.restype = ctypes.c_int
        f.argtypes = [
            ctypes.POINTER(ctypes.c_void_p),
            ctypes.POINTER(ctypes.c_void_p),
            ctypes.POINTER(_CASADI_INT),
            ctypes.POINTER(ctypes.c_double),
            ctypes.c_int,
        ]
        for suffix, restype in (("_n_in", _CASADI_INT), ("_n_out", _CASADI_INT)):
            getattr(self._lib, name + suffix).restype = restype
        sparsity_in = getattr(self._lib, name + "_sparsity_in")
        sparsity_out = getattr(self._lib, name + "_sparsity_out")
        for sp in (sparsity_in, sparsity_out):
            sp.restype = ctypes.POINTER(_CASADI_INT)
            sp.argtypes = [_CASADI_INT]
        n_in = int(getattr(self._lib, name + "_n_in")())
        n_out = int(getattr(self._lib, name + "_n_out")())
        sz = [_CASADI_INT(0) for _ in range(4)]
        work = getattr(self._lib, name + "_work")
        work.argtypes = [ctypes.POINTER(_CASADI_INT)] * 4
        if work(*(ctypes.byref(s) for s in sz)) != 0:
            raise RuntimeError(f"{name}_work failed")
        sz_arg, sz_res, sz_iw, sz_w = (int(s.value) for s in sz)

        def make(shape: tuple[int, int]) -> FloatArray:
            nrow, ncol = shape
            return np.zeros(nrow if ncol == 1 else (nrow, ncol), order="F")

        self.inputs: list[FloatArray] = [make(_dense_shape(sparsity_in(i))) for i in range(n_in)]
        self.outputs: list[FloatArray] = [make(_dense_shape(sparsity_out(i))) for i in range(n_out)]
        self._arg = (ctypes.c_void_p * max(sz_arg, n_in))()
        self._res = (ctypes.c_void_p * max(sz_res, n_out))()
        for i, a in enumerate(self.inputs):
            self._arg[i] = a.ctypes.data
        for i, r in enumerate(self.outputs):
            self._res[i] = r.ctypes.data
        self._iw = (_CASADI_INT * max(sz_iw, 1))()
        self._w = (ctypes.c_double * max(sz_w, 1))()
        incref = getattr(self._lib, name + "_incref", None)
        if incref is not None:
            incref()
        checkout = getattr(self._lib, name + "_checkout", None)
        self._mem = 0
        if checkout is not None:
            checkout.restype = ctypes.c_int
            self._mem = int(checkout())
        self._f = f
        self._call_args = (self._arg, self._res, self._iw, self._w, self._mem)

    def call(self) -> None:
        """Evaluate with the current :attr:`inputs`, writing :attr:`outputs`."""
        if self._f(*self._call_args) != 0:
            raise RuntimeError(f"native function {self.name} reported an error")

    def __call__(self, *args: Sequence[float] | FloatArray) -> list[FloatArray]:
        """Convenience form: copy ``args`` in, call, return copies of the outputs."""
        if len(args) != len(self.inputs):
            raise ValueError(f"{self.name}: expected {len(self.inputs)} inputs, got {len(args)}")
        for buf, a in zip(self.inputs, args, strict=True):
            buf[...] = np.asarray(a, dtype=float).reshape(buf.shape, order="F")
        self.call()
        return [o.copy(order="F") for o in self.outputs]
