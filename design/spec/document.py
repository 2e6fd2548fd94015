"""The design spec (YAML, ``schema_version: 1``) as a tree of frozen pydantic models.

A spec describes one design problem end to end: the robot (a planar serial arm
of revolute links, or a serial chain of revolute joints read from a URDF,
:mod:`design.spec.urdf`), its joint friction (LuGre with the load-dependent Coulomb
and static levels of eq 7), the computed-torque controller of eq 2 together
with the model error the controller and observers carry, the disturbance
observer of eq 14 with its low-velocity band, the overload detector of
eq 10, the simulation scenarios and the acceptance checks.

Every field declares its type, bounds, unit and meaning (:mod:`design.spec.fields`);
a section's own rules are its model validators, and the rules that tie
sections together are :class:`DesignSpec`'s.  :func:`spec_from_mapping`
validates a plain mapping and raises :class:`~design.errors.SpecError` with
*every* problem found, each with its dotted path, the value received and
what was expected; :func:`design.spec.loading.load_spec` reads YAML files.
The JSON Schema of the document is :func:`design.spec.schema.spec_json_schema`.

Equation numbers refer to the ICINCO 2011 paper "Detection of overload
generated faults in robot manipulators with friction" (see ``docs/method.md``).
"""

import functools
import hashlib
import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Annotated, Any

from pydantic import (
    Discriminator,
    Field,
    Tag,
    TypeAdapter,
    ValidationError,
    ValidationInfo,
    model_serializer,
    model_validator,
)

from design.errors import Problem, SpecError
from design.records import SAFE_NAME_MAX, SAFE_NAME_PATTERN, SAFE_NAME_TEXT
from design.spec.fields import (
    RULE_ERROR,
    Choice,
    Flag,
    Integer,
    Number,
    RuleProblem,
    Section,
    Text,
    Vector,
    broken_rules,
    local_rules_apply,
)
from design.spec.problems import capped, problems_from, show
from design.spec.urdf import (
    MAX_URDF_BYTES,
    ReducedUrdf,
    UrdfProblem,
    UrdfSourceError,
    read_urdf_source,
    reduce_urdf,
)

__all__ = ["MAX_JOINTS", "SCHEMA_VERSION", "DesignSpec", "spec_from_mapping"]

SCHEMA_VERSION = 1
MAX_JOINTS = 12
MAX_PLANAR_LINKS = 6
MAX_PLANT_STEPS = 1000


class _Found(list[RuleProblem]):
    """The problems a rule finds, with the paths given relative to where it runs."""

    def add(self, path: str, received: Any, expected: str) -> None:
        self.append(RuleProblem(path, received, expected))


class _Rules(Section):
    """A section with rules of its own: :meth:`rules` reports every broken one at once."""

    def rules(self, out: _Found) -> None:
        """Append what is wrong; paths relative to this section."""

    @model_validator(mode="after")
    def _check_rules(self, info: ValidationInfo) -> "_Rules":
        if local_rules_apply(info):
            found = _Found()
            self.rules(found)
            broken_rules(found)
        return self


# --------------------------------------------------------------------------- robot
class LinkSpec(_Rules):
    """One rigid link of the planar arm (joint i drives link i)."""

    length_m: Number(unit="m", gt=0, le=100, doc="joint axis to next joint axis")
    com_m: Number(unit="m", ge=0, le=100, doc="joint axis to the link's centre of mass")
    mass_kg: Number(unit="kg", gt=0, le=1e4)
    inertia_kg_m2: Number(unit="kg m^2", gt=0, le=1e4, doc="about the centre of mass, z")

    def rules(self, out: _Found) -> None:
        """The centre of mass lies on the link."""
        if self.com_m > self.length_m:
            out.add("com_m", self.com_m,
                    f"a centre of mass on the link, <= length_m = {self.length_m:g} m")


class GravitySpec(Section):
    """Where gravity acts relative to the plane of motion.

    ``horizontal``: the arm moves in a horizontal plane, gravity does no work.
    ``vertical``: gravity lies in the plane of motion along -y, with q = 0
    pointing along +x (so link 1 hangs down at q1 = -pi/2).
    """

    plane: Choice("horizontal", "vertical")
    g_m_s2: Number(unit="m/s^2", ge=0, le=100) = 9.81


class RobotSpec(Section):
    """Planar serial arm of revolute joints (eq 1), written as closed forms."""

    kind: Annotated[Choice("planar", doc="a planar arm of links (the default when kind is absent)"),
                    Field(exclude=True)] = "planar"
    links: tuple[LinkSpec, ...] = Field(min_length=1, description="From the base outwards")
    gravity: GravitySpec


class LockedJoint(Section):
    """A movable joint of the URDF that is held still (a finger, a tool changer)."""

    joint: Text(doc="joint name in the URDF")
    position: Number(ge=-1e3, le=1e3, doc="rad for a rotary joint, m for a prismatic one")


class UrdfRobotSpec(_Rules):
    """A serial chain of revolute joints described by a URDF (eq 1 from a rigid-body library).

    The actuated joints are listed base outwards; every other movable joint is
    locked at a given position.  The URDF's text is read when the spec is
    loaded and kept in ``document``, so that a design is tied to the exact
    robot description it was made for (the spec's SHA-256 covers it).
    """

    kind: Choice("urdf")
    urdf: Text(max_length=4096, doc="a URDF file (a path relative to the spec's folder) or "
                                    "example-robot-data:NAME (panda, ur5; pip install "
                                    "'loadwatch[robots]')")
    joints: tuple[Text(max_length=256), ...] = Field(min_length=1, description="actuated joints, "
                                                     "base outwards")
    locked_joints: tuple[LockedJoint, ...] = ()
    gravity_m_s2: Vector(unit="m/s^2", ge=-100, le=100, length=3, doc="gravity in the base frame")
    tool_frame: Text(max_length=256, doc="URDF link where end-effector forces act")
    armature_kg_m2: Vector(unit="kg m^2", ge=0, le=1e3,
                           doc="reflected rotor inertia per actuated joint (gear ratio^2 x "
                               "rotor inertia), added to H's diagonal; a URDF carries none") | None = None
    document: Text(max_length=MAX_URDF_BYTES, doc="the URDF's text, filled in when the spec is "
                   "read (give it only to pin the exact document)") | None = None

    @model_validator(mode="before")
    @classmethod
    def _read_document(cls, data: Any, info: ValidationInfo) -> Any:
        """Read the URDF that ``urdf`` names, unless the document came with the spec."""
        if not isinstance(data, Mapping) or data.get("document") is not None:
            return data
        source = data.get("urdf")
        if not isinstance(source, str) or not source.strip():
            return data  # the field's own check reports it
        spec_dir = info.context.get("spec_dir") if isinstance(info.context, dict) else None
        try:
            text = read_urdf_source(source, spec_dir)
        except UrdfSourceError as exc:
            broken_rules([RuleProblem(exc.problem.path, exc.problem.received, exc.problem.expected)])
        return {**data, "document": text}

    def rules(self, out: _Found) -> None:
        """The joints and links the spec names exist, form a chain, and carry physical inertias."""
        if self.document is None:
            return
        _, problems = self.reduced()
        for p in problems:
            out.add(p.path, p.received, p.expected)
        names = [lk.joint for lk in self.locked_joints]
        for i, name in enumerate(names):
            if name in names[:i]:
                out.add(f"locked_joints[{i}].joint", name, "each joint locked once")
        for i, name in enumerate(self.joints):
            if name in self.joints[:i]:
                out.add(f"joints[{i}]", name, "each joint listed once")
        if self.armature_kg_m2 is not None and len(self.armature_kg_m2) != len(self.joints):
            out.add("armature_kg_m2", list(self.armature_kg_m2),
                    f"one entry per actuated joint ({len(self.joints)})")

    def reduced(self) -> tuple[ReducedUrdf | None, list[UrdfProblem]]:
        """The URDF reduced to the chain (:func:`design.spec.urdf.reduce_urdf`)."""
        return _reduce_cached(self.document or "", tuple(self.joints),
                              tuple((lk.joint, lk.position) for lk in self.locked_joints),
                              self.tool_frame)


@functools.lru_cache(maxsize=16)
def _reduce_cached(document: str, joints: tuple[str, ...], locked: tuple[tuple[str, float], ...],
                   tool_frame: str) -> tuple[ReducedUrdf | None, list[UrdfProblem]]:
    return reduce_urdf(document, joints, dict(locked), tool_frame)


def _robot_kind(value: Any) -> str:
    """A robot section without ``kind`` is a planar arm (specs written before URDF robots)."""
    if isinstance(value, Mapping):
        kind = value.get("kind", "planar")
        return kind if isinstance(kind, str) else ""
    return getattr(value, "kind", "planar")


Robot = Annotated[
    Annotated[RobotSpec, Tag("planar")] | Annotated[UrdfRobotSpec, Tag("urdf")],
    Discriminator(_robot_kind),
]


# ------------------------------------------------------------------------ friction
class JointFrictionSpec(_Rules):
    """LuGre friction of one joint (eq 4) with load-dependent levels (eq 7)."""

    sigma0_Nm_rad: Number(unit="Nm/rad", gt=0, le=1e9, doc="bristle stiffness")
    sigma1_Nms_rad: Number(unit="Nm s/rad", ge=0, le=1e7, doc="bristle damping")
    Fv_Nms_rad: Number(unit="Nm s/rad", ge=0, le=1e4, doc="viscous coefficient")
    Fc_Nm: Number(unit="Nm", gt=0, le=1e4, doc="Coulomb level")
    Fs_Nm: Number(unit="Nm", gt=0, le=1e4, doc="static (breakaway) level")
    qs_rad_s: Number(unit="rad/s", ge=1e-6, le=100, doc="Stribeck velocity")
    F_CL: Number(unit="Nm/Nm", ge=0, le=10, doc="Coulomb level per unit joint load")
    F_SCL: Number(unit="Nm/Nm", ge=0, le=10, doc="Stribeck excess per unit joint load")

    def rules(self, out: _Found) -> None:
        """Breakaway is at least the Coulomb level (eq 4: Fs >= Fc)."""
        if self.Fs_Nm < self.Fc_Nm:
            out.add("Fs_Nm", self.Fs_Nm,
                    f"a static level >= Fc_Nm = {self.Fc_Nm:g} Nm (Stribeck, eq 4)")


class FrictionSpec(Section):
    """Per-joint friction, one entry per link."""

    joints: tuple[JointFrictionSpec, ...] = Field(min_length=1)


# ---------------------------------------------------------------------- controller
class PDGains(Section):
    """tau_PID = K_P e + K_D e' (eq 2), per joint."""

    kp_1_s2: Vector(unit="1/s^2", gt=0, le=1e8)
    kd_1_s: Vector(unit="1/s", gt=0, le=1e5)


class PIDGains(_Rules):
    """tau_PID = K_P e + K_D e' + K_I int(e) (eq 2), per joint."""

    kp_1_s2: Vector(unit="1/s^2", gt=0, le=1e8)
    kd_1_s: Vector(unit="1/s", gt=0, le=1e5)
    ki_1_s3: Vector(unit="1/s^3", gt=0, le=1e11)

    def rules(self, out: _Found) -> None:
        """Routh-Hurwitz for s^3 + kd s^2 + kp s + ki (eq 2: stable roots)."""
        gains = zip(self.kp_1_s2, self.kd_1_s, self.ki_1_s3, strict=False)
        for i, (kp, kd, ki) in enumerate(gains):
            if not kd * kp > ki:
                out.add(f"ki_1_s3[{i}]", ki,
                        f"ki < kd*kp = {kd * kp:g} so that s^3 + kd s^2 + kp s + ki is Hurwitz")


class ControllerGains(_Rules):
    """Linear parts of the computed-torque law; each present variant is simulated."""

    pd: PDGains | None = None
    pid: PIDGains | None = None

    def rules(self, out: _Found) -> None:
        """At least one controller variant."""
        if self.pd is None and self.pid is None:
            out.add("", {}, "at least one of 'pd', 'pid'")


class MismatchSpec(Section):
    """Relative error of the model the controller and observers use.

    Each model parameter is ``true * (1 + value)``: ``-0.05`` is 5 % low.
    """

    inertia: Number(gt=-0.5, lt=0.5, doc="link inertias Izz") = 0.0
    mass: Number(gt=-0.5, lt=0.5, doc="link masses") = 0.0
    friction: Number(gt=-0.5, lt=0.5, doc="Fc, Fs and Fv") = 0.0
    load_friction: Number(gt=-0.5, lt=0.5, doc="F_CL and F_SCL") = 0.0


class ControllerSpec(Section):
    """Computed-torque control (eq 2) at a fixed sample time with zero-order hold."""

    law: Choice("computed_torque") = "computed_torque"
    sample_time_s: Number(unit="s", ge=1e-6, le=1.0)
    gains: ControllerGains
    mismatch: MismatchSpec = MismatchSpec()


# ----------------------------------------------------------------------- observers
class DOBSpec(Section):
    """Disturbance observer of eq 14, first-order filters k_d per joint."""

    kd_rad_s: Vector(unit="rad/s", gt=0, le=1e5)


class BandSpec(_Rules):
    """Low-velocity band where F_L(q') ~ 0 and the load cannot be observed.

    A joint enters the band when ``|q'| < enter`` and leaves it only after
    ``|q'| > exit`` has held for ``exit_dwell_s`` (hysteresis plus dwell, so a
    one-sample excursion does not release a wrong estimate).
    """

    enter_rad_s: Vector(unit="rad/s", ge=0, le=100)
    exit_rad_s: Vector(unit="rad/s", gt=0, le=100)
    exit_dwell_s: Number(unit="s", ge=0, le=10)

    def rules(self, out: _Found) -> None:
        """Hysteresis: every exit speed above its enter speed."""
        for i, (lo, hi) in enumerate(zip(self.enter_rad_s, self.exit_rad_s, strict=False)):
            if not hi > lo:
                out.add(f"exit_rad_s[{i}]", hi,
                        f"an exit speed > enter_rad_s[{i}] = {lo:g} rad/s (hysteresis)")


class MomentumSpec(Section):
    """Generalized-momentum observer (De Luca and Mattone 2003), the baseline run beside the others.

    Its residual follows the unexplained torque with the time constant
    ``1 / K_O`` and is mapped to a load estimate through ``F_L`` as the DOB's
    signal is (:class:`observers.MomentumObserver`).  Its runs are scored
    against the same checks and shown beside the others, but are not part of
    the verdict: it is what the design is compared with.
    """

    ko_rad_s: Vector(unit="rad/s", gt=0, le=1e5,
                     doc="residual bandwidths K_O per joint (default: the DOB's kd_rad_s, so "
                         "that both filter at the same bandwidth)") | None = None


class ObserversSpec(Section):
    """Load observers run beside the controller."""

    dob: DOBSpec
    band: BandSpec
    momentum: MomentumSpec = MomentumSpec()

    @property
    def momentum_ko_rad_s(self) -> tuple[float, ...]:
        """The momentum observer's bandwidths: as given, else the DOB's."""
        ko = self.momentum.ko_rad_s
        return tuple(self.dob.kd_rad_s if ko is None else ko)


# ------------------------------------------------------------------------ detector
class ConstantThreshold(Section):
    """tau_Lmax,i constant (eq 10)."""

    kind: Choice("constant")
    tau_Lmax_Nm: Vector(unit="Nm", gt=0, le=1e6)


class MismatchBounds(Section):
    """Magnitude bounds of the relative model errors, for the envelope rule."""

    inertia: Number(ge=0, lt=0.5) = 0.0
    mass: Number(ge=0, lt=0.5) = 0.0
    friction: Number(ge=0, lt=0.5) = 0.0
    load_friction: Number(ge=0, lt=0.5) = 0.0


class EnvelopeThreshold(Section):
    """State-dependent tau_Lmax,i(q, q', tau) of eq 10 from the mismatch bounds.

    ``tau_Lmax,i = base_i + b_i(q, q', q''_d)`` where ``b_i`` bounds the load
    bias that the model error leaves in the estimate (see
    :class:`observers.detector.EnvelopeThreshold`).
    """

    kind: Choice("envelope")
    base_Nm: Vector(unit="Nm", gt=0, le=1e6)
    bounds: MismatchBounds


Threshold = Annotated[ConstantThreshold | EnvelopeThreshold, Field(discriminator="kind")]


class DetectorSpec(Section):
    """Overload decision of eq 10 with hysteresis and persistence."""

    threshold: Threshold
    release_ratio: Number(gt=0, le=1, doc="alarm clears below ratio*limit") = 0.9
    persistence_s: Number(unit="s", ge=0, le=10) = 0.0
    collision_window_s: Number(unit="s", ge=0, le=10) = 0.02


# ---------------------------------------------------------------------- simulation
class PhaseSpec(Section):
    """Move the desired velocity to ``to_rad_s`` over ``duration_s`` (raised cosine)."""

    duration_s: Number(unit="s", ge=1e-6, le=1e5)
    to_rad_s: Number(unit="rad/s", ge=-100, le=100)


class JointTrajectorySpec(Section):
    """Desired motion of one joint: start angle and velocity phases."""

    q0_rad: Number(unit="rad", ge=-100, le=100)
    phases: tuple[PhaseSpec, ...] = Field(min_length=1)


class TrajectorySpec(Section):
    """Desired trajectories q_d(t), one per joint."""

    joints: tuple[JointTrajectorySpec, ...] = Field(min_length=1)


class LoadSpec(Section):
    """True joint loads tau_L: constants plus white noise, held per sample."""

    nominal_Nm: Vector(unit="Nm", ge=0, le=1e6)
    noise_std_Nm: Vector(unit="Nm", ge=0, le=1e6)


class MeasurementNoiseSpec(Section):
    """White Gaussian noise on the measured joint positions and velocities."""

    position_std_rad: Number(unit="rad", ge=0, le=1)
    velocity_std_rad_s: Number(unit="rad/s", ge=0, le=10)


class _Interval(_Rules):
    """A fault active from ``start_s`` to ``end_s``."""

    def rules(self, out: _Found) -> None:
        """A fault ends after it starts."""
        start, end = self.start_s, self.end_s  # type: ignore[attr-defined]
        if not end > start:
            out.add("end_s", end, f"a time after start_s = {start:g} s")


class StepFault(_Interval):
    """Overload: the load of ``joint`` rises by ``magnitude`` (1.0 = +100 %)."""

    kind: Choice("step")
    joint: Integer(ge=1, le=MAX_JOINTS, doc="1-based")
    start_s: Number(unit="s", ge=0, le=1e5)
    end_s: Number(unit="s", gt=0, le=1e5)
    magnitude: Number(gt=0, le=100, doc="relative to the nominal load")


class RampFault(_Interval):
    """Incipient overload rising linearly to ``magnitude`` over ``rise_s``."""

    kind: Choice("ramp")
    joint: Integer(ge=1, le=MAX_JOINTS, doc="1-based")
    start_s: Number(unit="s", ge=0, le=1e5)
    end_s: Number(unit="s", gt=0, le=1e5)
    rise_s: Number(unit="s", gt=0, le=1e5)
    magnitude: Number(gt=0, le=100)


class CollisionFault(_Interval):
    """A force at a contact point, entering the joints as J_c(q)^T f.

    The point is the end effector unless ``link`` (and ``point_m`` in that
    link's frame) name another one on a URDF robot.
    """

    kind: Choice("collision")
    start_s: Number(unit="s", ge=0, le=1e5)
    end_s: Number(unit="s", gt=0, le=1e5)
    force_N: Vector(unit="N", ge=-1e6, le=1e6, min_length=2, max_length=3,
                    doc="in the base frame: (f_x, f_y) for a planar arm, (f_x, f_y, f_z) for a URDF robot")
    link: Text(max_length=256, doc="URDF link the force acts on (default: robot.tool_frame); "
                                   "URDF robots only") | None = None
    point_m: Vector(unit="m", ge=-100, le=100, length=3,
                    doc="contact point in the link's frame (default: its origin)") | None = None

    @model_serializer(mode="wrap")
    def _dump(self, handler: Any) -> dict[str, Any]:
        """``link`` and ``point_m`` are written only when given: older specs keep their hash."""
        data = handler(self)
        for key in ("link", "point_m"):
            if data.get(key) is None:
                data.pop(key, None)
        return data


Fault = Annotated[StepFault | RampFault | CollisionFault, Field(discriminator="kind")]


class ScenarioSpec(Section):
    """One simulated situation; each is run with every controller variant."""

    name: Text(pattern=SAFE_NAME_PATTERN, max_length=SAFE_NAME_MAX, expected=SAFE_NAME_TEXT,
               doc="names the scenario's figures and records")
    description: Text(allow_empty=True) = ""
    faults: tuple[Fault, ...]
    load_scale: Number(ge=0, le=100, doc="multiplies every joint's nominal load in this scenario: "
                       "the payload a run carries (identification experiments run several)") = 1.0


class SimulationSpec(Section):
    """Closed-loop simulation: sampled controller, finer plant steps, seeded noise."""

    duration_s: Number(unit="s", gt=0, le=3600)
    plant_step_s: Number(unit="s", ge=1e-7, le=1.0)
    seed: Integer(ge=0, le=2**63 - 1)
    trajectory: TrajectorySpec
    loads: LoadSpec
    measurement_noise: MeasurementNoiseSpec
    scenarios: tuple[ScenarioSpec, ...] = Field(min_length=1)


# ------------------------------------------------------------ scheduling and LMIs
def _check_increasing(values: tuple[float, ...], path: str, out: _Found) -> None:
    for i in range(1, len(values)):
        if not values[i] > values[i - 1]:
            out.add(f"{path}[{i}]", values[i], f"a value > {values[i - 1]:g} (strictly increasing)")


class ConfigurationAxis(_Rules):
    """Breakpoints of one joint angle that H(q) depends on (wrapped to [-pi, pi])."""

    joint: Integer(ge=2, le=MAX_JOINTS)
    breakpoints_rad: Vector(unit="rad", ge=-3.1415926536, le=3.1415926536, min_length=2)

    def rules(self, out: _Found) -> None:
        """Strictly increasing breakpoints."""
        _check_increasing(self.breakpoints_rad, "breakpoints_rad", out)


class SpeedAxis(_Rules):
    """Speed magnitudes of one joint; the first is the band's enter speed."""

    joint: Integer(ge=1, le=MAX_JOINTS)
    breakpoints_rad_s: Vector(unit="rad/s", gt=0, le=100, min_length=2)

    def rules(self, out: _Found) -> None:
        """Strictly increasing breakpoints."""
        _check_increasing(self.breakpoints_rad_s, "breakpoints_rad_s", out)


class SchedulingSpec(Section):
    """Partition of the scheduling variables rho = (q_2..q_n, q'_1..q'_n) into cells.

    The PI observer's gains are scheduled over cells (section 3.1: "partitioning
    the state space corresponding to H and F_L").  Speeds below the first
    breakpoint are the low-velocity band, excluded from synthesis.  With
    ``structure: workspace`` there is one cell: one gain in torque
    coordinates for every configuration and every speed up to the last
    breakpoint (:mod:`design.synthesis.workspace`).
    """

    structure: Choice(
        "cells", "workspace",
        doc="cells: one gain per box of (q_2..q_n, speeds), H affine in cosines (planar "
            "chains); workspace: one gain in torque coordinates for every configuration and "
            "speed up to the last breakpoint, certified by bounds on H over the whole "
            "workspace (any serial chain with armature; cost polynomial in the joints)",
    ) = "cells"
    configuration: tuple[ConfigurationAxis, ...]
    speed: tuple[SpeedAxis, ...] = Field(min_length=1)
    max_acceleration_rad_s2: Vector(unit="rad/s^2", ge=0, le=1e4)
    hysteresis: Number(ge=0, lt=0.5, doc="fraction of a cell's width") = 0.02
    uncertified_trajectory: Choice(
        "error", "warning",
        doc="a reference trajectory that leaves the scheduled range (where no gain is "
            "certified): refused, or accepted with a warning",
    ) = "error"

    @model_serializer(mode="wrap")
    def _dump(self, handler: Any) -> dict[str, Any]:
        """``structure`` is written only when it is not the default: older specs keep their hash."""
        data = handler(self)
        if data.get("structure") == "cells":
            data.pop("structure")
        return data


class ModelErrorBounds(Section):
    """Magnitude bounds of the relative model errors the observer must tolerate."""

    inertia: Number(ge=0, lt=0.5)
    mass: Number(ge=0, lt=0.5)
    friction: Number(ge=0, lt=0.5)
    load_friction: Number(ge=0, lt=0.5)


class LMISpec(_Rules):
    """Options of the PI-observer synthesis (eq 11) by LMIs."""

    formulation: Choice("hinf", "mean_square") = "hinf"
    decay_rate_rad_s: Number(unit="rad/s", gt=0, le=1e4)
    pole_disk_radius_rad_s: Number(unit="rad/s", gt=0, le=1e5)
    lyapunov: Choice("per_cell", "common") = "per_cell"
    margin: Number(gt=0, le=1e-2, doc="every '< 0' is '<= -margin'") = 1e-6
    model_error_bounds: ModelErrorBounds
    process_noise_weight: Number(
        ge=0, le=100, doc="scales the cell's model-error level in the performance channel"
    ) = 1.0
    solver: Choice("CLARABEL") = "CLARABEL"
    workers: Integer(ge=0, le=256, doc="processes; 0 = one per core") = 0

    def rules(self, out: _Found) -> None:
        """The decay rate fits in the pole disk (centre -r, radius r)."""
        if not self.decay_rate_rad_s < 2 * self.pole_disk_radius_rad_s:
            out.add("decay_rate_rad_s", self.decay_rate_rad_s,
                    f"< 2 * pole_disk_radius_rad_s = {2 * self.pole_disk_radius_rad_s:g} rad/s")


# ------------------------------------------------------------------- campaigns
class Interval(_Rules):
    """A closed range ``[lo, hi]`` a campaign draws uniformly from."""

    lo: Number(ge=-1e6, le=1e6)
    hi: Number(ge=-1e6, le=1e6)

    def rules(self, out: _Found) -> None:
        """``lo <= hi``."""
        if not self.hi >= self.lo:
            out.add("hi", self.hi, f"a value >= lo = {self.lo:g}")


class NonNegativeInterval(Interval):
    """A range of non-negative values (times, scale factors)."""

    lo: Number(ge=0, le=1e6)
    hi: Number(ge=0, le=1e6)


class PositiveInterval(Interval):
    """A range of strictly positive values."""

    lo: Number(gt=0, le=1e6)
    hi: Number(gt=0, le=1e6)


class FaultMix(_Rules):
    """Probabilities of the fault kinds drawn in a campaign's faulty runs."""

    step: Number(ge=0, le=1)
    ramp: Number(ge=0, le=1)
    collision: Number(ge=0, le=1)

    def rules(self, out: _Found) -> None:
        """The probabilities sum to one."""
        total = self.step + self.ramp + self.collision
        if abs(total - 1.0) > 1e-9:
            out.add("", {"step": self.step, "ramp": self.ramp, "collision": self.collision},
                    f"probabilities summing to 1 (they sum to {total:g})")


class CampaignFaults(Section):
    """How a campaign draws the fault of a faulty run."""

    kinds: FaultMix
    magnitude: PositiveInterval = Field(description="Relative overload (1.0 = +100 %)")
    onset_s: NonNegativeInterval = Field(
        description="Includes standstill and acceleration phases [s]")
    duration_s: PositiveInterval = Field(description="[s]")
    ramp_rise_s: PositiveInterval = Field(description="[s]")
    collision_force_N: PositiveInterval = Field(
        description="Magnitude; the direction is uniform [N]")


class ThresholdGrid(_Rules):
    """Threshold scales (x the spec's tau_Lmax rule) for ROC curves and design."""

    min: Number(gt=0, le=100)
    max: Number(gt=0, le=100)
    count: Integer(ge=2, le=1000)

    def rules(self, out: _Found) -> None:
        """``min < max``."""
        if not self.max > self.min:
            out.add("max", self.max, f"a scale > min = {self.min:g}")


class LearnedThresholdsSpec(Section):
    """Threshold scales learned per joint and threshold cell from healthy runs (eq 10).

    Before the campaign, ``training_runs`` healthy runs are drawn as the
    campaign draws its healthy ones (plant error, loads, noise) but from
    ``seed``; each monitor's threshold is then scaled, per joint and
    threshold cell (the schedule's configuration cell, the sign of the
    joint's velocity and the interval of its speed), for the campaign's
    ``false_alarm_target`` (design.validation.learning).  The campaign's own
    runs, from its own seed, score the result: never the training runs.
    """

    training_runs: Integer(ge=20, le=10**5)
    seed: Integer(ge=0, le=2**63 - 1)
    confidence: Number(ge=0.5, lt=1, doc="of the bootstrap upper bound on the extreme-value "
                                          "quantile that sets the scales") = 0.9


class CampaignSpec(_Rules):
    """Monte Carlo validation: plants, loads, noise and faults drawn per run.

    The controller and observers keep the design model; each run draws a true
    plant with ``model = true * (1 + eps)``, ``|eps| <= plant_error_bounds``.
    """

    runs: Integer(ge=1, le=10**6)
    seed: Integer(ge=0, le=2**63 - 1)
    controller: Choice("pd", "pid") = "pd"
    duration_s: Number(unit="s", gt=0, le=3600) | None = None
    healthy_fraction: Number(ge=0, le=1)
    plant_error_bounds: ModelErrorBounds
    load_scale: NonNegativeInterval
    load_noise_scale: NonNegativeInterval
    measurement_noise_scale: NonNegativeInterval
    faults: CampaignFaults
    false_alarm_target: Number(ge=0, lt=1, doc="per healthy run and joint")
    threshold_scales: ThresholdGrid
    learned_thresholds: LearnedThresholdsSpec | None = None

    def rules(self, out: _Found) -> None:
        """Learned thresholds train on other draws than the campaign scores them on."""
        if self.learned_thresholds is not None and self.learned_thresholds.seed == self.seed:
            out.add("learned_thresholds.seed", self.learned_thresholds.seed,
                    f"a seed other than the campaign's ({self.seed}): the training runs must "
                    "not be the runs that score them")
        if self.learned_thresholds is not None and not self.false_alarm_target > 0:
            out.add("false_alarm_target", self.false_alarm_target,
                    "a target > 0 (learned thresholds are set for it)")


# -------------------------------------------------------------------------- checks
class ChecksSpec(Section):
    """Acceptance criteria evaluated on every run."""

    max_detection_delay_s: Number(unit="s", gt=0, le=1e4)
    max_false_alarms: Integer(ge=0, le=10**6)
    require_isolation: Flag = True
    delay_measured_from: Choice(
        "observable", "onset",
        doc="the instant max_detection_delay_s counts from: the fault's onset, or the first "
            "sample after it at which the joint is observable (outside the low-velocity band)",
    ) = "observable"
    recovery_s: Number(
        unit="s", ge=0, le=1e4, doc="after a fault ends, alarms still belong to it"
    ) = 0.5


class DesignSpec(Section):
    """A complete Loadwatch design problem."""

    schema_version: Integer(ge=1, le=1)
    name: Text(pattern=SAFE_NAME_PATTERN, max_length=SAFE_NAME_MAX, expected=SAFE_NAME_TEXT,
               doc="names the output folder (loadwatch-out/NAME) and the records")
    description: Text(allow_empty=True) = ""
    robot: Robot
    friction: FrictionSpec
    controller: ControllerSpec
    observers: ObserversSpec
    detector: DetectorSpec
    simulation: SimulationSpec
    checks: ChecksSpec
    scheduling: SchedulingSpec | None = None
    lmi: LMISpec | None = None
    campaign: CampaignSpec | None = None

    @model_validator(mode="before")
    @classmethod
    def _schema_version_first(cls, data: Any) -> Any:
        """A document of another schema version is not read any further."""
        if isinstance(data, Mapping):
            version = data.get("schema_version", SCHEMA_VERSION)
            if version != SCHEMA_VERSION:
                broken_rules([RuleProblem("schema_version", version, f"{SCHEMA_VERSION}")])
        return data

    @model_validator(mode="after")
    def _rules_across_sections(self) -> "DesignSpec":
        """Lengths per joint, timing, names, faults, scheduling, campaign: every problem at once."""
        found = _Found()
        _semantic_checks(self, found)
        broken_rules(found)
        return self

    @property
    def n_joints(self) -> int:
        """Number of actuated joints (the links of a planar arm, the listed joints of a URDF)."""
        if isinstance(self.robot, UrdfRobotSpec):
            return len(self.robot.joints)
        return len(self.robot.links)

    @property
    def force_dim(self) -> int:
        """Entries of an end-effector force: 2 in a planar arm's plane, 3 for a URDF robot."""
        return 3 if isinstance(self.robot, UrdfRobotSpec) else 2

    @property
    def contact_sites(self) -> tuple[tuple[str, tuple[float, float, float]], ...]:
        """Where collision forces act on a URDF robot: ``(link, point in its frame)``.

        The tool frame's origin comes first (the campaign's collisions act
        there), then every other point a scenario names, in order of first
        appearance.  Empty for a planar arm (its end effector only).
        """
        robot = self.robot
        if not isinstance(robot, UrdfRobotSpec):
            return ()
        sites = [(robot.tool_frame, (0.0, 0.0, 0.0))]
        for scenario in self.simulation.scenarios:
            for fault in scenario.faults:
                if isinstance(fault, CollisionFault):
                    site = self.contact_site_of(fault)
                    if site not in sites:
                        sites.append(site)
        return tuple(sites)

    def contact_site_of(self, fault: CollisionFault) -> tuple[str, tuple[float, float, float]]:
        """``(link, point)`` of a collision fault (the tool frame's origin by default)."""
        tool = self.robot.tool_frame if isinstance(self.robot, UrdfRobotSpec) else ""
        point = tuple(float(x) for x in (fault.point_m or (0.0, 0.0, 0.0)))
        return (fault.link or tool, point)  # type: ignore[return-value]

    @property
    def force_entries(self) -> int:
        """Force entries per sample: :attr:`force_dim` per contact site."""
        return self.force_dim * max(1, len(self.contact_sites))

    @property
    def joints_path(self) -> str:
        """Where the spec gives its joints (for messages about per-joint lists)."""
        return "robot.joints" if isinstance(self.robot, UrdfRobotSpec) else "robot.links"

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


# ------------------------------------------------------------- rules across sections
def _is_multiple(big: float, small: float) -> bool:
    ratio = big / small
    return abs(ratio - round(ratio)) <= 1e-9 * max(1.0, ratio) and round(ratio) >= 1


def _semantic_checks(spec: DesignSpec, out: _Found, *, partial: bool = False) -> None:
    """The rules across sections.

    With ``partial``, ``spec`` holds only the sections that validated on their
    own (:func:`_valid_sections`): a rule that needs a missing section is
    skipped, every other one runs, so that a structural problem in one section
    does not hide the cross-section problems of the others.
    """
    for rule in _ACROSS_SECTIONS:
        if not partial:
            rule(spec, out)
            continue
        try:
            rule(spec, out)
        except AttributeError:  # a section this rule reads did not validate
            continue


def _joint_count(spec: DesignSpec, out: _Found) -> None:
    n = spec.n_joints
    if isinstance(spec.robot, UrdfRobotSpec):
        if n > MAX_JOINTS:
            out.add("robot.joints", f"{n} joints", f"at most {MAX_JOINTS} actuated joints")
    elif n > MAX_PLANAR_LINKS:
        out.add("robot.links", f"{n} links", f"at most {MAX_PLANAR_LINKS} links")


def _per_joint(spec: DesignSpec, out: _Found, path: str, values: tuple[Any, ...]) -> None:
    n = spec.n_joints
    if len(values) != n:
        out.add(path, list(values), f"one entry per joint ({n}, from {spec.joints_path})")


def _friction_per_joint(spec: DesignSpec, out: _Found) -> None:
    _per_joint(spec, out, "friction.joints", spec.friction.joints)


def _gains_per_joint(spec: DesignSpec, out: _Found) -> None:
    ctrl = spec.controller
    if ctrl.gains.pd is not None:
        _per_joint(spec, out, "controller.gains.pd.kp_1_s2", ctrl.gains.pd.kp_1_s2)
        _per_joint(spec, out, "controller.gains.pd.kd_1_s", ctrl.gains.pd.kd_1_s)
    if ctrl.gains.pid is not None:
        g = ctrl.gains.pid
        for name in ("kp_1_s2", "kd_1_s", "ki_1_s3"):
            _per_joint(spec, out, f"controller.gains.pid.{name}", getattr(g, name))


def _observers_per_joint(spec: DesignSpec, out: _Found) -> None:
    obs = spec.observers
    _per_joint(spec, out, "observers.dob.kd_rad_s", obs.dob.kd_rad_s)
    if obs.momentum.ko_rad_s is not None:
        _per_joint(spec, out, "observers.momentum.ko_rad_s", obs.momentum.ko_rad_s)
    _per_joint(spec, out, "observers.band.enter_rad_s", obs.band.enter_rad_s)
    _per_joint(spec, out, "observers.band.exit_rad_s", obs.band.exit_rad_s)


def _threshold_per_joint(spec: DesignSpec, out: _Found) -> None:
    thr = spec.detector.threshold
    if isinstance(thr, ConstantThreshold):
        _per_joint(spec, out, "detector.threshold.tau_Lmax_Nm", thr.tau_Lmax_Nm)
    else:
        _per_joint(spec, out, "detector.threshold.base_Nm", thr.base_Nm)


def _timing(spec: DesignSpec, out: _Found) -> None:
    sim = spec.simulation
    ts = spec.controller.sample_time_s
    if sim.plant_step_s > ts or not _is_multiple(ts, sim.plant_step_s):
        out.add(
            "simulation.plant_step_s",
            sim.plant_step_s,
            f"a step that divides controller.sample_time_s = {ts:g} s into a whole number",
        )
    elif ts / sim.plant_step_s > MAX_PLANT_STEPS:
        # Each controller sample runs its plant steps as one folded function.
        out.add("simulation.plant_step_s", sim.plant_step_s,
                f"at most {MAX_PLANT_STEPS} plant steps per controller sample "
                f"(>= {ts / MAX_PLANT_STEPS:g} s)")
    if not _is_multiple(sim.duration_s, ts):
        out.add(
            "simulation.duration_s",
            sim.duration_s,
            f"a whole number of controller samples ({ts:g} s)",
        )
    elif sim.duration_s / ts > 2e7:
        out.add("simulation.duration_s", sim.duration_s, "at most 2e7 controller samples")


def _simulation_per_joint(spec: DesignSpec, out: _Found) -> None:
    sim = spec.simulation
    _per_joint(spec, out, "simulation.trajectory.joints", sim.trajectory.joints)
    _per_joint(spec, out, "simulation.loads.nominal_Nm", sim.loads.nominal_Nm)
    _per_joint(spec, out, "simulation.loads.noise_std_Nm", sim.loads.noise_std_Nm)


def _scenarios(spec: DesignSpec, out: _Found) -> None:
    sim = spec.simulation
    n = spec.n_joints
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
            if isinstance(fault, CollisionFault) and len(fault.force_N) != spec.force_dim:
                out.add(f"{fp}.force_N", list(fault.force_N),
                        f"{spec.force_dim} entries, a force in the base frame "
                        f"({'f_x, f_y, f_z: a URDF robot' if spec.force_dim == 3 else 'f_x, f_y: a planar arm'})")
            if isinstance(fault, CollisionFault):
                _check_contact(spec, fault, fp, out)


def _check_contact(spec: DesignSpec, fault: CollisionFault, fp: str, out: _Found) -> None:
    """A contact point off the end effector names a link of the URDF."""
    robot = spec.robot
    for key in ("link", "point_m"):
        value = getattr(fault, key)
        if value is not None and not isinstance(robot, UrdfRobotSpec):
            out.add(f"{fp}.{key}", value if key == "link" else list(value),
                    "no contact point for a planar arm (its collisions act at the end effector): "
                    "a robot.kind: urdf section")
    if fault.link is None or not isinstance(robot, UrdfRobotSpec):
        return
    reduced, _ = robot.reduced()
    if reduced is not None and fault.link not in reduced.links:
        near = [name for name in reduced.links if fault.link.lower() in name.lower()][:4]
        out.add(f"{fp}.link", fault.link,
                "a link of the URDF" + (f" (did you mean {', '.join(near)}?)" if near else
                                        f" ({len(reduced.links)} links)"))


def _scheduling(spec: DesignSpec, out: _Found) -> None:
    if spec.scheduling is not None:
        _check_scheduling(spec, out)


def _campaign_rules(spec: DesignSpec, out: _Found) -> None:
    if spec.campaign is not None:
        _check_campaign(spec, out)


def _pole_disk(spec: DesignSpec, out: _Found) -> None:
    ts = spec.controller.sample_time_s
    if spec.lmi is not None and 2 * spec.lmi.pole_disk_radius_rad_s * ts > 1.0:
        out.add(
            "lmi.pole_disk_radius_rad_s",
            spec.lmi.pole_disk_radius_rad_s,
            f"<= 1 / (2 controller.sample_time_s) = {0.5 / ts:g} rad/s, so the "
            "discretised observer stays well inside the unit circle",
        )


_ACROSS_SECTIONS = (_joint_count, _friction_per_joint, _gains_per_joint, _observers_per_joint,
                    _threshold_per_joint, _timing, _simulation_per_joint, _scenarios,
                    _scheduling, _campaign_rules, _pole_disk)


def _check_campaign(spec: DesignSpec, out: _Found) -> None:
    camp = spec.campaign
    if camp is None:
        return
    variants = dict(spec.controller_variants())
    # With no variant at all, controller.gains is already reported.
    if variants and camp.controller not in variants:
        out.add("campaign.controller", camp.controller, "a variant present in controller.gains")
    duration = camp.duration_s if camp.duration_s is not None else spec.simulation.duration_s
    ts = spec.controller.sample_time_s
    if camp.duration_s is not None and not _is_multiple(camp.duration_s, ts):
        out.add("campaign.duration_s", camp.duration_s,
                f"a whole number of controller samples ({ts:g} s)")
    f = camp.faults
    if f.onset_s.lo < 0 or f.onset_s.hi + f.duration_s.hi > duration:
        out.add("campaign.faults.onset_s", {"lo": f.onset_s.lo, "hi": f.onset_s.hi},
                f"onsets >= 0 whose faults (up to {f.duration_s.hi:g} s) end within {duration:g} s")


def _check_scheduling(spec: DesignSpec, out: _Found) -> None:
    sch = spec.scheduling
    if sch is None:
        return
    n = spec.n_joints
    config_joints = [a.joint for a in sch.configuration]
    if sch.structure == "workspace":
        _check_workspace(spec, out)
    elif config_joints != list(range(2, n + 1)):
        out.add(
            "scheduling.configuration",
            [f"joint {j}" for j in config_joints],
            f"one axis per joint 2..{n}, in order (H(q) depends on those angles), or "
            "scheduling.structure: workspace (no axes: bounds over every configuration)",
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
            f"one entry per joint ({n}, from {spec.joints_path})",
        )
    if sch.uncertified_trajectory == "error":
        for path, value, expected in uncertified_trajectory(spec):
            out.add(path, value, expected + " -- or set scheduling.uncertified_trajectory: warning")


def _check_workspace(spec: DesignSpec, out: _Found) -> None:
    """A workspace design: no configuration axes, one speed interval per joint up to a top speed."""
    sch = spec.scheduling
    assert sch is not None
    if sch.configuration:
        out.add("scheduling.configuration", [f"joint {a.joint}" for a in sch.configuration],
                "no axes with structure: workspace (configuration enters through bounds over "
                "every configuration)")
    for i, axis in enumerate(sch.speed):
        if len(axis.breakpoints_rad_s) != 2:
            out.add(f"scheduling.speed[{i}].breakpoints_rad_s", list(axis.breakpoints_rad_s),
                    "two speeds with structure: workspace, [band enter speed, top speed]: one "
                    "gain covers every speed up to the top")
        else:
            exit_ = spec.observers.band.exit_rad_s
            if i < len(exit_) and axis.breakpoints_rad_s[-1] < exit_[i]:
                out.add(f"scheduling.speed[{i}].breakpoints_rad_s[1]", axis.breakpoints_rad_s[-1],
                        f"a top speed >= the band's exit speed observers.band.exit_rad_s[{i}] = "
                        f"{exit_[i]:g} rad/s (joints in the band move up to it)")


def trajectory_extent(joint: JointTrajectorySpec, duration_s: float) -> dict[str, float]:
    """Range of one joint's reference over ``[0, duration_s]``, in closed form.

    The phases' raised-cosine velocity (see :mod:`sim.trajectory`) is monotone
    within a phase, so the speed peaks at a phase end, the acceleration at a
    phase's middle (``pi |dv| / (2 T)``, or where the run is cut short), and
    the angle at a phase end or where the velocity crosses zero.  After its
    last phase the joint keeps its final velocity.

    Returns
    -------
    dict
        ``q_min_rad``, ``q_max_rad``, ``max_speed_rad_s``, ``max_acceleration_rad_s2``.
    """
    q, v, t = joint.q0_rad, 0.0, 0.0
    q_lo = q_hi = q
    speed = acc = 0.0

    def at(q_start: float, v0: float, dv: float, period: float, tau: float) -> tuple[float, float]:
        # Exact integral of v0 + dv/2 (1 - cos(pi tau / T)), and the velocity.
        x = math.pi * tau / period
        return (q_start + v0 * tau + 0.5 * dv * (tau - period / math.pi * math.sin(x)),
                v0 + 0.5 * dv * (1.0 - math.cos(x)))

    for phase in joint.phases:
        if t >= duration_s:
            break
        period, dv = phase.duration_s, phase.to_rad_s - v
        tau_end = min(period, duration_s - t)
        times = [tau_end]
        if v * phase.to_rad_s < 0:  # the velocity crosses zero inside the phase
            times.append(period / math.pi * math.acos(max(-1.0, min(1.0, 1.0 + 2.0 * v / dv))))
        for tau in times:
            if tau <= tau_end:
                qt, vt = at(q, v, dv, period, tau)
                q_lo, q_hi = min(q_lo, qt), max(q_hi, qt)
        q_end, v_end = at(q, v, dv, period, tau_end)
        speed = max(speed, abs(v_end))
        acc = max(acc, 0.5 * abs(dv) * math.pi / period * math.sin(math.pi * min(tau_end, period / 2) / period))
        q, v, t = q_end, v_end, t + tau_end
    if t < duration_s:
        q_end = q + v * (duration_s - t)
        q_lo, q_hi = min(q_lo, q_end), max(q_hi, q_end)
    return {"q_min_rad": q_lo, "q_max_rad": q_hi, "max_speed_rad_s": speed,
            "max_acceleration_rad_s2": acc}


def _wrapped_covered(lo: float, hi: float, breakpoints: tuple[float, ...]) -> bool:
    """Whether every angle of ``[lo, hi]``, wrapped to ``[-pi, pi)``, lies in the breakpoints' span."""
    b0, b1 = breakpoints[0], breakpoints[-1]
    if b0 <= -math.pi + 1e-9 and b1 >= math.pi - 1e-9:
        return True
    if hi - lo >= 2 * math.pi:
        return False
    a = (lo + math.pi) % (2 * math.pi) - math.pi
    b = a + (hi - lo)
    if b >= math.pi:  # the interval wraps round: [a, pi) and [-pi, b - 2 pi]
        return False
    return b0 <= a and b <= b1


def uncertified_trajectory(spec: DesignSpec) -> list[tuple[str, Any, str]]:
    """Where the reference trajectory leaves the range the PI observer's gains cover.

    Gains are certified on the scheduling partition only: speeds up to the last
    speed breakpoint, accelerations up to ``max_acceleration_rad_s2`` (the
    bound on the turning rate the certificate uses), angles within the
    configuration breakpoints.  The real motion adds tracking error and noise
    to the reference; the hysteresis margin of the cells covers some of that.

    Returns
    -------
    list
        ``(path, value, expected)`` per finding, empty when the trajectory is covered.
    """
    sch = spec.scheduling
    if sch is None:
        return []
    found: list[tuple[str, Any, str]] = []
    duration = spec.simulation.duration_s
    if spec.campaign is not None and spec.campaign.duration_s is not None:
        duration = max(duration, spec.campaign.duration_s)
    joints = spec.simulation.trajectory.joints
    config = {a.joint - 1: a.breakpoints_rad for a in sch.configuration}
    for i, joint in enumerate(joints):
        ext = trajectory_extent(joint, duration)
        path = f"simulation.trajectory.joints[{i}]"
        if i < len(sch.speed) and ext["max_speed_rad_s"] > sch.speed[i].breakpoints_rad_s[-1]:
            found.append((path, f"peak speed {ext['max_speed_rad_s']:.4g} rad/s",
                          f"at most the last speed breakpoint scheduling.speed[{i}] = "
                          f"{sch.speed[i].breakpoints_rad_s[-1]:g} rad/s (no certified gain above it)"))
        if (i < len(sch.max_acceleration_rad_s2)
                and ext["max_acceleration_rad_s2"] > sch.max_acceleration_rad_s2[i] * (1 + 1e-9)):
            found.append((path, f"peak acceleration {ext['max_acceleration_rad_s2']:.4g} rad/s^2",
                          f"at most scheduling.max_acceleration_rad_s2[{i}] = "
                          f"{sch.max_acceleration_rad_s2[i]:g} rad/s^2 (the bound the gains are certified for)"))
        if i in config and not _wrapped_covered(ext["q_min_rad"], ext["q_max_rad"], config[i]):
            bp = config[i]
            found.append((path, f"angles {ext['q_min_rad']:.4g} to {ext['q_max_rad']:.4g} rad",
                          f"within the configuration breakpoints of joint {i + 1}, "
                          f"{bp[0]:g} to {bp[-1]:g} rad (wrapped)"))
    return found


def spec_warnings(spec: DesignSpec) -> list[Problem]:
    """What a valid spec still does that a reader should know (``check`` prints these)."""
    if spec.scheduling is None or spec.scheduling.uncertified_trajectory != "warning":
        return []
    return [Problem(path, show(value), expected + "; accepted as scheduling.uncertified_trajectory "
                    "is 'warning': the PI observer runs uncertified there")
            for path, value, expected in uncertified_trajectory(spec)]


def spec_from_mapping(data: Any, source: str = "spec", *, spec_dir: Path | None = None) -> DesignSpec:
    """Validate a plain mapping and build the :class:`DesignSpec`.

    Every problem is reported at once: the type and bound of every field, the
    rules of each section and -- when every section could be built -- the
    rules across sections.  Where only sections' own rules are broken, the
    document is validated a second time with those rules off, so that the
    rules across sections are reported beside them.

    ``spec_dir`` is where a relative ``robot.urdf`` path is taken from (the
    current folder when ``None``); a mapping that carries ``robot.document``
    reads no file.

    Raises
    ------
    SpecError
        With every problem found, each with its dotted path.
    """
    try:
        return DesignSpec.model_validate(data, context={"spec_dir": spec_dir})
    except ValidationError as exc:
        problems = problems_from(exc, DesignSpec)
        if all(e["type"] == RULE_ERROR and e["loc"] for e in exc.errors(include_url=False)):
            # Only sections' own rules are broken: the rules across sections can run too.
            try:
                DesignSpec.model_validate(data, context={"local_rules": False, "spec_dir": spec_dir})
            except ValidationError as across:
                problems += [p for p in problems_from(across, DesignSpec) if p not in problems]
        if not all(e["type"] == RULE_ERROR for e in exc.errors(include_url=False)):
            # A structural problem stops the model before the rules across
            # sections: run them on the sections that validate on their own.
            partial = _valid_sections(data, spec_dir)
            if partial is not None:
                found = _Found()
                _semantic_checks(partial, found, partial=True)
                for rp in found:
                    problem = Problem(rp.path or "<top level>", show(rp.received), rp.expected)
                    if problem not in problems:
                        problems.append(problem)
        raise SpecError(capped(problems), source) from None


def _valid_sections(data: Any, spec_dir: Path | None) -> DesignSpec | None:
    """A :class:`DesignSpec` of the sections of ``data`` that validate on their own.

    Built without validation (``model_construct``): a section that does not
    validate is absent, and reading it raises ``AttributeError``.
    """
    if not isinstance(data, Mapping):
        return None
    sections: dict[str, Any] = {}
    for name, field in DesignSpec.model_fields.items():
        if name in data:
            try:
                sections[name] = TypeAdapter(field.annotation).validate_python(
                    data[name], context={"spec_dir": spec_dir})
            except (ValidationError, TypeError, ValueError):
                continue
        elif not field.is_required():
            sections[name] = field.get_default(call_default_factory=True)
    return DesignSpec.model_construct(**sections)
