"""URDF robots: the model from adam-robotics against numeric Pinocchio and against closed forms.

References: Pinocchio's CRBA / RNEA / frame Jacobian on the URDF as shipped
(fingers at their locked positions), the closed-form planar model of
``paper-2dof`` for a planar arm written as a URDF, and the Christoffel
symbols of the URDF's own mass matrix as a second route to ``C q'``.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path

import casadi as ca
import numpy as np
import pytest
import yaml
from robot_data import needs_robots

from design.cli import main
from design.errors import SpecError, UsageError
from design.model.arm import (
    ArmModel,
    model_parameters,
    parameter_vector,
    plant_parameter_names,
    true_parameters,
    with_parameter_vector,
)
from design.spec import load_spec, spec_from_mapping
from design.synthesis.lpv import build_lpv_data


def planar_urdf(links: Sequence[dict[str, float]], name: str = "planar") -> str:
    """A planar arm of revolute joints about z, link i along its x axis.

    Each link is ``{length_m, com_m, mass_kg, inertia_kg_m2}`` as in a
    ``robot.kind: planar`` spec; the inertia about x and y equals the one
    about z (they do no work in the plane, and the tensor stays physical).
    The tool frame ``tool`` sits at the end of the last link.
    """
    parts = [f'<robot name="{name}">', '<link name="base"/>']
    parent, offset = "base", 0.0
    for i, lk in enumerate(links, start=1):
        izz = lk["inertia_kg_m2"]
        parts += [
            f'<link name="link{i}"><inertial><origin xyz="{lk["com_m"]!r} 0 0" rpy="0 0 0"/>'
            f'<mass value="{lk["mass_kg"]!r}"/>'
            f'<inertia ixx="{izz!r}" ixy="0" ixz="0" iyy="{izz!r}" iyz="0" izz="{izz!r}"/>'
            "</inertial></link>",
            f'<joint name="joint{i}" type="revolute"><parent link="{parent}"/><child link="link{i}"/>'
            f'<origin xyz="{offset!r} 0 0" rpy="0 0 0"/><axis xyz="0 0 1"/>'
            '<limit lower="-3.14159" upper="3.14159" effort="100" velocity="5"/></joint>',
        ]
        parent, offset = f"link{i}", lk["length_m"]
    parts += ['<link name="tool"/>',
              f'<joint name="tool_joint" type="fixed"><parent link="{parent}"/><child link="tool"/>'
              f'<origin xyz="{offset!r} 0 0" rpy="0 0 0"/></joint>', "</robot>"]
    return "\n".join(parts)


PANDA = {
    "kind": "urdf", "urdf": "example-robot-data:panda",
    "joints": [f"panda_joint{i}" for i in range(1, 8)],
    # Fingers locked apart (not at 0) so that locking a prismatic joint is checked too.
    "locked_joints": [{"joint": "panda_finger_joint1", "position": 0.02},
                      {"joint": "panda_finger_joint2", "position": 0.035}],
    "gravity_m_s2": [0.0, 0.0, -9.81], "tool_frame": "panda_hand_tcp",
}
UR5 = {
    "kind": "urdf", "urdf": "example-robot-data:ur5",
    "joints": ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint",
               "wrist_2_joint", "wrist_3_joint"],
    "gravity_m_s2": [0.0, 0.0, -9.81], "tool_frame": "tool0",
}


def _spec_mapping(robot: dict, n: int) -> dict:
    """paper-2dof's spec around another robot: per-joint lists repeated to ``n`` joints."""
    m = load_spec(example="paper-2dof").to_mapping()
    m.pop("scheduling"), m.pop("lmi"), m.pop("campaign")

    def widen(values: list) -> list:
        return [values[i % len(values)] for i in range(n)]

    m["robot"] = robot
    m["friction"]["joints"] = widen(m["friction"]["joints"])
    for g in m["controller"]["gains"].values():
        for k in g:
            g[k] = widen(g[k])
    m["observers"]["dob"]["kd_rad_s"] = widen(m["observers"]["dob"]["kd_rad_s"])
    for k in ("enter_rad_s", "exit_rad_s"):
        m["observers"]["band"][k] = widen(m["observers"]["band"][k])
    m["detector"]["threshold"]["tau_Lmax_Nm"] = widen(m["detector"]["threshold"]["tau_Lmax_Nm"])
    for k in ("nominal_Nm", "noise_std_Nm"):
        m["simulation"]["loads"][k] = widen(m["simulation"]["loads"][k])
    m["simulation"]["trajectory"]["joints"] = widen(m["simulation"]["trajectory"]["joints"])
    for sc in m["simulation"]["scenarios"]:
        for f in sc["faults"]:
            if f["kind"] == "collision":
                f["force_N"] = [*f["force_N"], 0.0][:3]
    return m


def _spec_with_robot(robot: dict, n: int, spec_dir: Path | None = None):
    return spec_from_mapping(_spec_mapping(robot, n), spec_dir=spec_dir)


def _pinocchio(robot: dict):
    pin = pytest.importorskip("pinocchio")
    from design.spec.urdf import example_robot_path

    model = pin.buildModelFromUrdf(str(example_robot_path(robot["urdf"].split(":", 1)[1])))
    model.gravity.linear = np.array(robot["gravity_m_s2"])
    return pin, model, model.createData()


@needs_robots
@pytest.mark.parametrize("robot", [PANDA, UR5], ids=["panda", "ur5"])
def test_urdf_terms_match_pinocchio_at_100_random_states(robot):
    pin, pmodel, pdata = _pinocchio(robot)
    n = len(robot["joints"])
    model = ArmModel(true_parameters(_spec_with_robot(robot, n)))
    f = ca.Function("terms", [model.q, model.qd],
                    [model.H, model.c, model.g, model.J, model.c_transposed])
    index = [pmodel.getJointId(name) for name in robot["joints"]]
    assert index == list(range(1, n + 1))  # actuated joints first in Pinocchio's order
    locked = np.array([lk["position"] for lk in robot.get("locked_joints", [])])
    frame = pmodel.getFrameId(robot["tool_frame"])
    rng = np.random.default_rng(20261215)
    worst = dict(H=0.0, c=0.0, g=0.0, J=0.0, c_T=0.0)
    for _ in range(100):
        q, qd = rng.uniform(-np.pi, np.pi, n), rng.uniform(-2.0, 2.0, n)
        qf, vf = np.concatenate([q, locked]), np.concatenate([qd, np.zeros(locked.size)])
        H_ref = pin.crba(pmodel, pdata, qf)
        H_ref = np.triu(H_ref) + np.triu(H_ref, 1).T
        g_ref = pin.computeGeneralizedGravity(pmodel, pdata, qf)
        c_ref = pin.rnea(pmodel, pdata, qf, vf, np.zeros(pmodel.nv)) - g_ref
        pin.computeJointJacobians(pmodel, pdata, qf)
        pin.updateFramePlacements(pmodel, pdata)
        J_ref = pin.getFrameJacobian(pmodel, pdata, frame, pin.LOCAL_WORLD_ALIGNED)[:3]
        # The momentum observer's C^T q' (kinetic-energy gradient) against
        # Pinocchio's Coriolis matrix (locked joints at rest).
        c_t_ref = pin.computeCoriolisMatrix(pmodel, pdata, qf, vf).T @ vf
        H, c, g, J, c_t = (np.array(v) for v in f(q, qd))
        for key, got, ref in (("H", H, H_ref[:n, :n]), ("c", c.ravel(), c_ref[:n]),
                              ("g", g.ravel(), g_ref[:n]), ("J", J, J_ref[:, :n]),
                              ("c_T", c_t.ravel(), c_t_ref[:n])):
            worst[key] = max(worst[key], float(np.abs(got - ref).max() / max(1.0, np.abs(ref).max())))
    assert max(worst.values()) <= 1e-12, worst


@needs_robots
@pytest.mark.parametrize("robot", [PANDA, UR5], ids=["panda", "ur5"])
def test_plant_accelerations_match_pinocchio_aba_at_100_random_states(robot):
    """The plant's articulated-body recursion (design.model.recursion) against Pinocchio's ABA.

    Pinocchio's model is reduced to the actuated joints (fingers locked where
    the spec locks them), its link masses and rotational inertias scaled as
    the parametric plant scales them, with the spec's armature; the plant is
    the parametric model, its scales set through the parameter vector.
    """
    pin = pytest.importorskip("pinocchio")
    from design.spec.urdf import example_robot_path

    n = len(robot["joints"])
    # The scales written into the URDF, link by link, before Pinocchio merges
    # the fixed links: a merged body's parallel-axis terms belong to the masses.
    root = ET.parse(example_robot_path(robot["urdf"].split(":", 1)[1])).getroot()
    for inertial in root.iter("inertial"):
        mass = inertial.find("mass")
        mass.set("value", repr(0.9 * float(mass.get("value"))))
        tensor = inertial.find("inertia")
        for key in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz"):
            tensor.set(key, repr(1.3 * float(tensor.get(key, "0"))))
    pmodel = pin.buildModelFromXML(ET.tostring(root, encoding="unicode"))
    pmodel.gravity.linear = np.array(robot["gravity_m_s2"])
    armature = [0.1 + 0.05 * i for i in range(n)]
    spec = _spec_with_robot({**robot, "armature_kg_m2": armature}, n)
    truth = true_parameters(spec)
    names = plant_parameter_names(truth)
    vector = parameter_vector(truth)
    vector[names.index("mass_scale")], vector[names.index("inertia_scale")] = 0.9, 1.3
    plant = ArmModel.parametric(truth)
    accelerations = plant.accelerations_fun()
    # The mass matrix at the same scales, written into the URDF (numeric
    # scales) and combined from the two descriptions (symbolic ones).
    scaled = ArmModel(with_parameter_vector(truth, vector))
    inertia_numeric = ca.Function("H", [scaled.q], [scaled.H])
    inertia_symbolic = ca.Function("H", [plant.q, plant.parameter_input], [plant.H])
    locked = [pmodel.getJointId(lk["joint"]) for lk in robot.get("locked_joints", [])]
    reference = pin.neutral(pmodel)
    for lk, jid in zip(robot.get("locked_joints", []), locked, strict=True):
        reference[pmodel.joints[jid].idx_q] = lk["position"]
    reduced = pin.buildReducedModel(pmodel, locked, reference) if locked else pmodel
    reduced.armature = np.array(armature)
    data = reduced.createData()
    assert [reduced.names[k] for k in range(1, n + 1)] == robot["joints"]
    rng = np.random.default_rng(20261224)
    worst = 0.0
    for _ in range(100):
        q, qd, t = rng.uniform(-np.pi, np.pi, n), rng.uniform(-2.0, 2.0, n), rng.uniform(-50.0, 50.0, n)
        ref = pin.aba(reduced, data, q, qd, t)
        got = np.array(accelerations(q, qd, t, vector)).ravel()
        H_ref = pin.crba(reduced, data, q)
        H_ref = np.triu(H_ref) + np.triu(H_ref, 1).T
        worst = max(worst, float(np.abs(got - ref).max() / max(1.0, np.abs(ref).max())),
                    *(float(np.abs(np.array(H) - H_ref).max() / np.abs(H_ref).max())
                      for H in (inertia_numeric(q), inertia_symbolic(q, vector))))
    assert worst <= 1e-12, worst


@needs_robots
def test_coriolis_matrix_from_christoffel_symbols_of_the_urdf_mass_matrix():
    """Second route: ``C(q, q') q'`` from H's Christoffel symbols equals RNEA's bias less gravity."""
    model = ArmModel(true_parameters(_spec_with_robot(UR5, 6)))
    f = ca.Function("c", [model.q, model.qd], [model.C, model.c, model.H])
    Hdot = ca.Function("Hdot", [model.q, model.qd], [ca.jtimes(model.H, model.q, model.qd)])
    rng = np.random.default_rng(7)
    for _ in range(5):
        q, qd = rng.uniform(-np.pi, np.pi, 6), rng.uniform(-2.0, 2.0, 6)
        C, c, H = (np.array(v) for v in f(q, qd))
        np.testing.assert_allclose(C @ qd, c.ravel(), rtol=0, atol=1e-12 * max(1.0, np.abs(c).max()))
        N = np.array(Hdot(q, qd)) - 2 * C  # skew-symmetric (Spong et al. 2006, property 7.3)
        np.testing.assert_allclose(N, -N.T, rtol=0, atol=1e-12)


def _planar_urdf_spec(example: str, tmp_path: Path):
    spec = load_spec(example=example)
    m = spec.to_mapping()
    (tmp_path / "arm.urdf").write_text(planar_urdf(m["robot"]["links"]))
    grav = spec.robot.gravity
    m["robot"] = {"kind": "urdf", "urdf": "arm.urdf", "joints": ["joint1", "joint2"],
                  "gravity_m_s2": [0.0, -grav.g_m_s2 if grav.plane == "vertical" else 0.0, 0.0],
                  "tool_frame": "tool"}
    for sc in m["simulation"]["scenarios"]:
        for f in sc["faults"]:
            if f["kind"] == "collision":
                f["force_N"] = [*f["force_N"], 0.0]
    return spec, spec_from_mapping(m, spec_dir=tmp_path)


def test_an_axis_that_is_not_a_unit_vector_turns_the_joint_as_its_direction(tmp_path):
    """``axis xyz="0 0 2"`` is the direction z (URDF: "should be normalized"), as Pinocchio
    reads it: the reduced document carries the unit axis, so the controller's model (adam)
    and the plant's recursion agree with the arm whose axes are written as units."""
    spec, unit = _planar_urdf_spec("paper-2dof-vertical-mass", tmp_path)
    m = unit.to_mapping()
    text = (tmp_path / "arm.urdf").read_text()
    (tmp_path / "arm2.urdf").write_text(text.replace('<axis xyz="0 0 1"/>', '<axis xyz="0 0 2"/>'))
    assert (tmp_path / "arm2.urdf").read_text().count('<axis xyz="0 0 2"/>') == 2
    m["robot"] = {**m["robot"], "urdf": "arm2.urdf"}
    m["robot"].pop("document", None)
    scaled = spec_from_mapping(m, spec_dir=tmp_path)
    a, b = ArmModel(true_parameters(unit)), ArmModel(true_parameters(scaled))
    fa, fb = (ca.Function("f", [x.q, x.qd], [x.H, x.h, x.accelerations(x.q, x.qd, ca.DM([4.0, -2.0]))])
              for x in (a, b))
    rng = np.random.default_rng(11)
    for _ in range(20):
        q, qd = rng.uniform(-np.pi, np.pi, 2), rng.uniform(-2.0, 2.0, 2)
        for x, y in zip(fa(q, qd), fb(q, qd), strict=True):
            np.testing.assert_allclose(np.array(y), np.array(x), rtol=0, atol=1e-12)


def test_the_recursion_refuses_an_actuated_joint_that_is_not_revolute():
    """A body handed over without the spec's checks: the joint is named, nothing is built."""
    from design.model.recursion import moving_bodies
    from design.model.urdf import UrdfBody

    link = {"length_m": 0.5, "com_m": 0.25, "mass_kg": 1.0, "inertia_kg_m2": 0.02}
    text = planar_urdf([link, link]).replace(
        '<joint name="joint2" type="revolute">', '<joint name="joint2" type="prismatic">')
    with pytest.raises(ValueError, match="joint 'joint2': type 'prismatic'.*expected revolute"):
        moving_bodies(UrdfBody(text, ("joint1", "joint2"), (0.0, -9.81, 0.0), "tool"))


@pytest.mark.parametrize("example", ["paper-2dof", "paper-2dof-vertical-mass"])
def test_planar_arm_written_as_urdf_gives_the_closed_form_model(example, tmp_path):
    """H, h, g, J, the controller's terms and one plant sample, true and mismatched, to 1e-12."""
    closed, urdf = _planar_urdf_spec(example, tmp_path)
    rng = np.random.default_rng(3)
    for params in (true_parameters, model_parameters):
        a, b = ArmModel(params(closed)), ArmModel(params(urdf))
        ta, tb = a.controller_terms_fun(), b.controller_terms_fun()
        for _ in range(50):
            q, qd = rng.uniform(-np.pi, np.pi, 2), rng.uniform(-2.0, 2.0, 2)
            for x, y in zip(ta(q, qd), tb(q, qd), strict=True):
                np.testing.assert_allclose(np.array(y), np.array(x), rtol=0,
                                           atol=1e-12 * max(1.0, np.abs(np.array(x)).max()))
            np.testing.assert_allclose(np.array(b.jacobian_fun()(q))[:2], np.array(a.jacobian_fun()(q)),
                                       rtol=0, atol=1e-12)
            assert np.abs(np.array(b.jacobian_fun()(q))[2]).max() == 0.0  # no motion out of the plane
    # The parametric plant (a campaign's draws): scales 0.9 / 1.1 against links scaled by hand.
    step_a = ArmModel.parametric(true_parameters(closed)).plant_sample_fun(1e-3, 4)
    step_b = ArmModel.parametric(true_parameters(urdf)).plant_sample_fun(1e-3, 4)
    pa, pb = true_parameters(closed), true_parameters(urdf)
    assert plant_parameter_names(pb)[:2] == ("mass_scale", "inertia_scale")
    drawn_a = parameter_vector(dataclasses.replace(pa, mass_kg=pa.mass_kg * 0.9,
                                                   inertia_kg_m2=pa.inertia_kg_m2 * 1.1))
    drawn_b = parameter_vector(with_parameter_vector(pb, np.concatenate(
        [[0.9, 1.1], parameter_vector(pb)[2:]])))
    x = np.concatenate([rng.uniform(-1, 1, 4), 1e-5 * rng.uniform(-1, 1, 2)])
    tau, tl = np.array([20.0, -5.0]), np.array([3.0, 1.0])
    xa, _ = step_a(x, tau, tl, [10.0, -4.0], drawn_a)
    xb, _ = step_b(x, tau, tl, [10.0, -4.0, 7.0], drawn_b)  # f_z does no work in the plane
    np.testing.assert_allclose(np.array(xb), np.array(xa), rtol=0, atol=1e-12)


def test_the_spec_carries_the_urdf_document(tmp_path):
    """The hash covers the URDF's text; a worker rebuilds the spec from its mapping alone."""
    closed, urdf = _planar_urdf_spec("paper-2dof", tmp_path)
    again = spec_from_mapping(json.loads(json.dumps(urdf.to_mapping())))  # no folder, no file
    assert again == urdf and again.sha256 == urdf.sha256
    assert closed.sha256 == load_spec(example="paper-2dof").sha256  # planar specs keep their hash
    heavier = (tmp_path / "arm.urdf").read_text().replace('<mass value="5.0"/>', '<mass value="5.5"/>', 1)
    (tmp_path / "arm.urdf").write_text(heavier)
    m = urdf.to_mapping()
    del m["robot"]["document"]
    changed = spec_from_mapping(m, spec_dir=tmp_path)
    assert changed.robot.document == heavier and changed.sha256 != urdf.sha256


@needs_robots
def test_a_spatial_arm_is_refused_by_the_cellwise_synthesis_with_a_reason():
    with pytest.raises(UsageError, match="planar chains"):
        build_lpv_data(_spec_with_robot(UR5, 6))


def _write_spec(tmp_path: Path, robot: dict, urdf_text: str | None, n: int = 2) -> Path:
    if urdf_text is not None:
        (tmp_path / "robot.urdf").write_text(urdf_text)
    doc = _spec_mapping(robot, n)
    path = tmp_path / "spec.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return path


GOOD_LINKS = [{"length_m": 1.0, "com_m": 0.5, "mass_kg": 5.0, "inertia_kg_m2": 1.0}] * 2
ROBOT = {"kind": "urdf", "urdf": "robot.urdf", "joints": ["joint1", "joint2"],
         "gravity_m_s2": [0.0, 0.0, -9.81], "tool_frame": "tool"}


def _bad(text: str, *pairs: tuple[str, str]) -> str:
    for old, new in pairs:
        assert old in text
        text = text.replace(old, new, 1)
    return text


BAD_URDFS = {
    "missing file": (dict(ROBOT, urdf="nowhere.urdf"), None, "robot.urdf", "an existing URDF file"),
    "unknown joint": (dict(ROBOT, joints=["joint1", "elbow"]), planar_urdf(GOOD_LINKS),
                      "robot.joints[1]", "'elbow'"),
    "prismatic actuated": (ROBOT, _bad(planar_urdf(GOOD_LINKS), ('name="joint2" type="revolute"',
                                                                 'name="joint2" type="prismatic"')),
                           "robot.joints[1]", "joint2 (prismatic)"),
    "zero inertia": (ROBOT, _bad(planar_urdf(GOOD_LINKS), ('ixx="1.0" ixy="0" ixz="0" iyy="1.0" iyz="0" izz="1.0"',
                                                           'ixx="0" ixy="0" ixz="0" iyy="0" iyz="0" izz="0"')),
                     "robot.urdf: link link1", "positive-definite inertia"),
    "indefinite inertia": (ROBOT, _bad(planar_urdf(GOOD_LINKS), ('ixy="0" ixz="0" iyy="1.0"', 'ixy="3" ixz="0" iyy="1.0"')),
                           "robot.urdf: link link1", "positive-definite inertia"),
    "not a chain": (dict(ROBOT, joints=["joint2", "joint1"]), planar_urdf(GOOD_LINKS),
                    "robot.joints[1]", "serial chain"),
    "joint left free": (dict(ROBOT, joints=["joint1"]), planar_urdf(GOOD_LINKS), "robot.locked_joints",
                        "joint2 is neither"),
    "unknown tool": (dict(ROBOT, tool_frame="gripper"), planar_urdf(GOOD_LINKS), "robot.tool_frame",
                     "a link of the URDF"),
    "entity": (ROBOT, '<!DOCTYPE r [<!ENTITY a "aaaa">]>' + planar_urdf(GOOD_LINKS), "robot.urdf",
               "without a document type declaration"),
}


@pytest.mark.parametrize("case", list(BAD_URDFS), ids=list(BAD_URDFS))
def test_bad_urdfs_are_refused_with_exit_2_naming_the_joint_or_link(case, tmp_path, capsys):
    robot, text, path, words = BAD_URDFS[case]
    n = len(robot["joints"])
    spec = _write_spec(tmp_path, robot, text, n)
    assert main(["check", str(spec)]) == 2
    err = capsys.readouterr().err
    assert path in err and words in err, err
    assert "Traceback" not in err
    with pytest.raises(SpecError):
        load_spec(spec)


def test_a_collision_force_has_three_entries_for_a_urdf_robot(tmp_path):
    closed, urdf = _planar_urdf_spec("paper-2dof", tmp_path)
    m = copy.deepcopy(urdf.to_mapping())
    scen = next(i for i, s in enumerate(m["simulation"]["scenarios"])
                if any(f["kind"] == "collision" for f in s["faults"]))
    fault = next(i for i, f in enumerate(m["simulation"]["scenarios"][scen]["faults"])
                 if f["kind"] == "collision")
    m["simulation"]["scenarios"][scen]["faults"][fault]["force_N"] = [30.0, 0.0]
    with pytest.raises(SpecError) as info:
        spec_from_mapping(m)
    assert f"simulation.scenarios[{scen}].faults[{fault}].force_N" in str(info.value)
    assert "3 entries" in str(info.value)


@needs_robots
def test_a_contact_point_on_link_4_enters_through_its_own_jacobian():
    """J_c of a point on panda_link4 against Pinocchio's frame Jacobian shifted to the point."""
    from design.assembly.scenarios import build_scenario

    pin, pmodel, pdata = _pinocchio(PANDA)
    spec = load_spec(example="panda")
    sites = spec.contact_sites
    assert sites[0] == ("panda_hand_tcp", (0.0, 0.0, 0.0))
    assert sites[1] == ("panda_link4", (0.08, 0.0, 0.0)) and spec.force_entries == 6
    model = ArmModel(true_parameters(spec))
    jac = ca.Function("J", [model.q], [model.J])
    frame = pmodel.getFrameId("panda_link4")
    tool = pmodel.getFrameId("panda_hand_tcp")
    locked = np.array([0.02, 0.02])
    rng = np.random.default_rng(4)
    worst = 0.0
    for _ in range(50):
        q = rng.uniform(-np.pi, np.pi, 7)
        qf = np.concatenate([q, locked])
        pin.computeJointJacobians(pmodel, pdata, qf)
        pin.updateFramePlacements(pmodel, pdata)
        place = pdata.oMf[frame]
        offset = place.rotation @ np.array([0.08, 0.0, 0.0])
        J6 = pin.getFrameJacobian(pmodel, pdata, frame, pin.LOCAL_WORLD_ALIGNED)
        # Velocity of a point rigidly attached at `offset` from the frame origin: v + w x r.
        J_point = J6[:3] - np.cross(offset, J6[3:].T).T
        J_tool = pin.getFrameJacobian(pmodel, pdata, tool, pin.LOCAL_WORLD_ALIGNED)[:3]
        J = np.array(jac(q))
        ref = np.vstack([J_tool[:, :7], J_point[:, :7]])
        worst = max(worst, float(np.abs(J - ref).max()))
        assert np.all(J[3:, 4:] == 0.0)  # joints past link 4 do not move it
    assert worst <= 1e-12
    # The scenario's force signal puts the link-4 push in the second site's entries.
    scenario = next(s for s in spec.simulation.scenarios if s.name == "collision-link4")
    force = build_scenario(spec, scenario).signals()["force"]
    assert force.shape[1] == 6 and np.all(force[:, :3] == 0.0)
    assert np.allclose(force[:, 3:].max(axis=0), [0.0, 42.4, 42.4])


@needs_robots
def test_a_contact_link_is_checked_against_the_urdf(tmp_path):
    m = load_spec(example="panda").to_mapping()
    fault = m["simulation"]["scenarios"][3]["faults"][0]
    fault["link"] = "panda_link44"
    with pytest.raises(SpecError) as info:
        spec_from_mapping(m)
    problem = next(p for p in info.value.problems if p.path.endswith(".link"))
    assert problem.path == "simulation.scenarios[3].faults[0].link"
    assert "panda_link4" in problem.expected or "a link of the URDF" in problem.expected
    planar = load_spec(example="paper-2dof").to_mapping()
    scen = next(s for s in planar["simulation"]["scenarios"] if s["name"] == "collision")
    scen["faults"][0]["link"] = "link2"
    with pytest.raises(SpecError, match="no contact point for a planar arm"):
        spec_from_mapping(planar)
