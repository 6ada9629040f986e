"""A fixed explicit integration step from the arm's stiffest mode (systems/models/integration_step.py)."""

import math
import warnings
from pathlib import Path

import numpy as np
import pytest
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource

from multirate_arm.systems.errors import UserInputError
from multirate_arm.systems.plant.friction_disturbance import FrictionAndDisturbance
from multirate_arm.systems.models.integration_step import (
    RK2_SAFETY, RK3_SAFETY, IntegrationStepWarning, amplification, check_fixed_step, choose_fixed_step,
    rk3_amplification, rk3_stability_radius, rk3_stable_step)
from multirate_arm.systems.plant.parameters import ArmParameters, mass_matrix_table1
from multirate_arm.systems.models.rigid_body_model import RigidBodyModel, rest_state
from multirate_arm.systems.plant.urdf_arm import add_flexible_arm_plant, flexible_arm_from_urdf

DATA = Path(__file__).parent / "data"
TS = 2e-3
SEVEN_VALUES = dict(Im=(1.4e-4, 1.4e-4, 8e-5, 8e-5, 5e-5, 3e-5, 3e-5), n=(160, 160, 160, 160, 100, 160, 160),
                    k=(2e4, 2e4, 1e4, 1e4, 5e3, 3e3, 3e3), Dm=(10, 10, 5, 5, 3, 2, 2), dn=(10, 10, 5, 5, 3, 2, 2),
                    Dr=(5, 5, 3, 3, 2, 1, 1), DmC=(5, 5, 3, 3, 2, 1, 1), DrC=(5, 5, 3, 3, 2, 1, 1))
Q0 = np.array([0.3, 0.6, -0.2, -1.0, 0.4, 0.8, 0.1])


def test_rk3_stability_boundary_on_the_axes():
    """Real axis: the real root of R(z) = −1, i.e. z³/6 + z²/2 + z + 2 = 0 (−2.5127); imaginary: √3."""
    roots = np.roots([1 / 6, 1 / 2, 1, 2])
    real_root = roots[np.abs(roots.imag) < 1e-12].real[0]
    assert rk3_stability_radius(-1.0) == pytest.approx(-real_root, abs=1e-12)
    assert rk3_stability_radius(-1e-12 + 1j) == pytest.approx(math.sqrt(3), abs=1e-9)
    r = rk3_stability_radius(-1 + 1j)
    u = (-1 + 1j) / math.sqrt(2)
    assert abs(rk3_amplification(r * u)) == pytest.approx(1.0, abs=1e-12)
    assert abs(rk3_amplification(0.99 * r * u)) < 1 < abs(rk3_amplification(1.01 * r * u))
    assert rk3_stability_radius(0) == math.inf and rk3_stability_radius(1 + 1j) == 0


def test_stable_step_is_the_boundary_of_the_limiting_mode(rng):
    lam = -rng.uniform(1, 1e4, 6) + 1j * rng.uniform(-1e4, 1e4, 6)
    h, limiting = rk3_stable_step(np.r_[lam, 0.0])          # a rigid-body mode λ = 0 does not limit
    amp = np.abs(rk3_amplification(h * lam))
    assert amp.max() == pytest.approx(1.0, abs=1e-10) and np.all(amp <= 1 + 1e-10)
    assert abs(rk3_amplification(h * limiting)) == pytest.approx(1.0, abs=1e-10)
    assert np.abs(rk3_amplification(1.01 * h * lam)).max() > 1


def stuck_model_by_hand(p: ArmParameters, M):
    """The stuck model's A, dampings D + DC/ε written out here, independently of the module."""
    eps = p.coulomb_velocity
    Jinv, Minv = np.diag(1 / p.Jm), np.linalg.inv(M)
    K, Dn = np.diag(p.k), np.diag(p.dn)
    Dm = np.diag(np.add(p.Dm, np.divide(p.DmC, eps)))
    Dr = np.diag(np.add(p.Dr, np.divide(p.DrC, eps)))
    Z, I = np.zeros((2, 2)), np.eye(2)
    return np.block([[Z, Z, I, Z], [Z, Z, Z, I], [-Jinv @ K, Jinv @ K, -Jinv @ (Dm + Dn), Jinv @ Dn],
                     [Minv @ K, -Minv @ K, Minv @ Dn, -Minv @ (Dr + Dn)]])


def test_table1_default_quarter_period_passes():
    """Table 1 over q2 ∈ [0, π]: the limit is the stuck link mode (|λ| = 3.3e3 1/s at q2 = 0), and
    today's T_s/4 is within 2/3 of RK3's stability limit (no warning; chosen step = T_s/4)."""
    p = ArmParameters()
    Ms = [mass_matrix_table1(p, q2) for q2 in np.linspace(0, math.pi, 7)]
    with warnings.catch_warnings():
        warnings.simplefilter("error", IntegrationStepWarning)
        choice = check_fixed_step(TS / 4, p, Ms)
    assert choice.model == "stuck"
    lam_hand = max((np.linalg.eigvals(stuck_model_by_hand(p, M)) for M in Ms), key=lambda e: np.abs(e).max())
    assert abs(choice.stiffest_eigenvalue) == pytest.approx(np.abs(lam_hand).max(), rel=1e-12)
    assert choice.stable_step == pytest.approx(rk3_stability_radius(-1.0) / np.abs(lam_hand).max(), rel=1e-9)
    assert choose_fixed_step(p, Ms, period=TS).step == pytest.approx(TS / 4, rel=1e-15)
    # without friction the gear modes limit, and they allow far longer steps
    assert choose_fixed_step(p.replace(friction=False), Ms).model == "free"
    assert choose_fixed_step(p.replace(friction=False), Ms).step > 20 * choice.step


@pytest.fixture(scope="module")
def seven():
    arm = flexible_arm_from_urdf(DATA / "seven_joint_arm.urdf", SEVEN_VALUES)
    return arm, RigidBodyModel(arm)


def test_seven_joint_quarter_period_is_too_coarse(seven):
    """Wrist: DrC/ε = 100 N m s/rad over ~1e-3 kg m²: |λ| ~ 1e5 1/s; T_s/4 is refused with a warning."""
    arm, model = seven
    M = model.mass_matrix(Q0)
    with pytest.warns(IntegrationStepWarning, match=r"sim.max_step = 0.0005 s is too coarse.*stuck model"):
        choice = check_fixed_step(TS / 4, arm.params, M)
    assert abs(choice.stiffest_eigenvalue) > 5e4
    chosen = choose_fixed_step(arm.params, M, period=TS)
    assert chosen.step <= RK3_SAFETY * chosen.stable_step
    assert TS / chosen.step == pytest.approx(round(TS / chosen.step), abs=1e-9)


def end_state(arm, model, step, duration):
    """Fixed-step RK3 from the wound-spring rest with friction on and a torque step of a few N m."""
    phi0, tau = model.equilibrium(Q0)
    builder = DiagramBuilder()
    plant, idx = add_flexible_arm_plant(builder, arm)
    fr = builder.AddSystem(FrictionAndDisturbance(arm.params, idx))
    builder.Connect(plant.get_state_output_port(), fr.get_input_port())
    builder.Connect(fr.get_output_port(), plant.get_applied_generalized_force_input_port())
    src = builder.AddSystem(ConstantVectorSource(tau + 3.0 * np.sin(np.arange(1, 8))))
    builder.Connect(src.get_output_port(), plant.get_actuation_input_port())
    simulator = Simulator(builder.Build())
    ApplySimulatorConfig(SimulatorConfig(integration_scheme="runge_kutta3", max_step_size=step,
                                         use_error_control=False), simulator)
    ctx = simulator.get_mutable_context()
    plant.SetPositionsAndVelocities(plant.GetMyMutableContextFromRoot(ctx), idx.drake_state(rest_state(phi0, Q0)))
    simulator.AdvanceTo(duration)
    return idx.link_side_map() @ plant.GetPositionsAndVelocities(plant.GetMyContextFromRoot(ctx))


def test_chosen_step_is_accurate_where_the_quarter_period_is_not(seven):
    """Against the same integration at half the chosen step (RK3 error ∝ h³), after 30 ms: the
    chosen step agrees to < 1e-9 rad (0.0002 link-encoder count), T_s/4 is off by > 1e-4 rad."""
    arm, model = seven
    h = choose_fixed_step(arm.params, model.mass_matrix(Q0), period=TS).step
    ref = end_state(arm, model, h / 2, 0.03)[7:14]
    assert np.abs(end_state(arm, model, h, 0.03)[7:14] - ref).max() < 1e-9
    assert np.abs(end_state(arm, model, TS / 4, 0.03)[7:14] - ref).max() > 1e-4


@pytest.mark.parametrize("call,words", [
    (lambda p, M: check_fixed_step(0.0, p, M), ["sim.max_step = 0.0", "> 0"]),
    (lambda p, M: choose_fixed_step(p, np.eye(3)), ["2×2"]),
    (lambda p, M: choose_fixed_step(p, M, safety=1.5), ["safety", "(0, 1]"]),
    (lambda p, M: choose_fixed_step(p, M, period=-1.0), ["period", "> 0"]),
])
def test_bad_input_is_one_line_error(call, words):
    p = ArmParameters()
    with pytest.raises(UserInputError) as err:
        call(p, mass_matrix_table1(p, 0.0))
    assert "\n" not in str(err.value) and all(w in str(err.value) for w in words), str(err.value)


@pytest.mark.parametrize("Ts, step", [(1e-3, 2.5e-4), (2e-3, 5e-4), (4e-3, 5e-4), (8e-3, 5e-4)])
def test_default_step_of_the_two_link_arm_stays_within_its_stuck_modes_limit(Ts, step):
    """sim.max_step = 0 on the two-link arm: T_s/4, but at most 2/3 of RK3's limit on the Coulomb-stuck
    mode (0.76 ms), as T_s/m: from T_s = 4 ms on 0.5 ms. With T_s/4 = 1 ms at 4 ms the flagship was
    3.45 link counts off RK5 at 1e-11 (0.147 with 0.5 ms), and the feedforward alone at 6 ms 688
    counts instead of 9.8 (DESIGN §10). A user's coarser fixed step is warned about once."""
    from multirate_arm.diagrams.config import load_config
    from multirate_arm.diagrams.wiring.simulation import integrator_step, simulator_config

    config = load_config("mr_ff_observer", None, [f"timing.Ts={Ts}"])
    with warnings.catch_warnings():
        warnings.simplefilter("error", IntegrationStepWarning)
        assert integrator_step(config) == pytest.approx(step, rel=1e-12)
        assert simulator_config(config).max_step_size == pytest.approx(step, rel=1e-12)
    stable = choose_fixed_step(ArmParameters(), mass_matrix_table1(ArmParameters(), 0.0)).stable_step
    assert 7.5e-4 < stable < 7.6e-4 and step <= RK3_SAFETY * stable
    coarse = load_config("mr_ff_observer", None, [f"timing.Ts={Ts}", "sim.max_step=0.001"])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        integrator_step(coarse)
        simulator_config(coarse)
    assert [type(w.message) for w in caught] == [IntegrationStepWarning]


@pytest.mark.parametrize("scheme", ["explicit_euler", "runge_kutta2", "runge_kutta3", "bogacki_shampine3",
                                    "runge_kutta5"])
def test_stability_polynomial_is_what_drakes_integrator_does_in_one_step(scheme):
    """One fixed step of Drake's integrator on ẋ = λx (a real mode, and a complex pair as a 2×2
    rotation-scaling block) multiplies x by the module's R(hλ)."""
    from pydrake.systems.primitives import LinearSystem

    from multirate_arm.systems.models.integration_step import amplification

    for z in (-1.0, -1.5, -2.2, -0.3 + 1.2j, -2.0 + 0.5j):
        z = complex(z)
        A = np.array([[z.real, -z.imag], [z.imag, z.real]]) if z.imag else np.array([[z.real]])
        n = A.shape[0]
        system = LinearSystem(A, np.zeros((n, 1)), np.zeros((0, n)), np.zeros((0, 1)))
        simulator = Simulator(system)
        ApplySimulatorConfig(SimulatorConfig(integration_scheme=scheme, max_step_size=1.0, use_error_control=False),
                             simulator)
        context = simulator.get_mutable_context()
        system.get_input_port().FixValue(context, [0.0])
        context.SetContinuousState(np.eye(n)[0])
        simulator.AdvanceTo(1.0)
        assert simulator.get_integrator().get_num_steps_taken() == 1
        x = context.get_continuous_state_vector().CopyToVector()
        assert complex(x[0], x[1] if n == 2 else 0.0) == pytest.approx(complex(amplification(z, scheme)), abs=1e-13)


def test_stability_radii_of_the_other_schemes():
    """Explicit Euler: |1 + r e^{iθ}| = 1 at r = −2 cos θ (2 on the real axis, 0 on the imaginary one);
    RK2 1 + z + z²/2: 2 on the real axis, 0 on the imaginary one (|R(iy)|² = 1 + y⁴/4; a ray at
    Re u = −1e-14 leaves at r = (8e-14)^(1/3), where −2e-14 r + r⁴/4 = 0); RK5's
    boundary is where |R| = 1, inside it |R| < 1."""
    from multirate_arm.systems.models.integration_step import amplification, stability_radius

    for theta in (math.pi, 0.75 * math.pi, 0.55 * math.pi, 0.5001 * math.pi):
        assert stability_radius(np.exp(1j * theta), "explicit_euler") == pytest.approx(-2 * math.cos(theta), rel=1e-9)
    assert stability_radius(1j, "explicit_euler") == 0.0
    assert stability_radius(-1.0, "runge_kutta2") == pytest.approx(2.0, rel=1e-12)
    assert stability_radius(1j, "runge_kutta2") == 0.0
    assert stability_radius(-1e-14 + 1j, "runge_kutta2") == pytest.approx((8e-14) ** (1 / 3), rel=1e-9)
    for lam in (-1.0, -1 + 1j, -0.1 + 1j):
        r = stability_radius(lam, "runge_kutta5")
        u = lam / abs(lam)
        assert abs(amplification(r * u, "runge_kutta5")) == pytest.approx(1.0, abs=1e-12)
        assert abs(amplification(0.99 * r * u, "runge_kutta5")) < 1 < abs(amplification(1.01 * r * u, "runge_kutta5"))
    with pytest.raises(UserInputError, match="radau3.*known: explicit_euler"):
        stability_radius(-1.0, "radau3")


def test_every_fixed_explicit_scheme_gets_a_safe_default_step_and_a_warning_beyond_it():
    """sim.max_step = 0 with RK2 on the two-link arm: its stuck-mode limit is 2/2.5127 of RK3's
    (0.60 ms); it takes RK2_SAFETY = 0.854 of it (where R = 3/4: RK2's R never turns negative, so a
    longer step slows the stiff mode's decay but never makes it ring), 0.514 ms, so at T_s = 2 ms the
    default is T_s/4 = 0.5 ms (0.83 of the limit); 0.55 ms given by the user warns naming RK2. RK3
    keeps 2/3 (at 0.667 its R(z) is already −0.055). The linear plant has no friction law: no stuck
    mode, no shortening, no warning, also for an arm from its URDF (which then needs no error
    control)."""
    from multirate_arm.diagrams.config import load_config
    from multirate_arm.diagrams.wiring.simulation import integrator_step, simulator_config, uses_error_control

    rk2 = load_config("mr_ff_observer", None, ['sim.integrator="runge_kutta2"'])
    with warnings.catch_warnings():
        warnings.simplefilter("error", IntegrationStepWarning)
        assert integrator_step(rk2) == pytest.approx(5e-4, rel=1e-12)
        assert simulator_config(rk2).max_step_size == pytest.approx(5e-4, rel=1e-12)
    stable = choose_fixed_step(ArmParameters(), mass_matrix_table1(ArmParameters(), 0.0), scheme="runge_kutta2")
    rk3 = choose_fixed_step(ArmParameters(), mass_matrix_table1(ArmParameters(), 0.0))
    assert stable.stable_step == pytest.approx(rk3.stable_step * 2 / rk3_stability_radius(-1.0), rel=1e-9)
    assert stable.safety == RK2_SAFETY and rk3.safety == RK3_SAFETY
    assert amplification(-2 * RK2_SAFETY, "runge_kutta2").real == pytest.approx(0.75, abs=1e-15)
    assert min(amplification(np.linspace(-2, 0, 2001), "runge_kutta2").real) == pytest.approx(0.5)   # never rings
    assert amplification(-rk3_stability_radius(-1.0) * RK3_SAFETY).real == pytest.approx(-0.0555, abs=1e-4)
    coarse = load_config("mr_ff_observer", None, ['sim.integrator="runge_kutta2"', "sim.max_step=0.00055"])
    with pytest.warns(IntegrationStepWarning, match="fixed-step RK2 on this arm.*stuck model"):
        integrator_step(coarse)
    with warnings.catch_warnings():
        warnings.simplefilter("error", IntegrationStepWarning)
        for sets in (['sim.plant="linear"', "sim.max_step=0.001"],
                     ['sim.plant="linear"', 'sim.integrator="runge_kutta2"', "sim.max_step=0.001"]):
            assert integrator_step(load_config("mr_ff_observer", None, sets)) == 0.001
        urdf = load_config("mr_ff_observer", None, [f'plant.urdf="{DATA / "seven_joint_arm.urdf"}"',
                                                    'sim.plant="linear"', "plant.gravity=false"]
                           + [f"plant.{key}={list(value)}" for key, value in SEVEN_VALUES.items()]
                           + ["trajectory.amplitude=0.3", "disturbance.torque=0.5"])
        assert integrator_step(urdf) == TS / 4 and not uses_error_control(urdf)
        assert uses_error_control(load_config("mr_ff_observer", None, [f'plant.urdf="{DATA / "seven_joint_arm.urdf"}"']
                                              + [f"plant.{key}={list(value)}" for key, value in SEVEN_VALUES.items()]
                                              + ["trajectory.amplitude=0.3", "disturbance.torque=0.5"]))


def test_semi_explicit_euler_step_matrix_is_what_drake_does_in_one_step():
    """One fixed step of Drake's semi-explicit Euler on a pendulum-free body on a revolute joint
    with a torsional spring k and joint damping d (q̈ = (−k q − d q̇)/I, no gravity) equals
    ``semi_explicit_euler_matrix`` of A = [[0, 1], [−k/I, −d/I]]; and its stable step is where
    ρ(S(h)) reaches 1 (undamped: h ω = 2, the symplectic limit)."""
    from pydrake.multibody.plant import MultibodyPlant
    from pydrake.multibody.tree import RevoluteJoint, RevoluteSpring, SpatialInertia, UnitInertia

    from multirate_arm.systems.models.integration_step import (semi_explicit_euler_matrix,
                                                               semi_explicit_euler_stable_step)

    inertia, k, d, h = 0.3, 50.0, 0.7, 0.01
    plant = MultibodyPlant(0.0)
    plant.mutable_gravity_field().set_gravity_vector([0, 0, 0])
    body = plant.AddRigidBody("body", SpatialInertia(1.0, np.zeros(3), UnitInertia(inertia, inertia, inertia)))
    joint = plant.AddJoint(RevoluteJoint("joint", plant.world_frame(), body.body_frame(), [0, 0, 1], damping=d))
    plant.AddForceElement(RevoluteSpring(joint, 0.0, k))
    plant.Finalize()
    simulator = Simulator(plant)
    ApplySimulatorConfig(SimulatorConfig(integration_scheme="semi_explicit_euler", max_step_size=h,
                                         use_error_control=False), simulator)
    context = simulator.get_mutable_context()
    x0 = np.array([0.2, -1.5])
    plant.SetPositionsAndVelocities(context, x0)
    simulator.AdvanceTo(h)
    assert simulator.get_integrator().get_num_steps_taken() == 1
    A = np.array([[0.0, 1.0], [-k / inertia, -d / inertia]])
    assert plant.GetPositionsAndVelocities(context) == pytest.approx(semi_explicit_euler_matrix(A, h) @ x0, abs=1e-14)
    undamped = np.array([[0.0, 1.0], [-k / inertia, 0.0]])
    assert semi_explicit_euler_stable_step([undamped]) == pytest.approx(2 / math.sqrt(k / inertia), rel=1e-6)
    with pytest.raises(UserInputError, match="positions; velocities"):
        semi_explicit_euler_matrix(np.ones((2, 2)), h)


def test_semi_explicit_euler_gets_a_safe_default_step_and_a_warning_beyond_it():
    """A new user's trial: semi-explicit Euler at 2 ms ran without a word; the flagship's final
    error was 14.4 / −10.1 link counts, against −0.6 / −0.8 with the default integrator. Its
    stuck-mode limit on the two-link arm (0.60 ms, the friction's real mode as in explicit Euler)
    gives a default of T_s/5 at 2 ms (final error 0.3 / 0.7 counts), and 2 ms warns."""
    from multirate_arm.diagrams.config import load_config
    from multirate_arm.diagrams.wiring.simulation import integrator_step

    sets = ['sim.integrator="semi_explicit_euler"']
    with warnings.catch_warnings():
        warnings.simplefilter("error", IntegrationStepWarning)
        assert integrator_step(load_config("mr_ff_observer", None, sets)) == pytest.approx(4e-4, rel=1e-12)
    choice = choose_fixed_step(ArmParameters(), mass_matrix_table1(ArmParameters(), 0.0), scheme="semi_explicit_euler")
    assert choice.model == "stuck" and 6.0e-4 < choice.stable_step < 6.02e-4
    with pytest.warns(IntegrationStepWarning, match="semi-explicit Euler on this arm.*scheme with error control"):
        integrator_step(load_config("mr_ff_observer", None, [*sets, "sim.max_step=0.002"]))


@pytest.mark.parametrize("scheme", ["runge_kutta2", "explicit_euler", "semi_explicit_euler"])
def test_error_control_asked_of_a_scheme_without_an_error_estimate_is_refused(scheme, tmp_path, capsys):
    """A new user's trial: these schemes ignored sim.fixed_step = false (the same fixed steps, and
    config.toml saying false). One line, exit 2, nothing written."""
    from multirate_arm.diagrams.cli import main

    out = tmp_path / "out"
    assert main(["simulate", "mr_ff_observer", "--set", f'sim.integrator="{scheme}"', "--set", "sim.fixed_step=false",
                 "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert f'sim.fixed_step = false with sim.integrator = "{scheme}": that scheme has no error estimate' in err
    assert err.count("\n") == 1 and not out.exists()


def test_cenic_is_refused_with_what_it_needs(tmp_path, capsys):
    """Drake lists "cenic" among its schemes, but its ConvexIntegrator asks for a MultibodyPlant
    named "plant" on a SceneGraph with a mass on every body; with this arm it raised a
    RuntimeError traceback from ApplySimulatorConfig. One line, exit 2, nothing written."""
    from multirate_arm.diagrams.cli import main

    out = tmp_path / "out"
    assert main(["simulate", "ff_only", "--set", 'sim.integrator="cenic"', "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert 'sim.integrator = "cenic": Drake\'s CENIC integrator needs a MultibodyPlant named "plant"' in err
    assert err.count("\n") == 1 and not out.exists()


def test_an_undamped_arm_is_refused_for_schemes_unstable_on_the_imaginary_axis(tmp_path, capsys):
    """Review: with every damping 0 the gear modes are undamped; explicit Euler and RK2 are unstable on
    them at every step (their region does not contain the imaginary axis) and the step rule divided
    by a zero limit (a traceback). One line, exit 2; RK3 (stable up to √3 on the axis) still runs."""
    from multirate_arm.diagrams.cli import main

    undamped = ["--set", "plant.Dm=[0, 0]", "--set", "plant.Dr=[0, 0]", "--set", "plant.dn=[0, 0]",
                "--set", "plant.friction=false"]
    for scheme in ("explicit_euler", "runge_kutta2"):
        out = tmp_path / scheme
        assert main(["simulate", "mr_ff_observer", "--set", f'sim.integrator="{scheme}"', *undamped,
                     "--out", str(out)]) == 2
        err = capsys.readouterr().err
        assert "is unstable on this arm at every step: its free model has an undamped mode" in err
        assert err.count("\n") == 1 and not out.exists()
    p = ArmParameters().replace(Dm=(0.0, 0.0), Dr=(0.0, 0.0), dn=(0.0, 0.0), friction=False)
    rk3 = choose_fixed_step(p, mass_matrix_table1(p, 0.0))
    assert rk3.stable_step == pytest.approx(math.sqrt(3) / abs(rk3.stiffest_eigenvalue), rel=1e-6)


def test_semi_explicit_euler_on_a_plant_without_a_position_velocity_split_is_explicit_euler():
    """Review: Drake's semi-explicit Euler integrates a LinearSystem's state (the linear plant) by
    explicit Euler, so its limit there is explicit Euler's, not the step matrix's (13.3 ms against
    2.6 ms on the linear two-link plant): the default step and the warning follow explicit Euler."""
    from pydrake.systems.primitives import LinearSystem

    from multirate_arm.diagrams.config import load_config
    from multirate_arm.diagrams.wiring.simulation import integrator_step

    A = np.array([[0.0, 1.0], [-1.0, -0.1]])
    system = LinearSystem(A, np.zeros((2, 1)), np.zeros((0, 2)), np.zeros((0, 1)))
    simulator = Simulator(system)
    ApplySimulatorConfig(SimulatorConfig(integration_scheme="semi_explicit_euler", max_step_size=0.5,
                                         use_error_control=False), simulator)
    context = simulator.get_mutable_context()
    system.get_input_port().FixValue(context, [0.0])
    context.SetContinuousState([1.0, -0.5])
    simulator.AdvanceTo(0.5)
    assert context.get_continuous_state_vector().CopyToVector() == pytest.approx(
        (np.eye(2) + 0.5 * A) @ [1.0, -0.5], abs=1e-15)
    sets = ["sim.fixed_step=true", "timing.Ts=0.016"]
    semi = load_config("ptc_linear", None, ['sim.integrator="semi_explicit_euler"', *sets])
    euler = load_config("ptc_linear", None, ['sim.integrator="explicit_euler"', *sets])
    assert integrator_step(semi) == integrator_step(euler) < 0.016 / 4
    with pytest.warns(IntegrationStepWarning, match=r"semi-explicit Euler \(explicit Euler on the linear plant"):
        integrator_step(load_config("ptc_linear", None, ['sim.integrator="semi_explicit_euler"', *sets,
                                                         "sim.max_step=0.003"]))


def test_on_the_flagship_explicit_euler_is_counts_off_by_its_order_and_rk3_within_a_tenth():
    """sim.integrator's doc and DESIGN §10: at the default steps, against RK5 at 1e-12 (2 s, fine
    encoders so that a count flip does not fork the runs), RK3 is within 0.1 link count while
    explicit Euler is about 11 counts off; halving its step halves the error (first order: the
    error is the order's, not the ring of R = −1/3 at 2/3 of its limit)."""
    from multirate_arm.benchmarks.numpy_baseline import FINE_ENCODERS
    from multirate_arm.benchmarks.runs import drake_run
    from multirate_arm.diagrams.config import load_config

    count = 2 * math.pi / 1382400          # one link-encoder count [rad]

    def link_angles(extra):
        config = load_config("mr_ff_observer", None, ["sim.t_final=2.0", *FINE_ENCODERS, *extra])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", IntegrationStepWarning)
            _, result, _ = drake_run(config)
        return np.column_stack([result.columns["q1"], result.columns["q2"]])

    reference = link_angles(['sim.integrator="runge_kutta5"', "sim.fixed_step=false", "sim.accuracy=1e-12",
                             "sim.max_step=0.0005"])

    def counts_off(extra):
        q = link_angles(extra)
        n = min(len(q), len(reference))
        return float(np.abs(q[:n] - reference[:n]).max()) / count

    assert counts_off([]) <= 0.1
    euler = counts_off(['sim.integrator="explicit_euler"'])                     # its default: 0.4 ms
    half = counts_off(['sim.integrator="explicit_euler"', "sim.max_step=0.0002"])
    assert 5 < euler < 20 and 0.35 < half / euler < 0.65, (euler, half)
