"""LqrServo LeafSystem (DESIGN §7) and the observer + servo closed loop on the linear plant."""

import numpy as np
import pytest

from conftest import servo_context, three_joint_model
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import (ConstantVectorSource, LinearSystem, LogVectorOutput, MatrixGain,
                                        Multiplexer)

from multirate_arm.systems.estimation.disturbance_observer import DisturbanceObserver
from multirate_arm.systems.errors import UserInputError
from multirate_arm.systems.models.linear_model import analytic_linear_model
from multirate_arm.systems.feedback.lqr_servo import LqrServo
from multirate_arm.systems.estimation.observer_design import match_poles, measurement_matrix, zoh
from multirate_arm.systems.plant.parameters import ArmParameters

T = 2e-3
D_TRUE = np.array([5.0, 2.5])  # §8 flagship link-side disturbance [N m]
X_REF = np.array([0.3, -0.2, 0.3, -0.2, 0, 0, 0, 0])  # a rest state (φ = q, no spring torque)


@pytest.fixture(scope="module")
def model():
    return analytic_linear_model(ArmParameters())


@pytest.fixture(scope="module")
def servo(model):
    return LqrServo(model)


@pytest.fixture(scope="module")
def servo_comp(model):
    return LqrServo(model, disturbance_compensation="link")


def test_ports(servo, servo_comp):
    assert [servo.get_input_port(i).get_name() for i in range(2)] == ["reference_state", "estimated_state"]
    assert servo.num_input_ports() == 2 and servo.GetOutputPort("torque").size() == 2
    assert servo_comp.GetInputPort("estimated_disturbance").size() == 2
    attr = servo.GetUniquePeriodicDiscreteUpdateAttribute()
    assert attr.period_sec() == T and attr.offset_sec() == 0.0
    # torque is a direct feedthrough of every input (declared through its prerequisites)
    for i in range(3):
        assert servo_comp.HasDirectFeedthrough(i, 0)
    assert servo.K_x.shape == (2, 8) and servo.K_v.shape == (2, 2) and servo_comp.G_d.shape == (2, 2)


@pytest.mark.parametrize("compensate", [False, True])
def test_update_and_output_formulas(servo, servo_comp, compensate):
    sys = servo_comp if compensate else servo
    rng = np.random.default_rng(5)
    ctx = sys.CreateDefaultContext()
    xr, xh, v, dh = rng.normal(size=8), rng.normal(size=8), rng.normal(size=2), rng.normal(size=2)
    sys.GetInputPort("reference_state").FixValue(ctx, xr)
    sys.GetInputPort("estimated_state").FixValue(ctx, xh)
    if compensate:
        sys.GetInputPort("estimated_disturbance").FixValue(ctx, dh)
    ctx.SetDiscreteState(0, v)
    u = sys.GetOutputPort("torque").Eval(ctx)
    expected = -sys.K_x @ (xh - xr) - sys.K_v @ v - (dh if compensate else 0)
    np.testing.assert_allclose(u, expected, rtol=1e-12, atol=1e-12 * np.abs(sys.K_x @ (xh - xr)).max())
    v_next = sys.EvalUniquePeriodicDiscreteUpdate(ctx).get_vector(0).CopyToVector()
    np.testing.assert_allclose(v_next, v + T * (xh[2:4] - xr[2:4]), rtol=1e-12)


def test_torque_is_cached_between_events(model):
    """Prerequisites {inputs, xd}: advancing the plant (continuous state, time) must not recompute."""
    calls = []

    class Counting(LqrServo):
        def _calc_torque(self, context, output):
            calls.append(1)
            super()._calc_torque(context, output)

    b = DiagramBuilder()
    plant = b.AddSystem(LinearSystem(model.A, model.B, np.eye(8), np.zeros((8, 2))))
    meas = b.AddSystem(MatrixGain(measurement_matrix(model, "motor")))
    obs = b.AddSystem(DisturbanceObserver(model))
    servo = b.AddSystem(Counting(model, disturbance_compensation="link"))
    b.Connect(servo.get_output_port(), plant.get_input_port())
    b.Connect(servo.get_output_port(), obs.GetInputPort("torque"))
    b.Connect(plant.get_output_port(), meas.get_input_port())
    b.Connect(meas.get_output_port(), obs.GetInputPort("measured_angles"))
    # The reference is a fixed diagram input here: Drake's ConstantVectorSource declares its
    # output time-dependent (all sources), which would invalidate the torque at every SetTime.
    b.ExportInput(servo.GetInputPort("reference_state"))
    b.Connect(obs.GetOutputPort("estimated_state"), servo.GetInputPort("estimated_state"))
    b.Connect(obs.GetOutputPort("estimated_disturbance"), servo.GetInputPort("estimated_disturbance"))
    diagram = b.Build()
    ctx = diagram.CreateDefaultContext()
    diagram.get_input_port(0).FixValue(ctx, X_REF)
    sub = servo.GetMyContextFromRoot(ctx)
    servo.get_output_port().Eval(sub)
    plant.GetMyMutableContextFromRoot(ctx).SetContinuousState(np.arange(8.0))
    ctx.SetTime(0.001)
    servo.get_output_port().Eval(sub)
    assert len(calls) == 1
    obs.GetMyMutableContextFromRoot(ctx).SetDiscreteState(0, np.ones(10))  # observer event
    servo.get_output_port().Eval(sub)
    assert len(calls) == 2
    sub.SetDiscreteState(0, np.ones(2))  # own event (v)
    servo.get_output_port().Eval(sub)
    assert len(calls) == 3


def test_user_errors(model):
    with pytest.raises(UserInputError, match="lqr.disturbance_compensation = 'gear'"):
        LqrServo(model, disturbance_compensation="gear")
    with pytest.raises(UserInputError, match="initial_integral has 3 values"):
        LqrServo(model, initial_integral=[0, 0, 0])


# --- closed loop ----------------------------------------------------------------------------------

def numpy_closed_loop(model, obs, servo, x0, xr, d, steps, x_prior):
    """The project timing semantics written out: plant sampled exactly (ZOH), events at k T_s.

    Event k reads the pre-update values y(k) = C_meas x(k), u(k−1), x̂a(k−1), v(k−1), x_r; then
    u(k) = −K_x (x̂(k) − x_r) − K_v v(k) − G_d d̂(k) is applied over [k T_s, (k+1) T_s).
    Returns x(k), k = 0 … steps.
    """
    n = model.num_states
    As, Bs = zoh(model.A, model.B, T)
    _, Es = zoh(model.A, model.E, T)
    Cm = obs.C_a[:, :n]
    G = np.zeros((servo.K_x.shape[0], obs.A_a.shape[0] - n)) if servo.G_d is None else servo.G_d

    def torque(xa, v):
        return -servo.K_x @ (xa[:n] - xr) - servo.K_v @ v - G @ xa[n:]

    xa, v = np.r_[x_prior, np.zeros(obs.A_a.shape[0] - n)], np.zeros(servo.C_i.shape[0])
    u, x, X = torque(xa, v), x0.copy(), [x0.copy()]
    for _ in range(steps):
        xp = obs.A_a @ xa + obs.B_a @ u
        xa, v = xp + obs.L @ (Cm @ x - obs.C_a @ xp), v + T * servo.C_i @ (xa[:n] - xr)
        u = torque(xa, v)
        x = As @ x + Bs @ u + Es @ d
        X.append(x.copy())
    return np.array(X)


def closed_loop_matrix(model, obs, servo):
    """Homogeneous (x_r = 0, d = 0) post-event map of s = [x; x̂a; v]."""
    n, na, p = model.num_states, obs.A_a.shape[0], servo.C_i.shape[0]
    As, Bs = zoh(model.A, model.B, T)
    G = np.zeros((servo.K_x.shape[0], na - n)) if servo.G_d is None else servo.G_d
    U = np.hstack([np.zeros((Bs.shape[1], n)), -servo.K_x, -G, -servo.K_v])
    Sx = np.hstack([np.eye(n), np.zeros((n, na + p))])
    Sa = np.hstack([np.zeros((na, n)), np.eye(na), np.zeros((na, p))])
    Sv = np.hstack([np.zeros((p, n + na)), np.eye(p)])
    X1 = As @ Sx + Bs @ U
    Cm = obs.C_a[:, :n]
    I_LC = np.eye(na) - obs.L @ obs.C_a
    A1 = I_LC @ (obs.A_a @ Sa + obs.B_a @ U) + obs.L @ Cm @ X1
    V1 = Sv + T * servo.C_i @ Sa[:n]
    return np.vstack([X1, A1, V1])


@pytest.mark.parametrize("compensate", [False, True])
def test_separation_principle(model, compensate):
    """Closed-loop eigenvalues = LQR poles ∪ observer poles: the timing model is consistent."""
    obs = DisturbanceObserver(model)
    servo = LqrServo(model, disturbance_compensation="link" if compensate else None)
    w = np.linalg.eigvals(closed_loop_matrix(model, obs, servo))
    expected = np.r_[servo.design.closed_loop_poles, obs.design.poles]
    # 1e-4: the observer block is the ill-conditioned Table 2 placement (cond(V) ~ 1e11)
    assert match_poles(w, expected) < 1e-4


def build_loop(model, compensate, d, xr, measurement="motor"):
    nj = model.num_inputs
    b = DiagramBuilder()
    plant = b.AddSystem(LinearSystem(model.A, np.hstack([model.B, model.E]), np.eye(4 * nj),
                                     np.zeros((4 * nj, 2 * nj))))
    mux = b.AddSystem(Multiplexer([nj, nj]))
    dist = b.AddSystem(ConstantVectorSource(d))
    ref = b.AddSystem(ConstantVectorSource(xr))
    obs = b.AddSystem(DisturbanceObserver(model, initial_state=xr, measurement=measurement))
    servo = b.AddSystem(LqrServo(model, disturbance_compensation="link" if compensate else None))
    meas = b.AddSystem(MatrixGain(measurement_matrix(model, measurement)))
    b.Connect(servo.get_output_port(), mux.get_input_port(0))
    b.Connect(dist.get_output_port(), mux.get_input_port(1))
    b.Connect(mux.get_output_port(), plant.get_input_port())
    b.Connect(plant.get_output_port(), meas.get_input_port())
    b.Connect(meas.get_output_port(), obs.GetInputPort("measured_angles"))
    b.Connect(servo.get_output_port(), obs.GetInputPort("torque"))
    b.Connect(ref.get_output_port(), servo.GetInputPort("reference_state"))
    b.Connect(obs.GetOutputPort("estimated_state"), servo.GetInputPort("estimated_state"))
    if compensate:
        b.Connect(obs.GetOutputPort("estimated_disturbance"), servo.GetInputPort("estimated_disturbance"))
    log = LogVectorOutput(plant.get_output_port(), b, T)
    diagram = b.Build()
    sim = Simulator(diagram)
    plant.GetMyMutableContextFromRoot(sim.get_mutable_context()).SetContinuousState(xr)
    sim.get_mutable_integrator().set_target_accuracy(1e-10)
    return sim, log, obs, servo


@pytest.mark.parametrize("compensate, settle", [(False, 2e-5), (True, 1e-5)])
def test_closed_loop_rejects_constant_link_disturbance(model, compensate, settle):
    """Continuous LinearSystem plant + observer (motor encoders) + servo, d = [5, 2.5] N m from t = 0.

    (1) Drake's trajectory at t = k T_s equals the numpy recursion of the timing semantics;
    (2) the link angles return to the reference: |q − q_r| < settle for t ≥ 2 s (integral action;
        measured max 1.6e-5 rad without, 7.1e-6 rad with compensation), after a peak of
        ≈ 1.0e-2 rad (without) / 2.0e-3 rad (with).
    """
    t_end = 3.0
    sim, log, obs, servo = build_loop(model, compensate, D_TRUE, X_REF)
    sim.AdvanceTo(t_end)
    data = log.FindLog(sim.get_context())
    t, X = data.sample_times(), data.data().T
    steps = int(round(t_end / T))
    assert t.size == steps + 1 and np.allclose(t, T * np.arange(steps + 1), atol=1e-12)
    X_np = numpy_closed_loop(model, obs, servo, X_REF, X_REF, D_TRUE, steps, X_REF)
    # integrator target accuracy 1e-10: agreement to 1e-10 rad (measured 7e-12; deviations ~1e-2 rad)
    np.testing.assert_allclose(X[:, :4], X_np[:, :4], rtol=0, atol=1e-10)
    e = np.abs(X[:, 2:4] - X_REF[2:4])
    assert e.max() > 1e-3                      # the disturbance really pushed the arm
    assert e[t >= 2.0].max() < settle
    assert e[-1].max() < settle / 4


def test_three_joint_closed_loop():
    m3 = three_joint_model()
    xr = np.r_[0.1, 0.2, -0.3, 0.1, 0.2, -0.3, np.zeros(6)]
    d = np.array([5.0, 2.5, 1.0])
    sim, log, obs, servo = build_loop(m3, True, d, xr)
    sim.AdvanceTo(0.5)
    data = log.FindLog(sim.get_context())
    X_np = numpy_closed_loop(m3, obs, servo, xr, xr, d, 250, xr)
    np.testing.assert_allclose(data.data().T[:, :6], X_np[:, :6], rtol=0, atol=1e-10)
    w = np.linalg.eigvals(closed_loop_matrix(m3, obs, servo))
    assert np.abs(w).max() < 1


def test_rest_design_switch_is_bumpless(model):
    """At the first rest sample the integral is reset so that the new gains on the last error
    give the torque the old gains gave: −K_x1 e − K_v1 v_new = −K_x0 e − K_v0 v (e = x̂(k−1) − x_r(k−1));
    away from a switch the integral is the plain v + T_s C_i e and the output uses that sample's gains."""
    from multirate_arm.systems.feedback.lqr_design import design_lqr_servo

    T = 2e-3
    rest = design_lqr_servo(model, T, [1e6] * 4 + [1e5] * 4 + [1e6, 1e5], [1.0, 1.0])
    schedule = np.array([False, False, True, True])
    servo = LqrServo(model, T, rest_design=rest, rest_schedule=schedule)
    rng = np.random.default_rng(1)
    e, v = rng.normal(size=8) * 1e-4, rng.normal(size=2) * 1e-5
    for k, switch in ((1, False), (2, True), (3, False)):
        ctx = servo.CreateDefaultContext()
        ctx.SetTime(k * T)
        ctx.SetDiscreteState(0, v)
        servo.GetInputPort("reference_state").FixValue(ctx, np.zeros(8))
        servo.GetInputPort("estimated_state").FixValue(ctx, e)
        update = servo.EvalUniquePeriodicDiscreteUpdate(ctx)
        v_new = update.get_vector(0).CopyToVector()
        v_plain = v + T * servo.C_i @ e
        if switch:
            np.testing.assert_allclose(-rest.K_x @ e - rest.K_v @ v_new, -servo.K_x @ e - servo.K_v @ v_plain,
                                       rtol=1e-9)
        else:
            np.testing.assert_allclose(v_new, v_plain, rtol=1e-12)
        K_x, K_v = (rest.K_x, rest.K_v) if schedule[k] else (servo.K_x, servo.K_v)
        ctx.SetDiscreteState(update)      # the state after the event: v(k) and the design of interval k
        np.testing.assert_allclose(servo.GetOutputPort("torque").Eval(ctx), -K_x @ e - K_v @ v_new, rtol=1e-12)
        ctx.SetTime((k + 0.7) * T)        # within the interval the output does not follow the time
        np.testing.assert_allclose(servo.GetOutputPort("torque").Eval(ctx), -K_x @ e - K_v @ v_new, rtol=1e-12)


def test_a_list_of_rest_designs_switches_bumplessly_between_any_two(model):
    """With rest_design a list (the rest design and the partly held ones, §7.3) and an integer
    schedule, sample k's torque uses design schedule[k] and at every change of design, between
    any two, the integral is reset so that the torque is continuous:
    −K_x,new e − K_v,new v_new = −K_x,old e − K_v,old (v + T_s C_i e)."""
    from multirate_arm.systems.feedback.lqr_design import design_lqr_servo

    T = 2e-3
    designs = [design_lqr_servo(model, T, [1e6] * 4 + [1e5] * 4 + [1e6, 1e5], [1.0, 1.0]),
               design_lqr_servo(model, T, [1e7] * 4 + [1e3] * 4 + [1e9, 1e8], [1.0, 1.0])]
    schedule = np.array([0, 0, 2, 2, 1, 0, 2])
    servo = LqrServo(model, T, rest_design=designs, rest_schedule=schedule)
    gains = [(servo.K_x, servo.K_v)] + [(d.K_x, d.K_v) for d in designs]
    rng = np.random.default_rng(2)
    e, v = rng.normal(size=8) * 1e-4, rng.normal(size=2) * 1e-5
    for k in range(1, len(schedule)):
        ctx = servo_context(servo, k * T, v, schedule[k - 1], e)
        update = servo.EvalUniquePeriodicDiscreteUpdate(ctx)
        v_new, v_plain = update.get_vector(0).CopyToVector(), v + T * servo.C_i @ e
        (Kx0, Kv0), (Kx1, Kv1) = gains[schedule[k - 1]], gains[schedule[k]]
        np.testing.assert_allclose(-Kx1 @ e - Kv1 @ v_new, -Kx0 @ e - Kv0 @ v_plain, rtol=1e-9)
        ctx.SetDiscreteState(update)
        np.testing.assert_allclose(servo.GetOutputPort("torque").Eval(ctx), -Kx1 @ e - Kv1 @ v_new, rtol=1e-12)
    with pytest.raises(UserInputError, match="names designs 0 … 3; there are 3"):
        LqrServo(model, T, rest_design=designs, rest_schedule=[0, 3])
