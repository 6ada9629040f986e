"""Stability certificates of the sampled loop at rest (systems/models/loop_certificates.py) and the
certified slow design (feedback.weights = "robust", Kalman observer on the friction-slope model)."""

import warnings

import numpy as np
import pytest

from multirate_arm.diagrams.wiring import controllers as ctl
from multirate_arm.diagrams.config import load_config
from multirate_arm.diagrams.outputs.runner import simulate_config
from multirate_arm.diagrams.wiring.scenario_builders import build_scenario
from multirate_arm.systems.models import loop_certificates as lc
from multirate_arm.systems.estimation.disturbance_observer import DisturbanceObserver
from multirate_arm.systems.errors import UserInputError
from multirate_arm.systems.models.linear_model import linear_model
from multirate_arm.systems.feedback.lqr_servo import LqrServo
from multirate_arm.systems.estimation.observer_design import augmented_discrete_model, kalman_gain

EARLIER = ['feedback.weights="tuned"', 'feedback.at_rest="same"', 'observer.gain="poles"']
#: Table 2's observer poles in z (the default maps them to Table 2's continuous-time speed below 2 ms)
TABLE2_IN_Z = "observer.poles=[0.66, 0.67, 0.68, 0.69, 0.70, 0.71, 0.72, 0.73, 0.74, 0.75]"
ROBUST = ['feedback.at_rest="same"', 'feedback.weights="robust"', "feedback.design_friction_slope=0.03", 'observer.gain="kalman"',
          "observer.disturbance_noise=0.01"]


def facts(scenario, *sets):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return build_scenario(load_config(scenario, None, list(sets))).facts


def test_matrix_equals_stepping_the_drake_systems():
    """The closed-loop matrix against the actual LeafSystems stepped by hand (one event per
    sample: both updates from the pre-update context, then the torque from the new state),
    on the stuck ZOH plant, from a random deviation: identical trajectories."""
    config = load_config("mr_ff_observer", None, [])
    model = ctl.controller_model(config)
    Ts = 2e-3
    observer = DisturbanceObserver(model.linear, Ts)
    Q, R = ctl.TUNED_WEIGHTS
    servo = LqrServo(model.linear, Ts, Q, R, disturbance_compensation="link")
    d = observer.design
    c = lc.lqr_compensator(d.A_a, d.B_a, d.C_a, d.L, servo.K_x, servo.K_v, servo.C_i, Ts, servo.G_d)
    stuck = linear_model(lc.stuck_parameters(model.params))
    A_p, B_p = lc.plant_pair(stuck, Ts)
    M = lc.closed_loop_matrix(A_p, B_p, c)

    rng = np.random.default_rng(3)
    x, xa, v = rng.normal(size=8) * 1e-4, rng.normal(size=10) * 1e-4, rng.normal(size=2) * 1e-6
    s = np.concatenate([x, xa, v])
    oc, sc = observer.CreateDefaultContext(), servo.CreateDefaultContext()
    oc.SetDiscreteState(0, xa)
    sc.SetDiscreteState(0, v)
    zero = np.zeros(8)
    for k in range(1, 61):   # events k >= 1 (the event at t = 0 is a pure correction, no interval precedes it)
        oc.SetTime(k * Ts)
        sc.SetTime(k * Ts)
        servo.GetInputPort("reference_state").FixValue(sc, zero)
        servo.GetInputPort("estimated_state").FixValue(sc, xa[:8])
        servo.GetInputPort("estimated_disturbance").FixValue(sc, xa[8:])
        u_prev = servo.GetOutputPort("torque").Eval(sc)
        observer.GetInputPort("torque").FixValue(oc, u_prev)
        observer.GetInputPort("measured_angles").FixValue(oc, x[:2])
        xa = observer.EvalUniquePeriodicDiscreteUpdate(oc).get_vector(0).CopyToVector()
        v = servo.EvalUniquePeriodicDiscreteUpdate(sc).get_vector(0).CopyToVector()
        oc.SetDiscreteState(0, xa)
        sc.SetDiscreteState(0, v)
        servo.GetInputPort("estimated_state").FixValue(sc, xa[:8])
        servo.GetInputPort("estimated_disturbance").FixValue(sc, xa[8:])
        u = servo.GetOutputPort("torque").Eval(sc)
        x = A_p @ x + B_p @ u
        s = M @ s
        # state order of the matrix: [x(k+1); x̂a(k); v(k)]
        np.testing.assert_allclose(np.concatenate([x, xa, v]), s, rtol=1e-8, atol=1e-8 * np.abs(s).max())
    # and the growth over the last 60 samples is of the order of the spectral radius
    assert lc.spectral_radius(M) > 1.0


def test_controller_matrix_is_the_closed_loop_with_the_measurement_cut():
    rng = np.random.default_rng(0)
    n, na, m, p = 4, 5, 1, 1
    c = lc.Compensator(rng.normal(size=(na, na)) * 0.3, rng.normal(size=(na, m)), np.hstack([np.eye(2, n), np.zeros((2, 1))]),
                       rng.normal(size=(na, 2)), rng.normal(size=(m, na)), rng.normal(size=(m, p)),
                       rng.normal(size=(p, na)), np.zeros((p, p)))
    M = lc.closed_loop_matrix(np.eye(n) * 0.5, np.zeros((n, m)), c)   # plant not driven by u
    C = lc.controller_matrix(c, n)
    np.testing.assert_allclose(M[n:, n:], C)


@pytest.mark.parametrize("sets, free, stuck, controller, rel", [
    ([], 0.986, 1.094, 1.539, 0.12),                                # the issue: 1.54 at T_s = 2 ms
    (["timing.Ts=0.001", TABLE2_IN_Z], 0.993, 1.535, 2.536, 0.02),  # 2.54 at 1 ms (poles fixed in z, as then)
    (["timing.Ts=0.004"], 0.972, 1.013, 1.100, 0.02),               # 1.10 at 4 ms
    (['feedback.weights="table2"'], 0.994, 1.017, 1.059, 0.02),     # 1.06, stuck loop 1.02 (Table 2)
    (['feedback.measurement="link"'], 0.986, 0.9997, 1.000, 0.02),  # link encoders: integral mode at 1
])
def test_certificates_reproduce_the_issues_figures(sets, free, stuck, controller, rel):
    """The figures measured independently in the issue (its eigenvalue computation) for the
    earlier default design (Table 2's poles placed), to 2 %: that placement is set by rounding
    (test_observer_design.py::test_table2_placement_is_set_by_rounding_and_the_kalman_gain_is_not),
    so these radii differ between machines, i.e. with the BLAS kernel (DESIGN §7.4). The default
    design's stuck radius and compensator were 1.094 / 1.539 where the issue was measured and with
    the SkylakeX kernel, 1.0963 / 1.5166 with Haswell, 1.0998 / 1.5603 with Prescott and 1.2117 /
    1.6607 with Sandybridge: 12 % for it; every other case stays within 2 % on all four. The
    verdict holds on each: the loop at rest and the compensator are not contracting (> 1)."""
    f = facts("mr_ff_observer", *EARLIER, *sets)
    assert f["closed_loop_spectral_radius_free"] == pytest.approx(free, rel=0.02)
    assert f["closed_loop_spectral_radius_stuck"] == pytest.approx(stuck, rel=rel)
    assert f["controller_spectral_radius"] == pytest.approx(controller, rel=rel)
    if stuck > 1:
        assert f["closed_loop_spectral_radius_stuck"] > 1 and f["controller_spectral_radius"] > 1


def test_kalman_gain_is_the_limit_of_the_filter_recursion():
    config = load_config("mr_ff_observer", None, [])
    model = ctl.controller_model(config)
    A, _, C = augmented_discrete_model(model.linear, 2e-3)
    W = np.zeros((10, 10))
    W[8:, 8:] = np.eye(2) * 2e-3
    V = np.diag([4.8e-6, 6.3e-6]) ** 2 / 12
    L = kalman_gain(A, C, W, V)
    P = np.eye(10) * 1e-6
    for _ in range(20000):   # covariance recursion: prior → posterior → next prior
        Lk = P @ C.T @ np.linalg.inv(C @ P @ C.T + V)
        P = A @ (P - Lk @ C @ P) @ A.T + W
    Lk = P @ C.T @ np.linalg.inv(C @ P @ C.T + V)
    np.testing.assert_allclose(L, Lk, rtol=1e-5, atol=1e-9 * np.abs(L).max())
    assert max(abs(np.linalg.eigvals((np.eye(10) - L @ C) @ A))) < 1


def test_scheduled_known_response_reduces_to_the_free_one():
    config = load_config("mr_ff_observer", None, [])
    model = ctl.controller_model(config)
    ff = ctl.make_feedforward(config, model, ctl.make_trajectory(config))
    comp = ff.compensation
    K = comp.interval_response.shape[0]
    w = comp.scheduled_interval_response([model.linear], np.zeros(K, int), [np.zeros(2)], [np.zeros(2)])
    np.testing.assert_allclose(w, comp.interval_response, rtol=1e-10, atol=1e-14)


@pytest.mark.parametrize("Ts", [0.001, 0.002, 0.004])
def test_robust_design_is_certified_on_the_free_and_the_stuck_arm(Ts):
    f = facts("mr_ff_observer", *ROBUST, f"timing.Ts={Ts}")
    assert f["closed_loop_spectral_radius_free"] < 1
    assert f["closed_loop_spectral_radius_stuck"] < 1
    # measured 1.0003 / 1.0007 / 1.0018: not yet a compensator stable with its measurement held
    assert f["controller_spectral_radius"] < 1.01


def test_robust_design_settles_without_chatter():
    """2 s flagship with the certified design: no stick-slip cycle at rest (measured std(u_fb)
    0.09 / 0.06 N m over t >= 1.5 s, tuned default: 60 / 15), the move before the disturbance
    step within 5e-5 rad (measured 6.7e-6 / 7.2e-6). Its disturbance rejection is slow: the
    peak after the step is 1.5e-3 / 2.6e-3 rad and it does not recover within the run."""
    _, result, metrics = simulate_config(load_config("mr_ff_observer", None, ROBUST))
    col, t = result.columns, result.columns["t"]
    rest = t >= 1.5
    for i in (1, 2):
        assert np.std(col[f"ufb{i}"][rest]) < 2.0
        e = col[f"q{i}_ref"] - col[f"q{i}"]
        assert np.max(np.abs(e[(t >= 0.1) & (t < 0.5)])) < 5e-5
    assert metrics["closed_loop_spectral_radius_stuck"] < 1


@pytest.mark.parametrize("sets, message", [
    (["feedback.design_friction_slope=1.5"], "feedback.design_friction_slope"),
    (['observer.gain="kalman"', "observer.disturbance_noise=0.0"], "observer.disturbance_noise"),
    (['observer.gain="lqe"'], "observer.gain"),
    (['feedback.weights="fast"'], "feedback.weights"),
])
def test_bad_design_settings(sets, message):
    with pytest.raises(UserInputError, match=message):
        facts("mr_ff_observer", *sets)


def test_uncertified_design_warns_with_the_figure():
    """The warning names the figure it failed on and the rest posture where it is largest (1.094
    here; 1.09–1.21 with the BLAS kernels of test_certificates_reproduce_the_issues_figures; which
    of the move's start and end is the worse also depends on them: each judged alone here,
    DESIGN §7.3)."""
    config = load_config("mr_ff_observer", None, EARLIER)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        built = build_scenario(config)
    f = built.facts
    observer, servo = built.controllers["disturbance_observer"], built.controllers["lqr_servo"]
    model = ctl.controller_model(config)
    alone = [ctl.loop_certificates(config, model, observer, servo, "lqr", built.rest, [np.array(q)])
             ["closed_loop_spectral_radius_stuck"] for q in f["certificate_postures_rad"]]
    worst = f["certificate_postures_rad"][int(np.argmax(alone))]
    assert f["closed_loop_spectral_radius_stuck"] == max(alone) > 1
    where = "at q = [" + ", ".join(f"{v:.4g}" for v in worst) + "]"
    said = [str(w.message) for w in caught if issubclass(w.category, RuntimeWarning)]
    assert any(f"closed_loop_spectral_radius_stuck = {f['closed_loop_spectral_radius_stuck']:.4f} {where} (needs < 1"
               in line for line in said), said


# at 4 ms the rest design is the variant softened by 0.5 (REST_DECAY_TIME: the unsoftened one,
# 0.9979, decays in 1.9 s and let joint 2 drift under a constant disturbance)
@pytest.mark.parametrize("Ts, free, stuck", [(0.001, 0.9889, 0.9983), (0.002, 0.9779, 0.9973),
                                             (0.004, 0.9564, 0.9965)])
def test_default_design_is_certified(Ts, free, stuck):
    """The default (settling weights while moving, the certified design at rest): the moving loop
    on the free arm and the rest loop on every held arm (friction slope 0.02 … 1) contract."""
    f = facts("mr_ff_observer", f"timing.Ts={Ts}")
    assert f["closed_loop_spectral_radius_free"] == pytest.approx(free, abs=1e-3) and free < 1
    assert f["closed_loop_spectral_radius_stuck"] == pytest.approx(stuck, abs=1e-3) and stuck < 1
    # the crossed pairs (moving design on a stuck arm, rest design on a free arm) are not stable:
    # the design relies on the switch at the end of the move
    assert f["closed_loop_spectral_radius_crossed"] > 1


#: the paper's passivity law: link rates, its gains, no disturbance compensation (DESIGN §7.2)
PAPER_PASSIVITY = ['feedback.passivity_rates="link"', "feedback.disturbance_compensation=false",
                   "feedback.Lambda=[10.0, 10.0]", "feedback.KD=[50.0, 15.0]", "feedback.KI=[200.0, 60.0]"]


# the paper's law: its free loop is judged at the end of the move too (DESIGN §7.3), where it is
# 1.00169 / 1.00347 / 1.00720 (1.00163 / 1.00336 / 1.00699 at q0)
@pytest.mark.parametrize("Ts, free, stuck, free_paper, stuck_paper", [(0.001, 0.99205, 0.99854, 1.00169, 0.99858),
                                                                      (0.002, 0.98416, 0.99707, 1.00347, 0.99716),
                                                                      (0.004, 0.96852, 0.99511, 1.00720, 0.99513)])
def test_passivity_design_is_certified(Ts, free, stuck, free_paper, stuck_paper):
    """feedback.kind = "passivity" (DESIGN §7.2, §7.3): with the default motor (collocated) rates and
    gains the moving loop contracts on the free arm at 1, 2, 4 ms, and at rest the certified rest
    observer and the rest gains PASSIVITY_REST contract on every held arm (REST_SLOPES; 4 ms: the
    softened rest observer) with the rest design's decay rule: the slowest mode within
    REST_DECAY_TIME, |z| < exp(−T_s / 1.5 s) (the earlier rest gains: 0.99907 / 0.99874 / 0.99882,
    outside it at 2 and 4 ms, and joint 2 then rested at up to 21 counts at 4 ms with some BLAS
    kernels). The paper's law (link rates, its gains) leaves the free loop just outside the unit
    circle at every period. The rest observer is chosen on the passivity loop that runs at rest
    (the paper's law without d̂ takes the unsoftened one at 4 ms: 0.99513; judged on the LQR
    servo's loop, as before, it took the softened one, 0.99467)."""
    import math

    from multirate_arm.diagrams.wiring.controllers import REST_DECAY_TIME

    f = facts("passivity_observer", f"timing.Ts={Ts}")
    assert f["closed_loop_spectral_radius_free"] == pytest.approx(free, abs=2e-4) and free < 1
    assert f["closed_loop_spectral_radius_stuck"] == pytest.approx(stuck, abs=2e-4)
    assert f["closed_loop_spectral_radius_stuck"] < math.exp(-Ts / REST_DECAY_TIME)
    p = facts("passivity_observer", f"timing.Ts={Ts}", *PAPER_PASSIVITY)
    assert p["closed_loop_spectral_radius_free"] == pytest.approx(free_paper, abs=2e-4) and free_paper > 1
    assert p["closed_loop_spectral_radius_stuck"] == pytest.approx(stuck_paper, abs=2e-4) and stuck_paper < 1
