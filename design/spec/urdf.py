"""The robot description of a ``robot.kind: urdf`` spec: reading, checking and reducing a URDF.

A URDF names links (with their mass, centre of mass and inertia tensor) and
joints (parent, child, origin, axis, type).  What the workbench needs of it is
a serial chain of revolute joints -- the actuated joints, in order from the
base -- with everything else rigid: joints that are not actuated are *locked*
at a position the spec gives (fingers, a tool changer) and become fixed
joints.  :func:`reduce_urdf` checks the document against the spec's joint
lists and returns the reduced description, a URDF holding only links,
inertials and joints (no meshes, no visuals), that
:mod:`design.model.urdf` hands to the rigid-body library.  Every problem is
returned at once, each naming the joint or link and what was expected.

Only the standard library's XML parser is used: entity expansion is refused
(no document type declarations), and the document's size is capped.
"""

from __future__ import annotations

import importlib.metadata
import math
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = [
    "EXAMPLE_ROBOTS",
    "MAX_URDF_BYTES",
    "ReducedUrdf",
    "UrdfProblem",
    "UrdfSourceError",
    "example_robot_path",
    "read_urdf_source",
    "reduce_urdf",
    "rotation_rpy",
]

MAX_URDF_BYTES = 8 * 1024 * 1024
EXAMPLE_PREFIX = "example-robot-data:"
# Named robots of the `example-robot-data` distribution (the `[robots]` extra).
EXAMPLE_ROBOTS = {
    "panda": "panda_description/urdf/panda.urdf",
    "ur5": "ur_description/urdf/ur5_robot.urdf",
}
_MOVABLE = ("revolute", "continuous", "prismatic")
_JOINT_TYPES = (*_MOVABLE, "fixed", "floating", "planar")


@dataclass(frozen=True)
class UrdfProblem:
    """One problem of a URDF: ``path`` relative to the robot section."""

    path: str
    received: object
    expected: str


class UrdfSourceError(Exception):
    """The URDF named by the spec cannot be read (carries one :class:`UrdfProblem`)."""

    def __init__(self, problem: UrdfProblem) -> None:
        super().__init__(problem.expected)
        self.problem = problem


def example_robot_path(name: str) -> Path:
    """The URDF file of a named robot of ``example-robot-data``.

    Raises
    ------
    UrdfSourceError
        If the name is unknown or the distribution is not installed.
    """
    if name not in EXAMPLE_ROBOTS:
        raise UrdfSourceError(UrdfProblem(
            "urdf", EXAMPLE_PREFIX + name,
            "a robot of example-robot-data: " + ", ".join(EXAMPLE_PREFIX + k for k in EXAMPLE_ROBOTS)))
    try:
        dist = importlib.metadata.distribution("example-robot-data")
    except importlib.metadata.PackageNotFoundError:
        raise UrdfSourceError(UrdfProblem(
            "urdf", EXAMPLE_PREFIX + name,
            "the example-robot-data package, which ships this URDF: pip install 'loadwatch[robots]'",
        )) from None
    path = Path(str(dist.locate_file(
        f"cmeel.prefix/share/example-robot-data/robots/{EXAMPLE_ROBOTS[name]}")))
    if not path.is_file():
        raise UrdfSourceError(UrdfProblem(
            "urdf", EXAMPLE_PREFIX + name,
            f"example-robot-data with {EXAMPLE_ROBOTS[name]} (the installed version lacks it)"))
    return path


def read_urdf_source(source: str, spec_dir: Path | None) -> str:
    """The text of the URDF ``source`` names: ``example-robot-data:NAME`` or a file path.

    A relative path is taken from the spec's folder (``spec_dir``; the current
    folder for a spec given as a mapping).

    Raises
    ------
    UrdfSourceError
        If the file is missing, unreadable, too large or not UTF-8.
    """
    if source.startswith(EXAMPLE_PREFIX):
        path = example_robot_path(source[len(EXAMPLE_PREFIX):])
    else:
        path = Path(source)
        if not path.is_absolute() and spec_dir is not None:
            path = spec_dir / path
    if not path.is_file():
        raise UrdfSourceError(UrdfProblem(
            "urdf", source, "an existing URDF file (relative paths are taken from the spec's folder)"))
    size = path.stat().st_size
    if size > MAX_URDF_BYTES:
        raise UrdfSourceError(UrdfProblem("urdf", source, f"a URDF of at most {MAX_URDF_BYTES} bytes "
                                          f"(the file has {size})"))
    try:
        return path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise UrdfSourceError(UrdfProblem("urdf", source, f"a readable UTF-8 file ({exc})")) from None


# ------------------------------------------------------------------- parsing
@dataclass(frozen=True)
class _Joint:
    name: str
    type: str
    parent: str
    child: str
    xyz: np.ndarray
    rpy: np.ndarray
    axis: np.ndarray
    element: ET.Element


def _floats(text: str | None, count: int, default: Sequence[float]) -> np.ndarray | None:
    if text is None:
        return np.array(default, dtype=float)
    try:
        values = np.array([float(t) for t in text.split()], dtype=float)
    except ValueError:
        return None
    if values.size != count or not np.all(np.isfinite(values)):
        return None
    return values


def _origin(element: ET.Element) -> tuple[np.ndarray | None, np.ndarray | None]:
    origin = element.find("origin")
    if origin is None:
        return np.zeros(3), np.zeros(3)
    return _floats(origin.get("xyz"), 3, (0, 0, 0)), _floats(origin.get("rpy"), 3, (0, 0, 0))


def rotation_rpy(rpy: np.ndarray) -> np.ndarray:
    """URDF's fixed-axis roll-pitch-yaw: ``R = Rz(yaw) Ry(pitch) Rx(roll)``."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array([
        [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
        [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
        [-sp, cp * sr, cp * cr],
    ])


def _rpy_of(R: np.ndarray) -> np.ndarray:
    """Roll-pitch-yaw of a rotation matrix (the inverse of :func:`rotation_rpy`)."""
    pitch = math.atan2(-R[2, 0], math.hypot(R[0, 0], R[1, 0]))
    if math.hypot(R[0, 0], R[1, 0]) < 1e-12:  # gimbal lock: put the whole turn in roll
        return np.array([math.atan2(-R[1, 2], R[1, 1]), pitch, 0.0])
    return np.array([math.atan2(R[2, 1], R[2, 2]), pitch, math.atan2(R[1, 0], R[0, 0])])


def _axis_rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    k = axis / np.linalg.norm(axis)
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * (K @ K)


@dataclass(frozen=True)
class ReducedUrdf:
    """The URDF reduced to what the dynamics need, and what the checks found out.

    Attributes
    ----------
    text:
        A URDF document of links (inertials only) and joints; locked joints
        are fixed at their positions.
    joints:
        The actuated joints, base outwards.
    root_link:
        The link with no parent.
    links:
        Every link of the reduced document (where contact forces may act).
    """

    text: str
    joints: tuple[str, ...]
    root_link: str
    links: tuple[str, ...] = ()  # every link of the reduced document


def _parse(text: str) -> ET.Element:
    if "<!DOCTYPE" in text or "<!ENTITY" in text:
        raise ValueError("a URDF without a document type declaration (entities are not expanded)")
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise ValueError(f"well-formed XML ({exc})") from None
    if root.tag != "robot":
        raise ValueError(f"a <robot> document (the root element is <{root.tag}>)")
    return root


def _inertial_problems(link: ET.Element, out: list[UrdfProblem]) -> float:
    """Check one link's inertial; return its mass (0 for a massless frame)."""
    name = link.get("name", "")
    inertial = link.find("inertial")
    path = f"urdf: link {name}"
    if inertial is None:
        return 0.0
    mass_el, inertia_el = inertial.find("mass"), inertial.find("inertia")
    try:
        mass = float(mass_el.get("value", "nan")) if mass_el is not None else math.nan
    except ValueError:
        mass = math.nan
    keys = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")
    try:
        vals = [float(inertia_el.get(k, "0")) for k in keys] if inertia_el is not None else [0.0] * 6
    except ValueError:
        vals = [math.nan] * 6
    xyz, rpy = _origin(inertial)
    if not math.isfinite(mass) or mass < 0 or not all(math.isfinite(v) for v in vals) or xyz is None or rpy is None:
        out.append(UrdfProblem(path, mass_el.get("value") if mass_el is not None else None,
                               "a finite mass >= 0 kg, a finite inertia tensor and origin"))
        return 0.0
    ixx, ixy, ixz, iyy, iyz, izz = vals
    tensor = np.array([[ixx, ixy, ixz], [ixy, iyy, iyz], [ixz, iyz, izz]])
    if mass == 0.0 and not np.any(tensor):
        return 0.0  # a massless frame (a tool centre point, a flange)
    eig = np.linalg.eigvalsh(tensor)
    if mass <= 0.0 or eig.min() <= 1e-12 * max(1.0, eig.max()):
        out.append(UrdfProblem(
            path, f"mass {mass:g} kg, principal inertias {', '.join(f'{e:.3g}' for e in eig)} kg m^2",
            "a positive mass and a positive-definite inertia tensor (or none of either: a massless frame)"))
        return 0.0
    # Principal moments of a physical body obey the triangle inequality.
    if eig[0] + eig[1] < eig[2] * (1 - 1e-9):
        out.append(UrdfProblem(
            path, f"principal inertias {', '.join(f'{e:.4g}' for e in eig)} kg m^2",
            "principal moments of a physical body: each at most the sum of the other two"))
    return mass


def reduce_urdf(text: str, joints: Sequence[str], locked: Mapping[str, float],
                tool_frame: str) -> tuple[ReducedUrdf | None, list[UrdfProblem]]:
    """Check ``text`` against the spec's joints and build the reduced description.

    Parameters
    ----------
    text:
        The URDF document.
    joints:
        Actuated joints, base outwards: each revolute or continuous, each the
        next one's ancestor.
    locked:
        Every other movable joint with its position (rad, or m for a prismatic joint).
    tool_frame:
        A link on the chain's last body (or beyond it, rigidly): where the
        end-effector force acts.

    Returns
    -------
    reduced, problems:
        ``reduced`` is ``None`` when there are problems.  In the reduced
        document each movable joint's axis is a unit vector.  Paths name the
        robot section's field (``joints[2]``, ``locked_joints.NAME``,
        ``tool_frame``) or ``urdf: link NAME`` / ``urdf: joint NAME``.
    """
    out: list[UrdfProblem] = []
    try:
        root = _parse(text)
    except ValueError as exc:
        return None, [UrdfProblem("urdf", "the document", str(exc))]
    links = {el.get("name"): el for el in root.findall("link")}
    parsed: dict[str, _Joint] = {}
    child_of: dict[str, str] = {}
    for el in root.findall("joint"):
        name, kind = el.get("name", ""), el.get("type", "")
        parent_el, child_el = el.find("parent"), el.find("child")
        parent = parent_el.get("link", "") if parent_el is not None else ""
        child = child_el.get("link", "") if child_el is not None else ""
        xyz, rpy = _origin(el)
        axis_el = el.find("axis")
        axis = _floats(axis_el.get("xyz") if axis_el is not None else None, 3, (1, 0, 0))
        path = f"urdf: joint {name}"
        if kind not in _JOINT_TYPES:
            out.append(UrdfProblem(path, kind, "a joint type of " + ", ".join(_JOINT_TYPES)))
            continue
        if parent not in links or child not in links:
            out.append(UrdfProblem(path, f"{parent} -> {child}", "a parent and a child link defined in the URDF"))
            continue
        if xyz is None or rpy is None or axis is None or (kind in _MOVABLE and np.linalg.norm(axis) < 1e-9):
            out.append(UrdfProblem(path, "origin/axis", "finite origin xyz, rpy and a non-zero axis"))
            continue
        if child in child_of:
            out.append(UrdfProblem(path, child, f"a tree: link {child} already has parent joint {child_of[child]}"))
            continue
        parsed[name] = _Joint(name, kind, parent, child, xyz, rpy, axis, el)
        child_of[child] = name
    roots = [name for name in links if name not in child_of]
    if len(roots) != 1:
        out.append(UrdfProblem("urdf", ", ".join(map(str, roots)) or "none",
                               "exactly one root link (a tree of links)"))
    masses = {str(name): _inertial_problems(el, out) for name, el in links.items()}

    for i, name in enumerate(joints):
        if name not in parsed:
            known = [n for n, j in parsed.items() if j.type in _MOVABLE]
            out.append(UrdfProblem(f"joints[{i}]", name, "a movable joint of the URDF: " + ", ".join(known)))
        elif parsed[name].type not in ("revolute", "continuous"):
            out.append(UrdfProblem(f"joints[{i}]", f"{name} ({parsed[name].type})",
                                   "a revolute or continuous joint (the observers model rotary joints)"))
    for name in locked:
        if name not in parsed or parsed[name].type not in _MOVABLE:
            out.append(UrdfProblem(f"locked_joints.{name}", name, "a movable joint of the URDF"))
        elif name in joints:
            out.append(UrdfProblem(f"locked_joints.{name}", name, "a joint that is not also actuated"))
    for name, j in parsed.items():
        if j.type in _MOVABLE and name not in joints and name not in locked:
            out.append(UrdfProblem("locked_joints", name,
                                   f"every movable joint that is not actuated, with its position: {name} "
                                   "is neither in robot.joints nor in robot.locked_joints"))
        if j.type in ("floating", "planar"):
            out.append(UrdfProblem(f"urdf: joint {name}", j.type, "a fixed-base arm (no floating or planar joint)"))
    if tool_frame not in links:
        out.append(UrdfProblem("tool_frame", tool_frame, "a link of the URDF"))
    if out:
        return None, out

    def ancestors(link: str) -> list[str]:
        """Joints from ``link`` up to the root."""
        chain = []
        while link in child_of:
            chain.append(child_of[link])
            link = parsed[child_of[link]].parent
        return chain

    for i in range(1, len(joints)):
        if joints[i - 1] not in ancestors(parsed[joints[i]].parent):
            out.append(UrdfProblem(f"joints[{i}]", joints[i],
                                   f"a joint beyond {joints[i - 1]} (the actuated joints form a serial "
                                   "chain, listed base outwards)"))
    if joints and joints[-1] not in ancestors(tool_frame):
        out.append(UrdfProblem("tool_frame", tool_frame, f"a link moved by the last joint, {joints[-1]}"))
    # A joint that moves no mass makes H singular.
    for i, name in enumerate(joints):
        moved = [link for link in links if name in ancestors(str(link))]
        if not any(masses[str(link)] > 0 for link in moved):
            out.append(UrdfProblem(f"joints[{i}]", name, "a joint that moves a body with mass and inertia"))
    if out:
        return None, out

    reduced = ET.Element("robot", {"name": root.get("name", "robot")})
    for name, el in links.items():
        link = ET.SubElement(reduced, "link", {"name": str(name)})
        inertial = el.find("inertial")
        if inertial is not None and masses[str(name)] > 0:
            link.append(_clean_inertial(inertial))
    for name, j in parsed.items():
        kind, xyz, rpy = j.type, j.xyz, j.rpy
        if name in locked:
            position = float(locked[name])
            R0 = rotation_rpy(rpy)
            if kind == "prismatic":
                xyz = xyz + R0 @ (j.axis / np.linalg.norm(j.axis)) * position
            else:
                rpy = _rpy_of(R0 @ _axis_rotation(j.axis, position))
            kind = "fixed"
        el = ET.SubElement(reduced, "joint", {"name": name, "type": kind})
        ET.SubElement(el, "parent", {"link": j.parent})
        ET.SubElement(el, "child", {"link": j.child})
        ET.SubElement(el, "origin", {"xyz": " ".join(repr(float(v)) for v in xyz),
                                     "rpy": " ".join(repr(float(v)) for v in rpy)})
        if kind != "fixed":
            # The axis is a direction (URDF: "should be normalized"); written as a
            # unit vector, as Pinocchio and urdfdom read it, so that every
            # library the reduced document reaches turns the joint alike.
            unit = j.axis / np.linalg.norm(j.axis)
            ET.SubElement(el, "axis", {"xyz": " ".join(repr(float(v)) for v in unit)})
            limit = j.element.find("limit")
            attrs = {k: limit.get(k) for k in ("lower", "upper", "effort", "velocity")
                     if limit is not None and limit.get(k) is not None}
            # urdf_parser_py wants a limit on revolute joints; effort/velocity are not used.
            attrs.setdefault("effort", "0")
            attrs.setdefault("velocity", "0")
            ET.SubElement(el, "limit", attrs)
    return ReducedUrdf(
        text=ET.tostring(reduced, encoding="unicode"),
        joints=tuple(joints),
        root_link=roots[0],
        links=tuple(str(link.get("name")) for link in reduced.iter("link")),
    ), []


def _clean_inertial(inertial: ET.Element) -> ET.Element:
    out = ET.Element("inertial")
    origin = inertial.find("origin")
    ET.SubElement(out, "origin", {"xyz": (origin.get("xyz") if origin is not None else None) or "0 0 0",
                                  "rpy": (origin.get("rpy") if origin is not None else None) or "0 0 0"})
    ET.SubElement(out, "mass", {"value": inertial.find("mass").get("value")})  # type: ignore[union-attr]
    inertia = inertial.find("inertia")
    ET.SubElement(out, "inertia", {k: (inertia.get(k) if inertia is not None else None) or "0"
                                   for k in ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")})
    return out
