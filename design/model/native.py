"""Compile CasADi functions to a shared library the simulator can call.

CasADi writes C for the functions (``CodeGenerator``); the system C compiler
turns it into a shared library, cached by the hash of the source, compiler
and flags, so a model is compiled once per machine.  The simulator loads the
library with :class:`sim.native.NativeFunction` -- no symbolic object crosses
into ``sim``.  Where no compiler works, :class:`SymbolicFunction` offers the
same buffer interface by evaluating the CasADi function itself (correct, but
about a hundred times slower per call).
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

import casadi as ca
import numpy as np

from design.errors import CompilerUnavailable, GeneratedCodeError
from sim.native import NativeFunction

__all__ = [
    "SymbolicFunction",
    "cache_dir",
    "casadi_source",
    "compile_functions",
    "compile_library",
    "numeric_functions",
]

# No floating-point contraction: the exported observers reach numpy's
# verdicts only if every product is rounded on its own.
_CFLAGS = ("-O2", "-ffp-contract=off", "-fPIC", "-shared", "-std=c99")


def cache_dir() -> Path:
    """Where compiled model libraries are kept (``LOADWATCH_CACHE_DIR`` overrides)."""
    env = os.environ.get("LOADWATCH_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "loadwatch"


def _compiler() -> str:
    cc = os.environ.get("CC", "cc")
    if shutil.which(cc) is None:
        raise CompilerUnavailable(f"C compiler {cc!r} not found (set CC)")
    return cc


def _builds_an_empty_library(cc: str, tmp: Path) -> bool:
    """Whether ``cc`` builds a library from an empty translation unit with our flags."""
    probe = tmp / "probe.c"
    probe.write_text("int loadwatch_probe(void);\nint loadwatch_probe(void) { return 0; }\n")
    try:
        proc = subprocess.run([cc, *_CFLAGS, "-o", str(tmp / "probe.so"), str(probe)],
                              capture_output=True, text=True, check=False)
    except OSError:
        return False
    return proc.returncode == 0


def dense_function(f: ca.Function) -> ca.Function:
    """``f`` with dense outputs (structural zeros stored as zeros); ``f`` itself if they are.

    A term can be structurally zero for some parameters -- the gravity of a
    link whose centre of mass sits on its joint axis (``com_m: 0``) -- and
    CasADi then stores that output sparse, while the callers' buffers are dense.
    """
    if all(f.sparsity_out(i).is_dense() for i in range(f.n_out())):
        return f
    ins = [ca.MX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
    outs = f.call(ins)
    return ca.Function(f.name(), ins, [ca.densify(o) for o in outs], f.name_in(), f.name_out())


def casadi_source(functions: Sequence[ca.Function], tag: str) -> str:
    """C source for ``functions`` (outputs made dense) from CasADi's code generator."""
    if not tag.isidentifier():
        raise ValueError(f"tag: expected a C identifier, got {tag!r}")
    functions = [dense_function(f) for f in functions]
    with tempfile.TemporaryDirectory(prefix="loadwatch-cg-") as tmp:
        cwd = os.getcwd()
        os.chdir(tmp)
        try:
            gen = ca.CodeGenerator(f"{tag}.c", {"with_header": False})
            for f in functions:
                gen.add(f)
            gen.generate()
        finally:
            os.chdir(cwd)
        return (Path(tmp) / f"{tag}.c").read_text()


def compile_library(sources: dict[str, str], tag: str, extra_flags: Sequence[str] = ()) -> Path:
    """Build (or reuse) a shared library from C sources ``{file name: text}``.

    Every ``.c`` file is compiled; headers are written beside them.  The
    library is cached by the hash of the sources, compiler and flags, and
    appears atomically (concurrent builders never see a partial file).
    ``extra_flags`` follow the portable defaults (``-O2 -std=c99``), e.g. to
    measure what ``-O3 -march=native`` buys on this machine.

    Raises
    ------
    CompilerUnavailable
        If there is no working C compiler (none found, or it cannot build
        even an empty library).
    GeneratedCodeError
        If a working compiler rejects these sources.
    """
    if isinstance(extra_flags, str):
        raise TypeError(f"extra_flags: got the string {extra_flags!r}; expected a sequence of flags")
    cc = _compiler()
    flags = (*_CFLAGS, *extra_flags)
    key = hashlib.sha256(
        "\0".join([*(f"{k}\0{v}" for k, v in sorted(sources.items())), cc, " ".join(flags),
                   ca.__version__, sys.platform]).encode()
    ).hexdigest()[:20]
    target = cache_dir() / f"{tag}-{key}.so"
    if target.is_file():
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="loadwatch-cc-") as tmp:
        for name, text in sources.items():
            (Path(tmp) / name).write_text(text)
        partial = Path(tmp) / "lib.so"
        c_files = [str(Path(tmp) / name) for name in sorted(sources) if name.endswith(".c")]
        try:
            proc = subprocess.run(
                [cc, *flags, "-o", str(partial), *c_files, "-lm"],
                capture_output=True, text=True, check=False,
            )
        except OSError as exc:
            raise CompilerUnavailable(f"could not run {cc!r}: {exc}") from exc
        if proc.returncode != 0:
            if not _builds_an_empty_library(cc, Path(tmp)):
                raise CompilerUnavailable(f"{cc} cannot build a shared library: {proc.stderr.strip()[:500]}")
            raise GeneratedCodeError(f"{cc} rejected the generated {', '.join(sorted(sources))}: "
                                     f"{proc.stderr.strip()[:2000]}")
        fd, staging = tempfile.mkstemp(dir=target.parent, suffix=".so.part")
        os.close(fd)
        shutil.copyfile(partial, staging)
        os.replace(staging, target)
    return target


def compile_functions(functions: Sequence[ca.Function], tag: str) -> Path:
    """Generate C for ``functions`` and build (or reuse) a shared library.

    Parameters
    ----------
    functions:
        CasADi functions with dense inputs and outputs.
    tag:
        File-name prefix of the library; a C identifier.

    Returns
    -------
    Path
        The shared library; its functions keep their CasADi names.

    Raises
    ------
    CompilerUnavailable
        If there is no working C compiler.
    GeneratedCodeError
        If a working compiler rejects the generated code.
    """
    return compile_library({f"{tag}.c": casadi_source(functions, tag)}, tag)


class SymbolicFunction:
    """The :class:`sim.native.NativeFunction` interface over a CasADi function.

    Used only where no C compiler is available.
    """

    def __init__(self, function: ca.Function) -> None:
        self._f = function
        self.name = function.name()

        def buf(sp: ca.Sparsity) -> np.ndarray:
            return np.zeros(sp.size1() if sp.size2() == 1 else sp.shape, order="F")

        self.inputs = [buf(function.sparsity_in(i)) for i in range(function.n_in())]
        self.outputs = [buf(function.sparsity_out(i)) for i in range(function.n_out())]

    def call(self) -> None:
        """Evaluate with the current inputs, writing the outputs."""
        res = self._f.call([ca.DM(a) for a in self.inputs])
        for out, r in zip(self.outputs, res, strict=True):
            out[...] = np.asarray(r.full()).reshape(out.shape, order="F")

    def __call__(self, *args: np.ndarray) -> list[np.ndarray]:
        """Copy ``args`` in, evaluate, return copies of the outputs."""
        for b, a in zip(self.inputs, args, strict=True):
            b[...] = np.asarray(a, dtype=float).reshape(b.shape, order="F")
        self.call()
        return [o.copy(order="F") for o in self.outputs]


def numeric_functions(
    functions: Sequence[ca.Function], tag: str
) -> tuple[list[NativeFunction | SymbolicFunction], bool]:
    """Compiled callables for ``functions``, or symbolic ones without a working C compiler.

    Generated code that a working compiler rejects is a defect, not a reason
    to run slowly: its :class:`~design.errors.GeneratedCodeError` propagates.

    Returns
    -------
    (callables, compiled):
        One callable per function, in order, and whether they are native.
    """
    try:
        lib = compile_functions(functions, tag)
    except CompilerUnavailable as exc:
        print(f"loadwatch: warning: {exc}; using the slow symbolic evaluation", file=sys.stderr)
        return [SymbolicFunction(dense_function(f)) for f in functions], False
    return [NativeFunction(str(lib), f.name()) for f in functions], True
