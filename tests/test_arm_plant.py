"""The Drake plant is exactly the §1 model (DESIGN §1)."""

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from conftest import three_joint_params
from multirate_arm.systems.plant.arm_plant import GRAVITY, add_arm_plant, arm_urdf, shipped_urdf
from multirate_arm.systems.plant.friction_disturbance import FrictionAndDisturbance
from multirate_arm.systems.plant.parameters import ArmParameters, mass_matrix_table1


def coordinate_map(indices):
    """T with q = T [φ_drake..δ_drake] (positions) for the link angles."""
    nj = indices.num_joints
    T = np.zeros((nj, indices.num_positions))
    T[np.arange(nj), indices.motor_positions] = 1
    T[np.arange(nj), indices.spring_positions] = 1
    return T


@pytest.mark.parametrize("params", [ArmParameters(), three_joint_params()], ids=["2-joint", "3-joint"])
def test_mass_matrix_is_TtMT_plus_motor_inertia(params, rng):
    plant, idx = add_arm_plant(None, params)
    ctx = plant.CreateDefaultContext()
    T = coordinate_map(idx)
    for _ in range(20):
        s = rng.uniform(-math.pi, math.pi, plant.num_positions())
        plant.SetPositions(ctx, s)
        M_drake = plant.CalcMassMatrix(ctx)
        if params.num_joints == 2:
            M_link = mass_matrix_table1(params, (T @ s)[1])
        else:
            # 3 joints: the link mass matrix is the δ-δ block (no closed form needed, §1 says
            # Tᵀ M T has identical φ-φ, φ-δ, δ-δ blocks apart from J_m).
            M_link = M_drake[np.ix_(idx.spring_positions, idx.spring_positions)]
        expected = T.T @ M_link @ T
        expected[idx.motor_positions, idx.motor_positions] += params.Jm
        # 1e-12: both are sums of a few O(1) products, exact up to rounding.
        np.testing.assert_allclose(M_drake, expected, atol=1e-12, rtol=0)


def test_table1_parameters_round_trip():
    p = ArmParameters.table1()
    assert (p.Mr1, p.Mr2, p.R) == pytest.approx((2.21, 0.42, 0.2), abs=1e-15)
    np.testing.assert_allclose(p.Jm, [161**2 * 2.45e-4, 121**2 * 7.62e-5])
    assert p.Jm[0] == pytest.approx(6.35, abs=0.01) and p.Jm[1] == pytest.approx(1.116, abs=0.001)


def test_shipped_urdf_is_the_table1_arm():
    assert shipped_urdf() == arm_urdf(ArmParameters())


def section1_accelerations(p: ArmParameters, phi, q, dphi, dq, tau, d_link, d_motor, on):
    """The §1 equations, written independently of the package, solved for (φ'', q'')."""
    assert p.num_joints == 2
    eps = p.coulomb_velocity
    c = 1.0 if p.friction else 0.0
    K, Dm, Dr, Dn = (np.asarray(getattr(p, f)) for f in ("k", "Dm", "Dr", "dn"))
    DmC, DrC = np.asarray(p.DmC) * c, np.asarray(p.DrC) * c
    Jm = np.asarray(p.n) ** 2 * np.asarray(p.Im)
    spring = K * (phi - q) + Dn * (dphi - dq)
    ddphi = (tau + on * d_motor - Dm * dphi - DmC * np.tanh(dphi / eps) - spring) / Jm
    Mr1, Mr2, R = 2.21, 0.42, 0.2
    s2, c2 = math.sin(q[1]), math.cos(q[1])
    M = np.array([[Mr1 + Mr2 + 2 * R * c2, Mr2 + R * c2], [Mr2 + R * c2, Mr2]])
    Cqd = np.array([-R * s2 * (2 * dq[0] * dq[1] + dq[1] ** 2), R * s2 * dq[0] ** 2])
    G = np.zeros(2)
    if p.gravity:
        m1, lc1, l1, m2, lc2 = 5.0, 0.2, 0.4, 2.5, 0.2
        G = GRAVITY * np.array([(m1 * lc1 + m2 * l1) * math.cos(q[0]) + m2 * lc2 * math.cos(q[0] + q[1]),
                                m2 * lc2 * math.cos(q[0] + q[1])])
    ddq = np.linalg.solve(M, spring + on * d_link - Cqd - Dr * dq - DrC * np.tanh(dq / eps) - G)
    return ddphi, ddq


@pytest.mark.parametrize("friction,gravity,side", [(True, False, "link"), (False, False, "link"),
                                                   (True, True, "motor"), (False, True, "link")])
def test_time_derivatives_equal_section1(friction, gravity, side, rng):
    params = ArmParameters(friction=friction, gravity=gravity)
    d = np.array([5.0, -2.5])
    builder = DiagramBuilder()
    plant, idx = add_arm_plant(builder, params)
    fr = builder.AddSystem(FrictionAndDisturbance(params, idx, d, t_on=0.0, side=side))
    builder.Connect(plant.get_state_output_port(), fr.get_input_port())
    builder.Connect(fr.get_output_port(), plant.get_applied_generalized_force_input_port())
    tau_src = builder.AddSystem(ConstantVectorSource(np.zeros(2)))
    builder.Connect(tau_src.get_output_port(), plant.get_actuation_input_port())
    diagram = builder.Build()
    ctx = diagram.CreateDefaultContext()
    T = idx.link_side_map()
    for _ in range(10):
        x = np.concatenate([rng.uniform(-1, 1, 4) * [1, 1, 1.001, 1.001], rng.uniform(-0.05, 0.05, 4)])
        x[2:4] = x[0:2] + rng.uniform(-2e-3, 2e-3, 2)  # small gear deflection, as in operation
        tau = rng.uniform(-50, 50, 2)
        tau_src.get_mutable_source_value(tau_src.GetMyMutableContextFromRoot(ctx)).set_value(tau)
        plant.SetPositionsAndVelocities(plant.GetMyMutableContextFromRoot(ctx), idx.drake_state(x))
        xdot = T @ diagram.EvalTimeDerivatives(ctx).CopyToVector()[:8]
        d_link = d if side == "link" else np.zeros(2)
        d_motor = d if side == "motor" else np.zeros(2)
        ddphi, ddq = section1_accelerations(params, x[0:2], x[2:4], x[4:6], x[6:8], tau, d_link, d_motor, 1.0)
        np.testing.assert_allclose(xdot[0:4], x[4:8], atol=1e-14)
        # 1e-9 relative: accelerations are O(1..1e3); the two computations differ by rounding only.
        np.testing.assert_allclose(xdot[4:6], ddphi, rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose(xdot[6:8], ddq, rtol=1e-9, atol=1e-9)


def test_disturbance_switches_on_at_t_on():
    params = ArmParameters(friction=False)
    plant, idx = add_arm_plant(None, params)
    fr = FrictionAndDisturbance(params, idx, [5.0, 2.5], t_on=0.5, side="link")
    ctx = fr.CreateDefaultContext()
    fr.get_input_port().FixValue(ctx, np.zeros(8))
    assert np.all(fr.get_output_port().Eval(ctx) == 0)
    sim = Simulator(fr, ctx)
    sim.AdvanceTo(0.4999)
    assert np.all(fr.get_output_port().Eval(ctx) == 0)
    sim.AdvanceTo(0.5001)
    # Link-side d enters both the φ and δ rows of the generalized force (Q = G [f_φ; f_q]).
    np.testing.assert_array_equal(fr.get_output_port().Eval(ctx), idx.link_force_map() @ [0, 0, 5.0, 2.5])


def test_energy_conserved_without_damping():
    params = ArmParameters(Dm=(0, 0), Dr=(0, 0), dn=(0, 0), friction=False)
    builder = DiagramBuilder()
    plant, idx = add_arm_plant(builder, params)
    builder.ExportInput(plant.get_actuation_input_port())
    builder.ExportInput(plant.get_applied_generalized_force_input_port())
    diagram = builder.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    diagram.get_input_port(0).FixValue(ctx, np.zeros(2))
    diagram.get_input_port(1).FixValue(ctx, np.zeros(4))
    pc = plant.GetMyMutableContextFromRoot(ctx)
    x0 = np.array([0.1, -0.3, 0.1 + 3e-3, -0.3 - 2e-3, 0.5, -1.0, 0.8, 0.2])
    plant.SetPositionsAndVelocities(pc, idx.drake_state(x0))
    energy = lambda: plant.CalcKineticEnergy(pc) + plant.CalcPotentialEnergy(pc)
    e0 = energy()
    integrator = sim.get_mutable_integrator()
    integrator.set_target_accuracy(1e-9)
    worst = 0.0
    for t in np.linspace(0.1, 2.0, 20):
        sim.AdvanceTo(t)
        worst = max(worst, abs(energy() - e0))
    # RK3 at accuracy 1e-9 over 2 s of free motion with spring oscillations at ~120 rad/s:
    # the drift stays below 1e-6 of the initial energy (about 0.1 J of spring + kinetic energy).
    assert worst < 1e-6 * e0, (worst, e0)
    assert e0 > 0.05


def test_without_gravity_the_field_is_disabled_and_the_derivatives_are_those_of_a_zero_field(rng):
    """plant.gravity = false: the gravity field is zero and disabled on every model instance, so
    Drake skips it at each derivative evaluation; the derivatives are bit for bit those of an
    enabled field of zero (the plant the code built before)."""
    from pydrake.multibody.tree import ModelInstanceIndex

    params = ArmParameters(gravity=False)
    plant, idx = add_arm_plant(None, params)
    field = plant.gravity_field()
    assert not any(field.is_enabled(ModelInstanceIndex(i)) for i in range(plant.num_model_instances()))
    assert np.array_equal(field.gravity_vector(), np.zeros(3))
    # the same arm with the field on but zero (gravity on, a zero gravity vector)
    reference, _ = add_arm_plant(None, ArmParameters(gravity=True), gravity_vector=np.zeros(3))
    assert all(reference.gravity_field().is_enabled(ModelInstanceIndex(i)) for i in range(reference.num_model_instances()))
    a, b = plant.CreateDefaultContext(), reference.CreateDefaultContext()
    for _ in range(20):
        x = rng.normal(size=plant.num_multibody_states())
        u, Q = rng.normal(size=params.num_joints) * 10, rng.normal(size=plant.num_velocities())
        for p, c in ((plant, a), (reference, b)):
            p.SetPositionsAndVelocities(c, x)
            p.get_actuation_input_port().FixValue(c, u)
            p.get_applied_generalized_force_input_port().FixValue(c, Q)
        assert np.array_equal(plant.EvalTimeDerivatives(a).CopyToVector(),
                              reference.EvalTimeDerivatives(b).CopyToVector())
