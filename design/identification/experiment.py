"""The identification experiment: constant-speed sweeps at several payloads.

The static friction law (eqs 6-8) ``tau_F(v, tau_L) = sgn(v) (Fc + F_CL tau_L
+ (Fs - Fc + F_SCL tau_L) exp(-|v|/qs)) + Fv v`` holds where the bristles of
eq 4 are at their steady state, i.e. at constant speed.  Its six parameters
per joint are identifiable from constant-speed segments that span

* speeds well below and well above the Stribeck velocity ``qs`` (below it
  ``Fs`` and ``F_SCL`` act, above it ``Fc``, ``F_CL`` and ``Fv``; the
  spread in between fixes ``qs``),
* both directions (``sgn(v)`` separates the Coulomb terms from the viscous one),
* at least two payloads (the load terms ``F_CL``, ``F_SCL`` multiply it).

:func:`experiment_plan` builds that experiment for a spec: every joint sweeps
geometrically spaced speeds from half its (believed) ``qs`` up to the
top of its certified range, each held in both directions, all joints on one
time base so that every joint is at constant speed at once (then ``H q''``
vanishes and the torque balance of eq 1 is ``tau = h(q, q') + tau_F``).  The
ramps keep the spec's acceleration bound.  It is written as a spec that
``extends`` the robot's, one scenario per payload (``load_scale``), which the
robot runs -- or ``loadwatch simulate --scenario NAME --log FILE`` simulates.
"""

from __future__ import annotations

import math
import os
import shlex
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from design.errors import UsageError
from design.model.arm import true_parameters
from design.model.urdf import joint_position_limits
from design.records import SAFE_NAME_MAX
from design.spec import (
    DesignSpec,
    JointTrajectorySpec,
    UrdfRobotSpec,
    load_spec_text,
    trajectory_extent,
)

__all__ = ["ExperimentPlan", "experiment_plan", "experiment_text", "extends_reference"]

#: At rest before the first sweep and after each speed level (s).
REST_S = 0.5
#: Shortest ramp of the reference velocity (s).
MIN_RAMP_S = 0.05
#: Margin on the acceleration bound (the raised cosine peaks at pi dv / 2T).
ACCELERATION_MARGIN = 0.95


@dataclass(frozen=True)
class ExperimentPlan:
    """An identification experiment for one spec.

    Attributes
    ----------
    speeds_rad_s:
        ``(n_levels, n_joints)``: the held speed of each joint at each level.
    load_scales:
        The payloads, as multiples of ``simulation.loads.nominal_Nm``; one
        scenario (one run of the robot) each.
    hold_s:
        How long each speed is held per direction (s).
    duration_s:
        Length of one run (s).
    scenario_names:
        The experiment's scenarios, one per load scale.
    excursion_rad:
        ``(n_joints,)``: the largest angle a joint moves from its start.
    """

    speeds_rad_s: np.ndarray
    load_scales: tuple[float, ...]
    hold_s: float
    duration_s: float
    scenario_names: tuple[str, ...]
    excursion_rad: np.ndarray
    mapping: dict[str, Any]  # the experiment spec's YAML content

    def text(self, header: str = "") -> str:
        """The experiment as YAML (a spec that extends the robot's)."""
        return header + yaml.safe_dump(self.mapping, sort_keys=False, width=100, default_flow_style=None)


def _top_speed(spec: DesignSpec, j: int) -> float:
    sch = spec.scheduling
    if sch is not None and j < len(sch.speed):
        # Below the last breakpoint: the PI observer stays certified while the robot sweeps.
        return 0.95 * sch.speed[j].breakpoints_rad_s[-1]
    joint = spec.simulation.trajectory.joints[j]
    return trajectory_extent(joint, spec.simulation.duration_s)["max_speed_rad_s"]


def _max_acceleration(spec: DesignSpec, j: int) -> float:
    sch = spec.scheduling
    if sch is not None and j < len(sch.max_acceleration_rad_s2):
        return ACCELERATION_MARGIN * sch.max_acceleration_rad_s2[j]
    joint = spec.simulation.trajectory.joints[j]
    peak = trajectory_extent(joint, spec.simulation.duration_s)["max_acceleration_rad_s2"]
    return ACCELERATION_MARGIN * peak if peak > 0 else 1.0


def _scenario_name(scale: float) -> str:
    return f"identify-load-{int(round(100 * scale)):03d}"


def experiment_plan(
    spec: DesignSpec,
    extends: str,
    *,
    load_scales: tuple[float, ...] = (0.5, 0.75, 1.0),
    levels: int = 9,
    hold_s: float = 1.2,
    lowest_speed_per_qs: float = 0.5,
    seed: int | None = None,
) -> ExperimentPlan:
    """The sweep experiment for ``spec``, as a spec that ``extends`` it.

    Parameters
    ----------
    spec:
        The robot's design spec (its friction section is the prior belief:
        its ``qs`` sets the lowest speeds).
    extends:
        What the experiment's ``extends`` names: a built-in example or the
        spec's path as the experiment file will find it.
    load_scales:
        Payloads as multiples of the nominal loads; at least two different.
        The default stays at or below the nominal load, which is healthy by
        the spec's own account: a payload near the overload threshold would
        raise alarms while the robot runs the experiment.
    levels:
        Speed levels per joint (geometric from ``lowest_speed_per_qs * qs``
        to the top of the certified speed range).
    hold_s:
        Time each speed is held per direction (s); the fit uses what follows
        the settling of the closed loop.
    lowest_speed_per_qs:
        The slowest sweep speed in units of the spec's ``qs``.  Much below
        ``qs / 2`` a computed-torque loop with servo-rate velocity noise
        does not hold the speed (measured on ``paper-2dof`` at ``qs / 4``:
        the true velocity's spread is the speed itself, and it reverses),
        so the bristles never reach the steady state the law describes.
    seed:
        The experiment's ``simulation.seed`` (None: the spec's).

    Raises
    ------
    UsageError
        For fewer than two distinct payloads, a payload whose load (with
        three standard deviations of its noise) reaches a joint's healthy
        bound (``detector.threshold``: ``tau_Lmax_Nm``, or ``base_Nm`` of an
        envelope), fewer than 3 levels, a hold shorter than 0.5 s, a
        speed range that is empty, or a sweep that leaves a URDF joint's limits.
    """
    n = spec.n_joints
    scales = tuple(float(s) for s in load_scales)
    if len(set(scales)) < 2 or any(not (0 <= s <= 100) or not math.isfinite(s) for s in scales):
        raise UsageError(f"--load-scales: {','.join(f'{s:g}' for s in scales)}: expected at least "
                         "two different payloads, each 0 to 100 times the nominal load "
                         "(the load terms F_CL, F_SCL are not identifiable from one)")
    if len(set(_scenario_name(s) for s in scales)) != len(scales):
        raise UsageError(f"--load-scales: {','.join(f'{s:g}' for s in scales)}: expected payloads "
                         "that differ by at least 0.01")
    thr = spec.detector.threshold
    bound = np.array(thr.tau_Lmax_Nm if thr.kind == "constant" else thr.base_Nm, dtype=float)
    nominal = np.array(spec.simulation.loads.nominal_Nm, dtype=float)
    noise = np.array(spec.simulation.loads.noise_std_Nm, dtype=float)
    for scale in scales:
        over = np.flatnonzero(nominal * scale + 3 * noise >= bound)
        if over.size:
            j = int(over[0])
            raise UsageError(
                f"--load-scales: {scale:g}: joint {j + 1} would carry {nominal[j] * scale:.4g} Nm "
                f"(+- {3 * noise[j]:.3g} Nm of noise), up to its overload threshold "
                f"{bound[j]:.4g} Nm (detector.threshold): expected payloads the monitors call healthy, "
                f"below {float(np.min((bound - 3 * noise) / np.where(nominal > 0, nominal, np.inf))):.3g} "
                "x the nominal loads")
    if levels < 3 or levels > 40:
        raise UsageError(f"--levels: {levels}: expected 3 to 40 speed levels (three fix qs at least)")
    if not (0.5 <= hold_s <= 60):
        raise UsageError(f"--hold: {hold_s:g} s: expected 0.5 to 60 s (the closed loop settles "
                         "for about 0.3 s after each ramp)")
    speeds = np.empty((levels, n))
    for j in range(n):
        qs = spec.friction.joints[j].qs_rad_s
        lo, hi = lowest_speed_per_qs * qs, _top_speed(spec, j)
        if not hi > 2 * lo:
            raise UsageError(f"joint {j + 1}: top speed {hi:.4g} rad/s: expected above "
                             f"{2 * lo:.4g} rad/s (twice the lowest sweep speed, {lowest_speed_per_qs:g} qs)")
        speeds[:, j] = [float(f"{x:.6g}") for x in np.geomspace(lo, hi, levels)]
    acc = np.array([_max_acceleration(spec, j) for j in range(n)])
    phases: list[list[dict[str, float]]] = [[{"duration_s": REST_S, "to_rad_s": 0.0}] for _ in range(n)]
    duration = REST_S
    for k in range(levels):
        v = speeds[k]
        # A raised cosine over T changes the velocity by dv with peak acceleration pi dv / (2 T).
        ramp = max(MIN_RAMP_S, float(np.max(math.pi * v / (2 * acc))))
        ramp = math.ceil(ramp * 1000) / 1000
        for j in range(n):
            vj = float(v[j])
            phases[j] += [{"duration_s": ramp, "to_rad_s": vj},
                          {"duration_s": hold_s, "to_rad_s": vj},
                          {"duration_s": 2 * ramp, "to_rad_s": -vj},
                          {"duration_s": hold_s, "to_rad_s": -vj},
                          {"duration_s": ramp, "to_rad_s": 0.0},
                          {"duration_s": REST_S, "to_rad_s": 0.0}]
        duration += 4 * ramp + 2 * hold_s + REST_S
    duration = math.ceil(duration * 1000) / 1000
    joints = spec.simulation.trajectory.joints
    # The angles the sweep reaches, in closed form (the spec's own rule for a trajectory's range).
    extents = [trajectory_extent(JointTrajectorySpec.model_validate(
        {"q0_rad": joints[j].q0_rad, "phases": phases[j]}), duration) for j in range(n)]
    # Rounded at 1e-9 rad: the closed form's last bits (a start at 0 reads -8e-17) are not motion.
    low = np.round([e["q_min_rad"] for e in extents], 9) + 0.0
    high = np.round([e["q_max_rad"] for e in extents], 9) + 0.0
    if isinstance(spec.robot, UrdfRobotSpec):
        lower, upper = joint_position_limits(true_parameters(spec).body)  # type: ignore[arg-type]
        for j in range(n):
            limited = upper[j] - lower[j] < 2 * math.pi - 1e-9  # not a joint that turns fully
            if limited and not (lower[j] <= low[j] and high[j] <= upper[j]):
                raise UsageError(
                    f"joint {j + 1}: the sweep moves it from {low[j]:.4g} to {high[j]:.4g} rad: expected "
                    f"within its URDF limits {lower[j]:.4g} to {upper[j]:.4g} rad (a shorter --hold, or "
                    "a start angle in simulation.trajectory further from the upper limit, keeps it inside)")
    excursion = np.maximum(high - np.array([jt.q0_rad for jt in joints[:n]]),
                           np.array([jt.q0_rad for jt in joints[:n]]) - low)
    names = tuple(_scenario_name(s) for s in scales)
    name = f"{spec.name}-identification"
    if len(name) > SAFE_NAME_MAX:
        name = name[:SAFE_NAME_MAX]
    mapping = {
        "extends": extends,
        "name": name,
        "description": (f"Friction identification experiment for {spec.name}: every joint holds "
                        f"{levels} speeds from {lowest_speed_per_qs:g} qs to the top of its range in "
                        f"both directions, {hold_s:g} s each, at {len(scales)} payloads."),
        "simulation": {
            **({} if seed is None else {"seed": int(seed)}),
            "duration_s": duration,
            "trajectory": {"joints": [{"q0_rad": joints[j].q0_rad, "phases": phases[j]}
                                      for j in range(n)]},
            "scenarios": [{"name": nm, "description": f"the sweep carrying {s:g} x the nominal load",
                           "load_scale": s, "faults": []} for nm, s in zip(names, scales, strict=True)],
        },
    }
    return ExperimentPlan(speeds, scales, hold_s, duration, names, excursion, mapping)


def extends_reference(spec: DesignSpec, spec_source: str | None, out: str | Path) -> str:
    """What a spec written at ``out`` says to ``extends`` ``spec``: the built-in example's name
    (``spec_source`` None), else the spec file's path relative to ``out``'s folder."""
    if spec_source is None:
        return spec.name
    src = Path(spec_source).resolve()
    try:
        return os.path.relpath(src, Path(out).resolve().parent)
    except ValueError:  # another drive
        return str(src)


def experiment_text(spec: DesignSpec, spec_source: str | None, out: str | Path, **options: object
                    ) -> tuple[str, ExperimentPlan]:
    """The experiment file for ``spec`` to be written at ``out``, checked as a spec.

    ``spec_source`` is the spec's path (None: ``spec`` is the built-in
    example of its name); the experiment ``extends`` it by a path relative
    to ``out``'s folder.

    Raises
    ------
    UsageError
        For options :func:`experiment_plan` refuses.
    SpecError
        If the experiment is not a valid spec (the sweep leaves what the
        spec allows; the problems name the trajectory's joint).
    """
    out = Path(out)
    extends = extends_reference(spec, spec_source, out)
    plan = experiment_plan(spec, extends, **options)  # type: ignore[arg-type]
    robot = f"--example {spec.name}" if spec_source is None else f"--spec {shlex.quote(extends)}"
    header = (f"# Loadwatch identification experiment for {spec.name} (spec {spec.sha256[:12]}).\n"
              "# Run each scenario on the robot with its payload (or: loadwatch simulate THIS_FILE\n"
              "# --scenario NAME --log NAME.csv), then, naming the robot's spec (not this file):\n"
              f"# loadwatch identify LOG [LOG ...] {robot} --out FRAGMENT.yaml\n"
              f"# Largest excursion from the start angle per joint (rad): "
              f"{', '.join(f'{x:.3g}' for x in plan.excursion_rad)}.\n")
    text = plan.text(header)
    # The experiment is a spec: check it as one, from where it will live.
    load_spec_text(text, str(out), out.resolve().parent)
    return text, plan
