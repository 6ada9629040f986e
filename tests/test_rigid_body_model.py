"""The controllers' models from the rigid URDF's MultibodyPlant (DESIGN §10, §3, §1)."""

import math
from pathlib import Path

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from multirate_arm.systems.plant.arm_plant import GRAVITY
from multirate_arm.systems.errors import UserInputError
from multirate_arm.systems.plant.friction_disturbance import FrictionAndDisturbance
from multirate_arm.systems.models.linear_model import analytic_linear_model
from multirate_arm.systems.plant.parameters import ArmParameters, mass_matrix_table1
from multirate_arm.systems.models.rigid_body_model import RigidBodyModel, rest_state
from multirate_arm.systems.plant.urdf_arm import add_flexible_arm_plant, flexible_arm_from_urdf

DATA = Path(__file__).parent / "data"
TABLE1_VALUES = {f: getattr(ArmParameters(), f) for f in ("Im", "n", "Dm", "Dr", "DmC", "DrC", "k", "dn")}
SEVEN_VALUES = dict(Im=(1.4e-4, 1.4e-4, 8e-5, 8e-5, 5e-5, 3e-5, 3e-5), n=(160, 160, 160, 160, 100, 160, 160),
                    k=(2e4, 2e4, 1e4, 1e4, 5e3, 3e3, 3e3), Dm=(10, 10, 5, 5, 3, 2, 2), dn=(10, 10, 5, 5, 3, 2, 2),
                    Dr=(5, 5, 3, 3, 2, 1, 1), DmC=(5, 5, 3, 3, 2, 1, 1), DrC=(5, 5, 3, 3, 2, 1, 1))
ONE_VALUES = dict(Im=5e-5, n=100, k=2000.0, Dm=2.0, dn=1.0, Dr=1.0, DmC=1.0, DrC=1.0)
#: the 1-joint arm's link (tests/data/one_joint_arm.urdf): mass, centre of mass, inertia about y there
M1, LC1, IYY1 = 2.0, 0.2, 0.0277
VERTICAL = (0.0, 0.0, 0.0, math.pi / 2, 0.0, 0.0)   # base rpy: the z joint axes horizontal (world −y)


def table1_formulas(q, qd):
    """§1 closed forms of the Table 1 arm in a vertical plane (G along the planar −y)."""
    R = 0.2
    m1, lc1, l1, m2, lc2 = 5.0, 0.2, 0.4, 2.5, 0.2
    s2 = math.sin(q[1])
    Cqd = np.array([-R * s2 * (2 * qd[0] * qd[1] + qd[1] ** 2), R * s2 * qd[0] ** 2])
    G = GRAVITY * np.array([(m1 * lc1 + m2 * l1) * math.cos(q[0]) + m2 * lc2 * math.cos(q[0] + q[1]),
                            m2 * lc2 * math.cos(q[0] + q[1])])
    return Cqd, G


@pytest.fixture(scope="module")
def table1_vertical():
    arm = flexible_arm_from_urdf(DATA / "table1_arm.urdf", TABLE1_VALUES, base_pose=VERTICAL)
    return RigidBodyModel(arm)


def test_table1_mass_bias_gravity_equal_section1_formulas(table1_vertical, rng):
    """The two-link URDF, base turned so that −z gravity acts in the arm's plane: M, Cq', G of §1."""
    params = ArmParameters()
    for _ in range(20):
        q, qd = rng.uniform(-math.pi, math.pi, 2), rng.uniform(-3, 3, 2)
        Cqd, G = table1_formulas(q, qd)
        # 1e-12: O(1..30) values; the two computations differ by rounding only.
        np.testing.assert_allclose(table1_vertical.mass_matrix(q), mass_matrix_table1(params, q[1]), atol=1e-12, rtol=0)
        np.testing.assert_allclose(table1_vertical.bias(q, qd), Cqd, atol=1e-12, rtol=0)
        np.testing.assert_allclose(table1_vertical.gravity(q), G, atol=1e-12, rtol=0)


def test_table1_linear_model_equals_the_analytic_one(table1_vertical):
    for q2 in (0.0, 0.7, -2.0):
        a = table1_vertical.linear_model(q_star=[0.3, q2])
        b = analytic_linear_model(ArmParameters(), q2)
        for x, y in ((a.A, b.A), (a.B, b.B), (a.C, b.C), (a.E, b.E)):
            np.testing.assert_allclose(x, y, rtol=1e-12, atol=1e-12 * np.abs(y).max())


def test_gravity_direction_switch_and_override(rng):
    """Default −z: a z-up planar arm (vertical joint axes) carries no gravity torque; the switch
    and the override act as stated."""
    arm = flexible_arm_from_urdf(DATA / "table1_arm.urdf", TABLE1_VALUES)   # identity base: axes along z
    q = rng.uniform(-1, 1, 2)
    assert np.all(RigidBodyModel(arm).gravity(q) == 0.0)
    _, G = table1_formulas(q, np.zeros(2))
    np.testing.assert_allclose(RigidBodyModel(arm, gravity_vector=(0, -GRAVITY, 0)).gravity(q), G, atol=1e-12)
    np.testing.assert_allclose(RigidBodyModel(arm, gravity_vector=(0, -2 * GRAVITY, 0)).gravity(q), 2 * G, atol=1e-12)
    off = flexible_arm_from_urdf(DATA / "table1_arm.urdf", TABLE1_VALUES, base_pose=VERTICAL, gravity=False)
    assert np.all(RigidBodyModel(off).gravity(q) == 0.0)
    assert np.all(RigidBodyModel(off, gravity=True).gravity(q) != 0.0)


def test_one_joint_gravity_stiffness_and_scaled_inertias():
    """1 joint about y, centre of mass 0.2 m along x: G = −m g lc cos q (the torque that holds
    the link), ∂G/∂q = m g lc sin q, M = I_yy + m lc², scaled per model.mass/inertia_scale."""
    arm = flexible_arm_from_urdf(DATA / "one_joint_arm.urdf", ONE_VALUES)
    model = RigidBodyModel(arm)
    for q in (-1.0, 0.0, 0.4, 2.5):
        assert model.gravity([q])[0] == pytest.approx(-M1 * GRAVITY * LC1 * math.cos(q), abs=1e-13)
        # 1e-8: central differences, truncation and rounding both ~1e-10 here.
        assert model.gravity_stiffness([q])[0, 0] == pytest.approx(M1 * GRAVITY * LC1 * math.sin(q), abs=1e-8)
        assert model.mass_matrix([q])[0, 0] == pytest.approx(IYY1 + M1 * LC1 ** 2, abs=1e-15)
    scaled = RigidBodyModel(arm, mass_scale=1.2, inertia_scale=[0.7])
    assert scaled.mass_matrix([0.3])[0, 0] == pytest.approx(0.7 * IYY1 + 1.2 * M1 * LC1 ** 2, abs=1e-15)
    assert scaled.gravity([0.3])[0] == pytest.approx(1.2 * model.gravity([0.3])[0], rel=1e-14)
    assert model.mass_matrix([0.3])[0, 0] == pytest.approx(IYY1 + M1 * LC1 ** 2, abs=1e-15)   # unchanged


def test_linear_model_with_gravity_stiffness():
    """Link row at the wound equilibrium: M q'' = k(φ − q) − ∂G/∂q (q − q*) + …"""
    arm = flexible_arm_from_urdf(DATA / "one_joint_arm.urdf", ONE_VALUES)
    model = RigidBodyModel(arm)
    q_star = 0.4
    M = IYY1 + M1 * LC1 ** 2
    dG = M1 * GRAVITY * LC1 * math.sin(q_star)
    plain = model.linear_model(q_star=[q_star])
    lin = model.linear_model(q_star=[q_star], gravity_stiffness=True)
    assert plain.A[3, 1] == pytest.approx(-2000.0 / M, rel=1e-14)
    assert lin.A[3, 1] == pytest.approx((-2000.0 - dG) / M, rel=1e-9)
    np.testing.assert_array_equal(np.delete(lin.A, 3, axis=0), np.delete(plain.A, 3, axis=0))


def test_equilibrium_winds_the_springs():
    arm = flexible_arm_from_urdf(DATA / "seven_joint_arm.urdf", SEVEN_VALUES)
    model = RigidBodyModel(arm)
    q0 = np.array([0.3, 0.6, -0.2, -1.0, 0.4, 0.8, 0.1])
    phi0, tau = model.equilibrium(q0)
    G = model.gravity(q0)
    # 1e-12: φ0 − q0 = G/k is ~1e-3 rad, recovering G from it loses ~3 digits to rounding.
    np.testing.assert_allclose(np.asarray(SEVEN_VALUES["k"]) * (phi0 - q0), G, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(tau, G)
    assert np.abs(G[1]) > 10   # the shoulder really carries the arm (~ 40 N m)


def hold_diagram(arm, tau):
    builder = DiagramBuilder()
    plant, idx = add_flexible_arm_plant(builder, arm)
    fr = builder.AddSystem(FrictionAndDisturbance(arm.params.replace(friction=False), idx))
    builder.Connect(plant.get_state_output_port(), fr.get_input_port())
    builder.Connect(fr.get_output_port(), plant.get_applied_generalized_force_input_port())
    src = builder.AddSystem(ConstantVectorSource(np.asarray(tau, float)))
    builder.Connect(src.get_output_port(), plant.get_actuation_input_port())
    return builder.Build(), plant, idx


def max_speed(arm, x0, tau, duration):
    diagram, plant, idx = hold_diagram(arm, tau)
    simulator = Simulator(diagram)
    # Error control alone lets the step grow to its 0.1 s default maximum at rest (the error
    # estimate is ~0 there), far beyond RK3's stability for the gear modes (up to ~2e3 1/s on the
    # wrist): the rounding residue then grows (1e-5 rad/s after 1 s). 1e-4 s keeps h·|λ| < 0.3.
    simulator.get_mutable_integrator().set_maximum_step_size(1e-4)
    ctx = simulator.get_mutable_context()
    plant.SetPositionsAndVelocities(plant.GetMyMutableContextFromRoot(ctx), idx.drake_state(x0))
    nj = idx.num_joints
    T = idx.link_side_map()
    peak = [0.0]

    def monitor(root):
        x = T @ plant.GetPositionsAndVelocities(plant.GetMyContextFromRoot(root))
        peak[0] = max(peak[0], np.abs(x[3 * nj:]).max())

    simulator.set_monitor(monitor)
    simulator.AdvanceTo(duration)
    return peak[0]


@pytest.mark.parametrize("urdf,values,q0", [
    ("seven_joint_arm.urdf", SEVEN_VALUES, [0.3, 0.6, -0.2, -1.0, 0.4, 0.8, 0.1]),
    ("one_joint_arm.urdf", ONE_VALUES, [-0.5]),
])
def test_open_loop_holds_still_at_the_gravity_equilibrium(urdf, values, q0):
    """Friction off, springs wound, the holding torque as constant actuation: |q'| < 1e-9 rad/s over
    1 s (the equilibrium is exact up to rounding). Without the holding torque the arm falls."""
    arm = flexible_arm_from_urdf(DATA / urdf, values)
    model = RigidBodyModel(arm)
    phi0, tau = model.equilibrium(q0)
    assert max_speed(arm, rest_state(phi0, q0), tau, 1.0) < 1e-9
    assert max_speed(arm, rest_state(phi0, q0), np.zeros_like(tau), 0.05) > 1e-3


def test_seven_joint_model_is_the_flexible_plants_link_block(rng):
    """M(q) from the rigid URDF equals the δ-δ block of the converted flexible plant's mass matrix."""
    arm = flexible_arm_from_urdf(DATA / "seven_joint_arm.urdf", SEVEN_VALUES)
    model = RigidBodyModel(arm)
    plant, idx = add_flexible_arm_plant(None, arm)
    ctx = plant.CreateDefaultContext()
    q = rng.uniform(-2, 2, 7)
    plant.SetPositions(ctx, idx.drake_state(rest_state(q, q))[:14])
    M = plant.CalcMassMatrix(ctx)[np.ix_(idx.spring_positions, idx.spring_positions)]
    np.testing.assert_allclose(model.mass_matrix(q), M, atol=1e-12, rtol=0)
    lin = model.linear_model(q_star=q)
    assert lin.A.shape == (28, 28) and lin.B.shape == (28, 7)
    np.testing.assert_allclose(lin.E[21:], np.linalg.inv(model.mass_matrix(q)), rtol=1e-12)


@pytest.mark.parametrize("kwargs,words", [
    ({"mass_scale": (1.0, 1.1)}, ["model.mass_scale has 2 values", "7 controlled joints"]),
    ({"inertia_scale": 0.0}, ["model.inertia_scale", "> 0"]),
    ({"gravity_vector": (0, 9.81)}, ["plant.gravity_vector", "3 finite numbers"]),
])
def test_bad_model_input_is_one_line_error(kwargs, words):
    arm = flexible_arm_from_urdf(DATA / "seven_joint_arm.urdf", SEVEN_VALUES)
    with pytest.raises(UserInputError) as err:
        RigidBodyModel(arm, **kwargs)
    assert "\n" not in str(err.value) and all(w in str(err.value) for w in words), str(err.value)
    with pytest.raises(UserInputError, match="plant.k"):
        RigidBodyModel(arm).equilibrium(np.zeros(7), k=[1.0, 2.0])


def test_ptc_on_the_seven_joint_urdf_model_tracks_at_frames():
    """PTC (§4) designed on the 7-joint arm's §3 model at q0 (M(q0) and ∂G/∂q from the URDF), run on
    the exact ZOH discretisation of that model: at every frame q = y_d within 1e-9 rad (rounding
    amplified by cond(B_l) ~ 4e6 from 1e-16; the issue's acceptance figure)."""
    from multirate_arm.systems.models.discretization import discretize
    from multirate_arm.systems.feedforward.multirate_feedforward import MultirateFeedforward, ptc_feedforward
    from multirate_arm.systems.feedforward.trajectory import rest_to_rest

    arm = flexible_arm_from_urdf(DATA / "seven_joint_arm.urdf", SEVEN_VALUES)
    q0 = np.array([0.3, 0.6, -0.2, -1.0, 0.4, 0.8, 0.1])
    lin = RigidBodyModel(arm).linear_model(q_star=q0, gravity_stiffness=True)
    traj = rest_to_rest(np.zeros(7), [0.5, 0.4, 0.3, 0.5, 0.6, 0.8, 1.0], 0.1, 1.0)
    N, Ts = 4, 2e-3
    ff = MultirateFeedforward(lin.A, lin.B, Ts, N, traj, 1.2)
    U = ptc_feedforward(ff.A_l, ff.B_l, ff.x_r[::N], N)
    As, Bs = discretize(lin.A, lin.B, Ts)
    x = ff.x_r[0].copy()
    worst = 0.0
    for i, frame in enumerate(U):
        for u in frame:
            x = As @ x + Bs @ u
        t = (i + 1) * N * Ts
        worst = max(worst, np.abs(x[7:14] - traj.evaluate(t)[0][0]).max())
    assert worst <= 1e-9
    assert 1e5 < ff.cond_Bl < 1e9


@pytest.mark.parametrize("resource", ["drake/examples/acrobot/Acrobot.urdf", "drake/examples/pendulum/Pendulum.urdf"])
def test_urdfs_shipped_with_drake_give_drakes_own_models(resource, rng):
    """Third-party URDFs (their own world weld, a world link with an <inertial>, a transmission on one
    joint, collision geometry): M(q), C(q, q')q', G(q) equal those of Drake's plant of the file itself."""
    from pydrake.common import FindResourceOrThrow
    from pydrake.multibody.parsing import Parser
    from pydrake.multibody.plant import MultibodyPlant

    path = FindResourceOrThrow(resource)
    arm = flexible_arm_from_urdf(path, dict(Im=1e-4, n=100, k=1e3))
    model = RigidBodyModel(arm)
    plant = MultibodyPlant(0.0)
    Parser(plant).AddModels(path)
    plant.Finalize()
    ctx = plant.CreateDefaultContext()
    order = [plant.GetJointByName(j).position_start() for j in arm.joints]
    for _ in range(5):
        q, qd = rng.uniform(-2, 2, arm.num_joints), rng.uniform(-2, 2, arm.num_joints)
        qq, vv = np.zeros(plant.num_positions()), np.zeros(plant.num_velocities())
        qq[order], vv[order] = q, qd
        plant.SetPositions(ctx, qq)
        plant.SetVelocities(ctx, vv)
        P = np.ix_(order, order)
        np.testing.assert_allclose(model.mass_matrix(q), plant.CalcMassMatrix(ctx)[P], atol=1e-12, rtol=0)
        np.testing.assert_allclose(model.bias(q, qd), plant.CalcBiasTerm(ctx)[order], atol=1e-12, rtol=0)
        np.testing.assert_allclose(model.gravity(q), -plant.CalcGravityGeneralizedForces(ctx)[order],
                                   atol=1e-12, rtol=0)
