"""Tests of systems/scheduling/scheduled_feedforward.py: PTC across sampling-period switches (DESIGN §9, §4)."""

import warnings

import numpy as np
import pytest
import scipy.linalg
from scipy.signal import cont2discrete

from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LinearSystem, LogVectorOutput

from multirate_arm.systems.errors import UserInputError
from multirate_arm.systems.feedforward.multirate_feedforward import MultirateFeedforward
from multirate_arm.systems.feedforward.reference import ReferenceGenerator
from multirate_arm.systems.scheduling.sampling_schedule import Schedule
from multirate_arm.systems.scheduling.scheduled_feedforward import ScheduledMultirateFeedforward
from multirate_arm.systems.feedforward.trajectory import rest_to_rest

N = 4
#: 5 switches among 1, 2, 4, 8 ms sub-periods (T_l = 4 … 32 ms), each on both frame grids;
#: the move (0.05 … 0.65 s) crosses the switches at 0.096, 0.192, 0.32, 0.48 s.
ENTRIES = [[0.0, 8e-3, N], [0.096, 1e-3, N], [0.192, 4e-3, N], [0.32, 2e-3, N], [0.48, 8e-3, N],
           [0.64, 1e-3, N]]
TF = 0.8


@pytest.fixture(scope="module")
def move():
    return rest_to_rest([0.0, 0.0], [1.0, 0.5], 0.05, 0.6)


@pytest.fixture(scope="module")
def schedule():
    return Schedule.from_entries(ENTRIES)


@pytest.fixture(scope="module")
def ff(model, move, schedule):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)       # cond(B_l) 1.5e7 at 1 ms: warned
        return ScheduledMultirateFeedforward(model.A, model.B, schedule, move, TF)


def _independent_pair(A, B, Ts):
    """A_l, B_l by cont2discrete and explicit products (not discretization.py)."""
    n, m = B.shape
    As, Bs, *_ = cont2discrete((A, B, np.eye(n), np.zeros((n, m))), Ts, method="zoh")
    cols, P = [], np.eye(n)
    for _ in range(N):
        cols.insert(0, P @ Bs)
        P = As @ P
    return P, np.hstack(cols)          # P = A_s^N


def _exact_states(ff, A, B, sub=8):
    """Exact propagation of the nominal plant from x_r(0) under the released piecewise-constant
    input, at T_b/sub steps (one expm per distinct step): times, states."""
    n, m = B.shape
    h = ff.base_tick / sub
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    E = scipy.linalg.expm(M * h)
    Aq, Bq = E[:n, :n], E[:n, n:]
    ticks, U = ff.released_inputs()
    end = ff.schedule.ticks(ff.t_final)
    hold = np.searchsorted(ticks, np.arange(end), side="right") - 1     # input held on each tick
    x = ff.reference_states([0])[0].copy()
    X = [x]
    for k in range(end):
        u = U[hold[k]]
        for _ in range(sub):
            x = Aq @ x + Bq @ u
            X.append(x)
    return np.arange(len(X)) * h, np.array(X)


def test_ports_and_known_response(ff, model):
    ctx = ff.CreateDefaultContext()
    names = [ff.get_output_port(i).get_name() for i in range(ff.num_output_ports())]
    assert names == ["feedforward_torque", "reference_state", "known_response"]
    u = ff.frame_inputs_table[0]
    np.testing.assert_array_equal(ff.get_output_port(0).Eval(ctx), u[0])
    np.testing.assert_array_equal(ff.get_output_port(1).Eval(ctx), ff.reference_states([0])[0])
    assert not np.any(ff.get_output_port(2).Eval(ctx))         # no model compensation in this version
    assert set(ff.pairs) == {(8, 4), (1, 4), (4, 4), (2, 4)}   # one lifted pair per distinct (T_s, N)


def test_release_at_each_switch_uses_the_new_period(ff, model, schedule):
    """At each switch t_k and the next sub-sample: u = B_l,k⁻¹(x_r(t_k + T_l,k) − A_l,k x_r(t_k)) block
    j with the NEW segment's (A_l, B_l), released at the new T_s; and the frame before the switch
    ends exactly at t_k with the old segment's pair."""
    rg = ReferenceGenerator(model, ff.generator.trajectory, "exact")
    sim = Simulator(ff)
    sim.Initialize()
    ctx = sim.get_context()
    Tb = schedule.base_tick
    for k in range(1, len(ENTRIES)):
        t_k, Ts, _ = ENTRIES[k]
        Tl = N * Ts
        Al, Bl = _independent_pair(model.A, model.B, Ts)
        x0, x1 = rg.states([t_k, t_k + Tl])
        u_ref = np.linalg.solve(Bl, x1 - Al @ x0).reshape(N, 2)
        scale = np.abs(u_ref).max()
        for j in (0, 1):
            sim.AdvanceTo(t_k + (j + 0.5) * Ts)           # inside the j-th new sub-interval
            u = ff.get_output_port(0).Eval(ctx)
            # forward error ≤ cond(B_l) (≤ 1.5e7 at 1 ms) × the rounding of the independent
            # matrices and reference (~1e-14 relative): ≤ ~2e-7 of |u|
            np.testing.assert_allclose(u, u_ref[j], rtol=0, atol=1e-6 * scale)
            if j == 1:   # the frame equation itself (backward error): A_l x_r(t_k) + B_l u = x_r(t_k + T_l)
                u_frame = np.concatenate([u_prev, u, ff.frame_inputs_table[
                    int(np.flatnonzero(ff.frame_ticks == round(t_k / Tb))[0])][2:].ravel()])
                # with the system's own pair to rounding (measured 2e-15 … 1e-13); with the
                # independent matrices (cond 1.5e7 at 1 ms) measured up to 5e-12 on |x| ≈ 3.6
                pair = ff.pairs[(round(Ts / Tb), N)]
                np.testing.assert_allclose(pair.A_l @ x0 + pair.B_l @ u_frame, x1, rtol=0, atol=1e-12)
                np.testing.assert_allclose(Al @ x0 + Bl @ u_frame, x1, rtol=0, atol=1e-10)
            u_prev = u
            np.testing.assert_allclose(ff.get_output_port(1).Eval(ctx), rg.states([t_k + j * Ts])[0],
                                       rtol=0, atol=1e-13)
        # the last frame of the old segment: x_r(i+1) at t_k, the old (T_s, N)
        Ts_old = ENTRIES[k - 1][1]
        Al_o, Bl_o = _independent_pair(model.A, model.B, Ts_old)
        xa, xb = rg.states([t_k - N * Ts_old, t_k])
        i = int(np.flatnonzero(ff.frame_ticks == round((t_k - N * Ts_old) / Tb))[0])
        u_old = np.linalg.solve(Bl_o, xb - Al_o @ xa).reshape(N, 2)
        np.testing.assert_allclose(ff.frame_inputs_table[i], u_old, rtol=0, atol=1e-7 * np.abs(u_old).max())


def test_events_release_the_batch_table(ff):
    """Every sub-sample release of the Drake events is the batch Eq. 41 table's entry for that
    instant (segment, frame and j located from the tick count)."""
    ticks, U = ff.released_inputs()
    sim = Simulator(ff)
    sim.Initialize()
    ctx = sim.get_context()
    Tb = ff.base_tick
    for k, u in zip(ticks, U):
        sim.AdvanceTo((k + 0.5) * Tb)
        np.testing.assert_array_equal(ff.get_output_port(0).Eval(ctx), u)


@pytest.mark.parametrize("how", ["drake", "exact"])
def test_frame_error_across_switches(ff, model, move, schedule, how):
    """§9 acceptance: on the nominal linear plant started on x_r(0), the link-angle error is
    ≤ 1e-9 rad at every frame instant, including the frames on both sides of each switch."""
    if how == "drake":
        b = DiagramBuilder()
        b.AddSystem(ff)
        plant = b.AddSystem(LinearSystem(model.A, model.B, np.eye(8), np.zeros((8, 2))))
        b.Connect(ff.get_output_port(0), plant.get_input_port())
        logger = LogVectorOutput(plant.get_output_port(), b, publish_period=schedule.base_tick)
        sim = Simulator(b.Build())
        ctx = sim.get_mutable_context()
        plant.GetMyMutableContextFromRoot(ctx).SetContinuousState(ff.reference_states([0])[0])
        ResetIntegratorFromFlags(sim, "runge_kutta5", schedule.base_tick).set_target_accuracy(1e-12)
        sim.Initialize()
        sim.AdvanceTo(TF)
        log = logger.FindLog(ctx)
        t, X = log.sample_times(), log.data().T
    else:
        t, X = _exact_states(ff, model.A, model.B)
    ticks = np.round(t / schedule.base_tick).astype(int)
    on_tick = np.isclose(t, ticks * schedule.base_tick, rtol=0, atol=1e-12)
    row = {k: i for i, k in enumerate(ticks) if on_tick[i]}
    frames = ff.frame_ticks
    err = np.abs(X[[row[k] for k in frames], 2:4] - move.evaluate(frames * schedule.base_tick, 0)[0])
    # Drake RK5 at accuracy 1e-12 / exact expm propagation: rounding only (measured in the report)
    assert err.max() <= 1e-9
    # both sides of every switch are among the checked frames
    for seg_prev, seg in zip(schedule.segments, schedule.segments[1:]):
        for f in (seg.start - seg_prev.Tl, seg.start, seg.start + seg.Tl):
            assert f in set(frames.tolist())
    # between frames the error is not zero: the check above is not vacuous (1-ms/8-ms deviation)
    err_all = np.abs(X[:, 2:4] - move.evaluate(t, 0)[0])
    assert err_all.max() > 100 * err.max()


def test_one_segment_equals_fixed_rate(model, move):
    """A one-segment schedule releases the fixed-rate MultirateFeedforward's table."""
    fixed = MultirateFeedforward(model.A, model.B, 2e-3, N, move, TF)
    sched = ScheduledMultirateFeedforward(model.A, model.B, Schedule.fixed(2e-3, N), move, TF)
    U_fixed = fixed.feedforward_table()
    U = np.array(sched.frame_inputs_table)
    F = min(len(U), len(U_fixed))
    assert F == 100
    np.testing.assert_allclose(U[:F], U_fixed[:F], rtol=0, atol=1e-9 * np.abs(U_fixed).max())


def test_start_mid_frame(ff, model, schedule):
    """Initialization at t0 = 0.2035 s (segment 2, T_s = 4 ms): sub-sample 0.2 s = frame 0.192 s, j = 2."""
    sim = Simulator(ff)
    sim.get_mutable_context().SetTime(0.2035)
    sim.Initialize()
    ctx = sim.get_context()
    i = int(np.flatnonzero(ff.frame_ticks == 192)[0])
    np.testing.assert_allclose(ff.get_output_port(0).Eval(ctx), ff.frame_inputs_table[i][2],
                               rtol=0, atol=1e-9 * np.abs(ff.frame_inputs_table[i]).max())
    np.testing.assert_allclose(ff.get_output_port(1).Eval(ctx), ff.reference_states([200])[0], rtol=0, atol=1e-14)


def test_bad_inputs(model, move):
    cases = [
        (dict(schedule=[[0.0, 2e-3, 4]]), "must be a Schedule"),
        (dict(schedule=Schedule.from_entries([[0.0, 2e-3, 3]])), r"timing.schedule\[0\].*N = n/m = 4"),
        (dict(schedule=Schedule.from_entries([[0.0, 2e-3, 4], [0.032, 1e-3, 4]]), max_cond=1e7),
         r"timing.schedule\[1\].*ill-conditioned"),
        (dict(reference="approx"), "reference"),
        (dict(t_final=0.0), "t_final"),
        (dict(t_final=0.5), "t_final >= 0.65"),
    ]
    for change, pattern in cases:
        args = dict(A_c=model.A, B_c=model.B, schedule=Schedule.fixed(2e-3, 4), trajectory=move, t_final=TF)
        args.update(change)
        with pytest.raises(UserInputError, match=pattern) as e:
            ScheduledMultirateFeedforward(**args)
        assert "\n" not in str(e.value)
