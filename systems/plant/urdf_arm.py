"""A rigid URDF (a vendor's arm) turned into the project's flexible-joint arm (DESIGN §10).

``flexible_arm_from_urdf`` reads a rigid URDF (revolute joints, links with inertias; meshes
may be missing: every ``<visual>``/``<collision>`` is dropped, the plant needs no geometry),
and rewrites it:

- the base (the URDF's root link) is welded to the world at ``base_pose`` (xyz + rpy; the
  pose of the URDF's own ``world`` frame if it has one);
- the joints not selected (every joint that is neither fixed nor controlled) become fixed
  joints at their ``locked_positions`` (rad, or m for a prismatic joint; default 0);
- each selected revolute/continuous joint j (number i = 1..n in the order selected) becomes
  the chain of ``arm_plant``: actuated revolute ``motor_i`` (the joint's origin, axis and
  position/velocity limits; damping D_m,i; a transmission with ``drake:rotor_inertia`` Im_i
  and ``drake:gear_ratio`` n_i, so Drake adds n_i² Im_i to φ_i), the massless body
  ``rotor_i``, revolute ``spring_i`` (identity origin, same axis, damping d_n,i; the
  ``RevoluteSpring`` k_i is added by ``add_arm_plant``), then the joint's original child
  link. So q_i = φ_i + δ_i is the rigid joint's angle, and the links' mass matrix is the
  rigid URDF's (``tests/test_urdf_arm.py`` proves M_flex = Tᵀ M T + diag(J_m, 0)).

The URDF ``effort`` limit of a selected joint is its link-side torque limit (unless
``torque_limit`` overrides it): it is returned (``FlexibleArm.torque_limit``, also in
``params.torque_limit``) so that the diagram saturates the command at it and logs what the
plant receives, and it is written as the ``motor_i`` effort (Drake clamps actuation to it,
which then never binds after the diagram's saturation).

``FlexibleArm.rigid_urdf`` is the same cleaned rigid arm (base welded, other joints locked, no
geometry), from which ``rigid_body_model`` computes M(q), C(q, q')q', G(q) and the §3 model.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np
from pydrake.common.eigen_geometry import AngleAxis
from pydrake.math import RigidTransform, RollPitchYaw

from .arm_plant import TRANSMISSION, add_arm_plant, read_user_urdf
from ..errors import UserInputError
from .parameters import PER_JOINT_FIELDS, ArmParameters

DRAKE_NS = "http://drake.mit.edu"
REVOLUTE = ("revolute", "continuous")
#: per-joint values that must be > 0 (the others must be >= 0)
POSITIVE_FIELDS = ("Im", "n", "k")
#: per-joint values that may be omitted (default 0)
OPTIONAL_FIELDS = ("Dm", "Dr", "DmC", "DrC", "dn")


@dataclass(frozen=True)
class UrdfJoint:
    """One joint of the rigid URDF, as read."""

    name: str
    type: str
    parent: str
    child: str
    xyz: tuple[float, float, float]
    rpy: tuple[float, float, float]
    axis: tuple[float, float, float]
    lower: float
    upper: float
    effort: float      # inf: no effort limit given
    velocity: float    # inf: none given


#: slack on the URDF's position limits: a position exactly at a limit is within it
LIMIT_TOLERANCE = 1e-9


def outside_limits(lower, upper, value):
    """Whether ``value`` (a number or an array) lies outside [lower, upper] by more than
    LIMIT_TOLERANCE."""
    value = np.asarray(value, dtype=float)
    return (value < lower - LIMIT_TOLERANCE) | (value > upper + LIMIT_TOLERANCE)


@dataclass(frozen=True)
class FlexibleArm:
    """The converted arm: flexible URDF text, its parameters and what the diagram needs.

    ``joints[i]`` is the rigid URDF's joint that became ``motor_{i+1}`` / ``spring_{i+1}``;
    ``links[i]`` its child link. ``params`` carries the per-joint values, the torque limits
    and the friction settings; its link fields (``link_length`` …) only describe the URDF
    (distance to the next joint, centre-of-mass distance from the axis, inertia about the
    axis through the centre of mass, mass of the body moved) and define no model: models come
    from ``rigid_body_model.RigidBodyModel(arm)``.
    """

    urdf: str
    rigid_urdf: str
    joints: tuple[str, ...]
    links: tuple[str, ...]
    params: ArmParameters
    torque_limit: np.ndarray
    position_lower: np.ndarray
    position_upper: np.ndarray
    velocity_limit: np.ndarray     # per joint [rad/s]; inf: none given
    base_pose: tuple[float, ...]
    source: str = field(default="<text>")

    @property
    def num_joints(self) -> int:
        return len(self.joints)


# --- reading ------------------------------------------------------------------------------

def _read_source(source) -> tuple[str, str]:
    """(text, name for messages) from a path or from URDF text."""
    if isinstance(source, Path) or (isinstance(source, str) and not source.lstrip().startswith("<")):
        return read_user_urdf(str(source)), str(source)
    if not isinstance(source, str):
        raise UserInputError(f"plant.urdf: expected a file path or URDF text, got {type(source).__name__}")
    return source, "<text>"


def _floats(text: str | None, count: int, default: float, what: str, where: str) -> tuple[float, ...]:
    if text is None:
        return (default,) * count
    try:
        values = tuple(float(v) for v in text.split())
    except ValueError:
        values = ()
    if len(values) != count or not all(math.isfinite(v) for v in values):
        raise UserInputError(f"{where}: {what} = {text!r} is not {count} finite numbers")
    return values


def _parse(text: str, name: str) -> ET.Element:
    try:
        root = ET.fromstring(text)
    except ET.ParseError as err:
        raise UserInputError(f"plant.urdf = {name!r}: not a URDF (XML error: {err})") from None
    if root.tag != "robot":
        raise UserInputError(f"plant.urdf = {name!r}: not a URDF (root element <{root.tag}>, expected <robot>)")
    return root


def _joint(element: ET.Element, name: str) -> UrdfJoint:
    jname = element.get("name")
    where = f"plant.urdf = {name!r}, joint {jname!r}"
    parent, child = element.find("parent"), element.find("child")
    if jname is None or parent is None or child is None or parent.get("link") is None or child.get("link") is None:
        raise UserInputError(f"plant.urdf = {name!r}: joint {jname!r} needs a name, <parent link=…> and <child link=…>")
    origin = element.find("origin")
    axis = element.find("axis")
    limit = element.find("limit")
    xyz = _floats(origin.get("xyz") if origin is not None else None, 3, 0.0, "origin xyz", where)
    rpy = _floats(origin.get("rpy") if origin is not None else None, 3, 0.0, "origin rpy", where)
    ax = _floats(axis.get("xyz") if axis is not None else None, 3, 0.0, "axis", where) if axis is not None \
        else (1.0, 0.0, 0.0)
    lim = {}
    for key, default in (("lower", -math.inf), ("upper", math.inf), ("effort", math.inf), ("velocity", math.inf)):
        raw = limit.get(key) if limit is not None else None
        lim[key] = default if raw is None else _floats(raw, 1, 0.0, f"limit {key}", where)[0]
    jtype = element.get("type", "")
    if jtype == "continuous":
        lim["lower"], lim["upper"] = -math.inf, math.inf
    for key, unit in (("effort", "N m"), ("velocity", "rad/s")):  # URDF: 0 means "not given"
        if lim[key] < 0:   # was taken as its magnitude without a word
            raise UserInputError(f"{where}: limit {key} = {lim[key]:g} must be > 0 [{unit}] (0 or none: no limit)")
        if lim[key] == 0:
            lim[key] = math.inf
    return UrdfJoint(jname, jtype, parent.get("link"), child.get("link"), xyz, rpy, ax,
                     lim["lower"], lim["upper"], lim["effort"], lim["velocity"])


def _mass(link: ET.Element | None) -> float:
    if link is None:
        return 0.0
    m = link.find("inertial/mass")
    try:
        return float(m.get("value")) if m is not None else 0.0
    except (TypeError, ValueError):
        return math.nan


def _check_inertial(link: ET.Element, where: str) -> None:
    """Mass >= 0 and a rotational inertia Drake accepts (principal moments >= 0, triangle inequality)."""
    from pydrake.multibody.tree import RotationalInertia

    inertial = link.find("inertial")
    if inertial is None:
        return
    m = _mass(link)
    if not (math.isfinite(m) and m >= 0):
        raise UserInputError(f"{where}: mass {m} must be a finite number >= 0 [kg]")
    it = inertial.find("inertia")
    if it is None:
        return
    try:
        g = {k: float(it.get(k, 0.0)) for k in ("ixx", "iyy", "izz", "ixy", "ixz", "iyz")}
    except ValueError:
        raise UserInputError(f"{where}: <inertia> values must be numbers [kg m²]") from None
    I = RotationalInertia(g["ixx"], g["iyy"], g["izz"], g["ixy"], g["ixz"], g["iyz"])
    if not all(math.isfinite(v) for v in g.values()) or not I.CouldBePhysicallyValid():
        raise UserInputError(f"{where}: inertia (ixx iyy izz ixy ixz iyz) = {list(g.values())} is not physically "
                             f"valid; its principal moments must be >= 0 and each at most the sum of the others")


def _fmt(x: float) -> str:
    return repr(float(x))


def _fmt3(v) -> str:
    return " ".join(_fmt(x) for x in v)


def _compose(xyz, rpy, joint_type: str, axis, position: float):
    """Origin (xyz, rpy) of a joint welded at ``position``: X_PF · X_FM(position)."""
    X_PF = RigidTransform(RollPitchYaw(*rpy), np.asarray(xyz, dtype=float))
    a = np.asarray(axis, dtype=float)
    a = a / np.linalg.norm(a)
    if joint_type in REVOLUTE:
        X_FM = RigidTransform(AngleAxis(position, a), np.zeros(3))
    else:  # prismatic
        X_FM = RigidTransform(position * a)
    X = X_PF @ X_FM
    return X.translation(), RollPitchYaw(X.rotation()).vector()


def _per_joint(values: Mapping, nj: int, joints: Sequence[str]) -> dict[str, tuple[float, ...]]:
    out = {}
    unknown = sorted(set(values) - set(PER_JOINT_FIELDS))
    if unknown:
        raise UserInputError(f"per-joint values: unknown key(s) {', '.join(unknown)}; allowed: "
                             f"{', '.join(PER_JOINT_FIELDS)}")
    for key in PER_JOINT_FIELDS:
        if key not in values:
            if key in OPTIONAL_FIELDS:
                out[key] = (0.0,) * nj
                continue
            raise UserInputError(f"plant.{key} is missing: the {nj} controlled joints need it "
                                 f"(a scalar or {nj} values)")
        v = np.atleast_1d(np.asarray(values[key], dtype=float)).ravel()
        if v.size == 1:
            v = np.full(nj, v[0])
        if v.size != nj:
            raise UserInputError(f"plant.{key} has {v.size} values; the arm has {nj} controlled joints "
                                 f"({', '.join(joints)}): give {nj} values or a scalar")
        if key in POSITIVE_FIELDS and not np.all(v > 0) or not np.all(np.isfinite(v)):
            raise UserInputError(f"plant.{key} = {v.tolist()}: every value must be finite and > 0")
        if key not in POSITIVE_FIELDS and not np.all(v >= 0):
            raise UserInputError(f"plant.{key} = {v.tolist()}: every value must be >= 0")
        out[key] = tuple(float(x) for x in v)
    return out


# --- the conversion -----------------------------------------------------------------------

_MOTOR = """  <link name="rotor_{i}"/>
  <joint name="motor_{i}" type="{type}">
    <parent link="{parent}"/>
    <child link="rotor_{i}"/>
    <origin xyz="{xyz}" rpy="{rpy}"/>
    <axis xyz="{axis}"/>
{limit}    <dynamics damping="{Dm}"/>
  </joint>
  <joint name="spring_{i}" type="continuous">
    <parent link="rotor_{i}"/>
    <child link="{child}"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="{axis}"/>
    <dynamics damping="{dn}"/>
  </joint>
"""


def flexible_arm_from_urdf(source, per_joint: Mapping, *, joints: Sequence[str] | None = None,
                           locked_positions: Mapping[str, float] | None = None,
                           base_pose: Sequence[float] | None = None,
                           torque_limit=None, friction: bool = True, coulomb_velocity: float = 0.01,
                           gravity: bool = True, gravity_vector=(0.0, 0.0, -9.81)) -> FlexibleArm:
    """Convert a rigid URDF (file path or text) into the flexible-joint arm of DESIGN §10.

    ``per_joint``: ``Im n Dm Dr DmC DrC k dn`` (link side, units of ``ArmParameters``), each a
    scalar or one value per controlled joint; ``Im n k`` are required (> 0), the dampings and
    Coulomb levels default to 0. ``joints``: the joints to control, in the order that numbers
    them (default: every revolute/continuous joint in tree order, depth first from the base).
    ``locked_positions``: {joint name: position} for joints not controlled (default 0).
    ``base_pose``: (x, y, z [m], roll, pitch, yaw [rad]) of the base in the world (default 0).
    ``torque_limit``: scalar or per joint [N m], overriding the URDF effort limits (None: the
    URDF's, inf where it gives none). ``gravity_vector`` [m/s², world]: the gravity when
    ``gravity`` is on. Every mistake is a one-line ``UserInputError``.
    """
    text, name = _read_source(source)
    robot = _parse(text, name)
    tag = f"plant.urdf = {name!r}"

    links = {el.get("name"): el for el in robot.findall("link")}
    if not links:
        raise UserInputError(f"{tag}: the URDF has no links (<link> elements); an arm needs a base link and the "
                             "links its revolute joints move")
    for ln, el in links.items():
        if ln != "world":   # Drake ignores the world link's <inertial>
            _check_inertial(el, f"{tag}, link {ln!r}")
    joint_list = [_joint(el, name) for el in robot.findall("joint")]
    by_name = {j.name: j for j in joint_list}
    if len(by_name) != len(joint_list):
        raise UserInputError(f"{tag}: two joints share a name")
    for j in joint_list:
        if j.type not in REVOLUTE + ("prismatic", "fixed", "floating", "planar"):
            raise UserInputError(f"{tag}: joint {j.name!r} has type {j.type!r}; allowed: revolute, continuous, "
                                 f"prismatic, fixed")
        if j.type in ("floating", "planar") and j.parent in {k.child for k in joint_list}:   # in the chain
            raise UserInputError(f"{tag}: joint {j.name!r} is {j.type}; the joints of the arm may be revolute, "
                                 f"continuous, prismatic or fixed")
        if j.type in ("floating", "planar"):
            raise UserInputError(f"{tag}: joint {j.name!r} is {j.type}; the arm needs a fixed base: make it a fixed "
                                 f"joint (the base is welded to the world at plant.base_pose)")
        for link in (j.parent, j.child):
            if link not in links and link != "world":
                raise UserInputError(f"{tag}: joint {j.name!r} refers to link {link!r}, which the URDF does not define")
        if j.type in REVOLUTE + ("prismatic",) and not np.linalg.norm(j.axis) > 0:
            raise UserInputError(f"{tag}: joint {j.name!r} has a zero axis")

    # Tree: every link has at most one parent joint, one root.
    parent_joint: dict[str, UrdfJoint] = {}
    for j in joint_list:
        if j.child in parent_joint:
            raise UserInputError(f"{tag}: link {j.child!r} is the child of two joints (a closed loop); "
                                 f"a URDF must be a tree")
        parent_joint[j.child] = j
    names = list(links) + (["world"] if any(j.parent == "world" for j in joint_list) else [])
    roots = [ln for ln in names if ln not in parent_joint]
    if "world" in roots:
        roots = ["world"]  # links left unconnected are reported below
    if not roots:
        raise UserInputError(f"{tag}: every link is the child of a joint (a closed loop); a URDF must be a tree")
    if len(roots) != 1:
        raise UserInputError(f"{tag}: links {', '.join(repr(r) for r in roots)} are not connected to one another; "
                             f"a URDF arm must be one tree (a separate link would float)")
    root = roots[0]
    children: dict[str, list[UrdfJoint]] = {}
    for j in joint_list:
        children.setdefault(j.parent, []).append(j)
    tree_order: list[UrdfJoint] = []   # depth first from the root, children in document order
    reached = {root}

    def walk(ln):
        for j in children.get(ln, []):
            tree_order.append(j)
            reached.add(j.child)
            walk(j.child)
    walk(root)
    unreached = [ln for ln in links if ln not in reached]
    if unreached:
        raise UserInputError(f"{tag}: links {', '.join(repr(r) for r in unreached)} are not connected to the base "
                             f"{root!r}; they would float")

    # Joints to control.
    movable = [j for j in tree_order if j.type in REVOLUTE]
    if joints is None:
        selected = movable
        if not selected:
            raise UserInputError(f"{tag}: no revolute or continuous joint to control")
    else:
        joints = [joints] if isinstance(joints, str) else list(joints)
        if not joints:
            raise UserInputError("plant.joints is empty; name at least one revolute joint of the URDF")
        selected = []
        for jn in joints:
            if jn not in by_name:
                raise UserInputError(f"plant.joints: no joint named {jn!r} in the URDF; its revolute joints are "
                                     f"{', '.join(j.name for j in movable) or 'none'}")
            if by_name[jn].type not in REVOLUTE:
                raise UserInputError(f"plant.joints: joint {jn!r} is {by_name[jn].type}, not revolute; controllable "
                                     f"joints are {', '.join(j.name for j in movable) or 'none'}")
            if by_name[jn] in selected:
                raise UserInputError(f"plant.joints: joint {jn!r} is named twice")
            selected.append(by_name[jn])
    nj = len(selected)
    selected_names = [j.name for j in selected]
    for reserved in [f"{k}_{i + 1}" for i in range(nj) for k in ("motor", "spring", "rotor")]:
        if reserved in by_name or reserved in links:
            raise UserInputError(f"{tag}: the URDF already uses the name {reserved!r}, which the flexible form "
                                 f"needs for its own joints (motor_i, spring_i, rotor_i); rename it")

    locked = dict(locked_positions or {})
    welded = [j for j in by_name.values() if j.type != "fixed" and j.name not in selected_names]   # the lockable
    for jn, value in locked.items():
        if jn not in by_name:
            raise UserInputError(f"plant.locked_positions: no joint named {jn!r} in the URDF; " + (
                f"the joints it can lock (not fixed, not in plant.joints) are {', '.join(j.name for j in welded)}"
                if welded else "every movable joint is controlled (plant.joints), so none is left to lock"))
        if jn in selected_names:
            raise UserInputError(f"plant.locked_positions: joint {jn!r} is controlled (plant.joints); only the "
                                 f"other joints can be locked")
        if by_name[jn].type == "fixed":
            raise UserInputError(f"plant.locked_positions: joint {jn!r} is fixed already")
        if not (isinstance(value, (int, float)) and math.isfinite(value)):
            raise UserInputError(f"plant.locked_positions.{jn} = {value!r}: must be a finite number (rad, or m)")
    # every joint welded (not fixed, not controlled) at its locked position, 0 by default: within its limits
    for j in welded:
        value = float(locked.get(j.name, 0.0))
        if outside_limits(j.lower, j.upper, value):
            given = "" if j.name in locked else " (the default; set plant.locked_positions for it)"
            raise UserInputError(f"plant.locked_positions.{j.name} = {value:.10g}{given}: beyond the joint's URDF "
                                 f"limits [{j.lower:.10g}, {j.upper:.10g}] (rad, or m)")

    pose = (0.0,) * 6 if base_pose is None else tuple(np.atleast_1d(np.asarray(base_pose, dtype=float)).ravel())
    if len(pose) != 6 or not all(math.isfinite(v) for v in pose):
        raise UserInputError(f"plant.base_pose = {list(pose)}: must be 6 finite numbers "
                             f"[x, y, z (m), roll, pitch, yaw (rad)]")

    values = _per_joint(per_joint, nj, selected_names)

    # Mass checks: the body each controlled joint moves (its child link and everything welded
    # to it, up to the next controlled joint) must have mass.
    selected_set = set(selected_names)

    def welded_mass(ln) -> float:
        m = _mass(links.get(ln))
        for j in children.get(ln, []):
            if j.name not in selected_set:
                m += welded_mass(j.child)
        return m

    for j in selected:
        if not welded_mass(j.child) > 0:
            raise UserInputError(f"{tag}: link {j.child!r} (moved by joint {j.name!r}) has zero mass and nothing "
                                 f"with mass is welded to it; every link on the controlled chain needs an "
                                 f"<inertial> with mass > 0")

    limits = np.array([j.effort for j in selected])
    if torque_limit is not None:
        t = np.atleast_1d(np.asarray(torque_limit, dtype=float)).ravel()
        t = np.full(nj, t[0]) if t.size == 1 else t
        if t.size != nj:
            raise UserInputError(f"plant.torque_limit has {t.size} values; the arm has {nj} controlled joints: "
                                 f"give {nj} values or a scalar")
        if not np.all(t > 0):
            raise UserInputError(f"plant.torque_limit = {t.tolist()}: every value must be > 0 [N m] (inf: none)")
        limits = t

    # --- write the rigid (cleaned) and the flexible URDF ----------------------------------
    def joint_xml(j: UrdfJoint, xyz, rpy, jtype=None) -> str:
        jtype = jtype or j.type
        lines = [f'  <joint name="{j.name}" type="{jtype}">', f'    <parent link="{j.parent}"/>',
                 f'    <child link="{j.child}"/>', f'    <origin xyz="{_fmt3(xyz)}" rpy="{_fmt3(rpy)}"/>']
        if jtype != "fixed":
            lines.append(f'    <axis xyz="{_fmt3(j.axis)}"/>')
            lines.append(_limit_xml(j, None))
        lines.append("  </joint>")
        return "\n".join(line for line in lines if line) + "\n"

    X_WB = RigidTransform(RollPitchYaw(*pose[3:]), np.asarray(pose[:3]))

    def origin(j: UrdfJoint):
        xyz, rpy = j.xyz, j.rpy
        if j.name in locked or (j.type != "fixed" and j.name not in selected_set):
            xyz, rpy = _compose(xyz, rpy, j.type, j.axis, float(locked.get(j.name, 0.0)))
        if j.parent == "world":
            X = X_WB @ RigidTransform(RollPitchYaw(*rpy), np.asarray(xyz, dtype=float))
            xyz, rpy = X.translation(), RollPitchYaw(X.rotation()).vector()
        return xyz, rpy

    head = ['<?xml version="1.0"?>', f'<robot name="{robot.get("name", "arm")}" xmlns:drake="{DRAKE_NS}">']
    link_xml = []
    for ln, el in links.items():
        if ln == "world":
            continue
        inertial = el.find("inertial")
        body = ET.tostring(inertial, encoding="unicode").strip() if inertial is not None else ""
        link_xml.append(f'  <link name="{ln}">\n    {body}\n  </link>\n' if body else f'  <link name="{ln}"/>\n')
    base = []
    if root != "world":
        base.append(f'  <joint name="base_weld" type="fixed"><parent link="world"/><child link="{root}"/>'
                    f'<origin xyz="{_fmt3(pose[:3])}" rpy="{_fmt3(pose[3:])}"/></joint>\n')
        if "base_weld" in by_name:
            raise UserInputError(f"{tag}: the URDF already uses the joint name 'base_weld'; rename it")
    rigid_joints, flex_joints = [], []
    for j in tree_order:
        xyz, rpy = origin(j)
        if j.name in selected_set:
            i = selected_names.index(j.name) + 1
            rigid_joints.append(joint_xml(j, xyz, rpy))
            flex_joints.append(_MOTOR.format(
                i=i, type=j.type, parent=j.parent, child=j.child, xyz=_fmt3(xyz), rpy=_fmt3(rpy),
                axis=_fmt3(j.axis), limit=_limit_xml(j, limits[i - 1]),
                Dm=_fmt(values["Dm"][i - 1]), dn=_fmt(values["dn"][i - 1]))
                + TRANSMISSION.format(i=i, Im=_fmt(values["Im"][i - 1]), n=_fmt(values["n"][i - 1])))
        else:
            fixed = joint_xml(j, xyz, rpy, "fixed")
            rigid_joints.append(fixed)
            flex_joints.append(fixed)
    rigid = "\n".join(head) + "\n" + "".join(link_xml) + "".join(base) + "".join(rigid_joints) + "</robot>\n"
    flex = "\n".join(head) + "\n" + "".join(link_xml) + "".join(base) + _ordered(flex_joints) \
        + "</robot>\n"

    geometry = [_describe(j, links, children, selected_set, welded_mass(j.child)) for j in selected]
    params = ArmParameters(**values, link_length=[g[0] for g in geometry], link_mass=[g[1] for g in geometry],
                           link_com=[g[2] for g in geometry], link_inertia=[g[3] for g in geometry],
                           friction=friction, coulomb_velocity=coulomb_velocity, gravity=gravity,
                           torque_limit=tuple(limits), gravity_vector=tuple(gravity_vector),
                           rigid_urdf=rigid, joint_names=tuple(selected_names))
    arm = FlexibleArm(urdf=flex, rigid_urdf=rigid, joints=tuple(selected_names),
                      links=tuple(j.child for j in selected), params=params, torque_limit=limits.copy(),
                      position_lower=np.array([j.lower for j in selected]),
                      position_upper=np.array([j.upper for j in selected]),
                      velocity_limit=np.array([j.velocity for j in selected]), base_pose=pose, source=name)
    _check_loads(arm, tag)
    return arm


def _limit_xml(j: UrdfJoint, effort: float | None) -> str:
    parts = []
    if j.type in ("revolute", "prismatic"):
        parts += [f'{key}="{_fmt(v)}"' for key, v in (("lower", j.lower), ("upper", j.upper)) if math.isfinite(v)]
    e = j.effort if effort is None else effort
    if math.isfinite(e):
        parts.append(f'effort="{_fmt(e)}"')
    if math.isfinite(j.velocity):
        parts.append(f'velocity="{_fmt(j.velocity)}"')
    return f'    <limit {" ".join(parts)}/>\n' if parts else ""


def _ordered(blocks: list[str]) -> str:
    """Joint blocks in tree order, with the motor_i transmissions moved to the end in order i."""
    joints_only, transmissions = [], {}
    for block in blocks:
        head, sep, tail = block.partition("  <transmission")
        joints_only.append(head)
        if sep:
            i = int(tail.split('"transmission_', 1)[1].split('"', 1)[0])
            transmissions[i] = sep + tail
    return "".join(joints_only) + "".join(transmissions[i] for i in sorted(transmissions))


def _describe(j: UrdfJoint, links, children, selected_set, moved_mass) -> tuple[float, float, float, float]:
    """(distance to the next controlled joint, mass moved, COM distance from the axis, inertia
    about the axis through the COM) of the child link of ``j``: descriptive only (FlexibleArm)."""
    el = links.get(j.child)
    a = np.asarray(j.axis, dtype=float) / np.linalg.norm(j.axis)
    com = np.zeros(3)
    inertia = 0.0
    inertial = el.find("inertial") if el is not None else None
    if inertial is not None:
        o = inertial.find("origin")
        com = np.asarray(_floats(o.get("xyz") if o is not None else None, 3, 0.0, "inertial origin", j.child))
        rpy = _floats(o.get("rpy") if o is not None else None, 3, 0.0, "inertial rpy", j.child)
        it = inertial.find("inertia")
        if it is not None:
            g = {k: float(it.get(k, 0.0)) for k in ("ixx", "iyy", "izz", "ixy", "ixz", "iyz")}
            I = np.array([[g["ixx"], g["ixy"], g["ixz"]], [g["ixy"], g["iyy"], g["iyz"]],
                          [g["ixz"], g["iyz"], g["izz"]]])
            R = RollPitchYaw(*rpy).ToRotationMatrix().matrix()
            inertia = float(a @ R @ I @ R.T @ a)
    r = com - (com @ a) * a
    nxt = [c for c in children.get(j.child, []) if c.name in selected_set]
    length = float(np.linalg.norm(nxt[0].xyz)) if nxt else 0.0
    return length, moved_mass, float(np.linalg.norm(r)), max(inertia, 0.0)


def _check_loads(arm: FlexibleArm, tag: str) -> None:
    """Parse both texts with Drake once, so that a URDF Drake rejects is a one-line error here."""
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import MultibodyPlant

    plant = MultibodyPlant(time_step=0.0)
    try:
        Parser(plant).AddModelsFromString(arm.rigid_urdf, "urdf")
        plant.Finalize()
    except RuntimeError as err:
        raise UserInputError(f"{tag}: not a URDF Drake can load ({str(err).splitlines()[0][:200]})") from None
    # The controlled joints must move some inertia about their axes (M(q) positive definite).
    context = plant.CreateDefaultContext()
    which = "a controlled joint"
    try:
        M = plant.CalcMassMatrix(context)
        values, vectors = np.linalg.eigh(M)
        ok = bool(np.all(values > 1e-12 * max(1.0, np.abs(M).max())))
        detail = "its mass matrix at q = 0 is singular"
        if not ok:   # the joint that moves most along the massless direction
            names = {plant.get_joint(j).velocity_start(): plant.get_joint(j).name()
                     for j in plant.GetJointIndices() if plant.get_joint(j).num_velocities() == 1}
            k = int(np.argmax(np.abs(vectors[:, 0])))
            which = f"joint {names[k]!r}" if k in names else which
    except RuntimeError as err:
        ok, detail = False, str(err).splitlines()[0][:200]
    if not ok:
        raise UserInputError(f"{tag}: {which} moves no inertia about its axis ({detail}); give the links "
                             f"on the controlled chain positive inertias")


def scale_link_inertias(source, links: Sequence[str], mass_scale, inertia_scale) -> str:
    """URDF text with each of ``links``' mass times ``mass_scale[i]`` and its rotational inertia
    about its centre of mass (the URDF's ``<inertia>``) times ``inertia_scale[i]``, the centre of
    mass kept: the model-mismatch draws of ``rigid_body_model.RigidBodyModel`` as a URDF."""
    text, name = _read_source(source)
    robot = _parse(text, name)
    by_name = {el.get("name"): el for el in robot.findall("link")}
    for link, sm, si in zip(links, np.broadcast_to(mass_scale, (len(links),)),
                            np.broadcast_to(inertia_scale, (len(links),))):
        inertial = by_name[link].find("inertial")
        if inertial is None:
            continue
        mass = inertial.find("mass")
        if mass is not None:
            mass.set("value", _fmt(float(mass.get("value")) * sm))
        inertia = inertial.find("inertia")
        if inertia is not None:
            for key in ("ixx", "iyy", "izz", "ixy", "ixz", "iyz"):
                inertia.set(key, _fmt(float(inertia.get(key, 0.0)) * si))
    return ET.tostring(robot, encoding="unicode")


def is_flexible_form(source) -> bool:
    """Whether a URDF (path or text) is already the flexible form (joints motor_1 and spring_1)."""
    return min(flexible_form_joint_count(source)) > 0


def flexible_form_joint_count(source) -> tuple[int, int]:
    """How many motor_i and how many spring_i joints (i = 1, 2, … without a gap) a URDF (path or
    text) has: (0, 0) when it is not in the flexible form."""
    text, name = _read_source(source)
    names = {el.get("name") for el in _parse(text, name).findall("joint")}

    def count(prefix):
        n = 0
        while f"{prefix}_{n + 1}" in names:
            n += 1
        return n

    return count("motor"), count("spring")


@functools.lru_cache(maxsize=32)
def _cached_arm(text: str, per_joint: tuple, joints, locked, base_pose, torque_limit, friction, coulomb_velocity,
                gravity, gravity_vector, source_name) -> FlexibleArm:
    arm = flexible_arm_from_urdf(text, dict(per_joint), joints=joints, locked_positions=dict(locked) if locked
                                 else None, base_pose=base_pose, torque_limit=torque_limit, friction=friction,
                                 coulomb_velocity=coulomb_velocity, gravity=gravity, gravity_vector=gravity_vector)
    return dataclasses.replace(arm, source=source_name)


def cached_flexible_arm(source, per_joint: Mapping, **options) -> FlexibleArm:
    """``flexible_arm_from_urdf`` memoised on its inputs (the configuration converts the same
    URDF for the plant, the controllers' model and the joint count). Options as there, as
    hashable values (tuples; ``locked_positions`` a tuple of (name, value) pairs)."""
    text, name = _read_source(source)
    try:
        return _cached_arm(text, tuple(sorted((k, tuple(np.atleast_1d(v).tolist())) for k, v in per_joint.items())),
                           options.get("joints"), options.get("locked_positions"), options.get("base_pose"),
                           options.get("torque_limit"), options.get("friction", True),
                           options.get("coulomb_velocity", 0.01), options.get("gravity", True),
                           tuple(options.get("gravity_vector", (0.0, 0.0, -9.81))), name)
    except UserInputError as err:
        raise UserInputError(str(err).replace("plant.urdf = '<text>'", f"plant.urdf = {name!r}")) from None


def add_flexible_arm_plant(builder, arm: FlexibleArm, name: str = "flexible_arm", gravity_vector=None):
    """``add_arm_plant`` on the converted arm: gravity along world −z (Drake's default, 9.81 m/s²)
    unless ``gravity_vector`` [m/s²] overrides it, none when ``arm.params.gravity`` is off."""
    from .arm_plant import GRAVITY

    g = (0.0, 0.0, -GRAVITY) if gravity_vector is None else gravity_vector
    return add_arm_plant(builder, arm.params, name=name, urdf_path=arm.source, urdf_text=arm.urdf,
                         gravity_vector=g)
