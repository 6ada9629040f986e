"""Tests of systems/feedforward/multirate_feedforward.py (DESIGN §4, Eq. 41) and Drake event semantics."""

import types

import numpy as np
import pytest
import scipy.linalg
from scipy.signal import cont2discrete

from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.framework import DiagramBuilder, EventStatus, LeafSystem
from pydrake.systems.primitives import LinearSystem, LogVectorOutput

from multirate_arm.systems.errors import UserInputError
from multirate_arm.systems.models.linear_model import linear_model_from_mass_matrix
from multirate_arm.systems.feedforward.multirate_feedforward import MultirateFeedforward, ptc_feedforward
from multirate_arm.systems.feedforward.reference import ReferenceGenerator
from multirate_arm.systems.feedforward.trajectory import flagship_move, rest_to_rest

from conftest import THREE_JOINT_M, three_joint_params

TS, N, TF = 2e-3, 4, 2.0
P3 = three_joint_params()
M3 = THREE_JOINT_M


@pytest.fixture(scope="module")
def ff2(model, traj):
    return MultirateFeedforward(model.A, model.B, TS, N, traj, TF, method=2, reference="exact")


def _independent_lifted(A, B):
    n, m = B.shape
    As, Bs, *_ = cont2discrete((A, B, np.eye(n), np.zeros((n, m))), TS, method="zoh")
    Al, cols, P = np.eye(n), [], np.eye(n)
    for _ in range(N):
        Al = As @ Al
    for j in range(N):
        cols.insert(0, P @ Bs)
        P = As @ P
    return As, Bs, Al, np.hstack(cols)


# --- Drake semantics ---------------------------------------------------------------
class _Probe(LeafSystem):
    """Two periodic events (0.4 s and 0.1 s, offset 0) recording what they see."""

    def __init__(self):
        super().__init__()
        self.log = []
        self.a = self.DeclareDiscreteState(1)
        self.b = self.DeclareDiscreteState(1)
        self.DeclarePeriodicDiscreteUpdateEvent(0.4, 0.0, self._frame)
        self.DeclarePeriodicDiscreteUpdateEvent(0.1, 0.0, self._sub)

    def _frame(self, context, d):
        self.log.append(("frame", context.get_time(), context.get_discrete_state(self.a).value()[0],
                         d.get_vector(self.a).value()[0]))
        d.get_mutable_vector(self.a).SetAtIndex(0, 100 * context.get_time() + 1)
        return EventStatus.Succeeded()

    def _sub(self, context, d):
        self.log.append(("sub", context.get_time(), context.get_discrete_state(self.a).value()[0],
                         d.get_vector(self.a).value()[0]))
        d.get_mutable_vector(self.b).SetAtIndex(0, 10 * context.get_time())
        return EventStatus.Succeeded()


def test_drake_periodic_event_semantics():
    probe = _Probe()
    sim = Simulator(probe)
    sim.Initialize()
    assert probe.log == []                            # Initialize does not run periodic events
    sim.AdvanceTo(0.0)
    # offset-0 periodic events DO fire at t = 0, at the start of the first AdvanceTo
    assert [e[:2] for e in probe.log] == [("frame", 0.0), ("sub", 0.0)]
    probe.log.clear()
    sim.AdvanceTo(0.4)
    # events at the end time of AdvanceTo(t) are not yet handled when it returns
    assert [e[0] for e in probe.log] == ["sub"] * 3
    assert probe.log[-1][1] == 0.30000000000000004       # event time = k·period, not accumulated
    probe.log.clear()
    sim.AdvanceTo(0.41)
    (f, s) = probe.log
    # simultaneous: declaration order; both read the pre-update context (a = 1 from t = 0)
    assert f[0] == "frame" and s[0] == "sub" and f[2] == 1.0 and s[2] == 1.0
    # ... and share one output buffer: the later handler sees the earlier one's write
    assert s[3] == pytest.approx(41.0)
    assert sim.get_context().get_discrete_state(probe.a).value()[0] == pytest.approx(41.0)


def test_initial_state_correct_without_events(ff2, model):
    ctx = ff2.CreateDefaultContext()
    u = ff2.feedforward_table()
    np.testing.assert_array_equal(ff2.get_output_port(0).Eval(ctx), u[0, 0])
    np.testing.assert_array_equal(ff2.get_output_port(1).Eval(ctx), ff2.x_r[0])
    assert ff2.get_output_port(0).get_name() == "feedforward_torque"
    assert ff2.get_output_port(1).get_name() == "reference_state"


def test_start_mid_frame(ff2):
    """Initialization event sets the state for a start at t0 = 0.5 s = frame 62, j = 2."""
    sim = Simulator(ff2)
    sim.get_mutable_context().SetTime(0.5)
    sim.Initialize()
    ctx = sim.get_context()
    np.testing.assert_allclose(ff2.get_output_port(0).Eval(ctx), ff2.feedforward_table()[62, 2], rtol=1e-14)
    np.testing.assert_allclose(ff2.get_output_port(1).Eval(ctx), ff2.x_r[250], rtol=1e-14)


# --- Eq. 41 event by event ----------------------------------------------------------------
@pytest.mark.parametrize("method", [1, 2])
def test_events_equal_eq41(model, traj, method):
    ff = MultirateFeedforward(model.A, model.B, TS, N, traj, TF, method=method, reference="exact")
    _, _, Al, Bl = _independent_lifted(model.A, model.B)
    rg = ReferenceGenerator(model, traj, "exact")
    K = 400                                            # 0.8 s: rest, start of move, mid move
    frames = rg.states(np.arange(K // N + 2) * N * TS)
    u_ref = np.linalg.solve(Bl, (frames[1:] - frames[:-1] @ Al.T).T).T.reshape(-1, N, 2)
    x_sub = rg.states(np.arange(K) * TS)
    sim = Simulator(ff)
    sim.Initialize()
    ctx = sim.get_context()
    scale = np.abs(u_ref).max()
    for k in range(K):
        sim.AdvanceTo((k + 0.5) * TS)                  # inside [k T_s, (k+1) T_s)
        u = ff.get_output_port(0).Eval(ctx)
        # independent A_l, B_l (cont2discrete + products) differ by rounding; cond(B_l) ≈ 1.8e6
        # amplifies it to ~1e-10 of |u| (Method 1: cond(S B_l) ≈ 1e9, up to ~1e-8)
        np.testing.assert_allclose(u, u_ref[k // N, k % N], rtol=0, atol=1e-7 * scale)
        np.testing.assert_allclose(ff.get_output_port(1).Eval(ctx), x_sub[k], rtol=0, atol=1e-13)
    np.testing.assert_allclose(ff.feedforward_table()[:K // N], u_ref[:K // N], rtol=0, atol=1e-7 * scale)


def test_ptc_feedforward_function(ff2):
    X = ff2.x_r[::N]
    U = ptc_feedforward(ff2.A_l, ff2.B_l, X, N)
    assert U.shape == (len(X) - 1, N, 2)
    # Eq. 41 inverted: the lifted model reproduces x_r(i+1) (LU is backward stable)
    Xn = X[:-1] @ ff2.A_l.T + U.reshape(len(U), -1) @ ff2.B_l.T
    np.testing.assert_allclose(Xn, X[1:], rtol=0, atol=1e-12)
    # batch (matrix right-hand side) vs the events' per-frame solve: same LU, different
    # BLAS rounding, amplified by cond(B_l) ≈ 1.8e6 to ~1e-10 of |u|
    np.testing.assert_allclose(U, ff2.feedforward_table(), rtol=0, atol=1e-9 * np.abs(U).max())
    with pytest.raises(UserInputError, match="dividing"):
        ptc_feedforward(ff2.A_l, ff2.B_l, X, 3)


def test_handler_order_does_not_matter(ff2):
    """At a frame instant both handlers run on the same buffer; either order gives the same."""
    ctx = ff2.CreateDefaultContext()
    ctx.SetTime(100 * N * TS)                       # frame 100 (k = 400)
    results = []
    for order in [(ff2._on_frame, ff2._on_subsample), (ff2._on_subsample, ff2._on_frame)]:
        d = ff2.AllocateDiscreteVariables()
        d.SetFrom(ctx.get_discrete_state())
        for handler in order:
            handler(ctx, d)
        results.append([d.get_vector(i).value().copy() for i in range(3)])
    for a, b in zip(*results):
        np.testing.assert_array_equal(a, b)
    u = ff2.feedforward_table()[100]
    np.testing.assert_allclose(results[0][1], u[0], rtol=1e-14)
    np.testing.assert_allclose(results[0][2], ff2.x_r[400], rtol=1e-14)


def test_methods_agree(model, traj):
    for ref in ("exact", "seed"):
        u1 = MultirateFeedforward(model.A, model.B, TS, N, traj, TF, method=1, reference=ref).feedforward_table()
        u2 = MultirateFeedforward(model.A, model.B, TS, N, traj, TF, method=2, reference=ref).feedforward_table()
        # equal in exact arithmetic; Method 1 solves with B_lz = S B_l, cond ≈ 1.06e9:
        # rounding ≈ cond·eps ≈ 2e-7 relative at worst, measured 1.6e-9 of max|u| ≈ 115 N m
        assert np.abs(u1 - u2).max() < 1e-7 * np.abs(u2).max()


def test_cond_attributes(ff2, model, traj):
    assert ff2.cond_Bl == pytest.approx(1.78e6, rel=0.01)
    ff1 = MultirateFeedforward(model.A, model.B, TS, N, traj, TF, method=1)
    assert ff1.cond_Blz == pytest.approx(1.06e9, rel=0.02)
    assert ff2.T_l == pytest.approx(8e-3)


# --- perfect tracking on the nominal linear plant ----------------------------------------------
def _simulate(ff, A, B, t_final):
    n, m = B.shape
    b = DiagramBuilder()
    b.AddSystem(ff)
    plant = b.AddSystem(LinearSystem(A, B, np.eye(n), np.zeros((n, m))))
    b.Connect(ff.get_output_port(0), plant.get_input_port())
    logger = LogVectorOutput(plant.get_output_port(), b, publish_period=TS / 4)
    diagram = b.Build()
    sim = Simulator(diagram)
    ctx = sim.get_mutable_context()
    plant.GetMyMutableContextFromRoot(ctx).SetContinuousState(ff.x_r[0])
    integrator = ResetIntegratorFromFlags(sim, "runge_kutta5", TS)
    integrator.set_target_accuracy(1e-12)
    sim.Initialize()
    sim.AdvanceTo(t_final)
    log = logger.FindLog(ctx)
    return log.sample_times(), log.data().T


def _exact_propagation(ff, A, B, t_final):
    """Piecewise-constant input ⇒ exact: x at q T_s/4 via expm of the augmented matrix."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    E = scipy.linalg.expm(M * TS / 4)
    Aq, Bq = E[:n, :n], E[:n, n:]
    U = ff.feedforward_table().reshape(-1, m)
    K = int(round(t_final / TS))
    x = ff.x_r[0].copy()
    X = [x]
    for k in range(K):
        for _ in range(4):
            x = Aq @ x + Bq @ U[k]
            X.append(x)
    return np.arange(len(X)) * TS / 4, np.array(X)


def _errors(times, X, traj, nj):
    err = X[:, nj:2 * nj] - traj.evaluate(times, 0)[0]
    frame = np.isclose(np.mod(times + 1e-12, N * TS), 0, atol=1e-9)
    return np.abs(err[frame]).max(axis=0), np.abs(err).max(axis=0)


@pytest.mark.parametrize("method", [2, 1])
def test_perfect_tracking_flagship(model, traj, method):
    ff = MultirateFeedforward(model.A, model.B, TS, N, traj, TF, method=method, reference="exact")
    t, X = _simulate(ff, model.A, model.B, TF)
    te, Xe = _exact_propagation(ff, model.A, model.B, TF)
    assert len(t) == len(te) and np.allclose(t, te)
    # Drake's RK5 (accuracy 1e-12) vs exact propagation: integrator error only
    assert np.abs(X - Xe).max() < 1e-8
    for times, states in ((t, X), (te, Xe)):
        at_frames, between = _errors(times, states, traj, 2)
        # §4: zero at frames up to rounding (measured 4e-15 M2, 4e-13 M1); between frames the
        # piecewise-constant torque differs from u_r: measured 1.9e-10 rad
        assert at_frames.max() < 1e-9
        assert between.max() < 1e-6
    at_frames, between = _errors(te, Xe, traj, 2)
    # exact propagation accumulates rounding over 4000 quarter-steps: measured 1e-13 (M2),
    # 4.5e-13 (M1, cond(S B_l) ≈ 1e9)
    assert at_frames.max() < (1e-12 if method == 2 else 5e-12)
    assert between.max() < 1e-9
    # the full state also equals x_r at every frame
    np.testing.assert_allclose(Xe[::4 * N][:len(ff.x_r[::N])], ff.x_r[::N][:len(Xe[::4 * N])],
                               rtol=0, atol=1e-10)


def test_seed_mode_tracking_error(model, traj):
    ff = MultirateFeedforward(model.A, model.B, TS, N, traj, TF, method=2, reference="seed")
    te, Xe = _exact_propagation(ff, model.A, model.B, TF)
    at_frames, between = _errors(te, Xe, traj, 2)
    # seed drops V1: the plant follows C x_r = y_d + V1 V0⁻¹ y_d' (millimetre-scale)
    np.testing.assert_allclose(at_frames, [2.69e-3, 5.53e-3], rtol=0.01)
    np.testing.assert_allclose(between, [2.69e-3, 5.53e-3], rtol=0.01)
    ffe = MultirateFeedforward(model.A, model.B, TS, N, traj, TF, method=2, reference="exact")
    _, between_exact = _errors(*_exact_propagation(ffe, model.A, model.B, TF), traj, 2)
    # factor between seed and exact errors between frames: measured ≈ 2.9e7
    assert between.max() / between_exact.max() > 1e6


def test_perfect_tracking_three_joints():
    m = linear_model_from_mass_matrix(P3, M3)
    tr = rest_to_rest([0.0, 0.1, 0.0], [1.0, 0.5, -0.3], [0.1, 0.2, 0.15], [1.0, 0.8, 0.6])
    ff = MultirateFeedforward(m.A, m.B, TS, N, tr, 1.5, method=2, reference="exact")
    assert ff.x_r.shape[1] == 12 and ff.feedforward_table().shape[1:] == (N, 3)
    t, X = _simulate(ff, m.A, m.B, 1.5)
    at_frames, between = _errors(t, X, tr, 3)
    assert at_frames.max() < 1e-9 and between.max() < 1e-6
    ff1 = MultirateFeedforward(m.A, m.B, TS, N, tr, 1.5, method=1, reference="exact")
    u1, u2 = ff1.feedforward_table(), ff.feedforward_table()
    assert np.abs(u1 - u2).max() < 1e-6 * np.abs(u2).max()     # cond(B_lz) larger for 3 joints


# --- validation -------------------------------------------------------------------------------
def test_validation_errors(model, traj):
    A, B = model.A, model.B
    bad_start = types.SimpleNamespace(t_start=-0.1, t_end=1.0, smoothness=3, num_joints=2)
    cases = [
        (dict(T_s=0.0), "T_s"),
        (dict(T_s=-1e-3), "T_s"),
        (dict(N=3), "N = n/m = 4"),
        (dict(trajectory=bad_start), "start"),
        (dict(t_final=1.0), "t_final >= 1.1"),
        (dict(trajectory=flagship_move("quintic"), reference="seed"), "C\\^3"),
        (dict(method=3), "method"),
        (dict(reference="approx"), "reference"),
        (dict(T_s=2e-4), "ill-conditioned"),
    ]
    for change, pattern in cases:
        args = dict(A_c=A, B_c=B, T_s=TS, N=N, trajectory=traj, t_final=TF)
        args.update(change)
        with pytest.raises(UserInputError, match=pattern) as e:
            MultirateFeedforward(**args)
        assert "\n" not in str(e.value)
    with pytest.raises(UserInputError, match="joints"):
        MultirateFeedforward(A, B, TS, N, rest_to_rest([0, 0, 0], [1, 1, 1]), TF)


def test_periodic_logger_sees_pre_update_value(model, traj):
    """Drake semantics for loggers: a publish at t_k runs before the discrete update at t_k,
    so a T_s-periodic log of feedforward_torque holds u(k−1) at t_k (the value on
    [t_{k−1}, t_k))."""
    ff2 = MultirateFeedforward(model.A, model.B, TS, N, traj, TF)   # own instance: one diagram per system
    b = DiagramBuilder()
    b.AddSystem(ff2)
    logger = LogVectorOutput(ff2.get_output_port(0), b, publish_period=TS)
    d = b.Build()
    sim = Simulator(d)
    sim.AdvanceTo(0.4)
    U = logger.FindLog(sim.get_context()).data().T
    u = ff2.feedforward_table().reshape(-1, 2)
    np.testing.assert_array_equal(U[1:200], u[:199])
