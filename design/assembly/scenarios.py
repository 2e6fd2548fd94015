"""The numeric scenarios of a spec: desired trajectories, loads, noise and faults."""

from __future__ import annotations

import numpy as np

from design.spec import DesignSpec, ScenarioSpec
from design.spec import RampFault as RampFaultSpec
from design.spec import StepFault as StepFaultSpec
from sim.closed_loop import Scenario
from sim.faults import CollisionFault, Fault, RampFault, StepFault
from sim.trajectory import JointProfile, Phase, PhaseTrajectory

__all__ = ["build_scenario", "build_trajectory", "fault_object"]


def fault_object(f: object, spec: DesignSpec | None = None) -> Fault:
    if isinstance(f, StepFaultSpec):
        return StepFault(joint=f.joint, start_s=f.start_s, end_s=f.end_s, magnitude=f.magnitude)
    if isinstance(f, RampFaultSpec):
        return RampFault(
            joint=f.joint, start_s=f.start_s, end_s=f.end_s, rise_s=f.rise_s, magnitude=f.magnitude
        )
    sites = spec.contact_sites if spec is not None else ()
    site = sites.index(spec.contact_site_of(f)) if sites else 0  # type: ignore[arg-type, union-attr]
    return CollisionFault(start_s=f.start_s, end_s=f.end_s, force_N=tuple(f.force_N), site=site)  # type: ignore[attr-defined]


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
        nominal_load_Nm=np.array(sim.loads.nominal_Nm) * scenario.load_scale,
        load_noise_std_Nm=np.array(sim.loads.noise_std_Nm),
        position_noise_std_rad=sim.measurement_noise.position_std_rad,
        velocity_noise_std_rad_s=sim.measurement_noise.velocity_std_rad_s,
        faults=tuple(fault_object(f, spec) for f in scenario.faults),
        seed=sim.seed,
        force_dim=spec.force_entries,
    )
