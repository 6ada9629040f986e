"""The symbolic plant is the MultibodyPlant's equations of motion from the same URDF (DESIGN §1)."""

import warnings

import numpy as np
import pytest
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource
from pydrake.multibody.plant import MultibodyPlant

from conftest import three_joint_params
from multirate_arm.systems.plant.arm_plant import add_arm_plant, arm_urdf
from multirate_arm.systems.plant.friction_disturbance import FrictionAndDisturbance, friction_expressions
from multirate_arm.systems.plant.parameters import ArmParameters, mass_matrix_table1
from multirate_arm.systems.plant.symbolic_plant import (MAX_SYMBOLIC_JOINTS, SymbolicArmPlant, SymbolicPlantFallback,
                                                  add_symbolic_arm_plant, random_state_and_inputs,
                                                  symbolic_arm_dynamics)

ARMS = {
    "2-joint": ArmParameters(),
    "2-joint-gravity": ArmParameters(gravity=True),
    "3-joint": three_joint_params(),
    "3-joint-gravity": three_joint_params(gravity=True),
}


def derivatives(system, context, x, u, Q):
    system.SetPositionsAndVelocities(context, x)
    system.get_actuation_input_port().FixValue(context, u)
    system.get_applied_generalized_force_input_port().FixValue(context, Q)
    return system.EvalTimeDerivatives(context).CopyToVector()


@pytest.mark.parametrize("name", list(ARMS))
def test_derivatives_equal_the_multibody_plants(name, rng):
    params = ARMS[name]
    mbp, idx = add_arm_plant(None, params)
    # The C++ system itself (built directly: 3 joints are above the fallback limit).
    symbolic = SymbolicArmPlant(symbolic_arm_dynamics(params, check_states=0))
    mbp_context, sym_context = mbp.CreateDefaultContext(), symbolic.CreateDefaultContext()
    worst = 0.0
    for _ in range(50):
        x, u, Q = random_state_and_inputs(rng, idx)
        reference = derivatives(mbp, mbp_context, x, u, Q)
        value = derivatives(symbolic, sym_context, x, u, Q)
        worst = max(worst, np.abs(value - reference).max() / np.abs(reference).max())
    # 1e-12 of the derivative scale: the same equations, different rounding only (the
    # MultibodyPlant's articulated-body recursion against the symbolic closed form).
    assert worst <= 1e-12


@pytest.mark.parametrize("name", ["2-joint", "3-joint"])
def test_link_mass_matrix_and_motor_inertia(name, rng):
    """M(q) taken from the symbolic plant is the §1 one; J_m = n² Im (Table 1)."""
    params = ARMS[name]
    mbp, idx = add_arm_plant(None, params)
    dynamics = symbolic_arm_dynamics(params, check_states=0)
    np.testing.assert_allclose(dynamics.motor_inertia, params.Jm, rtol=1e-13)
    context = mbp.CreateDefaultContext()
    for _ in range(10):
        x, _, _ = random_state_and_inputs(rng, idx)
        env = dict(zip(dynamics.state, x))
        M = np.array([[e.Evaluate(env) for e in row] for row in dynamics.mass_matrix])
        if params.num_joints == 2:
            expected = mass_matrix_table1(params, x[idx.motor_positions[1]] + x[idx.spring_positions[1]])
        else:
            mbp.SetPositionsAndVelocities(context, x)
            expected = mbp.CalcMassMatrix(context)[np.ix_(idx.spring_velocities, idx.spring_velocities)]
        np.testing.assert_allclose(M, expected, rtol=0, atol=1e-13 * np.abs(expected).max())


def test_motor_rows_are_the_section1_motor_equation(rng):
    """J_m φ'' = τ − D_m φ' + k δ + d_n δ' + f_φ (Q_φ − Q_δ = f_φ), evaluated from the expressions."""
    params = ArmParameters()
    dynamics = symbolic_arm_dynamics(params, check_states=0)
    idx = dynamics.indices
    nq = idx.num_positions
    for _ in range(10):
        x, u, Q = random_state_and_inputs(rng, idx)
        env = dict(zip(dynamics.state, x)) | dict(zip(dynamics.actuation, u)) | dict(zip(dynamics.generalized_force, Q))
        f = np.array([e.Evaluate(env) for e in dynamics.derivatives])
        delta, dphi = x[idx.spring_positions], x[nq + idx.motor_velocities]
        ddelta = x[nq + idx.spring_velocities]
        f_phi = Q[idx.motor_velocities] - Q[idx.spring_velocities]
        expected = (u - params.vector("Dm") * dphi + params.vector("k") * delta + params.vector("dn") * ddelta
                    + f_phi) / params.Jm
        np.testing.assert_allclose(f[nq + idx.motor_velocities], expected, rtol=1e-13)
        np.testing.assert_array_equal(f[:nq], x[nq:])


def test_ports_and_state_layout_equal_the_multibody_plants():
    params = ArmParameters()
    mbp, idx = add_arm_plant(None, params)
    symbolic, sym_idx = add_symbolic_arm_plant(None, params)
    assert isinstance(symbolic, SymbolicArmPlant)
    for field in ("motor_positions", "spring_positions", "motor_velocities", "spring_velocities"):
        np.testing.assert_array_equal(getattr(sym_idx, field), getattr(idx, field))
    for getter in ("get_actuation_input_port", "get_applied_generalized_force_input_port", "get_state_output_port"):
        a, b = getattr(mbp, getter)(), getattr(symbolic, getter)()
        assert (b.get_name(), b.size()) == (a.get_name(), a.size())
    assert (symbolic.num_positions(), symbolic.num_velocities(), symbolic.num_actuated_dofs()) == \
        (mbp.num_positions(), mbp.num_velocities(), mbp.num_actuated_dofs())
    # The state output does not depend on the inputs (the diagram closes friction on it).
    state = symbolic.get_state_output_port().get_index()
    assert not any(symbolic.HasDirectFeedthrough(i, state) for i in range(symbolic.num_input_ports()))
    context = symbolic.CreateDefaultContext()
    x = np.arange(1.0, 9.0)
    symbolic.SetPositionsAndVelocities(context, x)
    np.testing.assert_array_equal(symbolic.get_state_output_port().Eval(context), x)
    np.testing.assert_array_equal(symbolic.GetPositionsAndVelocities(context), x)


def simulate_arm(add_plant, params, t_final=0.5):
    """The arm wired as ``arm_diagram.add_simulated_arm`` does (friction on the state output), a
    constant torque, RK3 at T_s/4 fixed steps; returns the final Drake state."""
    builder = DiagramBuilder()
    plant, idx = add_plant(builder, params)
    friction = builder.AddSystem(FrictionAndDisturbance(params, idx, [5.0, -2.0], t_on=0.2))
    builder.Connect(plant.get_state_output_port(), friction.get_input_port())
    builder.Connect(friction.get_output_port(), plant.get_applied_generalized_force_input_port())
    torque = builder.AddSystem(ConstantVectorSource([40.0, -15.0]))
    builder.Connect(torque.get_output_port(), plant.get_actuation_input_port())
    diagram = builder.Build()
    simulator = Simulator(diagram)
    ApplySimulatorConfig(SimulatorConfig(integration_scheme="runge_kutta3", max_step_size=5e-4,
                                         use_error_control=False), simulator)
    context = simulator.get_mutable_context()
    x0 = idx.drake_state([0.3, -0.2, 0.3, -0.2, 0, 0, 0, 0])
    plant.SetPositionsAndVelocities(plant.GetMyMutableContextFromRoot(context), x0)
    simulator.AdvanceTo(t_final)
    return x0, plant.get_state_output_port().Eval(plant.GetMyContextFromRoot(context))


def test_open_loop_run_equals_the_multibody_plants():
    params = ArmParameters(gravity=True)
    x0, reference = simulate_arm(add_arm_plant, params)
    _, value = simulate_arm(add_symbolic_arm_plant, params)
    # 0.5 s with friction, gravity and a disturbance step: derivatives equal to ~1e-15 of their
    # scale stay within 1e-9 (rad, rad/s) over 1000 steps of this damped arm.
    assert np.abs(value - reference).max() <= 1e-9
    assert np.abs(reference - x0).max() > 0.05   # the arm did move


@pytest.mark.parametrize("name", ["2-joint", "2-joint-gravity"])
def test_friction_inside_the_equations_equals_the_friction_system(name, rng):
    """The symbolic plant with the friction law in its equations (the arm diagram's symbolic
    plant) has the derivatives of the plant closed by FrictionAndDisturbance, at random states
    (velocities across the Coulomb regularisation, ±50 ε) and inputs, to 1e-12 of their scale."""
    params = ARMS[name]
    plain, idx = add_symbolic_arm_plant(None, params)
    merged, _ = add_symbolic_arm_plant(None, params, friction=friction_expressions)
    assert merged.includes_friction and not plain.includes_friction
    law = FrictionAndDisturbance(params, idx)
    law_context = law.CreateDefaultContext()
    a, b = plain.CreateDefaultContext(), merged.CreateDefaultContext()
    for _ in range(40):
        x = np.concatenate([rng.uniform(-1, 1, 4), rng.uniform(-50, 50, 4) * params.coulomb_velocity])
        u, Q = rng.normal(size=2) * 50, rng.normal(size=4) * 5
        law.get_input_port().FixValue(law_context, x)
        friction = law.get_output_port().Eval(law_context)
        reference = derivatives(plain, a, x, u, Q + friction)
        value = derivatives(merged, b, x, u, Q)
        assert np.abs(value - reference).max() <= 1e-12 * np.abs(reference).max()


def _count(e, kind) -> int:
    from pydrake.symbolic import Expression

    if e.get_kind() == kind:
        return 1 + sum(_count(a, kind) for a in e.Unapply()[1] if isinstance(a, Expression))
    if e.get_kind().name in ("Constant", "Var"):
        return 0
    return sum(_count(a, kind) for a in e.Unapply()[1] if isinstance(a, Expression))


def test_collected_sums_keep_the_values_and_let_the_friction_terms_cancel(rng):
    """``collected_sums`` distributes each constant multiple of a sum into the sum around it:
    the same values (to rounding) with fewer nodes. In the two-link arm's equations with the
    friction law inside, a link's Coulomb term reaches δ'' once through q'' and twice, with
    opposite signs, through φ'' (the link force acts on the motor and the spring coordinate):
    collected, those cancel, and the tanh evaluations per derivative evaluation halve (16 → 8)."""
    from pydrake.symbolic import Expression, ExpressionKind, Variable, tanh

    from multirate_arm.systems.plant.symbolic_plant import collected_sums, expression_size

    a, b, c = Variable("a"), Variable("b"), Variable("c")
    e = 2.0 * (a + tanh(b)) - 2.0 * (tanh(b) - 3.0 * (c + 1.0)) + 0.5 * ((a + b) * c)
    collected = collected_sums(e)
    assert _count(collected, ExpressionKind.Tanh) == 0 and _count(e, ExpressionKind.Tanh) == 2
    for _ in range(20):
        env = dict(zip((a, b, c), rng.normal(size=3)))
        assert collected.Evaluate(env) == pytest.approx(e.Evaluate(env), rel=1e-15, abs=1e-15)
    params = ArmParameters()
    dynamics = symbolic_arm_dynamics(params, check_states=0)
    Q = friction_expressions(params, dynamics.indices, dynamics.state)
    total = {q: Expression(q) + f for q, f in zip(dynamics.generalized_force, Q)}
    raw = [e.Substitute(total) for e in dynamics.derivatives]
    plant = SymbolicArmPlant(dynamics, Q)
    kept = [collected_sums(e) for e in raw]
    assert sum(_count(e, ExpressionKind.Tanh) for e in raw) == 16
    assert sum(_count(e, ExpressionKind.Tanh) for e in kept) == 8
    assert sum(map(expression_size, kept)) < 0.75 * sum(map(expression_size, raw))
    variables = list(dynamics.state) + list(dynamics.inputs)
    for _ in range(20):
        values = np.concatenate([rng.uniform(-1, 1, 4), rng.uniform(-50, 50, 4) * params.coulomb_velocity,
                                 rng.normal(size=6) * 10])
        env = dict(zip(variables, values))
        before = np.array([e.Evaluate(env) for e in raw])
        after = np.array([e.Evaluate(env) for e in kept])
        assert np.abs(after - before).max() <= 1e-13 * np.abs(before).max()
    assert plant.includes_friction   # the plant's own equations are the collected ones
    assert [plant.equations.dynamics_for_variable(x).EqualTo(e) for x, e in zip(dynamics.state, kept)] == [True] * 8


def test_fallback_above_the_joint_limit_gives_a_note():
    params = three_joint_params()
    assert params.num_joints > MAX_SYMBOLIC_JOINTS
    builder = DiagramBuilder()
    with pytest.warns(SymbolicPlantFallback) as record:
        plant, idx = add_symbolic_arm_plant(builder, params)
    assert isinstance(plant, MultibodyPlant) and idx.num_joints == 3
    message = next(str(w.message) for w in record if w.category is SymbolicPlantFallback)
    assert "3 joints" in message and "MultibodyPlant" in message and "\n" not in message


def test_fallback_for_a_urdf_without_the_structure(tmp_path):
    """Spring joint 2 off the motor axis: the link pose depends on φ and δ apart; the note says so."""
    params = ArmParameters()
    text = arm_urdf(params)
    marker = '<joint name="spring_2" type="continuous">\n    <parent link="rotor_2"/>\n    <child link="link_2"/>\n    <origin xyz="0 0 0"'
    assert marker in text
    path = tmp_path / "offset.urdf"
    path.write_text(text.replace(marker, marker.replace('xyz="0 0 0"', 'xyz="0.05 0 0"')))
    with pytest.warns(SymbolicPlantFallback) as record:
        plant, _ = add_symbolic_arm_plant(None, params, urdf_path=str(path))
    assert isinstance(plant, MultibodyPlant)
    message = next(str(w.message) for w in record if w.category is SymbolicPlantFallback)
    assert "cannot be written symbolically" in message and "\n" not in message


def test_no_note_within_the_limit():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        plant, _ = add_symbolic_arm_plant(None, ArmParameters())
    assert isinstance(plant, SymbolicArmPlant)


def test_the_flagship_on_the_symbolic_plant_equals_the_multibody_plant_with_gravity():
    """sim.plant = "symbolic" in a whole closed loop under gravity (the start at the gravity
    equilibrium takes G(q0) from the MultibodyPlant of the same URDF): the logs agree to 1e-9 rad."""
    from multirate_arm.diagrams.config import load_config
    from multirate_arm.diagrams.outputs.runner import simulate_config

    runs = {plant: simulate_config(load_config("mr_ff_observer", None, [f'sim.plant="{plant}"', "plant.gravity=true",
                                                                        "sim.t_final=1.2"]))[1]
            for plant in ("full", "symbolic")}
    for column in ("q1", "q2", "phi1", "phi2", "tau1", "tau2"):
        np.testing.assert_allclose(runs["symbolic"].columns[column], runs["full"].columns[column], rtol=0,
                                   atol=1e-9 if column[0] != "t" else 1e-6)


def test_in_a_builder_the_plant_is_two_systems_added_flat():
    """add_symbolic_arm_plant with a builder adds the equations and their input multiplexer to it
    directly (``SymbolicArmSystems``): the symbolic flagship's diagram has no sub-diagram (one on
    the derivative path cost about 5 % of the run), and the handle sets and reads the state."""
    from pydrake.systems.framework import Diagram

    from multirate_arm.diagrams.config import load_config
    from multirate_arm.diagrams.wiring.scenario_builders import build_scenario
    from multirate_arm.systems.plant.symbolic_plant import SymbolicArmSystems

    scenario = build_scenario(load_config("mr_ff_observer", None, ['sim.plant="symbolic"']))
    systems = scenario.diagram.GetSystems()
    assert not [s.get_name() for s in systems if isinstance(s, Diagram)]
    assert {"flexible_arm", "flexible_arm_inputs"} <= {s.get_name() for s in systems}
    plant = scenario.arm.plant
    assert isinstance(plant, SymbolicArmSystems) and plant.get_name() == "flexible_arm"
    context = scenario.diagram.CreateDefaultContext()
    x = np.arange(1.0, 9.0) * 0.01
    plant.SetPositionsAndVelocities(plant.GetMyMutableContextFromRoot(context), x)
    np.testing.assert_array_equal(plant.GetPositionsAndVelocities(plant.GetMyContextFromRoot(context)), x)
    np.testing.assert_array_equal(plant.get_state_output_port().Eval(plant.GetMyContextFromRoot(context)), x)
    with pytest.raises(RuntimeError, match="root Diagram's Context"):   # as the MultibodyPlant refuses it
        plant.SetPositionsAndVelocities(context, x)
    plant.get_actuation_input_port().FixValue(plant.inputs.GetMyMutableContextFromRoot(context), np.zeros(2))
