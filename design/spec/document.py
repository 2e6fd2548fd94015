"""The design spec (YAML, ``schema_version: 1``) as a tree of frozen dataclasses.

A spec describes one design problem end to end: the robot (a planar serial arm
of revolute links), its joint friction (LuGre with the load-dependent Coulomb
and static levels of eq 7), the computed-torque controller of eq 2 together
with the model error the controller and observers carry, the disturbance
observer of eq 14 with its low-velocity band, the overload detector of
eq 10, the simulation scenarios and the acceptance checks.

:func:`load_spec` reads a file (or a built-in example by name) with
``yaml.safe_load`` and returns a :class:`DesignSpec`, or raises
:class:`~design.errors.SpecError` listing *every* problem found, each with its
dotted path, the value received and what was expected.

Equation numbers refer to the ICINCO 2011 paper "Detection of overload
generated faults in robot manipulators with friction" (see ``docs/method.md``).
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from design.errors import SpecError
from design.spec.schema import (
    INVALID,
    Collector,
    build,
    flag,
    integer,
    number,
    section,
    sections,
    text,
    to_mapping,
    variant,
    vector,
)

SCHEMA_VERSION = 1
MAX_JOINTS = 6

_frozen = dataclass(frozen=True, kw_only=True, slots=True)


# --------------------------------------------------------------------------- robot
@_frozen
class LinkSpec:
    """One rigid link of the planar arm (joint i drives link i)."""

    length_m: float = number(unit="m", gt=0, le=100, doc="joint axis to next joint axis")
    com_m: float = number(unit="m", ge=0, le=100, doc="joint axis to the link's centre of mass")
    mass_kg: float = number(unit="kg", gt=0, le=1e4)
    inertia_kg_m2: float = number(unit="kg m^2", gt=0, le=1e4, doc="about the centre of mass, z")

    def check(self, path: str, out: Collector) -> None:
        """The centre of mass lies on the link."""
        if self.com_m > self.length_m:
            out.add(
                f"{path}.com_m",
                self.com_m,
                f"a centre of mass on the link, <= length_m = {self.length_m:g} m",
            )


@_frozen
class GravitySpec:
    """Where gravity acts relative to the plane of motion.

    ``horizontal``: the arm moves in a horizontal plane, gravity does no work.
    ``vertical``: gravity lies in the plane of motion along -y, with q = 0
    pointing along +x (so link 1 hangs down at q1 = -pi/2).
    """

    plane: str = text(choices=("horizontal", "vertical"))
    g_m_s2: float = number(unit="m/s^2", ge=0, le=100, default=9.81)


@_frozen
class RobotSpec:
    """Planar serial arm of revolute joints (eq 1)."""

    links: tuple[LinkSpec, ...] = sections(LinkSpec, min_length=1)
    gravity: GravitySpec = section(GravitySpec)


# ------------------------------------------------------------------------ friction
@_frozen
class JointFrictionSpec:
    """LuGre friction of one joint (eq 4) with load-dependent levels (eq 7)."""

    sigma0_Nm_rad: float = number(unit="Nm/rad", gt=0, le=1e9, doc="bristle stiffness")
    sigma1_Nms_rad: float = number(unit="Nm s/rad", ge=0, le=1e7, doc="bristle damping")
    Fv_Nms_rad: float = number(unit="Nm s/rad", ge=0, le=1e4, doc="viscous coefficient")
    Fc_Nm: float = number(unit="Nm", gt=0, le=1e4, doc="Coulomb level")
    Fs_Nm: float = number(unit="Nm", gt=0, le=1e4, doc="static (breakaway) level")
    qs_rad_s: float = number(unit="rad/s", gt=0, le=100, doc="Stribeck velocity")
    F_CL: float = number(unit="Nm/Nm", ge=0, le=10, doc="Coulomb level per unit joint load")
    F_SCL: float = number(unit="Nm/Nm", ge=0, le=10, doc="Stribeck excess per unit joint load")

    def check(self, path: str, out: Collector) -> None:
        """Breakaway is at least the Coulomb level (eq 4: Fs >= Fc)."""
        if self.Fs_Nm < self.Fc_Nm:
            out.add(
                f"{path}.Fs_Nm",
                self.Fs_Nm,
                f"a static level >= Fc_Nm = {self.Fc_Nm:g} Nm (Stribeck, eq 4)",
            )


@_frozen
class FrictionSpec:
    """Per-joint friction, one entry per link."""

    joints: tuple[JointFrictionSpec, ...] = sections(JointFrictionSpec, min_length=1)


# ---------------------------------------------------------------------- controller
@_frozen
class PDGains:
    """tau_PID = K_P e + K_D e' (eq 2), per joint."""

    kp_1_s2: tuple[float, ...] = vector(unit="1/s^2", gt=0, le=1e8)
    kd_1_s: tuple[float, ...] = vector(unit="1/s", gt=0, le=1e5)


@_frozen
class PIDGains:
    """tau_PID = K_P e + K_D e' + K_I int(e) (eq 2), per joint."""

    kp_1_s2: tuple[float, ...] = vector(unit="1/s^2", gt=0, le=1e8)
    kd_1_s: tuple[float, ...] = vector(unit="1/s", gt=0, le=1e5)
    ki_1_s3: tuple[float, ...] = vector(unit="1/s^3", gt=0, le=1e11)

    def check(self, path: str, out: Collector) -> None:
        """Routh-Hurwitz for s^3 + kd s^2 + kp s + ki (eq 2: stable roots)."""
        for i, (kp, kd, ki) in enumerate(zip(self.kp_1_s2, self.kd_1_s, self.ki_1_s3, strict=False)):
            if not kd * kp > ki:
                out.add(
                    f"{path}.ki_1_s3[{i}]",
                    ki,
                    f"ki < kd*kp = {kd * kp:g} so that s^3 + kd s^2 + kp s + ki is Hurwitz",
                )


@_frozen
class ControllerGains:
    """Linear parts of the computed-torque law; each present variant is simulated."""

    pd: PDGains | None = section(PDGains, default=None)
    pid: PIDGains | None = section(PIDGains, default=None)

    def check(self, path: str, out: Collector) -> None:
        """At least one controller variant."""
        if self.pd is None and self.pid is None:
            out.add(path, {}, "at least one of 'pd', 'pid'")


@_frozen
class MismatchSpec:
    """Relative error of the model the controller and observers use.

    Each model parameter is ``true * (1 + value)``: ``-0.05`` is 5 % low.
    """

    inertia: float = number(gt=-0.5, lt=0.5, default=0.0, doc="link inertias Izz")
    mass: float = number(gt=-0.5, lt=0.5, default=0.0, doc="link masses")
    friction: float = number(gt=-0.5, lt=0.5, default=0.0, doc="Fc, Fs and Fv")
    load_friction: float = number(gt=-0.5, lt=0.5, default=0.0, doc="F_CL and F_SCL")


@_frozen
class ControllerSpec:
    """Computed-torque control (eq 2) at a fixed sample time with zero-order hold."""

    law: str = text(choices=("computed_torque",), default="computed_torque")
    sample_time_s: float = number(unit="s", gt=0, le=1.0)
    gains: ControllerGains = section(ControllerGains)
    mismatch: MismatchSpec = section(MismatchSpec, default=MismatchSpec())


# ----------------------------------------------------------------------- observers
@_frozen
class DOBSpec:
    """Disturbance observer of eq 14, first-order filters k_d per joint."""

    kd_rad_s: tuple[float, ...] = vector(unit="rad/s", gt=0, le=1e5)


@_frozen
class BandSpec:
    """Low-velocity band where F_L(q') ~ 0 and the load cannot be observed.

    A joint enters the band when ``|q'| < enter`` and leaves it only after
    ``|q'| > exit`` has held for ``exit_dwell_s`` (hysteresis plus dwell, so a
    one-sample excursion does not release a wrong estimate).
    """

    enter_rad_s: tuple[float, ...] = vector(unit="rad/s", ge=0, le=100)
    exit_rad_s: tuple[float, ...] = vector(unit="rad/s", gt=0, le=100)
    exit_dwell_s: float = number(unit="s", ge=0, le=10)

    def check(self, path: str, out: Collector) -> None:
        """Hysteresis: every exit speed above its enter speed."""
        for i, (lo, hi) in enumerate(zip(self.enter_rad_s, self.exit_rad_s, strict=False)):
            if not hi > lo:
                out.add(
                    f"{path}.exit_rad_s[{i}]",
                    hi,
                    f"an exit speed > enter_rad_s[{i}] = {lo:g} rad/s (hysteresis)",
                )


@_frozen
class ObserversSpec:
    """Load observers run beside the controller."""

    dob: DOBSpec = section(DOBSpec)
    band: BandSpec = section(BandSpec)


# ------------------------------------------------------------------------ detector
@_frozen
class ConstantThreshold:
    """tau_Lmax,i constant (eq 10)."""

    kind: str = text(choices=("constant",))
    tau_Lmax_Nm: tuple[float, ...] = vector(unit="Nm", gt=0, le=1e6)


@_frozen
class MismatchBounds:
    """Magnitude bounds of the relative model errors, for the envelope rule."""

    inertia: float = number(ge=0, lt=0.5, default=0.0)
    mass: float = number(ge=0, lt=0.5, default=0.0)
    friction: float = number(ge=0, lt=0.5, default=0.0)
    load_friction: float = number(ge=0, lt=0.5, default=0.0)


@_frozen
class EnvelopeThreshold:
    """State-dependent tau_Lmax,i(q, q', tau) of eq 10 from the mismatch bounds.

    ``tau_Lmax,i = base_i + b_i(q, q', q''_d)`` where ``b_i`` bounds the load
    bias that the model error leaves in the estimate (see
    :class:`observers.detector.EnvelopeThreshold`).
    """

    kind: str = text(choices=("envelope",))
    base_Nm: tuple[float, ...] = vector(unit="Nm", gt=0, le=1e6)
    bounds: MismatchBounds = section(MismatchBounds)


@_frozen
class DetectorSpec:
    """Overload decision of eq 10 with hysteresis and persistence."""

    threshold: ConstantThreshold | EnvelopeThreshold = variant(
        {"constant": ConstantThreshold, "envelope": EnvelopeThreshold}
    )
    release_ratio: float = number(gt=0, le=1, default=0.9, doc="alarm clears below ratio*limit")
    persistence_s: float = number(unit="s", ge=0, le=10, default=0.0)
    collision_window_s: float = number(unit="s", ge=0, le=10, default=0.02)


# ---------------------------------------------------------------------- simulation
@_frozen
class PhaseSpec:
    """Move the desired velocity to ``to_rad_s`` over ``duration_s`` (raised cosine)."""

    duration_s: float = number(unit="s", gt=0, le=1e5)
    to_rad_s: float = number(unit="rad/s", ge=-100, le=100)


@_frozen
class JointTrajectorySpec:
    """Desired motion of one joint: start angle and velocity phases."""

    q0_rad: float = number(unit="rad", ge=-100, le=100)
    phases: tuple[PhaseSpec, ...] = sections(PhaseSpec, min_length=1)


@_frozen
class TrajectorySpec:
    """Desired trajectories q_d(t), one per joint."""

    joints: tuple[JointTrajectorySpec, ...] = sections(JointTrajectorySpec, min_length=1)


@_frozen
class LoadSpec:
    """True joint loads tau_L: constants plus white noise, held per sample."""

    nominal_Nm: tuple[float, ...] = vector(unit="Nm", ge=0, le=1e6)
    noise_std_Nm: tuple[float, ...] = vector(unit="Nm", ge=0, le=1e6)


@_frozen
class MeasurementNoiseSpec:
    """White Gaussian noise on the measured joint positions and velocities."""

    position_std_rad: float = number(unit="rad", ge=0, le=1)
    velocity_std_rad_s: float = number(unit="rad/s", ge=0, le=10)


def _check_interval(fault: Any, path: str, out: Collector) -> None:
    if not fault.end_s > fault.start_s:
        out.add(f"{path}.end_s", fault.end_s, f"a time after start_s = {fault.start_s:g} s")


@_frozen
class StepFault:
    """Overload: the load of ``joint`` rises by ``magnitude`` (1.0 = +100 %)."""

    kind: str = text(choices=("step",))
    joint: int = integer(ge=1, le=MAX_JOINTS)
    start_s: float = number(unit="s", ge=0, le=1e5)
    end_s: float = number(unit="s", gt=0, le=1e5)
    magnitude: float = number(gt=0, le=100, doc="relative to the nominal load")

    def check(self, path: str, out: Collector) -> None:
        """A fault ends after it starts."""
        _check_interval(self, path, out)


@_frozen
class RampFault:
    """Incipient overload rising linearly to ``magnitude`` over ``rise_s``."""

    kind: str = text(choices=("ramp",))
    joint: int = integer(ge=1, le=MAX_JOINTS)
    start_s: float = number(unit="s", ge=0, le=1e5)
    end_s: float = number(unit="s", gt=0, le=1e5)
    rise_s: float = number(unit="s", gt=0, le=1e5)
    magnitude: float = number(gt=0, le=100)

    def check(self, path: str, out: Collector) -> None:
        """A fault ends after it starts."""
        _check_interval(self, path, out)


@_frozen
class CollisionFault:
    """A force at the end effector, entering the joints as J(q)^T f."""

    kind: str = text(choices=("collision",))
    start_s: float = number(unit="s", ge=0, le=1e5)
    end_s: float = number(unit="s", gt=0, le=1e5)
    force_N: tuple[float, ...] = vector(unit="N", ge=-1e6, le=1e6, length=2)

    def check(self, path: str, out: Collector) -> None:
        """A fault ends after it starts."""
        _check_interval(self, path, out)


Fault = StepFault | RampFault | CollisionFault


@_frozen
class ScenarioSpec:
    """One simulated situation; each is run with every controller variant."""

    name: str = text()
    description: str = text(allow_empty=True, default="")
    faults: tuple[Fault, ...] = variant(
        {"step": StepFault, "ramp": RampFault, "collision": CollisionFault}, many=True
    )

    def check(self, path: str, out: Collector) -> None:
        """Scenario names become file names."""
        if not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", self.name):
            out.add(f"{path}.name", self.name, "letters, digits, '-', '_' or '.' (a file name)")


@_frozen
class SimulationSpec:
    """Closed-loop simulation: sampled controller, finer plant steps, seeded noise."""

    duration_s: float = number(unit="s", gt=0, le=3600)
    plant_step_s: float = number(unit="s", gt=0, le=1.0)
    seed: int = integer(ge=0, le=2**63 - 1)
    trajectory: TrajectorySpec = section(TrajectorySpec)
    loads: LoadSpec = section(LoadSpec)
    measurement_noise: MeasurementNoiseSpec = section(MeasurementNoiseSpec)
    scenarios: tuple[ScenarioSpec, ...] = sections(ScenarioSpec, min_length=1)


# ------------------------------------------------------------ scheduling and LMIs
@_frozen
class ConfigurationAxis:
    """Breakpoints of one joint angle that H(q) depends on (wrapped to [-pi, pi])."""

    joint: int = integer(ge=2, le=MAX_JOINTS)
    breakpoints_rad: tuple[float, ...] = vector(unit="rad", ge=-3.1415926536, le=3.1415926536,
                                                min_length=2)

    def check(self, path: str, out: Collector) -> None:
        """Strictly increasing breakpoints."""
        _check_increasing(self.breakpoints_rad, f"{path}.breakpoints_rad", out)


@_frozen
class SpeedAxis:
    """Speed magnitudes of one joint; the first is the band's enter speed."""

    joint: int = integer(ge=1, le=MAX_JOINTS)
    breakpoints_rad_s: tuple[float, ...] = vector(unit="rad/s", gt=0, le=100, min_length=2)

    def check(self, path: str, out: Collector) -> None:
        """Strictly increasing breakpoints."""
        _check_increasing(self.breakpoints_rad_s, f"{path}.breakpoints_rad_s", out)


def _check_increasing(values: tuple[float, ...], path: str, out: Collector) -> None:
    for i in range(1, len(values)):
        if not values[i] > values[i - 1]:
            out.add(f"{path}[{i}]", values[i], f"a value > {values[i - 1]:g} (strictly increasing)")


@_frozen
class SchedulingSpec:
    """Partition of the scheduling variables rho = (q_2..q_n, q'_1..q'_n) into cells.

    The PI observer's gains are scheduled over cells (section 3.1: "partitioning
    the state space corresponding to H and F_L").  Speeds below the first
    breakpoint are the low-velocity band, excluded from synthesis.
    """

    configuration: tuple[ConfigurationAxis, ...] = sections(ConfigurationAxis)
    speed: tuple[SpeedAxis, ...] = sections(SpeedAxis, min_length=1)
    max_acceleration_rad_s2: tuple[float, ...] = vector(unit="rad/s^2", ge=0, le=1e4)
    hysteresis: float = number(ge=0, lt=0.5, default=0.02, doc="fraction of a cell's width")


@_frozen
class ModelErrorBounds:
    """Magnitude bounds of the relative model errors the observer must tolerate."""

    inertia: float = number(ge=0, lt=0.5)
    mass: float = number(ge=0, lt=0.5)
    friction: float = number(ge=0, lt=0.5)
    load_friction: float = number(ge=0, lt=0.5)


@_frozen
class LMISpec:
    """Options of the PI-observer synthesis (eq 11) by LMIs."""

    formulation: str = text(choices=("hinf", "mean_square"), default="hinf")
    decay_rate_rad_s: float = number(unit="rad/s", gt=0, le=1e4)
    pole_disk_radius_rad_s: float = number(unit="rad/s", gt=0, le=1e5)
    lyapunov: str = text(choices=("per_cell", "common"), default="per_cell")
    margin: float = number(gt=0, le=1e-2, default=1e-6, doc="every '< 0' is '<= -margin'")
    model_error_bounds: ModelErrorBounds = section(ModelErrorBounds)
    process_noise_weight: float = number(
        ge=0, le=100, default=1.0,
        doc="scales the cell's model-error level in the performance channel",
    )
    solver: str = text(choices=("CLARABEL",), default="CLARABEL")
    workers: int = integer(ge=0, le=256, default=0, doc="processes; 0 = one per core")

    def check(self, path: str, out: Collector) -> None:
        """The decay rate fits in the pole disk (centre -r, radius r)."""
        if not self.decay_rate_rad_s < 2 * self.pole_disk_radius_rad_s:
            out.add(
                f"{path}.decay_rate_rad_s",
                self.decay_rate_rad_s,
                f"< 2 * pole_disk_radius_rad_s = {2 * self.pole_disk_radius_rad_s:g} rad/s",
            )


# ------------------------------------------------------------------- campaigns
@_frozen
class Interval:
    """A closed range ``[lo, hi]`` a campaign draws uniformly from."""

    lo: float = number(ge=-1e6, le=1e6)
    hi: float = number(ge=-1e6, le=1e6)

    def check(self, path: str, out: Collector) -> None:
        """``lo <= hi``."""
        if not self.hi >= self.lo:
            out.add(f"{path}.hi", self.hi, f"a value >= lo = {self.lo:g}")


@_frozen
class NonNegativeInterval(Interval):
    """A range of non-negative values (times, scale factors)."""

    lo: float = number(ge=0, le=1e6)
    hi: float = number(ge=0, le=1e6)


@_frozen
class PositiveInterval(Interval):
    """A range of strictly positive values."""

    lo: float = number(gt=0, le=1e6)
    hi: float = number(gt=0, le=1e6)


@_frozen
class FaultMix:
    """Probabilities of the fault kinds drawn in a campaign's faulty runs."""

    step: float = number(ge=0, le=1)
    ramp: float = number(ge=0, le=1)
    collision: float = number(ge=0, le=1)

    def check(self, path: str, out: Collector) -> None:
        """The probabilities sum to one."""
        total = self.step + self.ramp + self.collision
        if abs(total - 1.0) > 1e-9:
            out.add(path, {"step": self.step, "ramp": self.ramp, "collision": self.collision},
                    f"probabilities summing to 1 (they sum to {total:g})")


@_frozen
class CampaignFaults:
    """How a campaign draws the fault of a faulty run."""

    kinds: FaultMix = section(FaultMix)
    magnitude: PositiveInterval = section(PositiveInterval, doc="relative overload (1.0 = +100 %)")
    onset_s: NonNegativeInterval = section(NonNegativeInterval, doc="includes standstill and acceleration phases")
    duration_s: PositiveInterval = section(PositiveInterval)
    ramp_rise_s: PositiveInterval = section(PositiveInterval)
    collision_force_N: PositiveInterval = section(PositiveInterval, doc="magnitude; the direction is uniform")


@_frozen
class ThresholdGrid:
    """Threshold scales (x the spec's tau_Lmax rule) for ROC curves and design."""

    min: float = number(gt=0, le=100)
    max: float = number(gt=0, le=100)
    count: int = integer(ge=2, le=1000)

    def check(self, path: str, out: Collector) -> None:
        """``min < max``."""
        if not self.max > self.min:
            out.add(f"{path}.max", self.max, f"a scale > min = {self.min:g}")


@_frozen
class CampaignSpec:
    """Monte Carlo validation: plants, loads, noise and faults drawn per run.

    The controller and observers keep the design model; each run draws a true
    plant with ``model = true * (1 + eps)``, ``|eps| <= plant_error_bounds``.
    """

    runs: int = integer(ge=1, le=10**6)
    seed: int = integer(ge=0, le=2**63 - 1)
    controller: str = text(choices=("pd", "pid"), default="pd")
    duration_s: float | None = number(unit="s", gt=0, le=3600, default=None)
    healthy_fraction: float = number(ge=0, le=1)
    plant_error_bounds: ModelErrorBounds = section(ModelErrorBounds)
    load_scale: NonNegativeInterval = section(NonNegativeInterval)
    load_noise_scale: NonNegativeInterval = section(NonNegativeInterval)
    measurement_noise_scale: NonNegativeInterval = section(NonNegativeInterval)
    faults: CampaignFaults = section(CampaignFaults)
    false_alarm_target: float = number(ge=0, lt=1, doc="per healthy run and joint")
    threshold_scales: ThresholdGrid = section(ThresholdGrid)


# -------------------------------------------------------------------------- checks
@_frozen
class ChecksSpec:
    """Acceptance criteria evaluated on every run."""

    max_detection_delay_s: float = number(unit="s", gt=0, le=1e4)
    max_false_alarms: int = integer(ge=0, le=10**6)
    require_isolation: bool = flag(default=True)
    recovery_s: float = number(
        unit="s", ge=0, le=1e4, default=0.5, doc="after a fault ends, alarms still belong to it"
    )


@_frozen
class DesignSpec:
    """A complete Loadwatch design problem."""

    schema_version: int = integer(ge=1, le=1)
    name: str = text()
    description: str = text(allow_empty=True, default="")
    robot: RobotSpec = section(RobotSpec)
    friction: FrictionSpec = section(FrictionSpec)
    controller: ControllerSpec = section(ControllerSpec)
    observers: ObserversSpec = section(ObserversSpec)
    detector: DetectorSpec = section(DetectorSpec)
    simulation: SimulationSpec = section(SimulationSpec)
    checks: ChecksSpec = section(ChecksSpec)
    scheduling: SchedulingSpec | None = section(SchedulingSpec, default=None)
    lmi: LMISpec | None = section(LMISpec, default=None)
    campaign: CampaignSpec | None = section(CampaignSpec, default=None)

    @property
    def n_joints(self) -> int:
        """Number of joints (= links)."""
        return len(self.robot.links)

    def to_mapping(self) -> dict[str, Any]:
        """Canonical plain-data form (round-trips through :func:`spec_from_mapping`)."""
        return to_mapping(self)

    @property
    def sha256(self) -> str:
        """SHA-256 of the canonical JSON form; stamped into every record."""
        canonical = json.dumps(self.to_mapping(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(canonical.encode()).hexdigest()

    def controller_variants(self) -> list[tuple[str, PDGains | PIDGains]]:
        """The configured controller variants, PD first."""
        out: list[tuple[str, PDGains | PIDGains]] = []
        if self.controller.gains.pd is not None:
            out.append(("pd", self.controller.gains.pd))
        if self.controller.gains.pid is not None:
            out.append(("pid", self.controller.gains.pid))
        return out


# ------------------------------------------------------------------ semantic rules
def _is_multiple(big: float, small: float) -> bool:
    ratio = big / small
    return abs(ratio - round(ratio)) <= 1e-9 * max(1.0, ratio) and round(ratio) >= 1


def _semantic_checks(spec: DesignSpec, out: Collector) -> None:
    n = spec.n_joints
    if n > MAX_JOINTS:
        out.add("robot.links", f"{n} links", f"at most {MAX_JOINTS} links")

    def per_joint(path: str, values: tuple[Any, ...]) -> None:
        if len(values) != n:
            out.add(path, list(values), f"one entry per joint ({n}, from robot.links)")

    per_joint("friction.joints", spec.friction.joints)

    ctrl = spec.controller
    if ctrl.gains.pd is not None:
        per_joint("controller.gains.pd.kp_1_s2", ctrl.gains.pd.kp_1_s2)
        per_joint("controller.gains.pd.kd_1_s", ctrl.gains.pd.kd_1_s)
    if ctrl.gains.pid is not None:
        g = ctrl.gains.pid
        for name in ("kp_1_s2", "kd_1_s", "ki_1_s3"):
            per_joint(f"controller.gains.pid.{name}", getattr(g, name))

    obs = spec.observers
    per_joint("observers.dob.kd_rad_s", obs.dob.kd_rad_s)
    per_joint("observers.band.enter_rad_s", obs.band.enter_rad_s)
    per_joint("observers.band.exit_rad_s", obs.band.exit_rad_s)
    thr = spec.detector.threshold
    if isinstance(thr, ConstantThreshold):
        per_joint("detector.threshold.tau_Lmax_Nm", thr.tau_Lmax_Nm)
    else:
        per_joint("detector.threshold.base_Nm", thr.base_Nm)

    sim = spec.simulation
    ts = ctrl.sample_time_s
    if sim.plant_step_s > ts or not _is_multiple(ts, sim.plant_step_s):
        out.add(
            "simulation.plant_step_s",
            sim.plant_step_s,
            f"a step that divides controller.sample_time_s = {ts:g} s into a whole number",
        )
    if not _is_multiple(sim.duration_s, ts):
        out.add(
            "simulation.duration_s",
            sim.duration_s,
            f"a whole number of controller samples ({ts:g} s)",
        )
    elif sim.duration_s / ts > 2e7:
        out.add("simulation.duration_s", sim.duration_s, "at most 2e7 controller samples")
    per_joint("simulation.trajectory.joints", sim.trajectory.joints)
    per_joint("simulation.loads.nominal_Nm", sim.loads.nominal_Nm)
    per_joint("simulation.loads.noise_std_Nm", sim.loads.noise_std_Nm)

    names: set[str] = set()
    for s_i, scen in enumerate(sim.scenarios):
        base = f"simulation.scenarios[{s_i}]"
        if scen.name in names:
            out.add(f"{base}.name", scen.name, "a name not used by another scenario")
        names.add(scen.name)
        for f_i, fault in enumerate(scen.faults):
            fp = f"{base}.faults[{f_i}]"
            if fault.end_s > sim.duration_s:
                out.add(
                    f"{fp}.end_s",
                    fault.end_s,
                    f"a time within simulation.duration_s = {sim.duration_s:g} s",
                )
            if isinstance(fault, (StepFault, RampFault)) and fault.joint > n:
                out.add(f"{fp}.joint", fault.joint, f"a joint number 1..{n}")

    if spec.scheduling is not None:
        _check_scheduling(spec, out)
    if spec.campaign is not None:
        _check_campaign(spec, out)
    if spec.lmi is not None and 2 * spec.lmi.pole_disk_radius_rad_s * ts > 1.0:
        out.add(
            "lmi.pole_disk_radius_rad_s",
            spec.lmi.pole_disk_radius_rad_s,
            f"<= 1 / (2 controller.sample_time_s) = {0.5 / ts:g} rad/s, so the "
            "discretised observer stays well inside the unit circle",
        )


def _check_campaign(spec: DesignSpec, out: Collector) -> None:
    camp = spec.campaign
    assert camp is not None
    variants = dict(spec.controller_variants())
    # With no variant at all, controller.gains is already reported.
    if variants and camp.controller not in variants:
        out.add("campaign.controller", camp.controller, "a variant present in controller.gains")
    duration = camp.duration_s if camp.duration_s is not None else spec.simulation.duration_s
    ts = spec.controller.sample_time_s
    if camp.duration_s is not None and not _is_multiple(camp.duration_s, ts):
        out.add("campaign.duration_s", camp.duration_s, f"a whole number of controller samples ({ts:g} s)")
    f = camp.faults
    if f.onset_s.lo < 0 or f.onset_s.hi + f.duration_s.hi > duration:
        out.add("campaign.faults.onset_s", {"lo": f.onset_s.lo, "hi": f.onset_s.hi},
                f"onsets >= 0 whose faults (up to {f.duration_s.hi:g} s) end within {duration:g} s")


def _check_scheduling(spec: DesignSpec, out: Collector) -> None:
    sch = spec.scheduling
    assert sch is not None
    n = spec.n_joints
    config_joints = [a.joint for a in sch.configuration]
    if config_joints != list(range(2, n + 1)):
        out.add(
            "scheduling.configuration",
            [f"joint {j}" for j in config_joints],
            f"one axis per joint 2..{n}, in order (H(q) depends on those angles)",
        )
    speed_joints = [a.joint for a in sch.speed]
    if speed_joints != list(range(1, n + 1)):
        out.add(
            "scheduling.speed",
            [f"joint {j}" for j in speed_joints],
            f"one axis per joint 1..{n}, in order (F_L depends on every velocity)",
        )
    else:
        enter = spec.observers.band.enter_rad_s
        for i, axis in enumerate(sch.speed):
            if i < len(enter) and abs(axis.breakpoints_rad_s[0] - enter[i]) > 1e-12:
                out.add(
                    f"scheduling.speed[{i}].breakpoints_rad_s[0]",
                    axis.breakpoints_rad_s[0],
                    f"the band's enter speed observers.band.enter_rad_s[{i}] = {enter[i]:g} rad/s "
                    "(cells start where the band ends)",
                )
    if len(sch.max_acceleration_rad_s2) != n:
        out.add(
            "scheduling.max_acceleration_rad_s2",
            list(sch.max_acceleration_rad_s2),
            f"one entry per joint ({n}, from robot.links)",
        )


def spec_from_mapping(data: Any, source: str = "spec") -> DesignSpec:
    """Validate a plain mapping and build the :class:`DesignSpec`.

    Raises
    ------
    SpecError
        With every structural and semantic problem found.
    """
    out = Collector()
    if isinstance(data, Mapping) and data.get("schema_version", SCHEMA_VERSION) != SCHEMA_VERSION:
        out.add("schema_version", data.get("schema_version"), f"{SCHEMA_VERSION}")
        raise SpecError(out.problems, source)
    spec = build(DesignSpec, data, "", out)
    if spec is INVALID:
        raise SpecError(out.problems, source)
    _semantic_checks(spec, out)  # cross-section rules, once every section is built
    if out.problems:
        raise SpecError(out.problems, source)
    return spec
