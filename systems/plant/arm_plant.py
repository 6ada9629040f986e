"""The flexible-joint arm as a Drake ``MultibodyPlant`` built from URDF (DESIGN §1).

Per joint i the kinematic chain is::

    parent ──motor_i (revolute, actuated, reflected inertia n_i² Im_i, damping D_m,i)──▶ rotor_i
           (massless) ──spring_i (revolute, RevoluteSpring k_i, damping d_n,i)──▶ link_i

with generalized coordinates (φ_i, δ_i), δ_i = q_i − φ_i. Why this is exactly the §1 model:
the links' kinetic energy is ½ q'ᵀ M(q) q' with q = φ + δ = T (φ, δ); the rotor adds
½ n_i² Im_i φ_i'² (Drake's reflected inertia adds n² Im to the φ_i diagonal only, Spong's
reduced model); the potential is ½ Σ k_i δ_i². Lagrange's equations in (φ, δ) are therefore
Tᵀ M T (φ'', δ'')ᵀ + diag(J_m, 0)(φ'', δ'')ᵀ + Tᵀ C T (…) = Q, and a generalized force pair
(f_φ on the motor, f_q on the link) enters as Q_φ = f_φ + f_q, Q_δ = f_q. The δ rows are the
link equation M q'' + C q' = −k δ − d_n δ' + f_q; the φ rows minus the δ rows are the motor
equation J_m φ'' = τ − D_m φ' + k δ + d_n δ' + f_φ. ``tests/test_arm_plant.py`` proves both
against the formulas. The plant is continuous (time_step = 0).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from importlib import resources

import numpy as np
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant
from pydrake.multibody.tree import ModelInstanceIndex, RevoluteSpring
from pydrake.systems.framework import DiagramBuilder

from ..errors import UserInputError
from .parameters import ArmParameters

GRAVITY = 9.81

_LINK = """  <link name="rotor_{i}">
    <visual>
      <origin xyz="0 0.06 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder length="0.08" radius="0.045"/></geometry>
      <material name="motor"><color rgba="0.25 0.25 0.28 1"/></material>
    </visual>
  </link>
  <joint name="motor_{i}" type="continuous">
    <parent link="{parent}"/>
    <child link="rotor_{i}"/>
    <origin xyz="{offset!r} 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <dynamics damping="{Dm!r}"/>
  </joint>
  <joint name="spring_{i}" type="continuous">
    <parent link="rotor_{i}"/>
    <child link="link_{i}"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 -1 0"/>
    <dynamics damping="{dn!r}"/>
  </joint>
  <link name="link_{i}">
    <inertial>
      <origin xyz="{lc!r} 0 0" rpy="0 0 0"/>
      <mass value="{m!r}"/>
      <inertia ixx="{Ixx!r}" ixy="0" ixz="0" iyy="{Iyy!r}" iyz="0" izz="{I!r}"/>
    </inertial>
    <visual>
      <origin xyz="{half!r} 0 0" rpy="0 1.5707963267948966 0"/>
      <geometry><cylinder length="{length!r}" radius="0.02"/></geometry>
      <material name="link_{i}"><color rgba="{rgba}"/></material>
    </visual>
    <visual>
      <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
      <geometry><cylinder length="0.05" radius="0.03"/></geometry>
      <material name="hub_{i}"><color rgba="0.6 0.6 0.62 1"/></material>
    </visual>
  </link>
"""


#: the actuator of motor i: its rotor inertia Im and gear ratio n (Drake's URDF extensions), as
#: text; shared by the generated arm and the conversion of a rigid URDF (urdf_arm)
TRANSMISSION = """  <transmission name="transmission_{i}">
    <type>transmission_interface/SimpleTransmission</type>
    <joint name="motor_{i}"><hardwareInterface>EffortJointInterface</hardwareInterface></joint>
    <actuator name="motor_{i}">
      <hardwareInterface>EffortJointInterface</hardwareInterface>
      <drake:rotor_inertia value="{Im}"/>
      <drake:gear_ratio value="{n}"/>
    </actuator>
  </transmission>
"""


#: link colours of the visual geometry (illustration only: the simulated plant has no SceneGraph)
_LINK_COLORS = ("0.12 0.47 0.71 1", "0.85 0.37 0.01 1", "0.17 0.63 0.17 1")


def arm_urdf(params: ArmParameters) -> str:
    """URDF text of the arm, every parameter-dependent value filled in from ``params``.

    Only the inertia about the rotation axis (izz) matters for the planar arm; ixx and iyy
    are set to the same value so that the inertia is physically valid. Visual geometry
    (``animate``): a cylinder per link along its length with a hub at its joint, and a motor
    drum below each joint on the rotor body; it has no effect on the simulation. The joint
    axes are world −y: the arm moves in the vertical x–z plane, so that gravity along world
    −z (``params.gravity_vector``) acts in its plane with G(q) of §1.

    With ``params.rigid_urdf`` (an arm from its URDF, DESIGN §10) the text is the flexible form
    of that URDF with ``params``' per-joint values (``urdf_arm.flexible_arm_from_urdf``).
    """
    if params.rigid_urdf:
        return _converted_urdf(params)
    parts = ['<?xml version="1.0"?>',
             '<robot name="flexible_joint_arm" xmlns:drake="http://drake.mit.edu">',
             '  <link name="base"/>',
             '  <joint name="base_weld" type="fixed"><parent link="world"/><child link="base"/></joint>']
    for j in range(params.num_joints):
        I = params.link_inertia[j]
        parts.append(_LINK.format(
            i=j + 1, parent="base" if j == 0 else f"link_{j}",
            offset=0.0 if j == 0 else params.link_length[j - 1],
            Dm=params.Dm[j], dn=params.dn[j], lc=params.link_com[j], m=params.link_mass[j],
            I=I, Ixx=I, Iyy=I, half=params.link_length[j] / 2, length=params.link_length[j],
            rgba=_LINK_COLORS[j % len(_LINK_COLORS)])
            + TRANSMISSION.format(i=j + 1, Im=repr(params.Im[j]), n=repr(params.n[j])))
    parts.append("</robot>")
    return "\n".join(parts) + "\n"


@functools.lru_cache(maxsize=32)
def _converted_urdf(params: ArmParameters) -> str:
    from .parameters import PER_JOINT_FIELDS
    from .urdf_arm import flexible_arm_from_urdf

    return flexible_arm_from_urdf(params.rigid_urdf, {k: getattr(params, k) for k in PER_JOINT_FIELDS},
                                  joints=params.joint_names, torque_limit=params.torque_limit).urdf


def shipped_urdf() -> str:
    """The Table 1 arm's URDF as shipped in the package data."""
    return resources.files("multirate_arm.systems.plant").joinpath("data/flexible_arm.urdf").read_text()


@dataclass(frozen=True)
class ArmIndices:
    """Where the link-side quantities sit in Drake's state and actuation vectors."""

    motor_positions: np.ndarray   # indices into q_drake of φ_i
    spring_positions: np.ndarray  # indices into q_drake of δ_i
    motor_velocities: np.ndarray  # indices into v_drake
    spring_velocities: np.ndarray
    num_positions: int
    num_velocities: int

    @property
    def num_joints(self) -> int:
        return len(self.motor_positions)

    def link_side_map(self) -> np.ndarray:
        """Matrix T_x with x = T_x [q_drake; v_drake], x = [φ, q, φ', q'] (link side)."""
        nj, nq, nv = self.num_joints, self.num_positions, self.num_velocities
        T = np.zeros((4 * nj, nq + nv))
        for i in range(nj):
            T[i, self.motor_positions[i]] = 1.0
            T[nj + i, self.motor_positions[i]] = 1.0
            T[nj + i, self.spring_positions[i]] = 1.0
            T[2 * nj + i, nq + self.motor_velocities[i]] = 1.0
            T[3 * nj + i, nq + self.motor_velocities[i]] = 1.0
            T[3 * nj + i, nq + self.spring_velocities[i]] = 1.0
        return T

    def drake_state(self, x: np.ndarray) -> np.ndarray:
        """Drake state [q; v] from the link-side state x = [φ, q, φ', q']."""
        return np.linalg.solve(self.link_side_map(), np.asarray(x, dtype=float))

    def link_force_map(self) -> np.ndarray:
        """Matrix G with generalized force Q_drake = G [f_φ; f_q] (motor-side, link-side)."""
        nj, nv = self.num_joints, self.num_velocities
        G = np.zeros((nv, 2 * nj))
        for i in range(nj):
            G[self.motor_velocities[i], i] = 1.0
            G[self.motor_velocities[i], nj + i] = 1.0
            G[self.spring_velocities[i], nj + i] = 1.0
        return G


def urdf_with_its_force_elements_noted(text: str, params: ArmParameters) -> str:
    """The flexible URDF ``text`` with an XML comment after its declaration naming what the plant adds
    that a URDF cannot hold (DESIGN §1.1): the gears' ``RevoluteSpring`` stiffnesses k on the
    ``spring_i`` joints, and the link viscous and Coulomb friction through the generalized-force input.
    ``multirate-arm urdf`` writes this, so that the file read alone is not taken for the arm."""
    def values(name):
        return "[" + ", ".join(f"{v:g}" for v in params.vector(name)) + "]"

    note = ("<!-- multirate-arm: a URDF has no spring element and no Coulomb friction. The simulated plant adds "
            f"a Drake RevoluteSpring on each spring_i joint, k = {values('k')} N m/rad (nominal angle 0), and "
            f"through its generalized-force input the link viscous friction Dr = {values('Dr')} N m s/rad and "
            f"the Coulomb friction DmC = {values('DmC')}, DrC = {values('DrC')} N m (tanh, "
            f"eps = {params.coulomb_velocity:g} rad/s{'' if params.friction else '; plant.friction = false: off'}); "
            "the joints' damping attributes (D_m, d_n) are in this file (DESIGN §1.1). -->")
    head, newline, rest = text.partition("\n")
    if head.lstrip().startswith("<?xml"):
        return f"{head}\n{note}\n{rest}"
    return f"{note}\n{text}"


def read_user_urdf(path: str) -> str:
    """The text of a user's URDF file (``plant.urdf``), or a one-line error."""
    from pathlib import Path

    p = Path(path)
    if p.is_dir():
        raise UserInputError(f"plant.urdf = {path!r} is a folder; give the path of a URDF file")
    if not p.is_file():
        raise UserInputError(f"plant.urdf = {path!r}: no such file (give the path of a URDF file)")
    try:
        return p.read_text()
    except (OSError, UnicodeDecodeError) as err:
        raise UserInputError(f"plant.urdf = {path!r}: cannot read it ({getattr(err, 'strerror', None) or err})") from None


def add_arm_plant(builder: DiagramBuilder | None, params: ArmParameters,
                  name: str = "flexible_arm", urdf_path: str | None = None, *,
                  urdf_text: str | None = None,
                  gravity_vector=None) -> tuple[MultibodyPlant, ArmIndices]:
    """Parse the arm URDF into a continuous MultibodyPlant, add the joint springs, finalize.

    With ``builder`` the plant is added to it; with None a standalone plant is returned (for
    model computations: mass matrix, inverse dynamics). No SceneGraph: nothing here needs
    geometry, and the diagram stays what the control engineer draws. ``urdf_path``: the
    user's own URDF instead of the one generated from ``params``; it must name its joints
    ``motor_i`` (actuated) and ``spring_i`` like ``arm_urdf`` does (the springs' stiffness
    still comes from ``params.k``). ``urdf_text``: the same, as text (e.g. the flexible form
    that ``urdf_arm.flexible_arm_from_urdf`` converts from a rigid URDF); ``urdf_path`` is then
    only the name used in error messages. ``gravity_vector`` [m/s², world frame]: the gravity
    acting when ``params.gravity`` is on (None: ``params.gravity_vector``, world −z by default,
    the generated arm's vertical plane, §1); with ``params.gravity`` off there is none.
    """
    plant = MultibodyPlant(time_step=0.0)
    plant.set_name(name)
    if builder is not None:
        builder.AddSystem(plant)
    if urdf_text is not None:
        text = urdf_text
    else:
        text = arm_urdf(params) if not urdf_path else read_user_urdf(urdf_path)
    try:
        Parser(plant).AddModelsFromString(text, "urdf")
    except RuntimeError as err:
        raise UserInputError(f"plant.urdf = {urdf_path!r}: not a URDF Drake can parse "
                             f"({str(err).splitlines()[0][:160]})") from None
    for j in range(params.num_joints):
        for kind in ("motor", "spring"):
            if not plant.HasJointNamed(f"{kind}_{j + 1}"):
                raise UserInputError(f"plant.urdf = {urdf_path!r}: no joint named {kind}_{j + 1}; the arm's "
                                     f"{params.num_joints} joints need motor_i and spring_i joints (see arm_urdf)")
        if not plant.HasJointActuatorNamed(f"motor_{j + 1}"):
            raise UserInputError(f"plant.urdf = {urdf_path!r}: joint motor_{j + 1} has no actuator (transmission)")
    if plant.num_actuators() != params.num_joints:
        raise UserInputError(f"plant.urdf = {urdf_path!r} has {plant.num_actuators()} actuated joints; the "
                             f"configuration describes {params.num_joints} (give every per-joint key "
                             f"{plant.num_actuators()} values, or name the rigid URDF)")
    for j in range(params.num_joints):
        spring = plant.GetJointByName(f"spring_{j + 1}")
        plant.AddForceElement(RevoluteSpring(spring, nominal_angle=0.0, stiffness=params.k[j]))
    g = plant.mutable_gravity_field()
    if not params.gravity:
        # zero and disabled: Drake then skips the field at every derivative evaluation (the 10 s
        # flagship about 1 % faster, the logs the same bit for bit)
        g.set_gravity_vector([0.0, 0.0, 0.0])
        for instance in range(plant.num_model_instances()):
            g.set_enabled(ModelInstanceIndex(instance), False)
    elif gravity_vector is None:
        g.set_gravity_vector(np.asarray(params.gravity_vector, dtype=float))
    else:
        g.set_gravity_vector(np.asarray(gravity_vector, dtype=float).reshape(3))
    plant.Finalize()
    nj = params.num_joints
    motors = [plant.GetJointByName(f"motor_{j + 1}") for j in range(nj)]
    springs = [plant.GetJointByName(f"spring_{j + 1}") for j in range(nj)]
    for j, joint in enumerate(motors):
        actuator = plant.get_joint_actuator(plant.GetJointActuatorByName(f"motor_{j + 1}").index())
        assert actuator.joint().index() == joint.index()
    indices = ArmIndices(
        motor_positions=np.array([jt.position_start() for jt in motors]),
        spring_positions=np.array([jt.position_start() for jt in springs]),
        motor_velocities=np.array([jt.velocity_start() for jt in motors]),
        spring_velocities=np.array([jt.velocity_start() for jt in springs]),
        num_positions=plant.num_positions(), num_velocities=plant.num_velocities())
    # Actuation vector order must be the joint order, so that input u_i is τ_i.
    B = plant.MakeActuationMatrix()
    expected = np.zeros_like(B)
    expected[indices.motor_velocities, np.arange(nj)] = 1.0
    if not np.array_equal(B, expected):
        raise RuntimeError("unexpected actuator ordering in the arm plant")
    return plant, indices


def gear_is_integer_ticks(ppr: int, n: float) -> bool:
    return math.isclose(ppr * n, round(ppr * n), rel_tol=0, abs_tol=1e-9)
