"""DisturbanceObserver LeafSystem (DESIGN §6): update formula, ports, caching, convergence."""

import numpy as np
import pytest

from conftest import three_joint_model
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import ConstantVectorSource, LinearSystem, MatrixGain

from multirate_arm.systems.estimation.disturbance_observer import DisturbanceObserver
from multirate_arm.systems.errors import UserInputError
from multirate_arm.systems.models.linear_model import analytic_linear_model
from multirate_arm.systems.estimation.observer_design import measurement_matrix
from multirate_arm.systems.plant.parameters import ArmParameters

T = 2e-3
D_TRUE = np.array([5.0, 2.5])  # §8 flagship link-side disturbance [N m]


@pytest.fixture(scope="module")
def model():
    return analytic_linear_model(ArmParameters())


@pytest.fixture(scope="module")
def observer(model):
    return DisturbanceObserver(model)


def step(obs, ctx, u, y):
    """One event: fix u(k−1), y(k); apply Drake's discrete update to the context; return x̂a(k)."""
    obs.GetInputPort("torque").FixValue(ctx, u)
    obs.GetInputPort("measured_angles").FixValue(ctx, y)
    new = obs.EvalUniquePeriodicDiscreteUpdate(ctx).get_vector(0).CopyToVector()
    ctx.SetDiscreteState(0, new)
    return new


def test_ports_and_attributes(observer):
    assert observer.num_input_ports() == 2 and observer.num_output_ports() == 3
    assert observer.GetInputPort("torque").size() == 2
    assert observer.GetInputPort("measured_angles").size() == 2
    assert observer.GetOutputPort("estimated_state").size() == 8
    assert observer.GetOutputPort("estimated_disturbance").size() == 2
    assert observer.GetOutputPort("residual").size() == 2
    assert observer.L.shape == (10, 2) and observer.A_a.shape == (10, 10)
    assert observer.B_a.shape == (10, 2) and observer.C_a.shape == (2, 10)
    attr = observer.GetUniquePeriodicDiscreteUpdateAttribute()
    assert attr.period_sec() == T and attr.offset_sec() == 0.0
    # outputs come from the discrete state only: no direct feedthrough from any input
    for i in range(2):
        for o in range(2):
            assert not observer.HasDirectFeedthrough(i, o)


def test_discrete_update_equals_current_estimator_formula(observer):
    rng = np.random.default_rng(1)
    ctx = observer.CreateDefaultContext()
    xa = rng.normal(size=10)
    u, y = rng.normal(size=2) * 10, rng.normal(size=2)
    ctx.SetDiscreteState(0, xa)
    got = step(observer, ctx, u, y)
    A, B, C, L = observer.A_a, observer.B_a, observer.C_a, observer.L
    prediction = A @ xa + B @ u
    expected = prediction + L @ (y - C @ prediction)
    # 1e-12 relative to the largest term L·innovation (same operations, different order).
    scale = np.abs(L @ (y - C @ prediction)).max()
    np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12 * scale)
    np.testing.assert_array_equal(observer.GetOutputPort("estimated_state").Eval(ctx), got[:8])
    np.testing.assert_array_equal(observer.GetOutputPort("estimated_disturbance").Eval(ctx), got[8:])


def test_initial_estimate(model):
    x0 = np.array([0.1, -0.2, 0.1, -0.2, 0, 0, 0, 0])
    obs = DisturbanceObserver(model, initial_state=x0)
    ctx = obs.CreateDefaultContext()
    np.testing.assert_array_equal(obs.GetOutputPort("estimated_state").Eval(ctx), x0)
    np.testing.assert_array_equal(obs.GetOutputPort("estimated_disturbance").Eval(ctx), [0, 0])
    obs.set_initial_estimate(ctx, np.ones(8), [1, 2])
    np.testing.assert_array_equal(obs.GetOutputPort("estimated_disturbance").Eval(ctx), [1, 2])
    # a rest prior with zero torque and a matching sample is a fixed point of the first event
    ctx = obs.CreateDefaultContext()
    # (atol 1e-10: ‖L‖ ~ 3e5 times the rounding of A_a x0 ~ 1e-17)
    np.testing.assert_allclose(step(obs, ctx, np.zeros(2), x0[:2]), np.r_[x0, 0, 0], atol=1e-10)
    with pytest.raises(UserInputError, match="initial_state has 3 values"):
        DisturbanceObserver(model, initial_state=[0, 0, 0])
    with pytest.raises(UserInputError, match="initial_disturbance has 4 values"):
        DisturbanceObserver(model, initial_disturbance=np.zeros(4))


def test_outputs_are_cached_between_events(model):
    """Output prerequisites are {xd}: changing the plant state or time must not recompute them."""
    calls = []

    class Counting(DisturbanceObserver):
        def _calc_state(self, context, output):
            calls.append(1)
            super()._calc_state(context, output)

    b = DiagramBuilder()
    plant = b.AddSystem(LinearSystem(model.A, model.B, np.eye(8), np.zeros((8, 2))))
    meas = b.AddSystem(MatrixGain(measurement_matrix(model, "motor")))
    obs = b.AddSystem(Counting(model))
    u = b.AddSystem(ConstantVectorSource(np.zeros(2)))
    b.Connect(u.get_output_port(), plant.get_input_port())
    b.Connect(u.get_output_port(), obs.GetInputPort("torque"))
    b.Connect(plant.get_output_port(), meas.get_input_port())
    b.Connect(meas.get_output_port(), obs.GetInputPort("measured_angles"))
    diagram = b.Build()
    ctx = diagram.CreateDefaultContext()
    port = obs.GetOutputPort("estimated_state")
    sub = obs.GetMyContextFromRoot(ctx)
    port.Eval(sub)
    plant.GetMyMutableContextFromRoot(ctx).SetContinuousState(np.arange(8.0))
    ctx.SetTime(0.001)
    port.Eval(sub)
    assert len(calls) == 1
    sub.SetDiscreteState(0, np.ones(10))
    np.testing.assert_array_equal(port.Eval(sub), np.ones(8))
    assert len(calls) == 2


def run_linear(obs, steps, d_true, x0, rng, d_map):
    """Nominal discrete augmented plant (exact, no quantization) driven by random torques, observed
    by the LeafSystem itself. Returns the error norms ‖x_a − x̂a‖ and the d̂ errors per step."""
    A, B, C = obs.A_a, obs.B_a, obs.C_a
    ctx = obs.CreateDefaultContext()
    xa = np.r_[x0, d_map @ d_true]
    ctx.SetDiscreteState(0, np.r_[x0, np.zeros(xa.size - x0.size)])
    u = np.zeros(B.shape[1])
    err, derr = [], []
    for _ in range(steps):
        xa = A @ xa + B @ u            # plant over [(k−1)T, kT) with u(k−1)
        est = step(obs, ctx, u, C @ xa)  # event at kT: reads u(k−1), y(k)
        err.append(np.linalg.norm(xa - est))
        derr.append(np.abs(xa[x0.size:] - est[x0.size:]).max())
        u = -d_true[:B.shape[1]] + rng.normal(size=B.shape[1])
    return np.array(err), np.array(derr)


def test_linear_plant_contraction_and_disturbance_estimate(observer):
    rng = np.random.default_rng(0)
    x0 = np.zeros(8)
    err, derr = run_linear(observer, 160, D_TRUE, x0, rng, np.eye(2))
    # The error is autonomous, e(k) = (I − L C_a) A_a e(k−1), whatever the torques: the simulated
    # error norms equal the recursion from e(0) = [0; d] to 1e-6 relative, 1e-13 absolute (the
    # rounding floor of ‖L‖ ~ 3e5 times eps-level innovations).
    F, e = observer.design.error_dynamics, np.r_[np.zeros(8), D_TRUE]
    ref = []
    for _ in range(160):
        e = F @ e
        ref.append(np.linalg.norm(e))
    ref = np.array(ref)
    big = ref > 1e-10
    np.testing.assert_allclose(err[big], ref[big], rtol=1e-6, atol=1e-13)
    # Contraction: mean rate per step over a window, (‖e(b)‖/‖e(a)‖)^(1/(b−a)). The 0.73/0.74
    # modes carry ~5x the weight of the 0.75 mode (cond(V) ~ 1e11), so the rate approaches the
    # slowest pole 0.75 from above, monotonically: measured 0.794, 0.773, 0.763.
    rates = [(err[b] / err[a]) ** (1 / (b - a)) for a, b in ((20, 60), (40, 100), (80, 120))]
    assert 0.80 > rates[0] > rates[1] > rates[2] > 0.75
    assert rates[2] - 0.75 < 0.02
    # Disturbance estimate: |d̂ − d| < 1e-3 N m after 60 steps (0.12 s; measured 7.6e-5) and
    # < 1e-7 N m after 100 steps (0.2 s; measured 2e-9), rounding level (< 1e-11) after 150.
    assert derr[60] < 1e-3 and derr[100] < 1e-7 and derr[150:].max() < 1e-11


def test_contraction_equals_a_well_separated_slowest_pole(model):
    # Slowest pole 0.9, the rest ≤ 0.5: after 80 steps the fast modes are (0.5/0.9)^80 ≈ 4e-21 of
    # it (times cond(V) ≈ 1e8), so the per-step error ratio is 0.9 to within 1e-6.
    poles = [0.9, 0.5, 0.5, 0.45, 0.45, 0.4, 0.4, 0.35, 0.35, 0.3]
    obs = DisturbanceObserver(model, poles=poles, measurement="both")
    err, _ = run_linear(obs, 100, D_TRUE, np.zeros(8), np.random.default_rng(2), np.eye(2))
    np.testing.assert_allclose(err[80:91] / err[79:90], 0.9, rtol=0, atol=1e-6)


@pytest.mark.parametrize("disturbance, measurement", [("motor", "motor"), ("link", "link"), ("both", "both")])
def test_other_disturbance_models_converge(model, disturbance, measurement):
    obs = DisturbanceObserver(model, disturbance=disturbance, measurement=measurement)
    d = np.r_[D_TRUE, -1.0, 0.5] if disturbance == "both" else D_TRUE
    _, derr = run_linear(obs, 200, d, np.zeros(8), np.random.default_rng(3), np.eye(d.size))
    assert derr[150:].max() < 1e-8   # measured ≤ 1e-11 (rounding) by 150 steps


def test_three_joint_observer_converges():
    m3 = three_joint_model()
    obs = DisturbanceObserver(m3)
    assert obs.GetInputPort("measured_angles").size() == 3
    assert obs.GetOutputPort("estimated_disturbance").size() == 3
    d = np.array([5.0, 2.5, 1.0])
    err, derr = run_linear(obs, 250, d, np.zeros(12), np.random.default_rng(4), np.eye(3))
    assert derr[200:].max() < 1e-8


def test_residual_is_the_innovation_of_the_last_update(observer):
    rng = np.random.default_rng(7)
    ctx = observer.CreateDefaultContext()
    xa = rng.normal(size=10) * 1e-3
    ctx.get_mutable_discrete_state(0).SetFromVector(xa)
    u, y = rng.normal(size=2), rng.normal(size=2) * 1e-3
    observer.GetInputPort("torque").FixValue(ctx, u)
    observer.GetInputPort("measured_angles").FixValue(ctx, y)
    update = observer.EvalUniquePeriodicDiscreteUpdate(ctx)
    xp = observer.A_a @ xa + observer.B_a @ u
    # Same arithmetic as the update; the residual is y − C_a x̂a⁻ (1e-12 relative).
    np.testing.assert_allclose(update.get_vector(1).get_value(), y - observer.C_a @ xp, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(update.get_vector(0).get_value(), xp + observer.L @ (y - observer.C_a @ xp),
                               rtol=1e-12, atol=1e-12)


def _updated_estimate(observer, t: float, xa, u, y) -> np.ndarray:
    """x̂a after the observer's update at time ``t`` from the estimate ``xa``, torque ``u`` and
    reading ``y``."""
    ctx = observer.CreateDefaultContext()
    ctx.SetTime(t)
    ctx.get_mutable_discrete_state(0).SetFromVector(xa)
    observer.GetInputPort("torque").FixValue(ctx, u)
    observer.GetInputPort("measured_angles").FixValue(ctx, y)
    return observer.EvalUniquePeriodicDiscreteUpdate(ctx).get_vector(0).get_value()


def test_rest_model_is_used_where_the_schedule_says(model):
    """The prediction at event k covers the interval k−1 → k, so it uses that interval's model
    (schedule[k−1]); the correction at k uses sample k's gain (the rest gain L_r when given)."""
    rng = np.random.default_rng(3)
    base = DisturbanceObserver(model)
    A_r, B_r, L_r = base.A_a * 0.5, base.B_a * 2.0, base.L * 0.7
    schedule = np.array([False, True, True, False, False])
    obs = DisturbanceObserver(model, rest_model=(A_r, B_r), rest_schedule=schedule)
    obs3 = DisturbanceObserver(model, rest_model=(A_r, B_r, L_r), rest_schedule=schedule)
    xa, u, y = rng.normal(size=10) * 1e-3, rng.normal(size=2), rng.normal(size=2) * 1e-3
    for k in range(1, len(schedule)):
        A, B = (A_r, B_r) if schedule[k - 1] else (base.A_a, base.B_a)
        xp = A @ xa + B @ u
        for o, L in ((obs, base.L), (obs3, L_r if schedule[k] else base.L)):
            np.testing.assert_allclose(_updated_estimate(o, k * T, xa, u, y), xp + L @ (y - o.C_a @ xp),
                                       rtol=1e-12, atol=1e-15)


def test_a_list_of_rest_designs_runs_the_one_the_integer_schedule_names(model):
    """With rest_model a list (the rest design and the partly held ones, §7.3) and an integer
    schedule, the prediction over k−1 → k uses design schedule[k−1], the correction at k the gain
    of design schedule[k] (0: the moving design); a schedule naming a design that is not there is
    refused."""
    rng = np.random.default_rng(5)
    base = DisturbanceObserver(model)
    designs = [(base.A_a * 0.5, base.B_a * 2.0, base.L * 0.7), (base.A_a * 0.8, base.B_a * 0.5, base.L * 1.3)]
    schedule = np.array([0, 2, 2, 1, 0, 1, 2])
    obs = DisturbanceObserver(model, rest_model=designs, rest_schedule=schedule)
    models = [(base.A_a, base.B_a, base.L)] + designs
    xa, u, y = rng.normal(size=10) * 1e-3, rng.normal(size=2), rng.normal(size=2) * 1e-3
    for k in range(1, len(schedule)):
        A, B, _ = models[schedule[k - 1]]
        xp = A @ xa + B @ u
        np.testing.assert_allclose(_updated_estimate(obs, k * T, xa, u, y),
                                   xp + models[schedule[k]][2] @ (y - obs.C_a @ xp), rtol=1e-12, atol=1e-15)
    with pytest.raises(UserInputError, match="names designs 0 … 3; there are 3"):
        DisturbanceObserver(model, rest_model=designs, rest_schedule=[0, 3])


def test_prior_at_start_makes_the_first_event_a_pure_correction(model):
    rng = np.random.default_rng(4)
    obs = DisturbanceObserver(model, prior_at_start=True)
    xa, u, y = rng.normal(size=10) * 1e-3, rng.normal(size=2), rng.normal(size=2) * 1e-3
    for t, xp in ((0.0, xa), (T, obs.A_a @ xa + obs.B_a @ u)):
        np.testing.assert_allclose(_updated_estimate(obs, t, xa, u, y), xp + obs.L @ (y - obs.C_a @ xp),
                                   rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("sets, measured", [([], 0.9922), (['observer.gain="poles"'], 0.9969)])
def test_friction_at_rest_model_keeps_the_error_dynamics_stable(sets, measured):
    """The gain designed on the §3 model must also stabilize the at-rest prediction model
    (Coulomb slope DC/ε added to the dampings): spectral radius below the 0.999 the observer
    requires (DESIGN §6: measured 0.9922 with the default Kalman gain, 0.9969 with Table 2's
    poles), for the gain the scenario builds."""
    from multirate_arm.diagrams.wiring import controllers as ctl
    from multirate_arm.diagrams.config import load_config
    from multirate_arm.systems.feedforward.trajectory import flagship_move

    config = load_config("mr_ff_observer", sets=sets)
    cm = ctl.controller_model(config)
    (A_r, _), at_rest = ctl.friction_at_rest_model(config, cm, flagship_move(), "link", "motor")
    obs = ctl.observer_design(config, cm)
    radius = max(abs(np.linalg.eigvals((np.eye(10) - obs.L @ obs.C_a) @ A_r)))
    assert radius < 0.999 and radius == pytest.approx(measured, abs=5e-4)
    assert at_rest[0] and at_rest[-1] and not at_rest[300]   # rest before and after the move
