"""The passivity-based controller's update and output equal Eq. 8–23 (DESIGN §7)."""

import math

import numpy as np
import pytest

from conftest import three_joint_params
from multirate_arm.systems.errors import UserInputError
from multirate_arm.systems.plant.parameters import ArmParameters
from multirate_arm.systems.feedback.passivity_controller import PassivityController, RigidArmModel


def christoffel_2link(R, q2, dq1, dq2):
    h = -R * math.sin(q2)
    return np.array([[h * dq2, h * (dq1 + dq2)], [-h * dq1, 0.0]])


def test_rigid_model_terms_equal_closed_form(rng):
    p = ArmParameters(gravity=True)
    model = RigidArmModel(p)
    for _ in range(5):
        q, qd, xi = rng.normal(size=2), rng.normal(size=2), rng.normal(size=2)
        c2 = math.cos(q[1])
        M = np.array([[2.21 + 0.42 + 0.4 * c2, 0.42 + 0.2 * c2], [0.42 + 0.2 * c2, 0.42]]) + np.diag(p.Jm)
        np.testing.assert_allclose(model.mass_matrix(q), M, atol=1e-12)
        np.testing.assert_allclose(model.coriolis_times(q, qd, xi), christoffel_2link(0.2, q[1], *qd) @ xi, atol=1e-12)
        g = 9.81
        G = g * np.array([(5 * 0.2 + 2.5 * 0.4) * math.cos(q[0]) + 2.5 * 0.2 * math.cos(q[0] + q[1]),
                          2.5 * 0.2 * math.cos(q[0] + q[1])])
        np.testing.assert_allclose(model.gravity(q), G, atol=1e-12)


def test_update_and_output_follow_eq_23(rng):
    p = ArmParameters()
    Ts, steps = 0.002, 10
    table = rng.normal(size=(3, steps, 2))
    Lam, KD, KI = np.diag([30.0, 40.0]), np.diag([300.0, 100.0]), np.diag([2000.0, 800.0])
    ctrl = PassivityController(p, Ts, table, [30.0, 40.0], [300.0, 100.0], [2000.0, 800.0])
    ctx = ctrl.CreateDefaultContext()
    integral = rng.normal(size=2)
    k = 4
    ctx.SetTime(k * Ts)
    ctx.get_mutable_discrete_state(0).SetAtIndex(0, k)
    ctx.get_mutable_discrete_state(1).SetFromVector(integral)
    x = rng.normal(size=8)
    ctrl.get_input_port().FixValue(ctx, x)
    q, dq = x[2:4], x[6:8]
    qd, qd_dot, qd_ddot = table[0, k], table[1, k], table[2, k]
    xi_dot = qd_dot - Lam @ (q - qd)
    xi_ddot = qd_ddot - Lam @ (dq - qd_dot)
    sigma = dq - xi_dot
    c2 = math.cos(q[1])
    M = np.array([[2.63 + 0.4 * c2, 0.42 + 0.2 * c2], [0.42 + 0.2 * c2, 0.42]]) + np.diag(p.Jm)
    D = np.array(p.Dm) + np.array(p.Dr)
    u = M @ xi_ddot + christoffel_2link(0.2, q[1], *dq) @ xi_dot + D * xi_dot - KD @ sigma - KI @ integral
    # Output: the same arithmetic in another order, 1e-10 relative to torques of O(100) N m.
    np.testing.assert_allclose(ctrl.get_output_port().Eval(ctx), u, rtol=1e-10, atol=1e-10)
    update = ctrl.EvalUniquePeriodicDiscreteUpdate(ctx)
    assert update.get_vector(0).GetAtIndex(0) == k + 1
    np.testing.assert_allclose(update.get_vector(1).get_value(), integral + Ts * sigma, rtol=1e-12, atol=1e-14)


def test_three_joint_controller_builds_and_evaluates(rng):
    p = three_joint_params()
    ctrl = PassivityController(p, 0.002, np.zeros((3, 5, 3)), 20.0, 100.0, 500.0)
    ctx = ctrl.CreateDefaultContext()
    ctrl.get_input_port().FixValue(ctx, np.zeros(12))
    # At rest on the reference with no integral: zero torque (horizontal arm).
    np.testing.assert_allclose(ctrl.get_output_port().Eval(ctx), np.zeros(3), atol=1e-12)


@pytest.mark.parametrize("gains,needle", [
    (([30.0, -1.0], 100.0, 100.0), "feedback.Lambda must be positive definite"),
    ((30.0, [[1.0, 2.0], [0.0, 1.0]], 100.0), "feedback.KD must be a finite symmetric matrix"),
    ((30.0, 100.0, [1.0, 2.0, 3.0]), "feedback.KI has 3 values"),
    ((30.0, 100.0, 0.0), "feedback.KI must be positive definite"),
])
def test_gains_must_be_positive_definite(gains, needle):
    with pytest.raises(UserInputError, match=needle.replace("(", r"\(").replace(".", r"\.")):
        PassivityController(ArmParameters(), 0.002, np.zeros((3, 2, 2)), *gains)


def test_feedback_only_form_is_zero_on_the_reference(rng):
    p = ArmParameters()
    table = rng.normal(size=(3, 6, 2))
    ctrl = PassivityController(p, 0.002, table, 30.0, 300.0, 1000.0, feedback_only=True)
    full = PassivityController(p, 0.002, table, 30.0, 300.0, 1000.0)
    for k in range(6):
        ctx, ctx_full = ctrl.CreateDefaultContext(), full.CreateDefaultContext()
        x = np.concatenate([table[0, k], table[0, k], table[1, k], table[1, k]])
        for c, s in ((ctx, ctrl), (ctx_full, full)):
            c.get_mutable_discrete_state(0).SetAtIndex(0, k)
            s.get_input_port().FixValue(c, x)
        np.testing.assert_allclose(ctrl.get_output_port().Eval(ctx), 0, atol=1e-11)
        # Off the reference the two differ exactly by the nominal torque.
        x2 = x + rng.normal(size=8) * 1e-3
        ctrl.get_input_port().FixValue(ctx, x2)
        full.get_input_port().FixValue(ctx_full, x2)
        nominal = full.get_output_port().Eval(ctx_full) - ctrl.get_output_port().Eval(ctx)
        full.get_input_port().FixValue(ctx_full, x)
        np.testing.assert_allclose(nominal, full.get_output_port().Eval(ctx_full), rtol=1e-10, atol=1e-10)


def test_rest_gains_are_used_at_rest_and_the_switch_is_bumpless(rng):
    """rest_gains with rest_schedule: Eq. 23 with the rest gains at a rest sample, and where the
    gain set changes from sample k to k+1 the integral is rescaled so that K_I Σ is continuous
    (Σ_new = K_I,(k+1)⁻¹ K_I,(k) (Σ + T_s σ))."""
    p = ArmParameters()
    Ts, steps = 0.002, 10
    table = rng.normal(size=(3, steps, 2))
    moving, rest = ([30.0, 40.0], [300.0, 100.0], [2000.0, 800.0]), ([100.0, 2.0], [150.0, 400.0], [900.0, 2e4])
    schedule = np.array([True] * 3 + [False] * 4 + [True] * 3)     # at rest k < 3 and k >= 7
    ctrl = PassivityController(p, Ts, table, *moving, rest_gains=rest, rest_schedule=schedule)
    plain_rest = PassivityController(p, Ts, table, *rest)
    plain_moving = PassivityController(p, Ts, table, *moving)
    x, integral = rng.normal(size=8), rng.normal(size=2)

    def context(c, k):
        ctx = c.CreateDefaultContext()
        ctx.SetTime(k * Ts)
        ctx.get_mutable_discrete_state(0).SetAtIndex(0, k)
        ctx.get_mutable_discrete_state(1).SetFromVector(integral)
        c.get_input_port().FixValue(ctx, x)
        return ctx

    for k, ref in ((1, plain_rest), (4, plain_moving), (8, plain_rest)):   # the gains of sample k
        np.testing.assert_allclose(ctrl.get_output_port().Eval(context(ctrl, k)),
                                   ref.get_output_port().Eval(context(ref, k)), rtol=1e-12, atol=1e-12)
    for k, (KI_now, KI_next) in ((2, (rest[2], moving[2])), (6, (moving[2], rest[2]))):   # the switches
        new = ctrl.EvalUniquePeriodicDiscreteUpdate(context(ctrl, k)).get_vector(1).get_value()
        plain = (plain_rest if k == 2 else plain_moving)
        summed = plain.EvalUniquePeriodicDiscreteUpdate(context(plain, k)).get_vector(1).get_value()
        np.testing.assert_allclose(np.diag(KI_next) * new, np.diag(KI_now) * summed, rtol=1e-12)
    # no switch: the plain sum
    np.testing.assert_allclose(ctrl.EvalUniquePeriodicDiscreteUpdate(context(ctrl, 4)).get_vector(1).get_value(),
                               plain_moving.EvalUniquePeriodicDiscreteUpdate(context(plain_moving, 4)).get_vector(1).get_value(),
                               rtol=1e-12)


def _context(controller, Ts: float, k: int, integral, x_est, x_ref=None, d_hat=None):
    """A PassivityController context at sample k (time k T_s, counter k) with the integral and the
    inputs it has fixed: x̂, and where it has those ports x_ref and d̂."""
    ctx = controller.CreateDefaultContext()
    ctx.SetTime(k * Ts)
    ctx.get_mutable_discrete_state(0).SetAtIndex(0, k)
    ctx.get_mutable_discrete_state(1).SetFromVector(integral)
    controller.GetInputPort("estimated_state").FixValue(ctx, x_est)
    for name, value in (("reference_state", x_ref), ("estimated_disturbance", d_hat)):
        if controller.HasInputPort(name):
            controller.GetInputPort(name).FixValue(ctx, value)
    return ctx


def test_motor_rates_and_disturbance_compensation_follow_the_law(rng):
    """rates = "motor" (§7.2): Eq. 23 with q' replaced by q_d' + (φ̂' − φ_r') everywhere (ξ'', Ĉ, σ),
    the integral summing that σ; disturbance compensation subtracts d̂ (G_d = I, link model).
    Checked against the "link" controller fed the substituted rate, and against the formula."""
    p = ArmParameters()
    Ts, steps, k = 0.002, 10, 3
    table = rng.normal(size=(3, steps, 2))
    gains = ([30.0, 40.0], [300.0, 100.0], [2000.0, 800.0])
    motor = PassivityController(p, Ts, table, *gains, rates="motor", disturbance_compensation="link")
    link = PassivityController(p, Ts, table, *gains)
    assert motor.HasInputPort("reference_state") and not link.HasInputPort("reference_state")
    x, x_ref, d_hat, integral = rng.normal(size=8), rng.normal(size=8), rng.normal(size=2), rng.normal(size=2)
    rate = table[1, k] + x[4:6] - x_ref[4:6]
    substituted = np.concatenate([x[:6], rate])

    def context(c, x_in):
        return _context(c, Ts, k, integral, x_in, x_ref, d_hat)

    ctx_m, ctx_l = context(motor, x), context(link, substituted)
    np.testing.assert_allclose(motor.get_output_port().Eval(ctx_m), link.get_output_port().Eval(ctx_l) - d_hat,
                               rtol=1e-12, atol=1e-12)
    Lam = np.diag(gains[0])
    sigma = rate - (table[1, k] - Lam @ (x[2:4] - table[0, k]))
    np.testing.assert_allclose(motor.EvalUniquePeriodicDiscreteUpdate(ctx_m).get_vector(1).get_value(),
                               integral + Ts * sigma, rtol=1e-12, atol=1e-14)
    with pytest.raises(UserInputError, match="feedback.passivity_rates = 'joint': must be one of motor, link"):
        PassivityController(p, Ts, table, *gains, rates="joint")


def test_rest_gains_use_the_link_rates(rng):
    """With rest gains the law at a rest sample uses q̂' whatever ``rates`` says (§7.2: the held
    motor's rate shows nothing of the link)."""
    p = ArmParameters()
    Ts, table = 0.002, rng.normal(size=(3, 6, 2))
    rest = ([100.0, 2.0], [150.0, 400.0], [900.0, 2e4])
    schedule = np.array([True, True, True, False, False, False])
    ctrl = PassivityController(p, Ts, table, 30.0, 300.0, 1000.0, rest_gains=rest, rest_schedule=schedule,
                               rates="motor")
    plain = PassivityController(p, Ts, table, *rest)
    x = rng.normal(size=8)
    for c in (ctrl, plain):
        ctx = c.CreateDefaultContext()
        ctx.SetTime(Ts)
        ctx.get_mutable_discrete_state(0).SetAtIndex(0, 1)
        c.GetInputPort("estimated_state").FixValue(ctx, x)
        if c.HasInputPort("reference_state"):
            c.GetInputPort("reference_state").FixValue(ctx, rng.normal(size=8))
        c.out = c.get_output_port().Eval(ctx)
    np.testing.assert_allclose(ctrl.out, plain.out, rtol=1e-12, atol=1e-12)


def test_a_partly_held_gain_set_takes_each_joints_own_gains_and_rates(rng):
    """A partly held design (§7.3): ``partly_held_gains`` puts the rest gains on the held joints
    and the moving ones on the others, without coupling (P_h G_r P_h + P_m G_m P_m); with
    rest_link_rates its law takes the held joint's link rate q̂' and the moving joint's motor
    rate q_d' + (φ̂' − φ_r'). Checked against the "link" controller with those gains fed the
    substituted rates, and at the switch onto it K_I Σ is continuous."""
    from multirate_arm.systems.feedback.passivity_controller import partly_held_gains

    p = ArmParameters()
    Ts, k = 0.002, 2
    table = rng.normal(size=(3, 6, 2))
    moving, rest = ([30.0, 40.0], [300.0, 100.0], [2000.0, 800.0]), ([100.0, 2.0], [150.0, 400.0], [900.0, 2e4])
    held = np.array([False, True])
    mixed = partly_held_gains([np.diag(g) for g in moving], [np.diag(g) for g in rest], held)
    for g, m, r in zip(mixed, moving, rest):   # joint 1 moving, joint 2 held, no coupling
        np.testing.assert_array_equal(g, np.diag([m[0], r[1]]))
    schedule = np.array([0, 1, 2, 2, 0, 0])
    ctrl = PassivityController(p, Ts, table, *moving, rest_gains=[rest, mixed], rest_schedule=schedule,
                               rates="motor", rest_link_rates=[np.ones(2, bool), held])
    plain = PassivityController(p, Ts, table, *mixed)
    x, x_ref, integral = rng.normal(size=8), rng.normal(size=8), rng.normal(size=2)
    rate = np.array([table[1, k, 0] + x[4] - x_ref[4], x[7]])    # joint 1 the motor's, joint 2 the link's

    def context(c, x_in, at):
        return _context(c, Ts, at, integral, x_in, x_ref)

    np.testing.assert_allclose(ctrl.get_output_port().Eval(context(ctrl, x, k)),
                               plain.get_output_port().Eval(context(plain, np.concatenate([x[:6], rate]), k)),
                               rtol=1e-12, atol=1e-12)
    summed = ctrl._gains[1][2] @ (integral + Ts * (ctrl.law(x, *ctrl._reference(1), integral, *ctrl._gains[1],
                                                            x_ref=x_ref, rates="link")[1]))
    new = ctrl.EvalUniquePeriodicDiscreteUpdate(context(ctrl, x, 1)).get_vector(1).get_value()
    np.testing.assert_allclose(mixed[2] @ new, summed, rtol=1e-12)   # K_I Σ continuous onto the mixed set
    with pytest.raises(UserInputError, match="names gain sets 0 … 3; there are 3"):
        PassivityController(p, Ts, table, *moving, rest_gains=[rest, mixed], rest_schedule=[0, 3])
