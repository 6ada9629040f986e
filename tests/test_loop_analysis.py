"""Loop analysis of the sampled LQR + observer loop (systems/models/loop_analysis.py, DESIGN §3, §6, §7)
and the ``analyze`` command."""

import json
import math

import numpy as np
import pytest
import scipy.linalg
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LinearSystem

from multirate_arm.diagrams import config as cfg
from multirate_arm.diagrams.wiring import controllers as ctl
from multirate_arm.diagrams.wiring.simulation import controller_system
from multirate_arm.diagrams.studies.analysis import loop_systems
from multirate_arm.diagrams.cli import main
from multirate_arm.diagrams.config import load_config
from multirate_arm.systems.models import loop_analysis as la
from multirate_arm.systems.models.linear_model import linear_model
from multirate_arm.systems.estimation.observer_design import match_poles


# --- textbook SISO loops ------------------------------------------------------------------
def test_margins_of_a_discrete_integrator_loop():
    # l(z) = kT/(z − 1) (u = −k y around a sampled integrator): gain crossover |e^{jθ} − 1| = kT →
    # PM = 90° − asin(kT/2); the closed-loop pole is 1 − kT.
    k, T = 100.0, 2e-3
    plant = la.StateSpace(np.array([[1.0]]), np.array([[T]]), np.array([[1.0]]), np.zeros((1, 1)), T)
    comp = la.StateSpace(np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), np.array([[-k]]), T)
    omega = np.linspace(1.0, math.pi / T, 4000)   # the phase crossover is at Nyquist: include it
    a = la.analyze_loop(plant, comp, np.append(omega[:-1], math.pi / T * (1 - 1e-9)))
    m = a.channel_margins[0]
    assert m["phase_margin_deg"] == pytest.approx(90 - math.degrees(math.asin(k * T / 2)), abs=1e-9)
    assert m["gain_crossover_rad_s"] == pytest.approx(2 * math.asin(k * T / 2) / T, rel=1e-9)
    # its phase crossover is Nyquist itself (Im l = 0 only at z = −1), not inside the grid
    assert m["gain_margin"] is None and m["phase_crossovers"] == []
    assert la.spectral_radius(a.A_cl) == pytest.approx(1 - k * T, abs=1e-12)


@pytest.mark.parametrize("a_pole, K", [(0.5, 0.1), (0.8, 0.05)])
def test_gain_margin_of_a_second_order_loop_equals_the_jury_bound(a_pole, K):
    # l(z) = K/((z − 1)(z − a)): closed loop z² − (1 + a) z + a + K; it loses stability when its
    # complex poles reach |z|² = a + gK = 1, so GM = (1 − a)/K, at cos(ωT) = (1 + a)/2.
    T = 1e-3

    def loop(w):
        z = np.exp(1j * w * T)
        return K / ((z - 1) * (z - a_pole))

    m = la.siso_margins(loop, np.geomspace(1e-2, math.pi / T * 0.999, 3000))
    assert m["gain_margin"] == pytest.approx((1 - a_pole) / K, rel=1e-9)
    assert m["phase_crossover_rad_s"] == pytest.approx(math.acos((1 + a_pole) / 2) / T, rel=1e-9)
    assert m["gain_margin_upper"] == m["gain_margin"] and m["gain_margin_lower"] is None


def test_channel_loop_with_the_other_loop_closed():
    rng = np.random.default_rng(1)
    L = rng.normal(size=(5, 2, 2)) + 1j * rng.normal(size=(5, 2, 2))
    l = la.channel_loops(L)
    expect1 = L[:, 0, 0] - L[:, 0, 1] * L[:, 1, 0] / (1 + L[:, 1, 1])
    expect2 = L[:, 1, 1] - L[:, 1, 0] * L[:, 0, 1] / (1 + L[:, 0, 0])
    np.testing.assert_allclose(l[:, 0], expect1, rtol=1e-12)
    np.testing.assert_allclose(l[:, 1], expect2, rtol=1e-12)
    # diagonal loops: the disk margin is the smallest |1 + l_ii|
    D = np.zeros((3, 2, 2), complex)
    D[:, 0, 0], D[:, 1, 1] = [0.5, -0.3, 2.0], [1j, -0.8, 0.1]
    alpha, w = la.disk_margin(D, [1.0, 2.0, 3.0])
    assert alpha == pytest.approx(0.2) and w == 2.0


# --- the flagship loop ---------------------------------------------------------------------
@pytest.fixture(scope="module")
def flagship():
    config = load_config("mr_ff_observer")
    scenario, _, loops = loop_systems(config)
    return config, scenario, loops


def _independent_closed_loop(observer, servo, A_s, B_s, design=0):
    """The loop on z = [x(k); x̂a(k); v(k)] written directly from the LeafSystems' equations, with
    the observer's and the servo's moving (0) or rest (1) design."""
    n, m = B_s.shape
    A_a, B_a, L = observer._models[design] if observer._models is not None else (observer.A_a, observer.B_a,
                                                                               observer.L)
    K_x, K_v = servo._gains[design] if servo._rest is not None else (servo.K_x, servo.K_v)
    n_a = A_a.shape[0]
    p = servo.C_i.shape[0]
    G_d = servo.G_d if servo.G_d is not None else np.zeros((m, n_a - n))
    X = np.eye(n + n_a + p)[:n]
    XA = np.eye(n + n_a + p)[n:n + n_a]
    V = np.eye(n + n_a + p)[n + n_a:]
    U = -(K_x @ XA[:n] + G_d @ XA[n:] + K_v @ V)          # u(k)
    X1 = A_s @ X + B_s @ U
    y1 = observer.C_a[:, :n] @ X1
    prior = A_a @ XA + B_a @ U
    XA1 = prior + L @ (y1 - observer.C_a @ prior)
    V1 = V + servo.period * servo.C_i @ XA[:n]
    return np.vstack([X1, XA1, V1])


def _compare_poles(poles, reference, tol=1e-9):
    """Every pole to ``tol``; except those whose eigenvalue condition number κ exceeds 1e6 (the
    clustered observer poles, κ ≈ 1e10: any rounding of the matrix moves them by ~1e-9), which
    are held to tol as a group (their sum, the trace of their invariant subspace, is well
    conditioned) and to 1e-6 each."""
    w, vl, vr = scipy.linalg.eig(reference, left=True, right=True)
    kappa = (np.linalg.norm(vl, axis=0) * np.linalg.norm(vr, axis=0) / np.abs(np.sum(vl.conj() * vr, axis=0)))
    w2, kappa2 = la.eigenvalues_and_conditions(reference)
    np.testing.assert_array_equal(w2, w)
    np.testing.assert_allclose(kappa2, kappa, rtol=1e-12)
    from scipy.optimize import linear_sum_assignment

    cost = np.abs(np.asarray(poles)[:, None] - w[None, :])
    i, j = linear_sum_assignment(cost)
    good = kappa[j] < 1e6
    assert good.sum() >= 10
    assert cost[i[good], j[good]].max() < tol
    if not good.all():
        assert abs(np.sum(poles[i[~good]]) - np.sum(w[j[~good]])) < tol
        assert cost[i[~good], j[~good]].max() < 1e-6


def test_closed_loop_poles_equal_the_independent_loop(flagship):
    config, scenario, loops = flagship
    observer = controller_system(scenario.diagram, "disturbance_observer")
    servo = controller_system(scenario.diagram, "lqr_servo")
    for name, (plant, comp) in loops.items():   # the moving design on the free arm, the rest design stuck
        poles = np.linalg.eigvals(la.closed_loop_matrices(plant, comp))
        _compare_poles(poles, _independent_closed_loop(observer, servo, plant.A, plant.B, int(name == "stuck")))
    # the free plant is the controllers' nominal model: separation, the poles are the LQR design's
    # and the observer's error dynamics (I − L C_a) A_a
    plant, comp = loops["free"]
    A_sep = scipy.linalg.block_diag(_servo_matrix(servo, plant), observer.design.error_dynamics)
    _compare_poles(np.linalg.eigvals(la.closed_loop_matrices(plant, comp)), A_sep)
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(_servo_matrix(servo, plant))),
                               np.sort_complex(servo.design.closed_loop_poles), atol=1e-9)


def test_analyze_closes_a_partly_held_arm_with_its_own_design(tmp_path, capsys):
    """Joint 1 moving alone (§7.3): analyze adds the arm with joint 2 stuck (its dampings + DC/ε,
    joint 1 free) closed with the partly held design the run uses there; its poles equal the loop
    written from the LeafSystems' equations with that design (mode 2), and the printout and
    analysis.json name it."""
    config = load_config("mr_ff_observer", None, ["trajectory.amplitude=[1.0, 0.0]"])
    scenario, fb, loops = loop_systems(config)
    assert list(loops) == ["free", "stuck", "joint 2 stuck"] and fb["designs"]["joint 2 stuck"] == "partly held"
    observer = controller_system(scenario.diagram, "disturbance_observer")
    servo = controller_system(scenario.diagram, "lqr_servo")
    params = cfg.arm_parameters(config, "plant")
    eps = params.coulomb_velocity
    held = np.array([0.0, 1.0])
    arm = linear_model(params.replace(Dm=tuple(params.vector("Dm") + held * params.vector("DmC") / eps),
                                      Dr=tuple(params.vector("Dr") + held * params.vector("DrC") / eps)),
                       list(config.model.q_star))
    plant, comp = loops["joint 2 stuck"]
    A_s = scipy.linalg.expm(arm.A * 0.002)
    np.testing.assert_allclose(plant.A, A_s, rtol=1e-10, atol=1e-12)
    _compare_poles(np.linalg.eigvals(la.closed_loop_matrices(plant, comp)),
                   _independent_closed_loop(observer, servo, plant.A, plant.B, design=2))
    out = tmp_path / "an"
    assert main(["analyze", "mr_ff_observer", "--set", "trajectory.amplitude=[1.0, 0.0]", "--out", str(out)]) == 0
    assert "joint 2 stuck plant (partly held design): closed-loop spectral radius" in capsys.readouterr().out
    info = json.loads((out / "analysis.json").read_text())
    assert info["plants"]["joint 2 stuck"]["stable"] and info["plants"]["joint 2 stuck"]["design"] == "partly held"
    # poles.png draws that design's own compensator poles too (it drew the moving and rest ones only)
    import matplotlib.pyplot as plt

    from multirate_arm.diagrams.studies import analysis as an

    _, analyses = an.analyze_config(config)
    fig = an._plot_poles(analyses, "t")
    lines = {line.get_label(): line for line in fig.axes[0].get_lines()}
    drawn = lines["compensator of the joint 2 stuck plant's design"]
    np.testing.assert_allclose(np.sort_complex(drawn.get_xdata() + 1j * drawn.get_ydata()),
                               np.sort_complex(np.linalg.eigvals(comp.A)), atol=1e-12)
    assert max(abs(drawn.get_xdata() + 1j * drawn.get_ydata())) == pytest.approx(
        info["plants"]["joint 2 stuck"]["compensator_spectral_radius"], rel=1e-12)
    plt.close(fig)


def _servo_matrix(servo, plant):
    from multirate_arm.systems.feedback.lqr_design import servo_augmented_model

    A, B = servo_augmented_model(plant.A, plant.B, servo.C_i, servo.period)
    return A - B @ np.hstack([servo.K_x, servo.K_v])


def test_stuck_plant_loop_is_unstable_without_the_at_rest_design(flagship):
    # The stick-slip limit cycle of the earlier single design (feedback.at_rest = "same"): with the
    # Coulomb slope DC/ε the linear loop has poles outside the unit circle; the default rest design
    # (feedback.at_rest = "certified") and observer.friction_at_rest bring them inside.
    _, _, loops = flagship
    assert la.spectral_radius(la.closed_loop_matrices(*loops["free"])) < 1
    assert la.spectral_radius(la.closed_loop_matrices(*loops["stuck"])) < 1
    _, facts, same = loop_systems(load_config("mr_ff_observer", sets=['feedback.at_rest="same"']))
    assert la.spectral_radius(la.closed_loop_matrices(*same["stuck"])) > 1
    assert facts["designs"] == {"free": "moving", "stuck": "moving"}     # "same": no rest design
    _, _, rest_loops = loop_systems(load_config("mr_ff_observer", sets=['feedback.at_rest="same"',
                                                                        "observer.friction_at_rest=true"]))
    assert la.spectral_radius(la.closed_loop_matrices(*rest_loops["stuck"])) < 1


def test_gain_margin_puts_a_closed_loop_pole_on_the_unit_circle(flagship):
    _, _, loops = flagship
    plant, comp = loops["free"]
    a = la.analyze_loop(plant, comp)
    for i, m in enumerate(a.channel_margins):
        g = m["gain_margin"]
        scale = np.ones(plant.B.shape[1])
        scale[i] = g
        scaled = la.StateSpace(plant.A, plant.B * scale, plant.C, plant.D, plant.period)
        poles = np.linalg.eigvals(la.closed_loop_matrices(scaled, comp))
        k = np.argmin(np.abs(np.abs(poles) - 1))
        assert abs(abs(poles[k]) - 1) < 1e-6
        # ... at the phase-crossover frequency
        assert abs(abs(np.angle(poles[k])) / plant.period - m["phase_crossover_rad_s"]) < 1e-4 * m["phase_crossover_rad_s"]


def _fresh_controllers(config):
    model = ctl.controller_model(config)
    n = model.linear.num_states
    return ctl.make_observer(config, model, np.zeros(n)), ctl.make_lqr(config, model, config.observer.disturbance)


def _controller_diagram(config, plant_system=None):
    """Observer + LQR servo (reference zero) as in the tracking diagram; the measurement either
    exported or from ``plant_system``, which the servo's torque drives."""
    observer, servo = _fresh_controllers(config)
    b = DiagramBuilder()
    b.AddSystem(observer)
    b.AddSystem(servo)
    zero = b.AddSystem(ConstantVectorSource(np.zeros(servo.K_x.shape[1])))
    b.Connect(zero.get_output_port(), servo.GetInputPort("reference_state"))
    b.Connect(observer.GetOutputPort("estimated_state"), servo.GetInputPort("estimated_state"))
    b.Connect(observer.GetOutputPort("estimated_disturbance"), servo.GetInputPort("estimated_disturbance"))
    b.Connect(servo.GetOutputPort("torque"), observer.GetInputPort("torque"))
    if plant_system is None:
        b.ExportInput(observer.GetInputPort("measured_angles"), "y")
    else:
        b.AddSystem(plant_system)
        b.Connect(plant_system.get_output_port(), observer.GetInputPort("measured_angles"))
        b.Connect(servo.GetOutputPort("torque"), plant_system.get_input_port())
    b.ExportOutput(servo.GetOutputPort("torque"), "u")
    return b.Build(), observer, servo


def test_compensator_matrices_step_like_the_leaf_systems(flagship):
    config, _, loops = flagship
    _, comp = loops["free"]
    diagram, observer, servo = _controller_diagram(config)
    rng = np.random.default_rng(3)
    n_a, p = observer.A_a.shape[0], servo.C_i.shape[0]
    for _ in range(3):
        c = rng.normal(size=n_a + p) * 1e-3
        y = rng.normal(size=observer.C_a.shape[0]) * 1e-3
        context = diagram.CreateDefaultContext()
        context.SetTime(observer.period)   # an event k >= 1 (the event at t = 0 only corrects the prior)
        observer.GetMyMutableContextFromRoot(context).SetDiscreteState(0, c[:n_a])
        servo.GetMyMutableContextFromRoot(context).SetDiscreteState(0, c[n_a:])
        diagram.GetInputPort("y").FixValue(context, y)
        # the torque before the event is u(k−1) = −F c(k): what the observer's prediction uses
        u_prev = diagram.GetOutputPort("u").Eval(context)
        F = np.hstack([servo.K_x, servo.G_d, servo.K_v])
        np.testing.assert_allclose(u_prev, -F @ c, rtol=1e-12, atol=1e-15)
        update = diagram.EvalUniquePeriodicDiscreteUpdate(context)
        after = np.concatenate([update.get_vector(i).value() for i in range(update.num_groups())])
        # groups: observer [x̂a, residual], servo [v] (in the order the systems were added)
        c_next = np.concatenate([after[:n_a], after[-p:]])
        np.testing.assert_allclose(c_next, comp.A @ c + comp.B @ y, rtol=1e-10, atol=1e-14)
        context.SetDiscreteState(update)
        u = diagram.GetOutputPort("u").Eval(context)
        np.testing.assert_allclose(u, comp.C @ c + comp.D @ y, rtol=1e-9, atol=1e-12)


def test_closed_loop_matrix_predicts_the_simulated_continuous_plant(flagship):
    # The continuous linear plant under the real LeafSystems in Drake's Simulator, sampled at
    # k T_s, must follow A_cl^k (ZOH + the one-sample timing); 1e-7 relative: integrator accuracy.
    config, _, loops = flagship
    plant, comp = loops["free"]
    params = cfg.arm_parameters(config, "plant")
    lm = linear_model(params, list(config.model.q_star))
    n = lm.num_states
    continuous = LinearSystem(lm.A, lm.B, plant.C, np.zeros((plant.C.shape[0], lm.B.shape[1])))
    diagram, observer, servo = _controller_diagram(config, continuous)
    x0 = np.array([1e-3, -2e-3, 1.5e-3, -1e-3, 0.01, 0.0, -0.02, 0.01])
    simulator = Simulator(diagram)
    simulator.get_mutable_integrator().set_target_accuracy(1e-11)
    context = simulator.get_mutable_context()
    continuous.GetMyMutableContextFromRoot(context).SetContinuousState(x0)
    context.SetTime(plant.period)   # start at event k = 1 (the event at t = 0 only corrects the prior)
    A_cl = la.closed_loop_matrices(plant, comp)
    z = np.concatenate([x0, np.zeros(A_cl.shape[0] - n)])
    simulator.Initialize()
    steps = 40
    for k in range(1, steps + 1):
        simulator.AdvanceTo((k + 1) * plant.period)
        z = A_cl @ z
        if k % 10 == 0:
            x = continuous.GetMyContextFromRoot(context).get_continuous_state_vector().CopyToVector()
            np.testing.assert_allclose(x, z[:n], rtol=0, atol=1e-7 * np.abs(z[:n]).max())


# --- the command ----------------------------------------------------------------------------
def test_analyze_writes_json_and_figures(tmp_path, capsys, flagship):
    out = tmp_path / "an"
    assert main(["analyze", "mr_ff_observer", "--out", str(out)]) == 0
    names = sorted(p.name for p in out.iterdir())
    # config.toml: the configuration analysed (a run of another one written here later retires the analysis)
    assert names == ["analysis.json", "config.toml", "loop_gain.png", "poles.png", "sensitivity.png"]
    info = json.loads((out / "analysis.json").read_text())
    assert info["period_s"] == 2e-3 and set(info["plants"]) == {"free", "stuck"}
    _, _, loops = flagship
    for name, r in info["plants"].items():
        A_cl = la.closed_loop_matrices(*loops[name])
        assert r["spectral_radius"] == pytest.approx(la.spectral_radius(A_cl), abs=1e-9)
        poles = np.array([complex(*p) for p in r["closed_loop_poles"]])
        assert match_poles(poles, np.linalg.eigvals(A_cl)) < 1e-6
        assert len(r["channel_margins"]) == 2 and 0 < r["disk_margin"]["alpha"] < 1
        assert len(r["closed_loop_pole_condition"]) == len(poles) and min(r["closed_loop_pole_condition"]) >= 1
    text = capsys.readouterr().out
    assert "free plant (moving design): closed-loop spectral radius" in text and "disk margin" in text
    # each plant names the design it is closed with: the rest design where the arm is held
    assert "stuck plant (rest design): closed-loop spectral radius" in text
    assert {name: r["design"] for name, r in info["plants"].items()} == {"free": "moving", "stuck": "rest"}
    # both gain margins printed, the lower (a gain reduction: the moving compensator is unstable on
    # its own, ρ ≈ 1.6) with the note that says what a negative margin means
    m = info["plants"]["free"]["channel_margins"][0]
    assert m["gain_margin_lower"] < 1 < m["gain_margin_upper"]
    assert (f"channel 1: gain margins {20 * np.log10(m['gain_margin_lower']):+.2f} dB / "
            f"{20 * np.log10(m['gain_margin_upper']):+.2f} dB") in text
    assert "a negative gain margin is a gain reduction that destabilizes the loop" in text


def test_analyze_rejects_a_loop_without_feedback(tmp_path, capsys):
    out = tmp_path / "bad"
    assert main(["analyze", "mr_ff_observer", "--out", str(out), "--set", "feedback.kind=\"none\""]) == 2
    err = capsys.readouterr().err
    assert "feedback.kind = 'none': analyze covers a feedback loop around the observer (allowed: 'lqr', 'passivity')" in err
    assert len(err.strip().splitlines()) == 1 and not out.exists()


@pytest.mark.parametrize("argv,message", [
    (["open_loop"], "scenario 'open_loop' has scenario.kind = 'open_loop': analyze covers a feedback loop"),
    (["scheduled_observer"], "timing.schedule = 'auto': analyze covers the loop at one sampling period"),
    (["mr_ff_observer", "--set", "timing.schedule=[[0.0, 0.002, 4], [0.4, 0.004, 4]]"],
     "timing.schedule = [[0.0, 0.002, 4], [0.4, 0.004, 4]]: analyze covers the loop at one sampling period"),
])
def test_analyze_rejects_what_has_no_single_loop(argv, message, tmp_path, capsys):
    """An open-loop scenario and a scheduled run (several periods): one line, exit 2, nothing written
    (they raised AttributeError tracebacks)."""
    out = tmp_path / "bad"
    assert main(["analyze", *argv, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert message in err and len(err.strip().splitlines()) == 1 and not out.exists()


@pytest.mark.parametrize("rates", ["link", "motor"])
def test_passivity_linearization_is_the_slotine_li_law_at_rest(rates):
    # At rest u = −M̂(q_d) Λ ṙ − (D̂ + K_D) Λ q̃ − K_D ṙ − K_I I − G_d d̂, I(k) = I(k−1) + T_s (Λ q̃ + ṙ)(k−1)
    # (DESIGN §7.2; no gravity), M̂ = M(q_d) + J_m (§1 closed form), with the rate ṙ = q̂' (the
    # paper's law, here without disturbance compensation) or φ̂' (the default: the motor's rate
    # error, the reference at rest; d̂ subtracted, G_d = I): the finite differences of the
    # LeafSystem must give exactly these matrices.
    from multirate_arm.systems.plant.parameters import mass_matrix_table1

    from multirate_arm.diagrams.wiring import controllers as ctl

    sets = ["sim.q0=[0.3, 0.7]", "trajectory.amplitude=[0.0, 0.0]", f'feedback.passivity_rates="{rates}"']
    if rates == "link":
        sets += ["feedback.disturbance_compensation=false", "feedback.Lambda=[10.0, 10.0]",
                 "feedback.KD=[50.0, 15.0]", "feedback.KI=[200.0, 60.0]"]   # the paper's gains
    config = load_config("passivity_observer", sets=sets)
    scenario, fb, loops = loop_systems(config)
    q_d = np.array(fb["linearized_at_q"])
    assert q_d.tolist() == [0.3, 0.7]              # at rest at sim.q0
    observer = controller_system(scenario.diagram, "disturbance_observer")
    controller = controller_system(scenario.diagram, "passivity_controller")
    c, _ = ctl.loop_compensators(config, ctl.controller_model(config), observer, controller, "passivity")
    params = cfg.arm_parameters(config, "model")
    Lam, KD, KI = (np.diag(getattr(config.feedback, k)) for k in ("Lambda", "KD", "KI"))
    M_hat = mass_matrix_table1(params, q_d[1]) + np.diag(params.Jm)
    D_hat = np.diag(params.vector("Dm") + params.vector("Dr"))
    Z, I = np.zeros((2, 2)), np.eye(2)
    n = 8
    rate_gain, rate_sum = (M_hat @ Lam + KD, I)
    if rates == "link":
        K_x = np.hstack([Z, (D_hat + KD) @ Lam, Z, rate_gain])
        H = np.hstack([Z, Lam, Z, rate_sum])
    else:
        K_x = np.hstack([Z, (D_hat + KD) @ Lam, rate_gain, Z])
        H = np.hstack([Z, Lam, rate_sum, Z])
    np.testing.assert_allclose(-c.F[:, :n], K_x, rtol=1e-7, atol=1e-6)
    np.testing.assert_allclose(-c.F[:, n:], 0.0 if rates == "link" else I, atol=1e-9)
    np.testing.assert_allclose(-c.F_v, KI, rtol=1e-7, atol=1e-6)
    np.testing.assert_allclose(c.H[:, :n] / config.timing.Ts, H, rtol=1e-7, atol=1e-8)
    assert (fb["G_d"] is None) == (rates == "link")
    # with the link rates the loop on the nominal plant has a growing 10.8 Hz mode (ρ > 1, see
    # the report); with the motor's (collocated) rates it contracts
    rho = la.spectral_radius(la.closed_loop_matrices(*loops["free"]))
    assert (rho > 1) if rates == "link" else (rho < 1)




def test_a_new_analysis_replaces_an_earlier_one_of_another_configuration(tmp_path, capsys):
    """`analyze` into its own folder again with another setting: the folder holds only the earlier
    analysis (its config.toml written by analyze, no run), so it is replaced, config.toml included;
    beside a run of another configuration it is still refused (exit 2)."""
    from multirate_arm.diagrams.config import load_config

    out = tmp_path / "an"
    assert main(["analyze", "mr_ff_observer", "--out", str(out)]) == 0
    assert main(["analyze", "mr_ff_observer", "--out", str(out), "--set", "timing.Ts=0.004"]) == 0
    assert json.loads((out / "analysis.json").read_text())["period_s"] == 4e-3
    assert load_config("mr_ff_observer", str(out / "config.toml")).timing.Ts == 0.004
    run = tmp_path / "run"
    assert main(["simulate", "mr_ff_observer", "--out", str(run), "--set", "sim.t_final=1.2"]) == 0
    capsys.readouterr()
    assert main(["analyze", "mr_ff_observer", "--out", str(run), "--set", "timing.Ts=0.004"]) == 2
    assert "holds a run of another configuration" in capsys.readouterr().err


def test_an_unstable_loop_is_given_no_margins_and_the_phase_reads_against_minus_180(tmp_path, capsys):
    """A control engineer's trial on mr_ff_link_encoder (its stuck loop ρ = 1.0004): the disk margin
    "α = 0.057, gains [0.946, 1.060]" was printed for the unstable loop; loop_gain.png's phase ran
    from +180° upward with no −180° line; poles.png did not say which held arm it shows. Now the
    unstable plant has no margins (printout, JSON, figures), the phase starts in (−360°, 0] beside
    the −180° + k·360° lines, and the poles' legend and footnote name the stuck arm."""
    from matplotlib import pyplot as plt

    from multirate_arm.diagrams.studies import analysis as an

    out = tmp_path / "an"
    assert main(["analyze", "mr_ff_link_encoder", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    info = json.loads((out / "analysis.json").read_text())
    stuck, free = info["plants"]["stuck"], info["plants"]["free"]
    assert not stuck["stable"] and stuck["spectral_radius"] > 1
    assert stuck["channel_margins"] is None and stuck["disk_margin"] is None and stuck["margins_note"] == an.NO_MARGINS
    assert free["stable"] and len(free["channel_margins"]) == 2 and "margins_note" not in free
    stuck_lines = text.split("  stuck plant")[1].splitlines()
    assert stuck_lines[1] == f"    {an.NO_MARGINS}" and not stuck_lines[2].startswith("    ")
    assert text.count("disk margin") == 1     # the free plant's only

    _, analyses = an.analyze_config(load_config("mr_ff_link_encoder"))
    fig = an._plot_loop_gain(analyses, "t", 2e-3)
    mag, phase = fig.axes
    curves = [line for line in phase.get_lines() if len(line.get_xdata()) > 2]
    assert len(curves) == 4 and all(-360 < line.get_ydata()[0] <= 0 for line in curves)
    levels = {float(line.get_ydata()[0]) for line in phase.get_lines() if len(line.get_xdata()) == 2
              and line.get_ydata()[0] == line.get_ydata()[1]}
    lowest = min(float(line.get_ydata().min()) for line in curves)
    assert -180.0 in levels and all((level + 180) % 360 == 0 for level in levels)
    assert min(levels) - 360 < lowest                      # every crossing level the phase reaches
    assert "−180° + k·360° (phase crossovers)" in [t.get_text() for t in phase.get_legend().get_texts()]
    labels = [t.get_text() for t in mag.get_legend().get_texts()]
    assert "0 dB (gain crossovers)" in labels
    assert labels.count("channel 1, stuck plant (closed loop unstable: no margins)") == 1
    plt.close(fig)
    fig = an._plot_poles(analyses, "t")
    legend = [t.get_text() for t in fig.axes[0].get_legend().get_texts()]
    assert f"closed loop, stuck arm (full Coulomb slope DC/ε) (ρ = {stuck['spectral_radius']:.4f}, UNSTABLE)" in legend
    assert any("closed_loop_spectral_radius_stuck" in t.get_text() for t in fig.texts)
    plt.close(fig)


def test_the_phase_starts_in_the_turn_below_zero():
    from multirate_arm.diagrams.studies.analysis import phase_deg

    for start in (-400.0, -360.0, -10.0, 0.0, 90.0, 180.0, 560.0):
        turn = np.exp(1j * np.radians(start + np.linspace(0, 300, 50)))
        phase = phase_deg(turn)
        assert -360 < phase[0] <= 1e-9 and np.exp(1j * np.radians(phase[0])) == pytest.approx(turn[0])
        np.testing.assert_allclose(np.diff(phase), 300 / 49, rtol=1e-9)


def test_each_partly_held_arm_has_its_own_curve_style():
    """Two partly held arms (joints starting apart: joint 2 held, then joint 1) are drawn in styles
    of their own, apart from the free and the stuck arm's and from each other (a trial could not
    tell them apart)."""
    from multirate_arm.diagrams.studies.analysis import line_style

    analyses = dict.fromkeys(["free", "stuck", "joint 2 stuck", "joint 1 stuck"])
    styles = [line_style(analyses, name) for name in analyses]
    assert styles[:2] == ["-", "--"] and len({str(s) for s in styles}) == 4


def test_many_partly_held_arms_are_drawn():
    """A 7-joint arm's staggered move passes through more partly held patterns than the figures have
    markers (6) or plain line styles: every figure is drawn, each arm with its own marker or style
    in turn (a third partly held arm's dash tuple was passed as a format string and raised, a
    seventh arm's marker was missing: KeyError), and the legends go under the axes instead of
    covering them. Eight copies of the flagship's loops stand in."""
    import matplotlib.pyplot as plt

    from multirate_arm.diagrams.studies import analysis as an

    _, analyses = an.analyze_config(load_config("mr_ff_observer"))
    many = {"free": analyses["free"], "stuck": analyses["stuck"],
            **{f"joint {k} stuck": analyses["stuck"] for k in range(1, 9)}}
    poles = an._plot_poles(many, "t")
    drawn = [line.get_label() for line in poles.axes[0].get_lines()]
    assert sum(label.startswith("closed loop, joint ") for label in drawn) == 8
    # that many entries go under the axes, in two columns, instead of covering the z-plane
    assert poles.axes[0].get_legend() is None and len(poles.legends) == 1
    entries = [t.get_text() for t in poles.legends[0].get_texts()]
    assert len(entries) > an.LEGEND_INSIDE and sum(e.startswith("closed loop, joint ") for e in entries) == 8
    for fig in (an._plot_sensitivity(many, "t", 2e-3), an._plot_loop_gain(many, "t", 2e-3)):
        assert all(ax.get_legend() is None for ax in fig.axes) and len(fig.legends) == 1
        assert sum("joint" in t.get_text() for t in fig.legends[0].get_texts()) == 16   # 2 curves of 8 arms
        plt.close(fig)
    plt.close(poles)
    styles = {str(an.line_style(many, name)) for name in many}
    assert len(styles) == 2 + len(an.PARTLY_HELD_LINE_STYLES)
