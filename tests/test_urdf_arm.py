"""A rigid URDF becomes the flexible-joint arm of §1 (DESIGN §10)."""

import math
from pathlib import Path

import numpy as np
import pytest
from pydrake.math import RigidTransform, RollPitchYaw
from pydrake.multibody.parsing import Parser
from pydrake.multibody.plant import MultibodyPlant

from multirate_arm.systems.plant.arm_plant import add_arm_plant, arm_urdf
from multirate_arm.systems.errors import UserInputError
from multirate_arm.systems.plant.parameters import ArmParameters
from multirate_arm.systems.plant.urdf_arm import add_flexible_arm_plant, flexible_arm_from_urdf

DATA = Path(__file__).parent / "data"
SEVEN = DATA / "seven_joint_arm.urdf"
ONE = DATA / "one_joint_arm.urdf"
TABLE1 = DATA / "table1_arm.urdf"

#: per-joint values of a 7-joint arm with harmonic drives (link side)
SEVEN_VALUES = dict(Im=(1.4e-4, 1.4e-4, 8e-5, 8e-5, 5e-5, 3e-5, 3e-5), n=(160, 160, 160, 160, 100, 160, 160),
                    k=(2e4, 2e4, 1e4, 1e4, 5e3, 3e3, 3e3), Dm=(10, 10, 5, 5, 3, 2, 2), dn=(10, 10, 5, 5, 3, 2, 2),
                    Dr=(5, 5, 3, 3, 2, 1, 1), DmC=(5, 5, 3, 3, 2, 1, 1), DrC=(5, 5, 3, 3, 2, 1, 1))
TABLE1_VALUES = {f: getattr(ArmParameters(), f) for f in ("Im", "n", "Dm", "Dr", "DmC", "DrC", "k", "dn")}
EFFORT = np.array([320, 320, 176, 176, 110, 40, 40], dtype=float)


def rigid_reference_plant(text: str, base_xyz=(0, 0, 0), base_rpy=(0, 0, 0), root="base_link", gravity=True):
    """The vendor URDF loaded by Drake directly (not through the converter), base welded."""
    weld = (f'<joint name="reference_weld" type="fixed"><parent link="world"/><child link="{root}"/>'
            f'<origin xyz="{" ".join(map(repr, base_xyz))}" rpy="{" ".join(map(repr, base_rpy))}"/></joint>')
    text = text.replace('friction="0.1"', "").replace("</robot>", weld + "</robot>")
    text = text.replace("<mechanicalReduction>160</mechanicalReduction>", "")
    plant = MultibodyPlant(0.0)
    Parser(plant).AddModelsFromString(text, "urdf")
    if not gravity:
        plant.mutable_gravity_field().set_gravity_vector([0, 0, 0])
    plant.Finalize()
    return plant


def flex_to_link_map(idx):
    """T with q = T [drake positions] (q_i = φ_i + δ_i)."""
    T = np.zeros((idx.num_joints, idx.num_positions))
    T[np.arange(idx.num_joints), idx.motor_positions] = 1
    T[np.arange(idx.num_joints), idx.spring_positions] = 1
    return T


@pytest.fixture(scope="module")
def seven():
    return flexible_arm_from_urdf(SEVEN, SEVEN_VALUES, base_pose=(0.1, -0.2, 0.3, 0.2, -0.1, 0.4))


def test_mass_bias_gravity_equal_rigid_plus_rotor(seven, rng):
    """M_flex = Tᵀ M T + diag(J_m, 0), C_flex v = Tᵀ C(q, q')q', τ_g,flex = Tᵀ τ_g(q) in (φ, δ)."""
    flex, idx = add_flexible_arm_plant(None, seven)
    rigid = rigid_reference_plant(SEVEN.read_text(), (0.1, -0.2, 0.3), (0.2, -0.1, 0.4))
    cf, cr = flex.CreateDefaultContext(), rigid.CreateDefaultContext()
    order = np.array([rigid.GetJointByName(f"joint_{i + 1}").position_start() for i in range(7)])
    T = flex_to_link_map(idx)
    Jm = np.asarray(SEVEN_VALUES["n"], float) ** 2 * np.asarray(SEVEN_VALUES["Im"])
    for _ in range(10):
        s = rng.uniform(-2, 2, 14)
        s[idx.spring_positions] *= 1e-2          # gear deflections of operation (any value is valid)
        sv = rng.uniform(-1.5, 1.5, 14)
        flex.SetPositions(cf, s)
        flex.SetVelocities(cf, sv)
        q, qd = T @ s, T @ sv
        qr, vr = np.zeros(7), np.zeros(7)
        qr[order], vr[order] = q, qd
        rigid.SetPositions(cr, qr)
        rigid.SetVelocities(cr, vr)
        P = np.ix_(order, order)
        M = rigid.CalcMassMatrix(cr)[P]
        expected = T.T @ M @ T
        expected[idx.motor_positions, idx.motor_positions] += Jm
        # 1e-12: sums of O(1) products computed along two different trees, equal up to rounding.
        np.testing.assert_allclose(flex.CalcMassMatrix(cf), expected, atol=1e-12, rtol=0)
        np.testing.assert_allclose(flex.CalcBiasTerm(cf), T.T @ rigid.CalcBiasTerm(cr)[order], atol=1e-12, rtol=0)
        np.testing.assert_allclose(flex.CalcGravityGeneralizedForces(cf),
                                   T.T @ rigid.CalcGravityGeneralizedForces(cr)[order], atol=1e-12, rtol=0)
    assert np.abs(rigid.CalcGravityGeneralizedForces(cr)).max() > 1.0   # gravity is really on


def test_joint_origin_axis_limits_and_drive_are_kept(seven):
    """motor_i: the URDF joint's origin, axis, limits; Im, n on the actuator; dampings; massless rotor."""
    flex, idx = add_flexible_arm_plant(None, seven)
    rigid = rigid_reference_plant(SEVEN.read_text())
    for i in range(7):
        src = rigid.GetJointByName(f"joint_{i + 1}")
        motor, spring = flex.GetJointByName(f"motor_{i + 1}"), flex.GetJointByName(f"spring_{i + 1}")
        X_src = src.frame_on_parent().GetFixedPoseInBodyFrame()
        X_mot = motor.frame_on_parent().GetFixedPoseInBodyFrame()
        if i > 0:  # joint 1's parent is the base, welded at the pose in both
            np.testing.assert_allclose(X_mot.GetAsMatrix4(), X_src.GetAsMatrix4(), atol=1e-15)
        np.testing.assert_array_equal(motor.revolute_axis(), src.revolute_axis())
        np.testing.assert_array_equal(spring.revolute_axis(), src.revolute_axis())
        assert spring.frame_on_parent().GetFixedPoseInBodyFrame().IsExactlyIdentity()
        np.testing.assert_array_equal(motor.position_lower_limits(), src.position_lower_limits())
        np.testing.assert_array_equal(motor.position_upper_limits(), src.position_upper_limits())
        np.testing.assert_array_equal(motor.velocity_upper_limits(), src.velocity_upper_limits())
        assert motor.default_damping() == SEVEN_VALUES["Dm"][i] and spring.default_damping() == SEVEN_VALUES["dn"][i]
        act = flex.GetJointActuatorByName(f"motor_{i + 1}")
        assert act.joint().name() == f"motor_{i + 1}"
        assert (act.default_rotor_inertia(), act.default_gear_ratio()) == (SEVEN_VALUES["Im"][i], SEVEN_VALUES["n"][i])
        assert act.effort_limit() == EFFORT[i]
        assert flex.GetBodyByName(f"rotor_{i + 1}").default_mass() == 0.0
    np.testing.assert_array_equal(seven.torque_limit, EFFORT)
    np.testing.assert_array_equal(seven.params.torque_limit, EFFORT)
    np.testing.assert_array_equal(seven.position_upper, [2.96, 2.09, 2.96, 2.09, 2.96, 2.09, 3.05])
    assert seven.joints == tuple(f"joint_{i}" for i in range(1, 8))
    assert seven.links == tuple(f"link_{i}" for i in range(1, 8))
    assert "<visual" not in seven.urdf and "<collision" not in seven.urdf and "mesh" not in seven.urdf


def test_locked_joint_and_base_pose_place_the_links_as_the_rigid_arm(rng):
    """Joint 3 welded at 0.4 rad, base at a pose: every link's world pose equals the rigid arm's."""
    pose = (0.5, 0.0, -0.2, 0.0, 0.3, -1.2)
    arm = flexible_arm_from_urdf(SEVEN, dict(Im=1e-4, n=100, k=1e4, Dm=5, dn=5),
                                 joints=["joint_1", "joint_2", "joint_4", "joint_5", "joint_6", "joint_7"],
                                 locked_positions={"joint_3": 0.4}, base_pose=pose)
    assert arm.joints == ("joint_1", "joint_2", "joint_4", "joint_5", "joint_6", "joint_7")
    np.testing.assert_array_equal(arm.torque_limit, EFFORT[[0, 1, 3, 4, 5, 6]])
    flex, idx = add_flexible_arm_plant(None, arm)
    rigid = rigid_reference_plant(SEVEN.read_text(), pose[:3], pose[3:])
    cf, cr = flex.CreateDefaultContext(), rigid.CreateDefaultContext()
    T = flex_to_link_map(idx)
    s = rng.uniform(-1, 1, idx.num_positions)
    flex.SetPositions(cf, s)
    q = T @ s
    for name, value in zip(arm.joints, q):
        rigid.GetJointByName(name).set_angle(cr, value)
    rigid.GetJointByName("joint_3").set_angle(cr, 0.4)
    for link in ("link_1", "link_3", "link_5", "link_7", "flange"):
        X_f = flex.EvalBodyPoseInWorld(cf, flex.GetBodyByName(link))
        X_r = rigid.EvalBodyPoseInWorld(cr, rigid.GetBodyByName(link))
        # 1e-14: a chain of 7 products of O(1) transforms.
        np.testing.assert_allclose(X_f.GetAsMatrix4(), X_r.GetAsMatrix4(), atol=1e-14)


def test_flexible_text_loads_through_the_user_urdf_path(seven, tmp_path, rng):
    """The converted text written to a file is a valid plant.urdf for add_arm_plant (same plant)."""
    f = tmp_path / "flexible.urdf"
    f.write_text(seven.urdf)
    a, _ = add_flexible_arm_plant(None, seven)
    b, _ = add_arm_plant(None, seven.params, urdf_path=str(f), gravity_vector=(0, 0, -9.81))
    ca, cb = a.CreateDefaultContext(), b.CreateDefaultContext()
    s = rng.uniform(-1, 1, 14)
    a.SetPositions(ca, s)
    b.SetPositions(cb, s)
    np.testing.assert_array_equal(a.CalcMassMatrix(ca), b.CalcMassMatrix(cb))
    np.testing.assert_array_equal(a.CalcGravityGeneralizedForces(ca), b.CalcGravityGeneralizedForces(cb))


def test_table1_rigid_urdf_converts_to_the_shipped_arm(rng):
    """The two-link arm as a rigid URDF + Table 1 values gives the shipped flexible arm's plant."""
    arm = flexible_arm_from_urdf(TABLE1, TABLE1_VALUES, gravity=False)
    p = arm.params
    assert (p.Mr1, p.Mr2, p.R) == pytest.approx((2.21, 0.42, 0.2), abs=1e-15)
    assert np.all(np.isinf(arm.torque_limit))   # continuous joints without <limit>: no limit
    conv, ic = add_flexible_arm_plant(None, arm)
    ship, ish = add_arm_plant(None, ArmParameters())
    c1, c2 = conv.CreateDefaultContext(), ship.CreateDefaultContext()
    for _ in range(10):
        s = rng.uniform(-math.pi, math.pi, 4)
        conv.SetPositions(c1, ic.drake_state(np.r_[s, 0, 0, 0, 0])[:4])
        ship.SetPositions(c2, ish.drake_state(np.r_[s, 0, 0, 0, 0])[:4])
        np.testing.assert_allclose(conv.CalcMassMatrix(c1), ship.CalcMassMatrix(c2), atol=1e-12, rtol=0)
    assert arm_urdf(ArmParameters()).count("motor_") == arm.urdf.count("motor_")


def test_default_selection_is_every_revolute_joint_in_tree_order():
    """A branching URDF: depth first from the base, children in document order; fixed ones skipped."""
    inertial = '<inertial><mass value="1"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" iyz="0"/></inertial>'
    links = "".join(f'<link name="{n}">{inertial}</link>' for n in ("b", "l1", "l2", "l3", "l4"))

    def joint(name, parent, child, jtype="revolute"):
        limit = '<limit lower="-1" upper="1" effort="10" velocity="1"/>' if jtype == "revolute" else ""
        return (f'<joint name="{name}" type="{jtype}"><parent link="{parent}"/><child link="{child}"/>'
                f'<axis xyz="0 0 1"/>{limit}</joint>')

    text = ('<robot name="tree">' + links + joint("c", "l1", "l3") + joint("a", "b", "l1", "continuous")
            + joint("f", "l1", "l2", "fixed") + joint("d", "b", "l4") + "</robot>")
    arm = flexible_arm_from_urdf(text, dict(Im=1e-4, n=100, k=1e3))
    assert arm.joints == ("a", "c", "d")
    assert arm.links == ("l1", "l3", "l4")
    np.testing.assert_array_equal(arm.torque_limit, [math.inf, 10, 10])   # a: continuous, no <limit>
    assert flexible_arm_from_urdf(text, dict(Im=1e-4, n=100, k=1e3), joints=["d", "a"]).joints == ("d", "a")


def test_world_link_joints_are_moved_by_the_base_pose(rng):
    """A URDF with its own world link: base_pose is the pose of that world frame."""
    text = ONE.read_text().replace('<link name="base"/>', '<link name="base"/><link name="world"/>'
                                   '<joint name="mount" type="fixed"><parent link="world"/><child link="base"/>'
                                   '<origin xyz="0 0 1.0" rpy="0 0 0"/></joint>')
    arm = flexible_arm_from_urdf(text, dict(Im=1e-4, n=100, k=1e3), base_pose=(1, 2, 3, 0, 0, math.pi / 2))
    flex, _ = add_flexible_arm_plant(None, arm)
    X = flex.EvalBodyPoseInWorld(flex.CreateDefaultContext(), flex.GetBodyByName("arm"))
    expected = RigidTransform(RollPitchYaw(0, 0, math.pi / 2), [1, 2, 3]) @ RigidTransform([0, 0, 1.1])
    np.testing.assert_allclose(X.GetAsMatrix4(), expected.GetAsMatrix4(), atol=1e-15)


def test_torque_limit_override_broadcasts():
    arm = flexible_arm_from_urdf(SEVEN, SEVEN_VALUES, torque_limit=100.0)
    np.testing.assert_array_equal(arm.torque_limit, np.full(7, 100.0))
    flex, _ = add_flexible_arm_plant(None, arm)
    assert flex.GetJointActuatorByName("motor_6").effort_limit() == 100.0


def _edit(old, new):
    text = SEVEN.read_text()
    assert old in text
    return text.replace(old, new, 1)


@pytest.mark.parametrize("source,kwargs,words", [
    ("/no/such/arm.urdf", {}, ["no such file"]),
    ("<robot name='x'><link name='a'></robot>", {}, ["not a URDF", "XML"]),
    ("<sdf version='1.7'/>", {}, ["not a URDF", "<sdf>"]),
    (SEVEN, {"joints": ["joint_9"]}, ["no joint named 'joint_9'", "joint_1"]),
    (SEVEN, {"joints": ["flange_joint"]}, ["'flange_joint' is fixed, not revolute"]),
    (SEVEN, {"joints": ["joint_1", "joint_1"]}, ["named twice"]),
    ("floating", {}, ["floating", "fixed base"]),
    ("planar_joint_2", {}, ["joint 'joint_2' is planar", "may be revolute, continuous, prismatic or fixed"]),
    ("<robot name='x'></robot>", {}, ["the URDF has no links"]),                 # said "a closed loop"
    ("negative_effort", {}, ["joint 'joint_2'", "limit effort = -5 must be > 0"]),   # taken as 5 N m
    ("zero_mass", {}, ["'link_4'", "zero mass", "mass > 0"]),
    ("disconnected", {}, ["'tool'", "not connected"]),
    ("no_axis_inertia", {}, ["joint 'joint_7' moves no inertia", "positive inertias"]),
    ("bad_inertia", {}, ["link 'link_3'", "not physically valid", "principal moments"]),
    ("negative_mass", {}, ["link 'link_2'", "mass -4.0", ">= 0"]),
    (SEVEN, {"values": {"Im": (1e-4, 1e-4, 1e-4)}}, ["plant.Im has 3 values", "7 controlled joints", "scalar"]),
    (SEVEN, {"values": {"k": 0.0}}, ["plant.k", "> 0"]),
    (SEVEN, {"values": {"Im": -1e-4}}, ["plant.Im", "> 0"]),
    (SEVEN, {"values": {"Dm": -1.0}}, ["plant.Dm", ">= 0"]),
    (SEVEN, {"values": {"stiffness": 1.0}}, ["unknown key", "stiffness"]),
    (SEVEN, {"drop": "n"}, ["plant.n is missing"]),
    (SEVEN, {"locked_positions": {"joint_8": 0.0}}, ["plant.locked_positions", "joint_8"]),
    (SEVEN, {"locked_positions": {"joint_2": 0.0}}, ["joint_2", "controlled"]),
    (SEVEN, {"base_pose": (0, 0, 1)}, ["plant.base_pose", "6 finite numbers"]),
    (SEVEN, {"torque_limit": (1, 2)}, ["plant.torque_limit has 2 values", "7 controlled joints"]),
    (SEVEN, {"torque_limit": -5}, ["plant.torque_limit", "> 0"]),
])
def test_bad_input_is_one_line_error(source, kwargs, words):
    if source == "floating":
        source = _edit("</robot>", '<link name="world"/><joint name="free" type="floating"><parent link="world"/>'
                                   '<child link="base_link"/></joint></robot>')
    elif source == "planar_joint_2":
        source = _edit('<joint name="joint_2" type="revolute">', '<joint name="joint_2" type="planar">')
    elif source == "negative_effort":
        source = _edit('upper="2.09" effort="320"', 'upper="2.09" effort="-5"')
    elif source == "zero_mass":
        source = _edit('<mass value="2.7"/>', '<mass value="0"/>')
    elif source == "disconnected":
        source = _edit("</robot>", '<link name="tool"><inertial><mass value="1"/>'
                                   '<inertia ixx="0.1" iyy="0.1" izz="0.1" ixy="0" ixz="0" iyz="0"/></inertial>'
                                   '</link></robot>')
    elif source == "no_axis_inertia":   # link_7 and the flange: point masses on joint 7's axis
        source = _edit('<origin xyz="0.0 0.0 0.02" rpy="0 0 0"/><mass value="1.0"/>', '<mass value="1.0"/>')
        source = source.replace('izz="0.0008"', 'izz="0"').replace('ixx="0.00373333"', 'ixx="0"').replace(
            'iyy="0.00373333"', 'iyy="0"').replace('izz="0.0001"', 'izz="0"').replace(
            'ixx="0.0002" ixy="0" ixz="0" iyy="0.0002"', 'ixx="0" ixy="0" ixz="0" iyy="0"')
    elif source == "bad_inertia":
        source = _edit('izz="0.0054"', 'izz="-1.0"')
    elif source == "negative_mass":
        source = _edit('<mass value="4.0"/>\n      <inertia ixx="0.0169333"', '<mass value="-4.0"/>\n      <inertia ixx="0.0169333"')
    values = dict(SEVEN_VALUES)
    values.update(kwargs.pop("values", {}))
    values.pop(kwargs.pop("drop", None), None)
    with pytest.raises(UserInputError) as err:
        flexible_arm_from_urdf(source, values, **kwargs)
    message = str(err.value)
    assert "\n" not in message
    for w in words:
        assert w in message, message


def test_zero_mass_link_with_a_massive_link_welded_to_it_is_valid():
    """A massless link whose mass sits in a link welded to it (a common vendor pattern) is accepted."""
    text = _edit('<mass value="1.0"/>', '<mass value="0"/>')   # link_7 massless, the flange is welded on
    text = text.replace('izz="0.0008"', 'izz="0"').replace('ixx="0.00373333"', 'ixx="0"').replace(
        'iyy="0.00373333"', 'iyy="0"')
    arm = flexible_arm_from_urdf(text, SEVEN_VALUES)
    flex, _ = add_flexible_arm_plant(None, arm)
    M = flex.CalcMassMatrix(flex.CreateDefaultContext())
    assert np.all(np.linalg.eigvalsh(M) > 0)


def test_prismatic_joint_locked_at_a_position():
    """A slider (prismatic, along z) in front of the shoulder, locked at 0.25 m, lifts the arm by 0.25 m."""
    text = ONE.read_text().replace('<link name="base"/>', '<link name="base"/><link name="carriage"><inertial>'
                                   '<mass value="3"/><inertia ixx="0.01" iyy="0.01" izz="0.01" ixy="0" ixz="0" '
                                   'iyz="0"/></inertial></link><joint name="slider" type="prismatic"><parent '
                                   'link="base"/><child link="carriage"/><axis xyz="0 0 1"/><limit lower="0" '
                                   'upper="1" effort="100" velocity="1"/></joint>')
    text = text.replace('<parent link="base"/>\n    <child link="arm"/>', '<parent link="carriage"/>\n    <child link="arm"/>')
    arm = flexible_arm_from_urdf(text, dict(Im=1e-4, n=100, k=1e3), locked_positions={"slider": 0.25})
    assert arm.joints == ("shoulder",)
    flex, _ = add_flexible_arm_plant(None, arm)
    X = flex.EvalBodyPoseInWorld(flex.CreateDefaultContext(), flex.GetBodyByName("arm"))
    np.testing.assert_allclose(X.translation(), [0, 0, 0.35], atol=1e-15)


def test_revolute_joint_without_limit_element_has_no_limits():
    """A revolute joint without <limit> (invalid by the URDF spec, common in practice): no torque or
    position limit, and the flexible text still loads (no "-inf" attributes written)."""
    text = ONE.read_text().replace('<limit lower="-3.0" upper="3.0" effort="60" velocity="2.0"/>', "")
    arm = flexible_arm_from_urdf(text, dict(Im=1e-4, n=100, k=1e3))
    assert np.isinf(arm.torque_limit[0]) and np.isinf(arm.position_lower[0]) and "<limit" not in arm.urdf
    flex, _ = add_flexible_arm_plant(None, arm)
    assert np.isinf(flex.GetJointByName("motor_1").position_lower_limits()[0])
    assert np.isinf(flex.GetJointActuatorByName("motor_1").effort_limit())
