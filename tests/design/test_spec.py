"""Tests of the design spec: loading, validation messages, ``extends`` and ``loadwatch check``."""

from __future__ import annotations

import contextlib
import copy
import io
import json
import math
import re
import tempfile
from pathlib import Path
from typing import Any

import jsonschema
import numpy as np
import pydantic
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from robot_data import HAVE_ROBOTS

from design.cli import main
from design.errors import Problem, SpecError
from design.spec import (
    CollisionFault,
    ConstantThreshold,
    DesignSpec,
    EnvelopeThreshold,
    JointTrajectorySpec,
    PIDGains,
    RampFault,
    StepFault,
    example_names,
    example_text,
    load_spec,
    spec_from_mapping,
    spec_json_schema,
    spec_warnings,
    trajectory_extent,
)
from design.spec.loading import parse_yaml
from sim.trajectory import JointProfile, Phase, PhaseTrajectory

PAPER = "paper-2dof"
VERTICAL = "paper-2dof-vertical-mass"
ENVELOPE = "paper-2dof-envelope"
LEARNED = "paper-2dof-learned"
THREE_LINK = "planar-3dof"
PANDA, UR5 = "panda", "ur5"  # URDF robots (the [robots] extra)

Token = str | int


# --------------------------------------------------------------------------- helpers
def _base() -> dict[str, Any]:
    """The paper-2dof document as plain data (a fresh copy each call)."""
    return copy.deepcopy(_BASE)


_BASE: dict[str, Any] = load_spec(example=PAPER).to_mapping()


def _raw(name: str) -> dict[str, Any]:
    """An example's YAML read by PyYAML's own safe loader (YAML 1.1: ``1.0e5`` stays a string)."""
    return yaml.safe_load(example_text(name))


def _dotted(tokens: tuple[Token, ...]) -> str:
    out = ""
    for tok in tokens:
        if isinstance(tok, int):
            out += f"[{tok}]"
        else:
            out = f"{out}.{tok}" if out else tok
    return out


def _tokens(path: str) -> tuple[Token, ...]:
    parts = re.findall(r"\[\d+\]|[^.\[\]]+", path)
    return tuple(int(t[1:-1]) if t.startswith("[") else t for t in parts)


def _get(doc: Any, tokens: tuple[Token, ...]) -> Any:
    for tok in tokens:
        doc = doc[tok]
    return doc


def _set(doc: Any, tokens: tuple[Token, ...], value: Any) -> None:
    _get(doc, tokens[:-1])[tokens[-1]] = value


def _delete(doc: Any, tokens: tuple[Token, ...]) -> None:
    del _get(doc, tokens[:-1])[tokens[-1]]


def _with(tokens: tuple[Token, ...], value: Any) -> dict[str, Any]:
    doc = _base()
    _set(doc, tokens, value)
    return doc


def _problems(mapping: Any) -> list[Problem]:
    with pytest.raises(SpecError) as info:
        spec_from_mapping(mapping)
    return info.value.problems


def _write(path: Path, mapping: Any) -> Path:
    path.write_text(yaml.safe_dump(mapping, sort_keys=False))
    return path


def _run_check(argv: list[str]) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return rc, out.getvalue(), err.getvalue()


def _first_replaced(old: str, new: str, name: str = PAPER) -> str:
    text = example_text(name)
    assert old in text
    return text.replace(old, new, 1)


# --------------------------------------------------------------- 1. examples, round trip
def test_example_names_lists_the_builtins():
    assert example_names() == [PANDA, PAPER, ENVELOPE, LEARNED, VERTICAL, THREE_LINK, UR5]


@pytest.mark.parametrize("name", [PAPER, ENVELOPE, VERTICAL])
def test_example_loads_and_round_trips_through_mapping(name):
    spec = load_spec(example=name)
    assert isinstance(spec, DesignSpec)
    assert spec.name == name
    assert spec.schema_version == 1
    assert spec.n_joints == 2
    assert [s.name for s in spec.simulation.scenarios] == [
        s["name"] for s in _raw(PAPER)["simulation"]["scenarios"]
    ]
    again = spec_from_mapping(spec.to_mapping())
    assert again == spec
    assert again.sha256 == spec.sha256


@pytest.mark.parametrize("name", [PAPER, VERTICAL, THREE_LINK])
def test_example_round_trips_through_yaml_file(name, tmp_path):
    spec = load_spec(example=name)
    path = _write(tmp_path / "copy.yaml", spec.to_mapping())
    assert load_spec(path) == spec


def test_paper_example_values():
    spec = load_spec(example=PAPER)
    assert spec.robot.gravity.plane == "horizontal"
    assert spec.robot.links[0].mass_kg == 5.0
    assert spec.friction.joints[0].sigma0_Nm_rad == 1.0e5
    assert isinstance(_raw(PAPER)["friction"]["joints"][0]["sigma0_Nm_rad"], str)
    assert spec.controller.sample_time_s == 0.001
    assert spec.controller.gains.pid == PIDGains(
        **{k: tuple(v) for k, v in _raw(PAPER)["controller"]["gains"]["pid"].items()}
    )
    assert spec.controller.mismatch.inertia == -0.05
    assert spec.controller.mismatch.mass == 0.0
    assert spec.observers.dob.kd_rad_s == (25.0, 25.0)
    assert isinstance(spec.detector.threshold, ConstantThreshold)
    raw_threshold = _raw(PAPER)["detector"]["threshold"]
    assert list(spec.detector.threshold.tau_Lmax_Nm) == raw_threshold["tau_Lmax_Nm"]
    assert spec.simulation.plant_step_s == 1.0e-4
    assert spec.simulation.seed == 2011
    assert spec.simulation.duration_s == 15.0
    faults = spec.simulation.scenarios[0].faults
    assert [type(f) for f in faults] == [StepFault] * 4
    assert [(f.joint, f.start_s) for f in faults] == [(1, 2.0), (2, 6.0), (1, 10.0), (2, 10.0)]
    assert isinstance(spec.simulation.scenarios[3].faults[0], RampFault)
    collision = spec.simulation.scenarios[4].faults[0]
    assert isinstance(collision, CollisionFault)
    raw = _raw(PAPER)["simulation"]["scenarios"][4]["faults"][0]
    assert collision.force_N == tuple(raw["force_N"])
    assert (collision.start_s, collision.end_s) == (raw["start_s"], raw["end_s"])
    assert [n for n, _ in spec.controller_variants()] == ["pd", "pid"]


def test_spec_is_frozen():
    spec = load_spec(example=PAPER)
    with pytest.raises(pydantic.ValidationError, match="frozen"):
        spec.name = "other"  # type: ignore[misc]
    with pytest.raises(pydantic.ValidationError, match="frozen"):
        spec.robot.links[0].mass_kg = 1.0  # type: ignore[misc]
    assert isinstance(spec.robot.links, tuple)
    assert hash(spec) == hash(load_spec(example=PAPER))


def test_sha256_is_hex_and_tracks_content():
    a = load_spec(example=PAPER)
    b = load_spec(example=PAPER)
    assert re.fullmatch(r"[0-9a-f]{64}", a.sha256)
    assert a is not b and a == b
    assert a.sha256 == b.sha256
    mass = _BASE["robot"]["links"][0]["mass_kg"]
    changed = spec_from_mapping(_with(("robot", "links", 0, "mass_kg"), mass + 1e-6))
    assert changed != a
    assert re.fullmatch(r"[0-9a-f]{64}", changed.sha256)
    assert changed.sha256 != a.sha256
    assert load_spec(example=VERTICAL).sha256 != a.sha256


def test_sha256_ignores_key_order_of_the_input():
    doc = _base()
    reordered = dict(reversed(list(doc.items())))
    reordered["robot"] = dict(reversed(list(doc["robot"].items())))
    assert list(reordered) != list(doc)
    assert spec_from_mapping(reordered).sha256 == spec_from_mapping(doc).sha256


def test_vertical_example_inherits_from_paper():
    paper = load_spec(example=PAPER)
    vert = load_spec(example=VERTICAL)
    assert vert.friction == paper.friction
    assert vert.robot.links == paper.robot.links
    assert vert.controller.gains == paper.controller.gains
    assert vert.controller.sample_time_s == paper.controller.sample_time_s
    assert vert.observers == paper.observers
    assert vert.simulation.scenarios == paper.simulation.scenarios
    assert vert.simulation.measurement_noise == paper.simulation.measurement_noise
    assert vert.simulation.duration_s == 15.0
    assert vert.checks == paper.checks
    assert vert.detector.release_ratio == paper.detector.release_ratio


def test_vertical_example_overrides_paper():
    paper = load_spec(example=PAPER)
    vert = load_spec(example=VERTICAL)
    assert vert.name == VERTICAL
    assert vert.description != paper.description
    assert vert.robot.gravity.plane == "vertical"
    assert vert.robot.gravity.g_m_s2 == 9.81
    assert vert.controller.mismatch.mass == -0.05
    assert paper.controller.mismatch.mass == 0.0
    raw = _raw(VERTICAL)
    thr = vert.detector.threshold
    assert isinstance(thr, EnvelopeThreshold)
    assert not hasattr(thr, "tau_Lmax_Nm")
    assert list(thr.base_Nm) == raw["detector"]["threshold"]["base_Nm"]
    assert thr.bounds.to_mapping() == raw["detector"]["threshold"]["bounds"]
    q0 = [j.q0_rad for j in vert.simulation.trajectory.joints]
    assert q0 == [j["q0_rad"] for j in raw["simulation"]["trajectory"]["joints"]]
    assert q0 != [j.q0_rad for j in paper.simulation.trajectory.joints]
    assert list(vert.simulation.loads.nominal_Nm) == raw["simulation"]["loads"]["nominal_Nm"]
    assert vert.simulation.loads != paper.simulation.loads


def test_round_trip_of_spec_with_defaulted_descriptions():
    doc = _base()
    del doc["description"]
    del doc["simulation"]["scenarios"][0]["description"]
    spec = spec_from_mapping(doc)
    assert spec.description == ""
    assert spec.simulation.scenarios[0].description == ""
    assert spec_from_mapping(spec.to_mapping()) == spec


# ------------------------------------------------------------------- 2. error paths
def _at(*tokens: Token) -> Any:
    """A value read from the base document when the case is built."""
    return lambda doc: _get(doc, tokens)


def _vec(tokens: tuple[Token, ...], index: int, item: Any) -> Any:
    """The base vector at ``tokens`` with entry ``index`` replaced by ``item(doc)``."""

    def make(doc: dict[str, Any]) -> list[Any]:
        values = list(_get(doc, tokens))
        values[index] = item(doc)
        return values

    return make


_LINK0 = ("robot", "links", 0)
_FAULT = ("simulation", "scenarios", 0, "faults")
_COLLISION = ("simulation", "scenarios", 4, "faults", 0)
_KI = ("controller", "gains", "pid", "ki_1_s3")
_EXIT = ("observers", "band", "exit_rad_s")
_DOB = ("observers", "dob", "kd_rad_s")

# (id, tokens, value or value(doc), dotted path, received repr or None for the repr found at path)
_BAD_VALUES: list[tuple[str, tuple[Token, ...], Any, str, str | None]] = [
    ("unknown-key-top", ("colour",), "red", "colour", "'red'"),
    ("unknown-key-nested", _LINK0 + ("colour",), "red", "robot.links[0].colour", "'red'"),
    ("string-for-number", _LINK0 + ("mass_kg",), "heavy", "robot.links[0].mass_kg", "'heavy'"),
    ("bool-for-number", _LINK0 + ("mass_kg",), True, "robot.links[0].mass_kg", "True"),
    ("bool-for-integer", ("simulation", "seed"), True, "simulation.seed", "True"),
    ("float-for-integer", ("simulation", "seed"), 2011.0, "simulation.seed", "2011.0"),
    ("list-for-mapping", ("robot", "gravity"), [1, 2], "robot.gravity", "[1, 2]"),
    ("number-for-string", ("name",), 7, "name", "7"),
    ("number-for-flag", ("checks", "require_isolation"), 1, "checks.require_isolation", "1"),
    ("bad-choice", ("robot", "gravity", "plane"), "diagonal", "robot.gravity.plane", "'diagonal'"),
    ("negative-mass", _LINK0 + ("mass_kg",), -5.0, "robot.links[0].mass_kg", "-5.0"),
    ("zero-mass", ("robot", "links", 1, "mass_kg"), 0.0, "robot.links[1].mass_kg", "0.0"),
    ("nan", _LINK0 + ("mass_kg",), float("nan"), "robot.links[0].mass_kg", "nan"),
    ("inf", ("friction", "joints", 0, "Fc_Nm"), float("inf"), "friction.joints[0].Fc_Nm", "inf"),
    ("minus-inf", ("simulation", "trajectory", "joints", 0, "q0_rad"), float("-inf"),
     "simulation.trajectory.joints[0].q0_rad", "-inf"),
    ("nan-in-vector", _DOB + (1,), float("nan"), "observers.dob.kd_rad_s[1]", "nan"),
    ("huge", _LINK0 + ("inertia_kg_m2",), 1e300, "robot.links[0].inertia_kg_m2", "1e+300"),
    ("mismatch-at-bound", ("controller", "mismatch", "mass"), -0.5,
     "controller.mismatch.mass", "-0.5"),
    ("fs-below-fc", ("friction", "joints", 1, "Fs_Nm"),
     lambda d: d["friction"]["joints"][1]["Fc_Nm"] * 0.75, "friction.joints[1].Fs_Nm", None),
    ("com-beyond-link", _LINK0 + ("com_m",),
     lambda d: d["robot"]["links"][0]["length_m"] * 1.5, "robot.links[0].com_m", None),
    ("dob-kd-zero", _DOB, _vec(_DOB, 1, lambda d: 0.0), "observers.dob.kd_rad_s[1]", "0.0"),
    ("dob-kd-negative", _DOB, _vec(_DOB, 0, lambda d: -1.0), "observers.dob.kd_rad_s[0]", "-1.0"),
    ("vector-wrong-length", _DOB, [25.0, 25.0, 25.0],
     "observers.dob.kd_rad_s", "[25.0, 25.0, 25.0]"),
    ("loads-wrong-length", ("simulation", "loads", "nominal_Nm"), [20.0],
     "simulation.loads.nominal_Nm", "[20.0]"),
    ("empty-vector", ("simulation", "loads", "noise_std_Nm"), [],
     "simulation.loads.noise_std_Nm", "[]"),
    ("collision-force-length", _COLLISION + ("force_N",), [1.0, 2.0, 3.0],
     "simulation.scenarios[4].faults[0].force_N", "[1.0, 2.0, 3.0]"),
    ("pid-routh-hurwitz-equal", _KI,
     _vec(_KI, 1, lambda d: d["controller"]["gains"]["pid"]["kd_1_s"][1]
          * d["controller"]["gains"]["pid"]["kp_1_s2"][1]),
     "controller.gains.pid.ki_1_s3[1]", None),
    ("pid-routh-hurwitz-above", _KI,
     _vec(_KI, 0, lambda d: 2.0 * d["controller"]["gains"]["pid"]["kd_1_s"][0]
          * d["controller"]["gains"]["pid"]["kp_1_s2"][0]),
     "controller.gains.pid.ki_1_s3[0]", None),
    ("band-exit-equal-enter", _EXIT, _vec(_EXIT, 1, _at("observers", "band", "enter_rad_s", 1)),
     "observers.band.exit_rad_s[1]", None),
    ("band-exit-below-enter", _EXIT,
     _vec(_EXIT, 0, lambda d: d["observers"]["band"]["enter_rad_s"][0] / 2),
     "observers.band.exit_rad_s[0]", None),
    ("fault-joint-out-of-range", _FAULT + (1, "joint"), 3,
     "simulation.scenarios[0].faults[1].joint", "3"),
    ("fault-joint-zero", _FAULT + (1, "joint"), 0, "simulation.scenarios[0].faults[1].joint", "0"),
    ("fault-end-after-duration", _FAULT + (0, "end_s"),
     lambda d: d["simulation"]["duration_s"] + 1.0,
     "simulation.scenarios[0].faults[0].end_s", None),
    ("fault-end-equals-start", _FAULT + (0, "end_s"), _at(*_FAULT, 0, "start_s"),
     "simulation.scenarios[0].faults[0].end_s", None),
    ("fault-end-before-start", ("simulation", "scenarios", 3, "faults", 0, "end_s"),
     lambda d: d["simulation"]["scenarios"][3]["faults"][0]["start_s"] * 0.5,
     "simulation.scenarios[3].faults[0].end_s", None),
    ("duplicate-scenario-name", ("simulation", "scenarios", 1, "name"),
     _at("simulation", "scenarios", 0, "name"), "simulation.scenarios[1].name", None),
    ("scenario-name-not-a-file-name", ("simulation", "scenarios", 1, "name"), "a b/c",
     "simulation.scenarios[1].name", "'a b/c'"),
    ("unknown-fault-kind", _FAULT + (0, "kind"), "jam",
     "simulation.scenarios[0].faults[0].kind", "'jam'"),
    ("unknown-threshold-kind", ("detector", "threshold", "kind"), "adaptive",
     "detector.threshold.kind", "'adaptive'"),
    ("no-controller-gains", ("controller", "gains"), {}, "controller.gains", "{}"),
    ("no-scenarios", ("simulation", "scenarios"), [], "simulation.scenarios", "[]"),
    ("schema-version-2", ("schema_version",), 2, "schema_version", "2"),
    # Positive but meaningless: a NaN trajectory, an infinite 1/qs, an unbounded loop.
    ("phase-of-a-denormal", ("simulation", "trajectory", "joints", 0, "phases", 0, "duration_s"),
     5e-324, "simulation.trajectory.joints[0].phases[0].duration_s", "5e-324"),
    ("stribeck-velocity-denormal", ("friction", "joints", 0, "qs_rad_s"), 5e-324,
     "friction.joints[0].qs_rad_s", "5e-324"),
    ("sample-time-denormal", ("controller", "sample_time_s"), 1e-300,
     "controller.sample_time_s", "1e-300"),
]


@pytest.mark.parametrize(
    ("tokens", "value", "path", "received"),
    [pytest.param(*case[1:], id=case[0]) for case in _BAD_VALUES],
)
def test_invalid_value_is_reported_with_path_and_value(tokens, value, path, received):
    if callable(value):
        value = value(_base())
    doc = _with(tokens, value)
    if received is None:
        received = repr(_get(doc, _tokens(path)))
    expected = f"  - {path}: got {received}; expected "
    with pytest.raises(SpecError, match=re.escape(expected)) as info:
        spec_from_mapping(doc)
    assert [(p.path, p.received) for p in info.value.problems] == [(path, received)]
    assert str(info.value).startswith("spec: 1 problem(s)\n")


@pytest.mark.parametrize(
    ("sample", "plant", "duration", "path", "received"),
    [
        (1e-3, 3e-4, 15.0, "simulation.plant_step_s", "0.0003"),
        (1e-3, 2e-3, 15.0, "simulation.plant_step_s", "0.002"),
        (1e-3, 1.5e-4, 15.0, "simulation.plant_step_s", "0.00015"),
        (1e-3, 1e-4, 15.0005, "simulation.duration_s", "15.0005"),
        (2e-3, 1e-4, 15.001, "simulation.duration_s", "15.001"),
        (1e-4, 1e-4, 3000.0, "simulation.duration_s", "3000.0"),
        (1e-3, 1e-7, 15.0, "simulation.plant_step_s", "1e-07"),  # 10000 plant steps per sample
        (1e-3, 1e-300, 15.0, "simulation.plant_step_s", "1e-300"),
    ],
)
def test_timing_rules(sample, plant, duration, path, received):
    doc = _with(("controller", "sample_time_s"), sample)
    doc["simulation"]["plant_step_s"] = plant
    doc["simulation"]["duration_s"] = duration
    expected = f"  - {path}: got {received}; expected "
    with pytest.raises(SpecError, match=re.escape(expected)) as info:
        spec_from_mapping(doc)
    assert [(p.path, p.received) for p in info.value.problems] == [(path, received)]


@pytest.mark.parametrize(
    ("sample", "plant", "duration"),
    [
        (1e-3, 1e-4, 15.0),
        (1e-3, 1e-3, 15.0),
        (1e-3, 2.5e-4, 15.0),
        (2e-3, 5e-4, 15.002),
        (1e-4, 1e-5, 1000.0),
    ],
)
def test_timing_rules_accept_whole_ratios(sample, plant, duration):
    doc = _with(("controller", "sample_time_s"), sample)
    doc["simulation"]["plant_step_s"] = plant
    doc["simulation"]["duration_s"] = duration
    spec = spec_from_mapping(doc)
    assert spec.controller.sample_time_s == sample
    assert spec.simulation.plant_step_s == plant
    assert spec.simulation.duration_s == duration


def test_routh_hurwitz_boundary_just_below_is_accepted():
    doc = _base()
    doc["controller"]["gains"]["pid"] = {
        "kp_1_s2": [2700.0, 2700.0],
        "kd_1_s": [90.0, 90.0],
        "ki_1_s3": [27000.0, 242999.0],
    }
    assert spec_from_mapping(doc).controller.gains.pid.ki_1_s3 == (27000.0, 242999.0)
    doc["controller"]["gains"]["pid"]["ki_1_s3"] = [27000.0, 243000.0]
    expected = (
        "  - controller.gains.pid.ki_1_s3[1]: got 243000.0; "
        "expected ki < kd*kp = 243000 so that s^3 + kd s^2 + kp s + ki is Hurwitz"
    )
    with pytest.raises(SpecError, match=re.escape(expected)):
        spec_from_mapping(doc)


@pytest.mark.parametrize(
    ("tokens", "path"),
    [
        (_LINK0 + ("mass_kg",), "robot.links[0].mass_kg"),
        (("robot",), "robot"),
        (("name",), "name"),
        (("schema_version",), "schema_version"),
        (_FAULT + (2, "joint"), "simulation.scenarios[0].faults[2].joint"),
        (_FAULT + (2, "kind"), "simulation.scenarios[0].faults[2].kind"),
        (("detector", "threshold", "tau_Lmax_Nm"), "detector.threshold.tau_Lmax_Nm"),
    ],
)
def test_missing_required_field(tokens, path):
    doc = _base()
    _delete(doc, tokens)
    with pytest.raises(SpecError, match=re.escape(f"  - {path}: got <missing>; expected ")) as info:
        spec_from_mapping(doc)
    assert [(p.path, p.received) for p in info.value.problems] == [(path, "<missing>")]


def test_missing_optional_fields_take_defaults():
    doc = _base()
    del doc["robot"]["gravity"]["g_m_s2"]
    del doc["controller"]["mismatch"]
    del doc["detector"]["release_ratio"]
    del doc["checks"]["require_isolation"]
    del doc["controller"]["gains"]["pd"]
    doc["campaign"]["controller"] = "pid"  # the campaign must use a variant that exists
    spec = spec_from_mapping(doc)
    assert spec.robot.gravity.g_m_s2 == 9.81
    assert spec.controller.mismatch.inertia == 0.0
    assert spec.detector.release_ratio == 0.9
    assert spec.checks.require_isolation is True
    assert spec.controller.gains.pd is None
    assert [n for n, _ in spec.controller_variants()] == ["pid"]


def test_top_level_not_a_mapping():
    problems = _problems([1, 2])
    assert [(p.path, p.received) for p in problems] == [("<top level>", "[1, 2]")]


def test_schema_version_2_is_the_only_problem_reported():
    doc = _with(("schema_version",), 2)
    doc["robot"]["links"][0]["mass_kg"] = -1.0
    problems = _problems(doc)
    assert problems == [Problem("schema_version", "2", "1")]


@pytest.mark.parametrize(
    ("tokens", "value", "path"),
    [
        pytest.param(_LINK0 + ("mass_kg",), 10**400, "robot.links[0].mass_kg", id="number"),
        pytest.param(_DOB + (0,), 10**400, "observers.dob.kd_rad_s[0]", id="vector-item"),
    ],
)
def test_integer_too_large_for_a_float_is_a_spec_error(tokens, value, path):
    with pytest.raises(SpecError, match=re.escape(f"  - {path}: got ")) as info:
        spec_from_mapping(_with(tokens, value))
    assert [p.path for p in info.value.problems] == [path]


@pytest.mark.parametrize("value", [["constant"], {"a": 1}], ids=["list", "dict"])
@pytest.mark.parametrize(
    ("tokens", "path"),
    [
        pytest.param(("detector", "threshold", "kind"), "detector.threshold.kind", id="threshold"),
        pytest.param(_FAULT + (0, "kind"), "simulation.scenarios[0].faults[0].kind", id="fault"),
    ],
)
def test_unhashable_variant_kind_is_a_spec_error(tokens, value, path):
    with pytest.raises(SpecError, match=re.escape(f"  - {path}: got {value!r}")) as info:
        spec_from_mapping(_with(tokens, value))
    assert [p.path for p in info.value.problems] == [path]


# -------------------------------------------------------------- errors from YAML files
@pytest.mark.parametrize(
    ("literal", "received"),
    [
        (".nan", "nan"),
        (".NaN", "nan"),
        (".inf", "inf"),
        ("-.inf", "-inf"),
        ("+.inf", "inf"),
        ("true", "True"),
        ("false", "False"),
        ("'5.0'", "'5.0'"),
        ("[5.0]", "[5.0]"),
        ("null", "None"),
    ],
)
def test_yaml_literal_for_a_number_is_refused(literal, received, tmp_path):
    path = tmp_path / "spec.yaml"
    path.write_text(_first_replaced("mass_kg: 5.0", f"mass_kg: {literal}"))
    expected = f"  - robot.links[0].mass_kg: got {received}; expected a finite number"
    with pytest.raises(SpecError, match=re.escape(expected)) as info:
        load_spec(path)
    found = [(p.path, p.received) for p in info.value.problems]
    assert found == [("robot.links[0].mass_kg", received)]
    assert info.value.source == str(path)


@pytest.mark.parametrize(
    ("text", "where"),
    [("a: [1, 2\nb: 3\n", "line 2, column 2"), ("a: b: c\n", "line 1, column 5")],
)
def test_malformed_yaml_names_line_and_column(text, where, tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text(text)
    expected = f"  - {where}: got malformed YAML; expected valid YAML ("
    with pytest.raises(SpecError, match=re.escape(expected)) as info:
        load_spec(path)
    assert [(p.path, p.received) for p in info.value.problems] == [(where, "malformed YAML")]


def test_nonexistent_file(tmp_path):
    path = tmp_path / "absent.yaml"
    expected = f"  - file: got {str(path)!r}; expected an existing YAML file"
    with pytest.raises(SpecError, match=re.escape(expected)):
        load_spec(path)


def test_directory_is_not_a_spec_file(tmp_path):
    with pytest.raises(SpecError, match=re.escape(f"  - file: got {str(tmp_path)!r}")):
        load_spec(tmp_path)


def test_unknown_example_name():
    expected = "  - example: got 'nope'; expected one of panda, paper-2dof, paper-2dof-envelope, paper-2dof-learned, paper-2dof-vertical-mass"
    with pytest.raises(SpecError, match=re.escape(expected)):
        load_spec(example="nope")


def test_path_and_example_together_are_refused(tmp_path):
    expected = r"  - arguments: got path and example; expected exactly one"
    with pytest.raises(SpecError, match=expected):
        load_spec(tmp_path / "x.yaml", example=PAPER)
    with pytest.raises(SpecError, match=r"  - arguments: "):
        load_spec()


def test_extends_missing_parent(tmp_path):
    path = tmp_path / "child.yaml"
    path.write_text("schema_version: 1\nextends: no-such-parent\nname: child\n")
    expected = "  - extends: got 'no-such-parent'; expected a built-in example or an existing file"
    with pytest.raises(SpecError, match=re.escape(expected)) as info:
        load_spec(path)
    assert [p.path for p in info.value.problems] == ["extends"]


@pytest.mark.parametrize(("value", "shown"), [(5, "5"), ("' '", "' '")])
def test_extends_not_a_name(value, shown, tmp_path):
    path = tmp_path / "child.yaml"
    path.write_text(f"extends: {value}\nname: child\n")
    with pytest.raises(SpecError, match=re.escape(f"  - extends: got {shown}; expected ")):
        load_spec(path)


def test_extends_cycle_between_two_files(tmp_path):
    (tmp_path / "a.yaml").write_text("extends: b.yaml\nname: a\n")
    (tmp_path / "b.yaml").write_text("extends: a.yaml\nname: b\n")
    expected = r"  - extends: got '[ab]\.yaml'; expected no cycle \("
    with pytest.raises(SpecError, match=expected) as info:
        load_spec(tmp_path / "a.yaml")
    assert [p.path for p in info.value.problems] == ["extends"]


def test_extends_self_is_a_cycle(tmp_path):
    (tmp_path / "a.yaml").write_text("extends: a.yaml\nname: a\n")
    with pytest.raises(SpecError, match=r"  - extends: got 'a\.yaml'; expected no cycle"):
        load_spec(tmp_path / "a.yaml")


def test_extends_builtin_example_from_a_file(tmp_path):
    path = tmp_path / "child.yaml"
    path.write_text(
        "schema_version: 1\nextends: paper-2dof\nname: child\nchecks: {max_false_alarms: 3}\n"
    )
    child = load_spec(path)
    paper = load_spec(example=PAPER)
    expected = paper.model_copy(
        update={"name": "child", "checks": paper.checks.model_copy(update={"max_false_alarms": 3})}
    )
    assert child == expected
    assert child.checks.max_detection_delay_s == 0.1


def test_extends_relative_file_and_kind_change_replaces(tmp_path):
    (tmp_path / "base.yaml").write_text(example_text(PAPER))
    sub = tmp_path / "sub"
    sub.mkdir()
    (sub / "child.yaml").write_text(
        "extends: ../base.yaml\nname: child\n"
        "detector:\n  threshold: {kind: envelope, base_Nm: [40.0, 20.0], bounds: {mass: 0.1}}\n"
    )
    child = load_spec(sub / "child.yaml")
    thr = child.detector.threshold
    assert isinstance(thr, EnvelopeThreshold)
    assert thr.base_Nm == (40.0, 20.0)
    assert thr.bounds.mass == 0.1 and thr.bounds.inertia == 0.0
    assert child.detector.persistence_s == 0.003
    assert child.friction == load_spec(example=PAPER).friction


def test_extends_invalid_child_override_reports_child_path(tmp_path):
    path = tmp_path / "child.yaml"
    path.write_text("extends: paper-2dof\nname: child\nrobot: {gravity: {plane: sideways}}\n")
    expected = "  - robot.gravity.plane: got 'sideways'; expected one of 'horizontal', 'vertical'"
    with pytest.raises(SpecError, match=re.escape(expected)) as info:
        load_spec(path)
    assert [p.path for p in info.value.problems] == ["robot.gravity.plane"]


def test_extends_chain_through_distinct_files_with_same_relative_name(tmp_path):
    (tmp_path / "sub" / "sub").mkdir(parents=True)
    (tmp_path / "sub" / "sub" / "x.yaml").write_text(example_text(PAPER))
    (tmp_path / "sub" / "x.yaml").write_text("extends: sub/x.yaml\nname: middle\n")
    (tmp_path / "top.yaml").write_text("extends: sub/x.yaml\nname: top\n")
    spec = load_spec(tmp_path / "top.yaml")
    assert spec.name == "top"
    assert spec.friction == load_spec(example=PAPER).friction


@pytest.mark.parametrize(
    "name",
    ["../../x", "/abs/path", "a/b", "a\\b", ".hidden", "..", "a b", "-rf", "x" * 101, "na\u00efve",
     "name\n", "<script>"],
)
def test_spec_name_is_a_safe_file_name(name, tmp_path, monkeypatch, capsys):
    """The name becomes loadwatch-out/NAME: no separators, no leading dot, a bounded length."""
    doc = _with(("name",), name)
    problems = _problems(doc)
    assert [p.path for p in problems] == ["name"]
    received = problems[0].received
    assert received == repr(name) if len(repr(name)) <= 80 else (
        len(received) <= 80 and received.startswith(repr(name)[:20]) and "..." in received)
    assert "(a file name)" in problems[0].expected
    monkeypatch.chdir(tmp_path)
    _write(tmp_path / "spec.yaml", doc)
    assert main(["run", "spec.yaml", "--quiet"]) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["spec.yaml"]  # nothing written
    assert "  - name: got " in capsys.readouterr().err


# ------------------------------------------------------- hostile and careless YAML
_LAUGHS = "\n".join(
    ["a: &a [lol, lol, lol, lol, lol, lol, lol, lol, lol]"]
    + [f"{chr(98 + i)}: &{chr(98 + i)} [*{chr(97 + i)}, *{chr(97 + i)}, *{chr(97 + i)}, "
       f"*{chr(97 + i)}, *{chr(97 + i)}, *{chr(97 + i)}, *{chr(97 + i)}, *{chr(97 + i)}, "
       f"*{chr(97 + i)}]" for i in range(8)]
) + "\n"


@pytest.mark.parametrize(
    ("text", "where", "received", "expected"),
    [
        pytest.param(_LAUGHS, "document", "more than 200000 nodes", "at most 200000", id="laughs"),
        pytest.param("a: " + "[" * 500 + "]" * 500 + "\n", "line 1, column ", "nesting deeper",
                     "at most 32 levels", id="deep-nesting"),
        pytest.param("name: a\nseed: 1\nname: b\n", "line 3, column 1", "the key 'name' again",
                     "each key once", id="duplicate-key"),
        pytest.param("x" * 1_000_001, "document", "1000001 characters", "at most 1000000",
                     id="huge"),
    ],
)
def test_unreasonable_yaml_is_refused_before_it_is_expanded(text, where, received, expected,
                                                            tmp_path, capsys):
    path = tmp_path / "spec.yaml"
    path.write_text(text)
    with pytest.raises(SpecError) as info:
        load_spec(path)
    [problem] = info.value.problems
    assert problem.path.startswith(where) and problem.received.startswith(received), problem
    assert expected in problem.expected
    assert main(["check", str(path)]) == 2
    out, err = capsys.readouterr()
    assert out == "" and "Traceback" not in err and len(err) < 400


@pytest.mark.parametrize(
    ("literal", "path", "received"),
    [
        ("seed: 33:31", "simulation.seed", "'33:31'"),  # YAML 1.1: base 60, 1: 2011
        ("seed: 0o17", "simulation.seed", "'0o17'"),
        ("seed: 2011-01-01", "simulation.seed", "'2011-01-01'"),  # not a date
        ("require_isolation: yes", "checks.require_isolation", "'yes'"),  # not a boolean
        ("require_isolation: on", "checks.require_isolation", "'on'"),
        ("seed: " + "7" * 5000, "simulation.seed", None),  # past Python's int() digit limit
    ],
)
def test_yaml_1_1_scalars_are_read_as_yaml_1_2(literal, path, received, tmp_path):
    key = literal.split(":")[0]
    text = example_text(PAPER)
    old = next(line for line in text.splitlines() if line.strip().startswith(key + ":"))
    spec_path = tmp_path / "spec.yaml"
    spec_path.write_text(text.replace(old, old[: len(old) - len(old.lstrip())] + literal, 1))
    with pytest.raises(SpecError) as info:
        load_spec(spec_path)
    assert [p.path for p in info.value.problems] == [path]
    if received is not None:
        assert info.value.problems[0].received == received
    assert load_spec(example=PAPER).simulation.seed == 2011  # decimal stays decimal


def test_leading_zeros_are_decimal(tmp_path):
    path = tmp_path / "spec.yaml"
    path.write_text(_first_replaced("seed: 2011", "seed: 0010"))
    assert load_spec(path).simulation.seed == 10  # YAML 1.1 read 0010 as octal 8


def test_extends_chain_is_bounded(tmp_path):
    (tmp_path / "s0.yaml").write_text(example_text(PAPER))
    for i in range(1, 40):
        (tmp_path / f"s{i}.yaml").write_text(f"extends: s{i - 1}.yaml\nname: s{i}\n")
    assert load_spec(tmp_path / "s10.yaml").name == "s10"
    expected = r"  - extends: got 's\d+\.yaml'; expected a chain of at most 16"
    with pytest.raises(SpecError, match=expected):
        load_spec(tmp_path / "s39.yaml")


@pytest.mark.parametrize(
    ("parent", "content", "expected"),
    [
        ("passwd", b"root:x:0:0:root:/root:/bin/bash\n", "a spec: a YAML mapping at the top level"),
        ("list.yaml", b"- 1\n- 2\n", "a spec: a YAML mapping at the top level (found list)"),
        ("latin1.yaml", "name: na\u00efve\n".encode("latin-1"), "a readable UTF-8 file"),
    ],
)
def test_extends_onto_what_is_not_a_spec(parent, content, expected, tmp_path):
    (tmp_path / parent).write_bytes(content)
    (tmp_path / "child.yaml").write_text(f"extends: {parent}\nname: child\n")
    with pytest.raises(SpecError) as info:
        load_spec(tmp_path / "child.yaml")
    [problem] = info.value.problems
    assert (problem.path, problem.received) == ("extends", repr(parent))
    assert expected in problem.expected


def test_a_huge_bad_value_is_reported_briefly():
    problems = _problems(_with(("simulation", "loads", "nominal_Nm"), ["bad"] * 100_000))
    assert len(problems) == 51
    assert problems[0] == Problem("simulation.loads.nominal_Nm[0]", "'bad'",
                                  "a finite number >= 0 and <= 1e+06 Nm")
    assert problems[-1] == Problem("...", "99950 more problem(s)", "the ones above fixed first")
    assert all(len(p.received) <= 80 for p in problems)


# ----------------------------------------------------------- 3. all problems at once
def test_structural_and_semantic_problems_reported_together():
    doc = _base()
    doc["robot"]["links"][0]["mass_kg"] = -5.0
    doc["robot"]["links"][0]["colour"] = "red"
    doc["friction"]["joints"][1].update(Fc_Nm=2.0, Fs_Nm=1.5)
    problems = _problems(doc)
    paths = {p.path for p in problems}
    assert len(problems) >= 3
    assert paths >= {
        "robot.links[0].mass_kg",
        "robot.links[0].colour",
        "friction.joints[1].Fs_Nm",
    }


def test_several_structural_problems_reported_together():
    doc = _base()
    doc["robot"]["links"][0]["mass_kg"] = -5.0
    doc["robot"]["links"][1]["colour"] = "red"
    doc["simulation"]["seed"] = "lucky"
    del doc["checks"]["max_false_alarms"]
    doc["observers"]["dob"]["kd_rad_s"] = [25.0, float("nan")]
    problems = _problems(doc)
    assert sorted((p.path, p.received) for p in problems) == [
        ("checks.max_false_alarms", "<missing>"),
        ("observers.dob.kd_rad_s[1]", "nan"),
        ("robot.links[0].mass_kg", "-5.0"),
        ("robot.links[1].colour", "'red'"),
        ("simulation.seed", "'lucky'"),
    ]


def test_several_semantic_problems_reported_together():
    doc = _base()
    doc["friction"]["joints"][0].update(Fc_Nm=3.0, Fs_Nm=2.0)
    doc["controller"]["sample_time_s"] = 1e-3
    doc["simulation"]["plant_step_s"] = 3e-4
    name = doc["simulation"]["scenarios"][1]["name"]
    doc["simulation"]["scenarios"][2]["name"] = name
    doc["observers"]["band"]["enter_rad_s"] = [0.05, 0.05]
    doc["observers"]["band"]["exit_rad_s"] = [0.05, 0.10]
    doc["simulation"]["scenarios"][0]["faults"][3]["joint"] = 4
    problems = _problems(doc)
    assert sorted((p.path, p.received) for p in problems) == [
        ("friction.joints[0].Fs_Nm", "2.0"),
        ("observers.band.exit_rad_s[0]", "0.05"),
        ("simulation.plant_step_s", "0.0003"),
        ("simulation.scenarios[0].faults[3].joint", "4"),
        ("simulation.scenarios[2].name", repr(name)),
    ]
    with pytest.raises(SpecError, match=r"^spec: 5 problem\(s\)\n"):
        spec_from_mapping(doc)


# -------------------------------------------------------------- 4. YAML 1.2 floats
@pytest.mark.parametrize(
    ("old", "new", "path", "value"),
    [
        ("sigma0_Nm_rad: 1.0e5", "sigma0_Nm_rad: 1e5", "friction.joints[0].sigma0_Nm_rad", 1e5),
        ("sigma1_Nms_rad: 300.0", "sigma1_Nms_rad: 3E2",
         "friction.joints[0].sigma1_Nms_rad", 300.0),
        ("plant_step_s: 1.0e-4", "plant_step_s: 1e-4", "simulation.plant_step_s", 1e-4),
        ("q0_rad: 0.5", "q0_rad: -5e-1", "simulation.trajectory.joints[1].q0_rad", -0.5),
        ("position_std_rad: 2.0e-6", "position_std_rad: +2e-6",
         "simulation.measurement_noise.position_std_rad", 2e-6),
    ],
)
def test_exponent_without_dot_is_a_number(old, new, path, value, tmp_path):
    spec_path = tmp_path / "spec.yaml"
    spec_path.write_text(_first_replaced(old, new))
    got = _get(load_spec(spec_path).to_mapping(), _tokens(path))
    assert isinstance(got, float)
    assert got == value


def test_quoted_exponent_stays_a_string(tmp_path):
    path = tmp_path / "spec.yaml"
    path.write_text(_first_replaced("sigma0_Nm_rad: 1.0e5", "sigma0_Nm_rad: '1e5'"))
    expected = "  - friction.joints[0].sigma0_Nm_rad: got '1e5'; expected a finite number"
    with pytest.raises(SpecError, match=re.escape(expected)):
        load_spec(path)


def test_project_loader_leaves_yaml_safe_load_unchanged():
    load_spec(example=PAPER)
    assert yaml.safe_load("x: 1e5") == {"x": "1e5"}
    assert yaml.safe_load("x: 1.0e+5") == {"x": 1e5}


# ----------------------------------------------------------------------------- 5. CLI
def test_cli_check_valid_file(tmp_path, capsys):
    path = _write(tmp_path / "spec.yaml", _base())
    assert main(["check", str(path)]) == 0
    out, err = capsys.readouterr()
    sha = load_spec(example=PAPER).sha256
    n = len(_BASE["simulation"]["scenarios"])
    assert out == (
        f"paper-2dof: valid (schema_version 1, 2 joints, {n} scenarios, sha256 {sha[:12]})\n"
    )
    assert err == ""


def test_cli_check_invalid_file(tmp_path, capsys):
    doc = _with(("robot", "links", 1, "mass_kg"), -2.0)
    path = _write(tmp_path / "spec.yaml", doc)
    assert main(["check", str(path)]) == 2
    out, err = capsys.readouterr()
    assert out == ""
    assert err.startswith(f"loadwatch: {path}: 1 problem(s)\n")
    assert (
        "  - robot.links[1].mass_kg: got -2.0; expected a finite number > 0 and <= 10000 kg\n"
    ) in err
    assert "Traceback" not in out + err


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("a: [1, 2\nb: 3\n", "  - line 2, column 2: got malformed YAML"),
        ("- 1\n- 2\n", "  - <top level>: got [1, 2]"),
    ],
)
def test_cli_check_unusable_file(text, needle, tmp_path, capsys):
    path = tmp_path / "spec.yaml"
    path.write_text(text)
    assert main(["check", str(path)]) == 2
    out, err = capsys.readouterr()
    assert needle in err
    assert "Traceback" not in out + err


def test_cli_check_missing_file(tmp_path, capsys):
    path = tmp_path / "absent.yaml"
    assert main(["check", str(path)]) == 2
    out, err = capsys.readouterr()
    assert f"  - file: got {str(path)!r}" in err
    assert out == ""
    assert "Traceback" not in out + err


def test_cli_check_unknown_example(capsys):
    assert main(["check", "--example", "nope"]) == 2
    out, err = capsys.readouterr()
    assert "  - example: got 'nope'; expected one of panda, paper-2dof, paper-2dof-envelope, paper-2dof-learned, paper-2dof-vertical-mass" in err
    assert out == ""
    assert "Traceback" not in out + err


@pytest.mark.parametrize(
    ("argv", "name"), [(["check"], PAPER), (["check", "--example", VERTICAL], VERTICAL)]
)
def test_cli_check_builtin(argv, name, capsys):
    assert main(argv) == 0
    out, err = capsys.readouterr()
    n = len(_BASE["simulation"]["scenarios"])
    assert out.startswith(f"{name}: valid (schema_version 1, 2 joints, {n} scenarios, sha256 ")
    assert load_spec(example=name).sha256[:12] in out
    assert err == ""


@pytest.mark.parametrize(
    ("argv", "needle"),
    [
        (
            ["check", "spec.yaml", "--example", PAPER],
            "loadwatch: error: give a spec file or --example, not both",
        ),
        (["check", "a.yaml", "b.yaml"], "loadwatch: error: unrecognized arguments: b.yaml"),
        ([], "loadwatch: error: the following arguments are required: command"),
    ],
)
def test_cli_usage_errors(argv, needle, capsys):
    assert main(argv) == 2
    out, err = capsys.readouterr()
    assert needle in err
    assert "Traceback" not in out + err


def _tree(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() if p.is_file() else b"<dir>"
        for p in root.rglob("*")
    }


def test_cli_check_writes_no_files(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    _write(tmp_path / "good.yaml", _base())
    _write(tmp_path / "bad.yaml", _with(("simulation", "seed"), -1))
    before = _tree(tmp_path)
    assert sorted(before) == ["bad.yaml", "good.yaml"]
    assert main(["check", "good.yaml"]) == 0
    assert main(["check", "bad.yaml"]) == 2
    assert main(["check"]) == 0
    assert main(["check", "--example", VERTICAL]) == 0
    assert _tree(tmp_path) == before
    out, err = capsys.readouterr()
    assert out.count(": valid (") == 3
    assert "  - simulation.seed: got -1; expected an integer >= 0" in err


# ------------------------------------------------------------------ 6. property tests
def _nodes(doc: Any, tokens: tuple[Token, ...] = ()) -> list[tuple[tuple[Token, ...], Any]]:
    found = [(tokens, doc)]
    if isinstance(doc, dict):
        for key, value in doc.items():
            found += _nodes(value, tokens + (key,))
    elif isinstance(doc, list):
        for i, value in enumerate(doc):
            found += _nodes(value, tokens + (i,))
    return found


# The field that governs a node is read from the published JSON Schema, a
# second description of the document beside the models that validate it.
_SCHEMA = spec_json_schema()
_DEFS = _SCHEMA["$defs"]


def _resolve(node: dict[str, Any], value: Any = None) -> dict[str, Any]:
    """Follow ``$ref``, ``X | None`` and, given the node's value, a variant's ``kind``."""
    while True:
        if "$ref" in node:
            node = _DEFS[node["$ref"].rsplit("/", 1)[-1]]
        elif "anyOf" in node:
            node = next(n for n in node["anyOf"] if n.get("type") != "null")
        elif "oneOf" in node and isinstance(value, dict):
            # A variant whose kind has a default is the one a mapping without kind is.
            node = next(n for n in node["oneOf"]
                        if _resolve(n)["properties"]["kind"].get("const")
                        == value.get("kind", _resolve(n)["properties"]["kind"].get("default")))
        else:
            return node


def _field_at(doc: Any, tokens: tuple[Token, ...]) -> tuple[dict[str, Any], bool]:
    """``(schema, required)`` of the node at ``tokens`` (an item's schema for a list entry)."""
    node, value, required = _DEFS["DesignSpec"], doc, True
    for tok in tokens:
        node = _resolve(node, value)
        if isinstance(tok, int):
            node, required = node["items"], True
        else:
            node, required = node["properties"][tok], tok in node.get("required", [])
        value = value[tok]
    return _resolve(node, value), required


def _required(tokens: tuple[Token, ...]) -> bool:
    return _field_at(_BASE, tokens)[1]


def _within(field: dict[str, Any], value: float) -> bool:
    return (
        ("exclusiveMinimum" not in field or value > field["exclusiveMinimum"])
        and ("minimum" not in field or value >= field["minimum"])
        and ("exclusiveMaximum" not in field or value < field["exclusiveMaximum"])
        and ("maximum" not in field or value <= field["maximum"])
    )


def _schema(tokens: tuple[Token, ...]) -> dict[str, Any]:
    return _field_at(_BASE, tokens)[0]


_ALL = _nodes(_BASE)
_NUMERIC = [t for t, v in _ALL if isinstance(v, (int, float)) and not isinstance(v, bool)]
_STRINGS = [t for t, v in _ALL if isinstance(v, str)]
_CHOICES = [t for t in _STRINGS if "enum" in _schema(t) or "const" in _schema(t)]
_TEXTS = [t for t in _STRINGS if t not in _CHOICES]
_FLAGS = [t for t, v in _ALL if isinstance(v, bool)]
_MAPPINGS = [t for t, v in _ALL if isinstance(v, dict)]
_DELETABLE = [t for t, _ in _ALL if t and isinstance(t[-1], str) and _required(t)]

_NUMERIC_BAD: list[Any] = [
    "abc", [1.0], {"a": 1.0}, None, True, False,
    float("nan"), float("inf"), float("-inf"), 1e300,
]
_STRING_BAD: list[Any] = [1.5, 7, ["a"], {"a": "b"}, True, None, 1e300]
_FLAG_BAD: list[Any] = [1, 0, "yes", None, ["true"], float("nan")]


def test_property_node_sets_cover_the_document():
    assert ("robot", "links", 0, "mass_kg") in _NUMERIC
    assert ("observers", "dob", "kd_rad_s", 1) in _NUMERIC
    assert ("simulation", "scenarios", 0, "faults", 1, "joint") in _NUMERIC
    assert ("detector", "threshold", "kind") in _STRINGS
    assert _FLAGS == [("checks", "require_isolation")]
    assert {t[-1] for t in _CHOICES} == {"plane", "law", "kind", "formulation", "lyapunov", "solver",
                                         "controller", "uncertified_trajectory", "delay_measured_from"}
    assert {t[-1] for t in _TEXTS} == {"name", "description"}
    assert () in _MAPPINGS
    assert ("simulation", "scenarios", 0, "faults", 1, "kind") in _DELETABLE
    assert ("controller", "gains", "pd") not in _DELETABLE
    assert ("controller", "mismatch") not in _DELETABLE
    assert ("description",) not in _DELETABLE
    assert ("friction",) in _DELETABLE
    assert ("controller", "mismatch", "friction") not in _DELETABLE
    assert len(_NUMERIC) > 100


def test_every_number_field_has_a_finite_upper_bound():
    for tokens in _NUMERIC:
        field = _schema(tokens)
        if field["type"] == "integer":
            continue
        assert field["type"] == "number", _dotted(tokens)
        upper = field.get("maximum", field.get("exclusiveMaximum"))
        assert upper is not None and upper <= 1e11, _dotted(tokens)
        assert not _within(field, 1e300), _dotted(tokens)


def test_base_document_passes_check_after_yaml_dump(tmp_path):
    path = _write(tmp_path / "spec.yaml", _BASE)
    rc, out, err = _run_check(["check", str(path)])
    assert (rc, err) == (0, "")
    assert out.startswith("paper-2dof: valid (")


@st.composite
def _mutations(draw: st.DrawFn) -> tuple[str, tuple[Token, ...], Any]:
    op = draw(st.sampled_from(["numeric", "choice", "text", "flag", "add", "delete"]))
    if op == "numeric":
        return op, draw(st.sampled_from(_NUMERIC)), draw(st.sampled_from(_NUMERIC_BAD))
    if op == "choice":
        return op, draw(st.sampled_from(_CHOICES)), draw(st.sampled_from(_STRING_BAD + ["bogus"]))
    if op == "text":
        return op, draw(st.sampled_from(_TEXTS)), draw(st.sampled_from(_STRING_BAD))
    if op == "flag":
        return op, draw(st.sampled_from(_FLAGS)), draw(st.sampled_from(_FLAG_BAD))
    if op == "add":
        return op, draw(st.sampled_from(_MAPPINGS)), draw(st.sampled_from([1, "x", None, [1]]))
    return op, draw(st.sampled_from(_DELETABLE)), None


def _mutated(mutation: tuple[str, tuple[Token, ...], Any]) -> tuple[dict[str, Any], str]:
    """The base document with ``mutation`` applied, and the dotted path it touches."""
    op, tokens, value = mutation
    doc = _base()
    if op == "add":
        _get(doc, tokens)["zz_unknown"] = value
        return doc, _dotted(tokens + ("zz_unknown",))
    if op == "delete":
        _delete(doc, tokens)
    else:
        _set(doc, tokens, value)
    return doc, _dotted(tokens)


_PROPERTY = settings(
    max_examples=150,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.too_slow],
)


@_PROPERTY
@given(_mutations())
def test_property_any_invalid_mutation_is_reported_at_its_path(mutation):
    op, tokens, value = mutation
    doc, path = _mutated(mutation)
    with tempfile.TemporaryDirectory() as tmp:
        spec_path = _write(Path(tmp) / "spec.yaml", doc)
        rc, out, err = _run_check(["check", str(spec_path)])
    assert rc == 2, (op, path, value, out)
    assert f"\n  - {path}: got " in err, (op, path, value, err)
    if op == "delete":
        assert f"\n  - {path}: got <missing>; expected " in err
    assert "Traceback" not in out + err
    assert out == ""


@st.composite
def _negative_leaf(draw: st.DrawFn) -> tuple[tuple[Token, ...], float | int]:
    tokens = draw(st.sampled_from(_NUMERIC))
    if _schema(tokens)["type"] == "integer":
        return tokens, draw(st.integers(min_value=-10**6, max_value=-1))
    value = draw(
        st.one_of(
            st.floats(min_value=-1e6, max_value=-1e-6, allow_nan=False),
            st.sampled_from([-0.25, -0.5, -1.0, -100.0, -100.5]),
        )
    )
    return tokens, value


@_PROPERTY
@given(_negative_leaf())
def test_property_negative_number_is_accepted_exactly_within_bounds(case):
    tokens, value = case
    doc = _base()
    _set(doc, tokens, value)
    path = _dotted(tokens)
    with tempfile.TemporaryDirectory() as tmp:
        spec_path = _write(Path(tmp) / "spec.yaml", doc)
        rc, out, err = _run_check(["check", str(spec_path)])
    assert rc in (0, 2)
    assert "Traceback" not in out + err
    field = _schema(tokens)
    accepted = _within(field, value)
    # Breakpoints must also increase; inside its own bounds a breakpoint may
    # still be refused, and then only for that reason.
    relational = "breakpoints" in path
    if relational and accepted and rc == 2:
        assert "strictly increasing" in err, (path, value, err)
        return
    # A reference trajectory must also stay where the gains are certified.
    if path.startswith("simulation.trajectory.") and accepted and rc == 2:
        joint = ".".join(path.split(".")[:3])
        assert f"\n  - {joint}: got " in err and "uncertified_trajectory" in err, (path, value, err)
        return
    assert rc == (0 if accepted else 2), (path, value, err)
    if rc == 2:
        assert f"\n  - {path}: got {value!r}; expected " in err, (path, value, err)
    else:
        assert err == ""
        spec = spec_from_mapping(doc)
        assert math.isclose(_get(spec.to_mapping(), tokens), value)


# ------------------------------------------------------------------ 7. JSON Schema
_VALIDATOR = jsonschema.Draft202012Validator(_SCHEMA)
_FULL = jsonschema.Draft202012Validator({**_SCHEMA, "$ref": "#/$defs/DesignSpec"})


def _schema_paths(validator: jsonschema.Draft202012Validator, doc: Any) -> set[str]:
    """Where the schema finds errors (with those of each variant tried by ``oneOf``)."""
    found: set[str] = set()
    errors = list(validator.iter_errors(doc))
    while errors:
        e = errors.pop()
        found.add(_dotted(tuple(e.absolute_path)) or "<top level>")
        errors += e.context or []
    return found


def test_cli_schema_prints_a_valid_json_schema(capsys):
    assert main(["schema"]) == 0
    out, err = capsys.readouterr()
    assert err == ""
    printed = json.loads(out)
    assert printed == _SCHEMA
    jsonschema.Draft202012Validator.check_schema(printed)
    assert printed["$schema"] == "https://json-schema.org/draft/2020-12/schema"


def test_published_schema_file_is_current():
    """``docs/spec.schema.json`` is what ``loadwatch schema`` prints (regenerate it with that)."""
    path = Path(__file__).resolve().parents[2] / "docs" / "spec.schema.json"
    assert json.loads(path.read_text()) == _SCHEMA


@pytest.mark.parametrize("name", [PAPER, VERTICAL, THREE_LINK, PANDA, UR5])
def test_schema_validates_every_builtin_example_file(name):
    if name in (PANDA, UR5) and not HAVE_ROBOTS:
        pytest.skip("example-robot-data (the [robots] extra) is not installed")
    document = parse_yaml(example_text(name), name)
    assert list(_VALIDATOR.iter_errors(document)) == []
    # ... and the resolved document (extends applied) against the complete form.
    assert list(_FULL.iter_errors(load_spec(example=name).to_mapping())) == []
    assert ("extends" in document) == (name == VERTICAL)


def test_schema_carries_units_docs_and_defaults():
    link = _DEFS["LinkSpec"]["properties"]
    assert link["mass_kg"]["x-unit"] == "kg"
    assert link["mass_kg"]["exclusiveMinimum"] == 0 and link["mass_kg"]["maximum"] == 1e4
    assert link["inertia_kg_m2"]["description"] == "About the centre of mass, z [kg m^2]"
    assert _DEFS["LinkSpec"]["additionalProperties"] is False
    assert _DEFS["LinkSpec"]["description"].startswith("One rigid link of the planar arm")
    assert _DEFS["GravitySpec"]["properties"]["g_m_s2"]["default"] == 9.81
    assert _DEFS["GravitySpec"]["properties"]["plane"]["enum"] == ["horizontal", "vertical"]
    kd = _DEFS["DOBSpec"]["properties"]["kd_rad_s"]
    assert kd["type"] == "array" and kd["minItems"] == 1 and kd["items"]["exclusiveMinimum"] == 0
    force = _DEFS["CollisionFault"]["properties"]["force_N"]
    assert force["minItems"] == 2 and force["maxItems"] == 3
    urdf = _DEFS["UrdfRobotSpec"]["properties"]
    assert urdf["kind"]["const"] == "urdf" and urdf["gravity_m_s2"]["minItems"] == 3
    assert _DEFS["RobotSpec"]["properties"]["kind"]["default"] == "planar"
    threshold = _DEFS["DetectorSpec"]["properties"]["threshold"]
    assert threshold["discriminator"]["propertyName"] == "kind"
    assert _DEFS["StepFault"]["properties"]["kind"]["const"] == "step"


def test_schema_of_a_file_that_extends_another(tmp_path):
    child = {"extends": PAPER, "name": "child", "checks": {"max_false_alarms": 3},
             "detector": {"threshold": {"kind": "constant", "tau_Lmax_Nm": [30.0, 20.0]}}}
    assert list(_VALIDATOR.iter_errors(child)) == []
    _write(tmp_path / "child.yaml", child)
    assert load_spec(tmp_path / "child.yaml").checks.max_false_alarms == 3
    # What the loader refuses in an override, the schema refuses at the same place.
    bad = {"extends": PAPER, "robot": {"gravity": {"plane": "sideways"}}}
    # (``robot`` itself too: the URDF variant of the robot's oneOf wants its own fields.)
    assert _schema_paths(_VALIDATOR, bad) == {"robot", "robot.gravity.plane"}
    # A list replaces the parent's list: its entries must be complete.
    short = {"extends": PAPER, "simulation": {"scenarios": [{"name": "only"}]}}
    assert _schema_paths(_VALIDATOR, short) == {"simulation.scenarios[0]"}
    # A variant names its kind; without one it would replace the parent's wholesale.
    kindless = {"extends": PAPER, "detector": {"threshold": {"tau_Lmax_Nm": [1.0, 1.0]}}}
    assert "detector.threshold" in _schema_paths(_VALIDATOR, kindless)
    assert list(_VALIDATOR.iter_errors({"extends": " "}))


@_PROPERTY
@given(_mutations())
def test_property_schema_refuses_what_check_refuses_at_the_same_path(mutation):
    """Two routes to the same verdict: the validating models and the published schema.

    JSON has no NaN, and YAML's ``.nan`` compares false with every bound, so a
    schema cannot refuse it: ``loadwatch check`` does (tested above).
    """
    op, tokens, value = mutation
    if isinstance(value, float) and math.isnan(value):
        return
    doc, path = _mutated(mutation)
    if op in ("add", "delete"):
        # An unknown key or a missing one is reported at its mapping.
        path = path.rpartition(".")[0] if "." in path else ""
    with pytest.raises(SpecError):
        spec_from_mapping(doc)
    found = _schema_paths(_VALIDATOR, doc)
    assert (path or "<top level>") in found, (op, path, value, found)


def test_a_structural_problem_does_not_hide_the_cross_section_problems():
    """A wrong type in one section used to stop the model before the rules
    across sections: now they run on every section that validates alone, and
    only the rules that need the broken section are left out."""
    base = load_spec(example="paper-2dof").to_mapping()
    doc = copy.deepcopy(base)
    doc["controller"]["sample_time_s"] = "fast"  # structural, in controller
    doc["observers"]["dob"]["kd_rad_s"] = [25.0]  # per joint: robot and observers are fine
    doc["simulation"]["loads"]["nominal_Nm"] = [1.0, 2.0, 3.0]  # per joint as well
    with pytest.raises(SpecError) as info:
        spec_from_mapping(doc)
    paths = [p.path for p in info.value.problems]
    assert paths == ["controller.sample_time_s", "observers.dob.kd_rad_s",
                     "simulation.loads.nominal_Nm"], paths
    # A rule that needs the broken section is not guessed at: with the robot
    # broken, nothing is known of the number of joints.
    doc = copy.deepcopy(base)
    doc["robot"]["links"][0]["mass_kg"] = "heavy"
    doc["observers"]["dob"]["kd_rad_s"] = [25.0]
    doc["simulation"]["plant_step_s"] = 0.0003  # timing needs controller and simulation only
    with pytest.raises(SpecError) as info:
        spec_from_mapping(doc)
    paths = [p.path for p in info.value.problems]
    assert paths == ["robot.links[0].mass_kg", "simulation.plant_step_s"], paths


# --------------------------------------------------- trajectories outside the certified range
def _faster(doc: dict[str, Any], joint: int, speed: float) -> dict[str, Any]:
    """``doc`` with joint ``joint``'s first constant-speed phase at ``speed`` rad/s."""
    phases = doc["simulation"]["trajectory"]["joints"][joint]["phases"]
    for p in phases:
        if abs(p["to_rad_s"]) == 1.0:
            p["to_rad_s"] = math.copysign(speed, p["to_rad_s"])
    return doc


def test_a_trajectory_faster_than_the_scheduled_range_is_refused():
    """The last speed breakpoint of joint 1 is 1.5 rad/s: a 1.8 rad/s reference leaves every cell."""
    problems = _problems(_faster(_base(), 0, 1.8))
    found = [p for p in problems if p.path == "simulation.trajectory.joints[0]"]
    assert found, problems
    assert "peak speed 1.8 rad/s" in found[0].received
    assert "scheduling.speed[0] = 1.5 rad/s" in found[0].expected
    assert "uncertified_trajectory: warning" in found[0].expected


def test_an_acceleration_over_the_certified_bound_is_refused():
    doc = _base()
    doc["scheduling"]["max_acceleration_rad_s2"] = [1.0, 2.0]  # the reference peaks at pi/2
    problems = _problems(doc)
    found = [p for p in problems if p.path == "simulation.trajectory.joints[0]"]
    assert found and "peak acceleration 1.571 rad/s^2" in found[0].received


def test_the_flag_downgrades_the_finding_to_a_warning_that_check_prints(tmp_path):
    doc = _faster(_base(), 0, 1.8)
    doc["scheduling"]["uncertified_trajectory"] = "warning"
    spec = spec_from_mapping(doc)
    # 1.8 rad/s reached over the 1 s phase also accelerates at pi 1.8 / 2 = 2.83 > 2 rad/s^2.
    warnings = spec_warnings(spec)
    assert [w.path for w in warnings] == ["simulation.trajectory.joints[0]"] * 2
    assert "peak acceleration 2.827 rad/s^2" in warnings[1].received
    rc, out, _ = _run_check(["check", str(_write(tmp_path / "fast.yaml", doc))])
    assert rc == 0
    assert "warning: simulation.trajectory.joints[0]: 'peak speed 1.8 rad/s'" in out
    assert "runs uncertified" in out


def test_configuration_outside_the_breakpoints_is_refused():
    doc = _base()
    # Joint 2's cells cover only [-pi/4, pi/4]; its reference sweeps far wider.
    doc["scheduling"]["configuration"][0]["breakpoints_rad"] = [-0.785398163397, 0.0, 0.785398163397]
    found = [p for p in _problems(doc) if p.path == "simulation.trajectory.joints[1]"]
    assert found and "configuration breakpoints of joint 2" in found[0].expected


@settings(max_examples=60, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(st.tuples(st.floats(0.05, 3.0), st.floats(-2.0, 2.0)), min_size=1, max_size=6),
       st.floats(-3.0, 3.0), st.floats(0.5, 12.0))
def test_trajectory_extent_matches_the_sampled_trajectory(phases, q0, duration):
    """Closed form of :func:`trajectory_extent` against the trajectory sampled at 0.1 ms.

    The samples bracket each peak: the closed form is never below them, and
    above them by at most what the grid can miss -- the nearest sample is
    within half a step of the peak, where a raised cosine of period ``T``
    has fallen by at most ``1 - cos(pi dt / (2 T))``.
    """
    joint = JointTrajectorySpec.model_validate(
        {"q0_rad": q0, "phases": [{"duration_s": d, "to_rad_s": v} for d, v in phases]})
    ext = trajectory_extent(joint, duration)
    traj = PhaseTrajectory([JointProfile(q0, tuple(Phase(d, v) for d, v in phases))])
    t = np.linspace(0.0, duration, int(duration / 1e-4) + 1)
    q, qd, qdd = (a[:, 0] for a in traj.evaluate(t))
    dt = float(t[1] - t[0])
    shortest = min(d for d, _ in phases)
    # Sampling misses a position peak by at most (step)^2 x curvature: 1e-8 x a few.
    assert ext["q_min_rad"] == pytest.approx(q.min(), abs=1e-6)
    assert ext["q_max_rad"] == pytest.approx(q.max(), abs=1e-6)
    # A speed peak ends a raised-cosine phase: within half a step of it the speed
    # has moved by at most |dv|/2 (1 - cos(pi dt / (2 T))), |dv| <= 2 x the peak.
    sampled_speed = float(np.abs(qd).max())
    assert sampled_speed <= ext["max_speed_rad_s"] + 1e-12
    missed_speed = ext["max_speed_rad_s"] * (1.0 - np.cos(np.pi * dt / (2.0 * shortest)))
    assert ext["max_speed_rad_s"] - sampled_speed <= missed_speed + 1e-12
    sampled = float(np.abs(qdd).max())
    assert sampled <= ext["max_acceleration_rad_s2"] + 1e-9
    missed = ext["max_acceleration_rad_s2"] * (1.0 - np.cos(np.pi * dt / (2.0 * shortest)))
    assert ext["max_acceleration_rad_s2"] - sampled <= missed + 1e-9
