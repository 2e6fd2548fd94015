"""One scenario simulated and written as a robot log (``loadwatch simulate --log``).

The log (:mod:`design.logs.format`) holds what the controller knew each
period and, in ``truth_`` columns, the run's ground truth, so that users see
the format and replay and identification have runs whose answer is known.
"""

from __future__ import annotations

from pathlib import Path

from design import __version__
from design.assembly.monitors import build_monitors
from design.assembly.plant import build_controller, build_numeric_models
from design.assembly.scenarios import build_scenario
from design.errors import UsageError
from design.logs import log_from_run, write_log
from design.spec import DesignSpec
from sim.closed_loop import SimResult, run_closed_loop

__all__ = ["simulate_to_log"]


def simulate_to_log(spec: DesignSpec, path: str | Path, scenario: str | None = None,
                    controller: str | None = None) -> tuple[Path, SimResult]:
    """Simulate ``scenario`` with ``controller`` (default: the spec's first of each) into a log.

    Raises
    ------
    UsageError
        For a scenario or controller the spec does not have, or a file type
        other than ``.csv`` / ``.parquet``.
    """
    scenarios = {s.name: s for s in spec.simulation.scenarios}
    name = scenario if scenario is not None else spec.simulation.scenarios[0].name
    if name not in scenarios:
        raise UsageError(f"--scenario: {name!r}: expected one of {', '.join(scenarios)}")
    variants = [v for v, _ in spec.controller_variants()]
    variant = controller if controller is not None else variants[0]
    if variant not in variants:
        raise UsageError(f"--controller: {variant!r}: expected one of {', '.join(variants)}")
    if Path(path).suffix.lower() not in (".csv", ".parquet"):
        raise UsageError(f"--log: {str(path)!r}: expected a file ending in .csv or .parquet")
    models = build_numeric_models(spec)
    ctrl = build_controller(spec, variant, models.terms)
    result = run_closed_loop(models.plant, ctrl, build_monitors(spec, None),
                             build_scenario(spec, scenarios[name]), controller_name=variant)
    t, columns, meta = log_from_run(result, {"spec_name": spec.name, "spec_sha256": spec.sha256,
                                             "package_version": __version__})
    return write_log(path, t, columns, meta), result
