"""Turn a :class:`~design.spec.DesignSpec` into numeric simulation objects.

The symbolic models (true plant, and the mismatched model the controller and
observers use) are compiled here; ``sim`` and ``observers`` receive only
compiled callables, numpy arrays and plain parameters.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from design.model import ArmModel, model_parameters, parameter_vector, true_parameters
from design.native import numeric_functions
from design.spec import ConstantThreshold as ConstantThresholdSpec
from design.spec import DesignSpec, PIDGains, ScenarioSpec
from design.spec import StepFault as StepFaultSpec
from design.spec import RampFault as RampFaultSpec
from observers import (
    ConstantThreshold,
    DisturbanceObserver,
    EnvelopeThreshold,
    LoadGain,
    LoadMonitor,
    LowVelocityBand,
    OverloadDetector,
    PIObserver,
)
from sim.closed_loop import CompiledPlant, Scenario
from sim.fast import CompiledLoop
from sim.controller import ComputedTorqueController, ModelTerms
from sim.faults import CollisionFault, Fault, RampFault, StepFault
from sim.trajectory import JointProfile, Phase, PhaseTrajectory

__all__ = [
    "NumericModels",
    "build_compiled_loop",
    "build_controller",
    "build_monitors",
    "build_numeric_models",
    "build_scenario",
    "samples",
]


def samples(seconds: float, sample_time_s: float) -> int:
    """Whole number of samples covering ``seconds`` (at least one)."""
    return max(1, int(np.ceil(seconds / sample_time_s - 1e-9)))


@dataclass
class NumericModels:
    """Compiled plant (true parameters) and controller model (mismatched)."""

    plant: CompiledPlant
    terms: ModelTerms
    compiled: bool


def build_numeric_models(spec: DesignSpec) -> NumericModels:
    """Compile the plant's one-sample function and the controller's model terms.

    The plant is parametric in :data:`design.model.PLANT_PARAMETERS` and set to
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


def observer_load_gain(spec: DesignSpec) -> LoadGain:
    """``F_L(q')`` of the observers' (mismatched) model, eq 8."""
    p = model_parameters(spec)
    return LoadGain(p.F_CL, p.F_SCL, p.qs)


def build_band(spec: DesignSpec) -> LowVelocityBand:
    """The low-velocity band of the spec."""
    b = spec.observers.band
    return LowVelocityBand.from_seconds(
        b.enter_rad_s, b.exit_rad_s, b.exit_dwell_s, spec.controller.sample_time_s
    )


def build_threshold(
    spec: DesignSpec, filter_alpha: np.ndarray
) -> ConstantThreshold | EnvelopeThreshold:
    """The threshold rule of eq 10 as the spec sets it."""
    thr = spec.detector.threshold
    if isinstance(thr, ConstantThresholdSpec):
        return ConstantThreshold(thr.tau_Lmax_Nm)
    b = thr.bounds
    return EnvelopeThreshold(
        thr.base_Nm,
        inertia=b.inertia,
        mass=b.mass,
        friction=b.friction,
        load_friction=b.load_friction,
        filter_alpha=filter_alpha,
    )


def build_detector(spec: DesignSpec) -> OverloadDetector:
    """The decision logic of eq 10 with the spec's persistence and hysteresis."""
    d, ts = spec.detector, spec.controller.sample_time_s
    return OverloadDetector(
        spec.n_joints,
        release_ratio=d.release_ratio,
        persistence_samples=samples(d.persistence_s, ts) if d.persistence_s > 0 else 1,
        collision_window_samples=int(round(d.collision_window_s / ts)),
    )


def build_monitors(spec: DesignSpec, gains: dict[str, Any] | None = None) -> list[LoadMonitor]:
    """The load monitors: the DOB of eq 14, and the PI observer of eq 11 if ``gains`` are given.

    The PI observer's envelope threshold (if any) filters the bias bound at the
    observer's fastest allowed rate, twice the pole-disk radius: its estimate
    follows a bias change at least that fast.
    """
    ts = spec.controller.sample_time_s
    dob = DisturbanceObserver(
        spec.observers.dob.kd_rad_s, ts, observer_load_gain(spec), build_band(spec)
    )
    monitors = [LoadMonitor("dob", dob, build_threshold(spec, dob.alpha), build_detector(spec))]
    if gains is not None:
        pi = PIObserver(gains, expected_spec_sha256=spec.sha256, sample_time_s=ts)
        rate = 2.0 * (spec.lmi.pole_disk_radius_rad_s if spec.lmi else 1.0 / ts)
        alpha = np.full(spec.n_joints, 1.0 - np.exp(-rate * ts))
        monitors.append(LoadMonitor("pi", pi, build_threshold(spec, alpha), build_detector(spec)))
    return monitors


def _fault(f: object) -> Fault:
    if isinstance(f, StepFaultSpec):
        return StepFault(joint=f.joint, start_s=f.start_s, end_s=f.end_s, magnitude=f.magnitude)
    if isinstance(f, RampFaultSpec):
        return RampFault(
            joint=f.joint, start_s=f.start_s, end_s=f.end_s, rise_s=f.rise_s, magnitude=f.magnitude
        )
    return CollisionFault(start_s=f.start_s, end_s=f.end_s, force_N=tuple(f.force_N))  # type: ignore[attr-defined]


def build_trajectory(spec: DesignSpec) -> PhaseTrajectory:
    """Desired trajectories of the spec."""
    return PhaseTrajectory(
        [
            JointProfile(j.q0_rad, tuple(Phase(p.duration_s, p.to_rad_s) for p in j.phases))
            for j in spec.simulation.trajectory.joints
        ]
    )


def build_scenario(spec: DesignSpec, scenario: ScenarioSpec) -> Scenario:
    """The numeric scenario for one entry of ``simulation.scenarios``."""
    sim = spec.simulation
    return Scenario(
        name=scenario.name,
        duration_s=sim.duration_s,
        sample_time_s=spec.controller.sample_time_s,
        trajectory=build_trajectory(spec),
        nominal_load_Nm=np.array(sim.loads.nominal_Nm),
        load_noise_std_Nm=np.array(sim.loads.noise_std_Nm),
        position_noise_std_rad=sim.measurement_noise.position_std_rad,
        velocity_noise_std_rad_s=sim.measurement_noise.velocity_std_rad_s,
        faults=tuple(_fault(f) for f in scenario.faults),
        seed=sim.seed,
    )


def build_compiled_loop(spec: DesignSpec, gains: dict[str, Any]) -> CompiledLoop | None:
    """The whole closed loop compiled into one library (None without a C compiler).

    Links CasADi's code for the plant and the controller's model terms with
    the exported observers (:mod:`design.export_c`) and the loop driver; the
    result reproduces :func:`sim.closed_loop.run_closed_loop` with the DOB and
    the PI observer, at compiled speed.
    """
    import jinja2

    from design.errors import CompilerUnavailable
    from design.export_c import observer_sources
    from design.native import casadi_source, compile_library

    ts = spec.controller.sample_time_s
    substeps = int(round(ts / spec.simulation.plant_step_s))
    truth = true_parameters(spec)
    tag = f"loadwatch_{spec.sha256[:12]}"
    functions = [ArmModel.parametric(truth).plant_sample_fun(ts, substeps),
                 ArmModel(model_parameters(spec)).controller_terms_fun()]
    driver = jinja2.Environment(loader=jinja2.PackageLoader("design", "templates")).get_template(
        "closed_loop.c.j2").render()
    sources = {f"{tag}.c": casadi_source(functions, tag), "closed_loop.c": driver,
               **observer_sources(gains)}
    try:
        lib = compile_library(sources, f"{tag}_loop")
    except CompilerUnavailable:
        return None
    return CompiledLoop(str(lib), spec.n_joints, ts, parameter_vector(truth), with_pi=True)
