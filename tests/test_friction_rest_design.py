"""The friction-law rest design (DESIGN §7.5): its prediction, its schedule, the observer's and
the servo's updates with it, and its certificates, each against an independent computation."""

import numpy as np
import pytest
from conftest import servo_context
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from multirate_arm.diagrams.config import load_config
from multirate_arm.diagrams.wiring import controllers as ctl
from multirate_arm.systems.estimation.disturbance_observer import DisturbanceObserver
from multirate_arm.systems.estimation.observer_design import augmented_discrete_model
from multirate_arm.systems.feedback.friction_rest_design import (SLOPE_GRID, coulomb_slopes,
                                                                 friction_law_prediction, nearest_grid_point)
from multirate_arm.systems.feedback.lqr_servo import LqrServo
from multirate_arm.systems.models import loop_certificates as lc

T = 2e-3


@pytest.fixture(scope="module")
def design():
    """(config, controller model, RestDesign) of disturbance_rejection with feedback.at_rest = "friction"."""
    config = load_config("disturbance_rejection", None, ['feedback.at_rest="friction"'])
    model = ctl.controller_model(config)
    rest = ctl.rest_design(config, model, ctl.make_trajectory(config))
    return config, model, rest


def test_slopes_and_their_grid_point():
    eps = 1e-3
    v = np.array([0.0, 0.5e-3, 2e-3, 1.0])
    s = coulomb_slopes(v, eps)
    with np.errstate(over="ignore"):   # cosh(1000) overflows to inf: the reference slope 0
        np.testing.assert_allclose(s, 1 / np.cosh(v / eps) ** 2, rtol=1e-14, atol=1e-40)   # ours clipped at 50 ε
    # sech²(0) = 1, sech²(0.5) = 0.7864 → 1.0, sech²(2) = 0.0707 → 0.1, sech²(1000) = 0 → 0.0
    assert nearest_grid_point(s) == (1.0, 1.0, 0.1, 0.0)
    assert nearest_grid_point([0.19, 0.21]) == (0.1, 0.3)     # nearer to 0.1 / to 0.3
    assert set(nearest_grid_point(np.linspace(0, 1, 101))) <= set(SLOPE_GRID)


def test_key_takes_each_joints_larger_slope(design):
    _, model, rest = design
    eps = model.params.coulomb_velocity
    x = np.zeros(8)
    x[4:8] = [0.0, 10 * eps, 10 * eps, 10 * eps]   # motor 1 held; joint 2 free on both sides
    assert rest.friction.key(x) == (1.0, 0.0)
    x[4:8] = [10 * eps, 10 * eps, 0.0, 2 * eps]    # link 1 held (motor free): joint 1 held
    assert rest.friction.key(x) == (1.0, 0.1)


def test_prediction_matches_an_accurate_integration_of_the_friction_law(design):
    """RK4 with 4 steps per T_s against solve_ivp (Radau, rtol 1e-11) from a state whose velocities
    sit on and cross the steep part of the law (|v| ≤ 20 ε). What the observer compares with the
    encoders is the angles: measured worst 3.1e-8 rad (0.007 link counts), bound 0.02 counts; the
    velocities, where the law is stiff (slope DC/ε), measured worst 2.9e-5 rad/s, bound 1e-4."""
    _, model, rest = design
    f = rest.friction
    p = model.params
    lin = model.linear
    eps = p.coulomb_velocity
    x0 = np.array([1e-4, -2e-4, 1.2e-4, -1.9e-4, 0.5 * eps, -3 * eps, 20 * eps, -eps])
    u, d = np.array([3.0, -1.0]), np.array([0.5, 0.2])

    def rate(_, x):
        fm = -p.vector("DmC") * np.tanh(x[4:6] / eps)
        fl = -p.vector("DrC") * np.tanh(x[6:8] / eps)
        return lin.A @ x + lin.B @ (u + fm) + lin.E @ (d + fl)

    exact = solve_ivp(rate, (0, T), x0, method="Radau", rtol=1e-11, atol=1e-15).y[:, -1]
    got = f.predict(np.concatenate([x0, d]), u)
    np.testing.assert_array_equal(got[8:], d)                      # d̂ is held
    count = 2 * np.pi / 1_382_400
    assert np.max(np.abs(got[:4] - exact[:4])) <= 0.02 * count
    assert np.max(np.abs(got[4:8] - exact[4:8])) <= 1e-4


def test_prediction_without_friction_is_the_linear_models_exponential(design):
    """With the Coulomb torques set to zero the law is linear: the prediction is e^{A T} x + ∫ e^{As} ds
    (B u + E d), to RK4's error on the spring modes (measured 3.5e-8 of the largest entry, bound 1e-6)."""
    _, model, rest = design
    f = rest.friction
    lin = model.linear
    rng = np.random.default_rng(3)
    x0, u, d = rng.normal(size=8) * 1e-3, rng.normal(size=2), rng.normal(size=2)
    zero = np.zeros(2)
    got = friction_law_prediction(f.A, f.B, f.E, f.E_d, zero, zero, f.eps, T, x0, u, d)
    M = expm(np.block([[lin.A, np.hstack([lin.B, lin.E])], [np.zeros((4, 12))]]) * T)
    exact = M[:8, :8] @ x0 + M[:8, 8:] @ np.concatenate([u, d])
    np.testing.assert_allclose(got, exact, rtol=0, atol=1e-6 * np.abs(exact).max())


def test_gains_at_a_grid_point_are_that_models_kalman_and_lqr(design):
    """The gains the schedule hands out at a key are the Kalman gain and the LQR of the linear model
    with the dampings D + s DC/ε at that key (recomputed here from the design functions)."""
    from multirate_arm.diagrams.wiring.arm_diagram import measured_resolution
    from multirate_arm.systems.estimation.observer_design import design_kalman_observer
    from multirate_arm.systems.feedback.lqr_design import design_lqr_servo

    config, model, rest = design
    key = (0.3, 0.02)
    L, K_x, K_v = rest.friction.gains(key)
    lin = ctl.friction_slope_model(config, model, np.array(key))
    spec = ctl.FRICTION_REST
    obs = design_kalman_observer(lin, T, measured_resolution(config, model.params), spec["disturbance_noise"],
                                 "link", "motor", torque_noise=spec["torque_noise"])
    servo = design_lqr_servo(lin, T, *spec["weights"])
    np.testing.assert_allclose(L, obs.L, rtol=1e-12)
    np.testing.assert_allclose(K_x, servo.K_x, rtol=1e-12)
    np.testing.assert_allclose(K_v, servo.K_v, rtol=1e-12)
    assert rest.friction.gains(key)[0] is L                  # designed once


def _observer(config, model, rest, schedule):
    r = rest.observer
    base = ctl.observer_design(config, model)
    return DisturbanceObserver(model.linear, T, design=base, rest_model=(r.A_a, r.B_a, r.L),
                               rest_schedule=schedule, friction_rest=rest.friction, prior_at_start=True)


def test_observer_update_predicts_through_the_law_and_uses_the_gain_at_the_slope(design):
    """x̂a(k) = P(x̂a(k−1), u) + L(key(x̂(k−1))) (y − C_a P) at a rest sample, with the moving
    design's L at a moving sample; the first event stays the pure correction of the prior."""
    config, model, rest = design
    schedule = np.array([True, True, False, False])
    obs = _observer(config, model, rest, schedule)
    f = rest.friction
    eps = model.params.coulomb_velocity
    xa = np.array([1e-4, 0, 1e-4, 0, 0.2 * eps, 5 * eps, 0.1 * eps, 5 * eps, 1.0, -0.5])
    u, y = np.array([2.0, -1.0]), np.array([1.01e-4, 2e-7])
    for k, L in ((1, f.gains((1.0, 0.0))[0]), (2, obs.L)):
        ctx = obs.CreateDefaultContext()
        ctx.SetTime(k * T)
        ctx.SetDiscreteState(0, xa)
        obs.GetInputPort("torque").FixValue(ctx, u)
        obs.GetInputPort("measured_angles").FixValue(ctx, y)
        got = obs.EvalUniquePeriodicDiscreteUpdate(ctx).get_vector(0).CopyToVector()
        xp = f.predict(xa, u)
        np.testing.assert_allclose(got, xp + L @ (y - obs.C_a @ xp), rtol=1e-12, atol=1e-18)
    ctx = obs.CreateDefaultContext()      # t = 0: the prior itself, corrected with the rest gain
    ctx.SetDiscreteState(0, xa)
    obs.GetInputPort("torque").FixValue(ctx, u)
    obs.GetInputPort("measured_angles").FixValue(ctx, y)
    got = obs.EvalUniquePeriodicDiscreteUpdate(ctx).get_vector(0).CopyToVector()
    np.testing.assert_allclose(got, xa + rest.observer.L @ (y - obs.C_a @ xa), rtol=1e-12, atol=1e-18)


def test_servo_uses_the_gains_at_the_estimates_slope_and_switches_bumplessly(design):
    """At rest u_fb = −K_x(key(x̂)) e − K_v(key(x̂)) v; at the first moving sample the integral is
    reset so that the moving gains give the torque the scheduled rest gains gave on that error."""
    config, model, rest = design
    Q, R = ctl.lqr_weights(config, model.params)
    schedule = np.array([True, True, False, False])
    servo = LqrServo(model.linear, T, Q, R, rest_design=rest.servo, rest_schedule=schedule,
                     rest_gains=ctl._scheduled_servo_gains(rest.friction))
    eps = model.params.coulomb_velocity
    x_est = np.array([2e-5, -1e-5, 1e-5, -2e-5, 8 * eps, 0.0, 8 * eps, 0.0])   # joint 1 free, joint 2 held
    v = np.array([1e-6, -2e-6])
    _, K_x, K_v = rest.friction.gains((0.0, 1.0))
    for k in (1, 2):
        ctx = servo_context(servo, k * T, v, schedule[k - 1], x_est)
        if k == 1:
            np.testing.assert_allclose(servo.GetOutputPort("torque").Eval(ctx), -K_x @ x_est - K_v @ v, rtol=1e-12)
            continue
        v_new = servo.EvalUniquePeriodicDiscreteUpdate(ctx).get_vector(0).CopyToVector()
        v_plain = v + T * servo.C_i @ x_est
        np.testing.assert_allclose(-servo.K_x @ x_est - servo.K_v @ v_new, -K_x @ x_est - K_v @ v_plain, rtol=1e-9)


def test_certificates_are_every_frozen_loop_and_the_separation_principle_holds(design):
    """closed_loop_spectral_radius_stuck is the worst frozen-slope loop; each frozen loop is an LQG
    design on its own model, so its eigenvalues are those of the LQR loop, of the observer's error
    and the sample delay's zeros (separation): its radius equals max(ρ(A − B K), ρ((I − L C) A_a))
    to 1e-6. Measured: all 25 < 0.982 at 2 ms."""
    from multirate_arm.systems.models.discretization import discretize

    config, model, rest = design
    f = rest.friction
    radii = []
    for key in f.grid_keys():
        L, K_x, K_v = f.gains(key)
        lin = ctl.friction_slope_model(config, model, np.array(key))
        A_a, B_a, C_a = augmented_discrete_model(lin, T, "link", "motor")
        comp = lc.lqr_compensator(A_a, B_a, C_a, L, K_x, K_v, lin.C, T)
        rho = lc.spectral_radius(lc.closed_loop_matrix(*lc.plant_pair(lin, T), comp))
        Ad, Bd = discretize(lin.A, lin.B, T)
        A_i = np.block([[Ad, np.zeros((8, 2))], [T * lin.C, np.eye(2)]])
        B_i = np.vstack([Bd, np.zeros((2, 2))])
        servo_loop = lc.spectral_radius(A_i - B_i @ np.hstack([K_x, K_v]))
        observer_loop = lc.spectral_radius((np.eye(10) - L @ C_a) @ A_a)
        np.testing.assert_allclose(rho, max(servo_loop, observer_loop), rtol=1e-6)
        radii.append(rho)
    assert len(radii) == len(SLOPE_GRID) ** 2 and max(radii) < 1
    obs = _observer(config, model, rest, rest.at_rest)
    Q, R = ctl.lqr_weights(config, model.params)
    servo = ctl.make_lqr(config, model, "link", rest)
    figures = ctl.loop_certificates(config, model, obs, servo, "lqr")
    assert figures["closed_loop_spectral_radius_stuck"] == pytest.approx(max(radii), rel=1e-12)
    assert figures["closed_loop_spectral_radius_free"] < 1


def test_passivity_keeps_its_certified_rest_gains(design):
    """The friction design's gains are an LQR's: with passivity feedback the certified rest design
    (and PASSIVITY_REST) runs instead."""
    config = load_config("disturbance_rejection", None, ['feedback.at_rest="friction"', 'feedback.kind="passivity"'])
    model = ctl.controller_model(config)
    rest = ctl.rest_design(config, model, ctl.make_trajectory(config))
    assert rest is not None and rest.friction is None and rest.slope == ctl.CERTIFIED_REST["slope"]
