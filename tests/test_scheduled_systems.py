"""The discrete systems on a sampling schedule (DESIGN §9): each update at a switch against its
equation with the new period's matrices — observer prediction and correction, LQR servo law and
integral state, passivity integral, encoder hold, fault latch, feedforward release with model
compensation."""

import warnings

import numpy as np
import pytest
import scipy.linalg

from multirate_arm.systems.estimation.fault_monitor import FaultLatch
from multirate_arm.systems.estimation.observer_design import design_disturbance_observer
from multirate_arm.systems.feedback.lqr_design import design_lqr_servo
from multirate_arm.systems.feedback.passivity_controller import slotine_li_torque
from multirate_arm.systems.feedforward.model_compensation import ModelCompensation
from multirate_arm.systems.feedforward.reference import ReferenceGenerator
from multirate_arm.systems.feedforward.trajectory import rest_to_rest
from multirate_arm.systems.models.linear_model import link_mass_matrix
from multirate_arm.systems.plant.parameters import ArmParameters
from multirate_arm.systems.scheduling.sampling_schedule import SampleClock, Schedule, composed_response, lifted_pair
from multirate_arm.systems.scheduling.scheduled_feedback import ScheduledLqrServo, ScheduledPassivityController
from multirate_arm.systems.scheduling.scheduled_feedforward import ScheduledMultirateFeedforward
from multirate_arm.systems.scheduling.scheduled_observer import ScheduledDisturbanceObserver, ScheduledSampleHold

#: 2 ms sub-periods until 16 ms, then 4 ms (a switch on both frame grids: 8 and 16 ms), base tick 1 ms
ENTRIES = [[0.0, 2e-3, 4], [0.016, 4e-3, 4], [0.048, 1e-3, 4]]
SWITCH = 16          # ticks
PERIODS = [2, 4, 1]  # ticks per segment


@pytest.fixture(scope="module")
def clock():
    return SampleClock(Schedule.from_entries(ENTRIES, 1e-3))


def _at(system, t, fix, state=None):
    """The system's update at time t from a context with inputs ``fix`` and discrete ``state``."""
    ctx = system.CreateDefaultContext()
    ctx.SetTime(t)
    for name, value in fix.items():
        system.GetInputPort(name).FixValue(ctx, value)
    for i, value in (state or {}).items():
        ctx.SetDiscreteState(i, value)
    return ctx, system.EvalUniquePeriodicDiscreteUpdate(ctx)


def test_sample_clock(clock):
    # samples: 0, 2, …, 14 (8), then 16, 20, …, 44 (8), then 48, 49, …
    assert [clock.index(t) for t in (0, 1, 2, 14, 15, 16, 18, 20, 44, 48, 49)] == \
        [0, None, 1, 7, None, 8, None, 9, 15, 16, 17]
    k = np.arange(20)
    np.testing.assert_array_equal(clock.ticks(k), [0, 2, 4, 6, 8, 10, 12, 14, 16, 20, 24, 28, 32, 36, 40, 44,
                                                   48, 49, 50, 51])
    np.testing.assert_array_equal(clock.periods(k)[[0, 7, 8, 15, 16]], [2, 2, 4, 4, 1])
    assert clock.index_at(0.016000000000000004) == 8 and clock.count(0.05) == 18


def test_composed_response_equals_one_long_interval(model):
    """Σ_j A_b^{b−1−j} w_b(j) over ZOH ticks = the forced response over [a, b) of the same
    piecewise-constant input (one matrix exponential per tick vs one exact augmented exponential)."""
    rng = np.random.default_rng(3)
    T_b, L = 1e-3, 5
    u = rng.normal(size=(L, 2))
    A, B = model.A, model.B
    Ad = scipy.linalg.expm(A * T_b)
    Bd = np.linalg.solve(A, (Ad - np.eye(8)) @ B)
    w_tick = u @ Bd.T
    x = np.zeros(8)
    for j in range(L):
        x = Ad @ x + Bd @ u[j]
    np.testing.assert_allclose(composed_response(w_tick, Ad, [0], [L])[0], x, rtol=1e-12, atol=1e-18)


# --- observer ---------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def observer(model, clock):
    designs = [design_disturbance_observer(model, p * 1e-3) for p in PERIODS]
    K = 40
    period_index = [PERIODS.index(p) for p in clock.periods(np.arange(K))]
    predict = [period_index[0]] + period_index[:-1]
    known = np.random.default_rng(4).normal(size=(K, 8)) * 1e-6
    obs = ScheduledDisturbanceObserver(clock, [(d.A_a, d.B_a, d.L) for d in designs], predict, period_index,
                                       designs[0].C_a, 8, np.zeros(10), known)
    return obs, designs, known


@pytest.mark.parametrize("k", [7, 8, 9, 16])
def test_observer_update_at_a_switch(observer, clock, k):
    """At t_k: x̂a⁻ = A_a,p x̂a + B_a,p u + [w(k−1); 0] with p the period of t_{k−1} (the elapsed
    interval), x̂a = x̂a⁻ + L_c (y − C_a x̂a⁻) with c the period of t_k (k = 8: 2 ms → 4 ms)."""
    obs, designs, known = observer
    rng = np.random.default_rng(k)
    xa, u, y = rng.normal(size=10), rng.normal(size=2), rng.normal(size=2)
    t = clock.ticks([k])[0] * 1e-3
    _, new = _at(obs, t, {"torque": u, "measured_angles": y}, {0: xa})
    p = designs[PERIODS.index(clock.periods([k - 1])[0])]
    c = designs[PERIODS.index(clock.periods([k])[0])]
    xp = p.A_a @ xa + p.B_a @ u
    xp[:8] += known[k - 1]
    np.testing.assert_allclose(new.get_vector(1).value(), y - c.C_a @ xp, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(new.get_vector(0).value(), xp + c.L @ (y - c.C_a @ xp), rtol=1e-12, atol=1e-14)
    if k == 8:   # the switch: the old period predicts, the new one corrects
        assert p.period == 2e-3 and c.period == 4e-3


def test_observer_does_nothing_between_samples(observer):
    obs = observer[0]
    xa = np.arange(10.0)
    _, new = _at(obs, 0.017, {"torque": np.ones(2), "measured_angles": np.ones(2)}, {0: xa})
    np.testing.assert_array_equal(new.get_vector(0).value(), xa)


# --- LQR servo ----------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def servo(model, clock):
    designs = [design_lqr_servo(model, p * 1e-3) for p in PERIODS]
    K = 40
    design = np.array([PERIODS.index(p) for p in clock.periods(np.arange(K))])
    mode = np.zeros(K, int)
    return ScheduledLqrServo(clock, [(d.K_x, d.K_v) for d in designs], design, mode, designs[0].C_i, 8, "link"), designs


@pytest.mark.parametrize("k", [0, 7, 8, 9, 16])
def test_servo_integral_and_law_at_a_switch(servo, clock, k):
    """v(k) = v(k−1) + Δ_k C_i e(k−1) with Δ_k = t_k − t_{k−1} (2 ms at the switch k = 8, 4 ms after,
    T_s of the first segment at k = 0); u_fb = −K_x,d e − K_v,d v − d̂ with d the design of t_k."""
    sys, designs = servo
    rng = np.random.default_rng(10 + k)
    xr, xh, dh, v = rng.normal(size=8), rng.normal(size=8), rng.normal(size=2), rng.normal(size=2)
    t = clock.ticks([k])[0] * 1e-3
    ctx, new = _at(sys, t, {"reference_state": xr, "estimated_state": xh, "estimated_disturbance": dh}, {0: v})
    dt = (clock.ticks([k])[0] - clock.ticks([k - 1])[0]) * 1e-3 if k else 2e-3
    v_new = v + dt * (xh[2:4] - xr[2:4])
    np.testing.assert_allclose(new.get_vector(0).value(), v_new, rtol=1e-13)
    d = PERIODS.index(clock.periods([k])[0])
    assert new.get_vector(1).value()[0] == d
    ctx.SetDiscreteState(0, v_new)
    ctx.SetDiscreteState(1, [float(d)])
    u = sys.GetOutputPort("torque").Eval(ctx)
    np.testing.assert_allclose(u, -designs[d].K_x @ (xh - xr) - designs[d].K_v @ v_new - dh, rtol=1e-11)


def test_servo_mode_change_is_bumpless(model, clock):
    """Where the mode changes (moving → rest) the integral is re-set so that the new gains give the
    old gains' torque on the last error: K_x1 e + K_v1 v' = K_x0 e + K_v0 v (§7.3)."""
    moving = design_lqr_servo(model, 2e-3)
    rest = design_lqr_servo(model, 2e-3, Q=[1e6] * 4 + [1e2] * 4 + [1e7, 1e7], R=[1.0, 1.0])
    K = 40
    mode = (np.arange(K) >= 5).astype(int)
    sys = ScheduledLqrServo(clock, [(moving.K_x, moving.K_v), (rest.K_x, rest.K_v)], mode, mode, moving.C_i, 8)
    rng = np.random.default_rng(1)
    xr, xh, v = rng.normal(size=8), rng.normal(size=8), rng.normal(size=2)
    _, new = _at(sys, 0.010, {"reference_state": xr, "estimated_state": xh}, {0: v})
    e = xh - xr
    v_acc = v + 2e-3 * e[2:4]
    v_new = new.get_vector(0).value()
    np.testing.assert_allclose(rest.K_x @ e + rest.K_v @ v_new, moving.K_x @ e + moving.K_v @ v_acc, rtol=1e-10)


# --- passivity controller --------------------------------------------------------------------------
def test_passivity_integral_uses_the_elapsed_interval(clock):
    """Σσ(k) = Σσ(k−1) + Δ_k σ(k−1): at the switch t_8 the elapsed interval is 2 ms, at t_9 4 ms."""
    params = ArmParameters()
    K = 40
    table = np.zeros((3, K, 2))
    table[0] = np.linspace(0, 0.1, K)[:, None]
    sys = ScheduledPassivityController(params, clock, table, 10.0, [50.0, 15.0], [200.0, 60.0])
    rng = np.random.default_rng(2)
    for k, dt in ((8, 2e-3), (9, 4e-3)):
        x, integral = rng.normal(size=8) * 0.1, rng.normal(size=2)
        t = clock.ticks([k])[0] * 1e-3
        _, new = _at(sys, t, {"estimated_state": x}, {0: [k - 1.0], 1: integral})
        _, sigma = slotine_li_torque(sys.model, x[2:4], x[6:8], table[0, k - 1], table[1, k - 1], table[2, k - 1],
                                     integral, sys.Lam, sys.KD, sys.KI)
        np.testing.assert_allclose(new.get_vector(1).value(), integral + dt * sigma, rtol=1e-12)
        assert new.get_vector(0).value()[0] == k
    _, new = _at(sys, 0.017, {"estimated_state": np.ones(8)}, {0: [8.0], 1: np.ones(2)})
    assert new.get_vector(0).value()[0] == 8                         # between samples: nothing


# --- encoder hold and fault latch --------------------------------------------------------------------
def test_sample_hold_and_fault_latch_act_only_at_sample_instants(clock):
    hold = ScheduledSampleHold(clock, 3)
    for t, acts in ((0.014, True), (0.015, False), (0.016, True), (0.018, False), (0.020, True)):
        _, new = _at(hold, t, {"u": np.array([1.0, 2.0, 3.0])})
        assert np.array_equal(new.get_vector(0).value(), [1.0, 2.0, 3.0] if acts else [0.0, 0.0, 0.0])
    latch = FaultLatch(2e-3, [1.0, 1.0], clock=clock)
    for t, acts in ((0.018, False), (0.020, True)):
        _, new = _at(latch, t, {"residual": np.array([0.0, 5.0])})
        assert new.get_vector(0).value()[0] == (1.0 if acts else 0.0)


# --- feedforward with model compensation ---------------------------------------------------------
def test_feedforward_release_with_compensation_at_a_switch(model):
    """The first frame after a 2 ms → 4 ms switch: u_f(i) = B_l,4⁻¹ (x_r(i+1) − A_l,4 x_r(i) − w(i)),
    with x_r's offset and w(i) from a fixed-rate ModelCompensation at 4 ms (its own quadrature) —
    the base-tick composition must agree to quadrature error."""
    params = ArmParameters()
    move = rest_to_rest([0.0, 0.0], [1.0, 0.5], 0.004, 0.1)
    entries, tf = [[0.0, 2e-3, 4], [0.048, 4e-3, 4]], 0.2
    M0 = link_mass_matrix(params, [0.0, 0.0])

    def comp(generator, Ts, N, frames):
        return ModelCompensation(params, model, M0, move, generator.states, Ts, N, frames, "full")

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        ff = ScheduledMultirateFeedforward(model.A, model.B, Schedule.from_entries(entries, 1e-3), move, tf,
                                           compensation=lambda g, T_b, ticks: comp(g, T_b, 1, ticks))
    gen = ReferenceGenerator(model, move, "exact")
    fixed = comp(gen, 4e-3, 4, 20)           # frames of 16 ms from t = 0: frame 3 starts at 48 ms
    i = 3
    pair = lifted_pair(model.A, model.B, 4e-3, 4)
    x0 = gen.states(np.array([0.048]))[0] + fixed.state_offset[i * 4]
    x1 = gen.states(np.array([0.064]))[0] + fixed.state_offset[(i + 1) * 4]
    expected = pair.solve(x1 - pair.A_l @ x0 - fixed.lifted_input[i]).reshape(4, 2)
    got = ff.frame_inputs(48)
    assert np.abs(got).max() > 1.0
    # both quadratures are exact to ~1e-13; B_l⁻¹ (cond 2e5 at 4 ms) amplifies that (measured 2.6e-12)
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-10 * np.abs(expected).max())
    # the reference state released at the switch carries the same offset
    np.testing.assert_allclose(ff._ref_at(48), x0, rtol=0, atol=1e-9 * np.abs(x0).max())
