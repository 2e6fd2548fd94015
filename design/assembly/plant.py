"""The compiled plant, the controller's model terms and the compiled closed loop.

The symbolic models (true plant, and the mismatched model the controller and
observers use) of :mod:`design.model.arm` are compiled here; ``sim``
receives only compiled callables, numpy arrays and plain parameters.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from design.assembly.monitors import build_monitors
from design.codegen.c_export import closed_loop_source, observer_sources, replay_source
from design.errors import CompilerUnavailable
from design.model.arm import ArmModel, model_parameters, parameter_vector, true_parameters
from design.model.native import casadi_source, compile_library, numeric_functions
from design.spec import DesignSpec, PIDGains
from observers import verify_gains
from sim.closed_loop import CompiledPlant
from sim.controller import ComputedTorqueController, ModelTerms
from sim.fast import CompiledLoop
from sim.replay import CompiledReplay

__all__ = ["NumericModels", "build_compiled_loop", "build_compiled_replay", "build_controller",
           "build_numeric_models"]


@dataclass
class NumericModels:
    """Compiled plant (true parameters) and controller model (mismatched)."""

    plant: CompiledPlant
    terms: ModelTerms
    compiled: bool


def build_numeric_models(spec: DesignSpec) -> NumericModels:
    """Compile the plant's one-sample function and the controller's model terms.

    The plant is parametric in :data:`design.model.arm.PLANT_PARAMETERS` and set to
    the spec's true values; a campaign sets a new draw per run.
    """
    ts = spec.controller.sample_time_s
    substeps = int(round(ts / spec.simulation.plant_step_s))
    truth = true_parameters(spec)
    ctrl_model = ArmModel(model_parameters(spec))
    (plant_fn, terms_fn), compiled = numeric_functions(
        [ArmModel.parametric(truth).plant_sample_fun(ts, substeps), ctrl_model.controller_terms_fun()],
        tag=f"loadwatch_{spec.sha256[:12]}",
    )
    plant = CompiledPlant(plant_fn, spec.n_joints, parameters=parameter_vector(truth))
    return NumericModels(plant, terms_fn, compiled)


def build_controller(spec: DesignSpec, variant: str, terms: ModelTerms) -> ComputedTorqueController:
    """The computed-torque controller of ``variant`` (``"pd"`` or ``"pid"``)."""
    gains = dict(spec.controller_variants())[variant]
    ki = np.array(gains.ki_1_s3) if isinstance(gains, PIDGains) else None
    return ComputedTorqueController(
        terms, np.array(gains.kp_1_s2), np.array(gains.kd_1_s), ki, spec.controller.sample_time_s
    )


def build_compiled_loop(spec: DesignSpec, gains: dict[str, Any]) -> CompiledLoop | None:
    """The whole closed loop compiled into one library (None without a C compiler).

    Links CasADi's code for the plant and the controller's model terms with
    the exported observers (:mod:`design.codegen.c_export`) and the loop driver; the
    result reproduces :func:`sim.closed_loop.run_closed_loop` with the DOB,
    the PI observer and the momentum observer, at compiled speed.
    """
    ts = spec.controller.sample_time_s
    # The observers compiled in take their settings from the gains file: it
    # must be this spec's, with the settings the spec gives (as the Python
    # loop's monitors are checked).
    table = verify_gains(gains)
    build_monitors(spec, table)
    substeps = int(round(ts / spec.simulation.plant_step_s))
    truth = true_parameters(spec)
    tag = f"loadwatch_{spec.sha256[:12]}"
    plant = ArmModel.parametric(truth)
    functions = [plant.plant_sample_fun(ts, substeps), plant.plant_sample_fun(ts, substeps, contact=False),
                 ArmModel(model_parameters(spec)).controller_terms_fun()]
    sources = {f"{tag}.c": casadi_source(functions, tag), "closed_loop.c": closed_loop_source(spec.force_entries),
               **observer_sources(gains, table)}
    try:
        lib = compile_library(sources, f"{tag}_loop")
    except CompilerUnavailable:
        return None
    return CompiledLoop(str(lib), spec.n_joints, ts, parameter_vector(truth), with_pi=True)


def build_compiled_replay(spec: DesignSpec, gains: dict[str, Any]) -> CompiledReplay | None:
    """The replay of logged rows compiled into one library (None without a C compiler).

    Links CasADi's code for the controller's model terms with the exported
    observers of ``gains`` and the replay driver; the result reproduces
    :func:`sim.replay.replay_rows` with the four monitors of the gains file.
    """
    table = verify_gains(gains)
    build_monitors(spec, table)  # the same settings the spec gives, as the numpy replay checks
    tag = f"loadwatch_{spec.sha256[:12]}_replay"
    sources = {f"{tag}.c": casadi_source([ArmModel(model_parameters(spec)).controller_terms_fun()], tag),
               "replay.c": replay_source(), **observer_sources(gains, table)}
    try:
        lib = compile_library(sources, tag)
    except CompilerUnavailable:
        return None
    return CompiledReplay(str(lib), spec.n_joints)
