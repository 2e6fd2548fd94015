"""Loadwatch design layer: spec, symbolic model, synthesis, validation, reports, CLI.

This is the top layer: it may use CasADi, cvxpy and matplotlib, and it hands
the simulator (:mod:`sim`) and the runtime (:mod:`observers`) only compiled
code, numpy arrays and plain parameters.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("loadwatch")
except PackageNotFoundError:  # running from a source tree
    __version__ = "0.1.0"

__all__ = ["__version__"]
