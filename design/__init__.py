"""Loadwatch design workbench: from a YAML spec to certified, validated overload monitors.

The workbench is the top layer of the project: it may use CasADi, cvxpy and
matplotlib, and it hands the simulator (:mod:`sim`) and the runtime
(:mod:`observers`) only compiled code, numpy arrays and plain parameters.
Its subpackages are the pipeline's stages, each importing only the stages
before it (``tests/architecture`` enforces the table there):

===================  ==========================================================
``spec``             the YAML design document, validated; JSON Schema; examples
``model``            CasADi robot and friction models, C compilation, reference
``codegen``          the runtime monitors as C99 (from a gains file)
``assembly``         spec + model -> plant, controller, monitors, scenarios
``synthesis``        partition, LPV polytopes, LMIs, verification, gains export
``report``           records -> HTML/Markdown report and figures
``logs``             the robot-log format: written from a run, read back checked
``identification``   the friction experiment and the IPOPT fit of its logs
``validation``       closed-loop scenarios and campaigns, scored against checks
``pipeline``         the jobs strung together (``loadwatch run``)
``cli``              the ``loadwatch`` command, a thin shell over the pipeline
===================  ==========================================================

:mod:`design.errors` (exception types), :mod:`design.records` (JSON
records, atomic writes, the checks that records belong together) and
:mod:`design.workers` (pool workers that exit with their parent) serve every
stage.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("loadwatch")
except PackageNotFoundError:  # running from a source tree
    __version__ = "0.1.0"

__all__ = ["__version__"]
