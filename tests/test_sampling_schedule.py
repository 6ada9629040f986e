"""Tests of systems/scheduling/sampling_schedule.py and systems/scheduling/schedule_design.py (DESIGN §9)."""

import warnings

import numpy as np
import pytest
import scipy.linalg
from scipy.signal import cont2discrete

from multirate_arm.systems.models.discretization import discretize
from multirate_arm.systems.plant.encoders import encoder_resolution
from multirate_arm.systems.errors import UserInputError
from multirate_arm.systems.feedback.lqr_design import design_lqr_servo, disturbance_compensation_matrix
from multirate_arm.systems.estimation.observer_design import design_disturbance_observer
from multirate_arm.systems.plant.parameters import ArmParameters, mass_matrix_table1
from multirate_arm.systems.feedforward.reference import ReferenceGenerator
from multirate_arm.systems.scheduling.sampling_schedule import (Schedule, controller_updates, lifted_pairs,
                                                     scheduled_ptc_feedforward)
from multirate_arm.systems.scheduling.schedule_design import (automatic_schedule, disturbance_step_peak,
                                                   lqr_observer_closed_loop, lqr_observer_loop_factory,
                                                   model_error_torques, quantization_floor, torque_response)
from multirate_arm.systems.scheduling.scheduled_feedforward import ScheduledMultirateFeedforward
from multirate_arm.systems.feedforward.trajectory import flagship_move, rest_to_rest

N = 4
ENTRIES = [[0.0, 8e-3, N], [0.096, 1e-3, N], [0.192, 4e-3, N], [0.32, 2e-3, N], [0.48, 8e-3, N],
           [0.64, 1e-3, N]]
#: the project's default ("tuned") LQR weights (README, feedback.weights)
Q_TUNED = [1e8] * 4 + [1e4] * 4 + [1e11, 1e10]
R_TUNED = [1.0, 1.0]


@pytest.fixture(autouse=True)
def _quiet_cond_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)     # cond(B_l) 1.5e7 at T_s = 1 ms is warned
        yield


# --- the schedule: integer instants ----------------------------------------------------------------
def test_segments_and_instants_in_ticks():
    s = Schedule.from_entries(ENTRIES)
    assert s.base_tick == 1e-3                                  # default: the smallest period
    assert [(g.start, g.Ts, g.N, g.Tl) for g in s.segments] == [
        (0, 8, 4, 32), (96, 1, 4, 4), (192, 4, 4, 16), (320, 2, 4, 8), (480, 8, 4, 32), (640, 1, 4, 4)]
    frames = s.frame_instants(0.8)
    expected = np.concatenate([np.arange(0, 96, 32), np.arange(96, 192, 4), np.arange(192, 320, 16),
                               np.arange(320, 480, 8), np.arange(480, 640, 32), np.arange(640, 800, 4)])
    np.testing.assert_array_equal(frames, expected)
    subs = s.subsample_instants(0.8)
    assert len(subs) == 12 + 96 + 32 + 80 + 20 + 160 and set(frames) <= set(subs)
    np.testing.assert_array_equal(s.segment_at([0, 95, 96, 191, 192, 639, 640, 10 ** 6]), [0, 0, 1, 1, 2, 4, 5, 5])
    start, end, seg = s.frames(0.8)
    np.testing.assert_array_equal(end[:-1], start[1:])         # x_r(i+1) at the next frame instant
    assert end[2] == 96 and seg[2] == 0 and seg[3] == 1        # the frame before the switch ends on it
    assert s.entries() == ENTRIES
    # no drift: 1 ms frames for 100 s are exact integers; a float accumulation of 0.004 is not
    f = Schedule.fixed(1e-3, 4).frame_instants(100.0)
    assert len(f) == 25000 and f[-1] == 99996 and f.dtype.kind == "i"
    acc = 0.0
    for _ in range(25000):
        acc += 0.004
    assert acc != 100.0                                        # what integer ticks avoid


def test_controller_updates_counts():
    u = controller_updates(Schedule.fixed(2e-3, 4), 2.0)
    assert (u.frames, u.subsamples, u.observer, u.servo) == (250, 1000, 1000, 1000)
    assert u.total == 3250 and u.per_second == 1625.0
    s = Schedule.from_entries(ENTRIES)
    u = controller_updates(s, 0.8)
    assert (u.frames, u.subsamples) == (100, 400) and u.total == 100 + 3 * 400
    # [0, t_final): the frame and sub-sample at 0.8 s count for t_final = 0.8005 s, not for 0.8 s
    u2 = controller_updates(s, 0.8005)
    assert (u2.frames, u2.subsamples) == (101, 401)
    ff_only = controller_updates(s, 0.8, observer=False, servo=False)
    assert ff_only.total == 500


def test_lifted_pairs_against_independent_discretization(model):
    s = Schedule.from_entries(ENTRIES)
    pairs = lifted_pairs(s, model.A, model.B)
    assert list(pairs) == [(8, 4), (1, 4), (4, 4), (2, 4)]     # one per distinct (T_s, N), in order of use
    for (ts, n_), pair in pairs.items():
        Ts = ts * s.base_tick
        As, Bs, *_ = cont2discrete((model.A, model.B, np.eye(8), np.zeros((8, 2))), Ts, method="zoh")
        Bl = np.hstack([np.linalg.matrix_power(As, N - 1 - j) @ Bs for j in range(N)])
        np.testing.assert_allclose(pair.A_l, np.linalg.matrix_power(As, N), rtol=0, atol=1e-12)
        np.testing.assert_allclose(pair.B_l, Bl, rtol=0, atol=1e-12 * np.abs(Bl).max())
        assert pair.cond_Bl == pytest.approx(np.linalg.cond(Bl), rel=1e-3)
        r = np.arange(8.0)
        x = pair.solve(r)                # LU is backward stable: residual ~ eps ‖B_l‖ ‖x‖
        assert np.abs(pair.B_l @ x - r).max() <= 1e-14 * np.linalg.norm(pair.B_l, 2) * np.linalg.norm(x)


def test_batch_ptc_across_switches(model):
    """Each frame satisfies its own segment's lifted equation, x_r(i+1) at the next frame instant."""
    s = Schedule.from_entries(ENTRIES)
    pairs = lifted_pairs(s, model.A, model.B)
    rg = ReferenceGenerator(model, rest_to_rest([0.0, 0.0], [1.0, 0.5], 0.05, 0.6), "exact")
    start, seg, U = scheduled_ptc_feedforward(s, pairs, lambda k: rg.states(k * s.base_tick), 0.8)
    assert len(U) == 100
    for f, g, u in zip(start, seg, U):
        sg = s.segments[g]
        pair = pairs[(sg.Ts, sg.N)]
        x0, x1 = rg.states(np.array([f, f + sg.Tl]) * s.base_tick)
        np.testing.assert_allclose(pair.A_l @ x0 + pair.B_l @ u.ravel(), x1, rtol=0, atol=1e-12)


# --- bad input: one line, naming the entry and the rule ---------------------------------------------
@pytest.mark.parametrize("entries, base_tick, pattern", [
    ([], None, r"timing.schedule is empty"),
    ([[0.0, 1e-3, 4], [0.032, 1.5e-3, 4]], None, r"timing.schedule\[1\] sub-period = 1.5 ms is not an integer multiple"),
    ([[0.0, 1e-3, 4]], 3e-4, r"timing.schedule\[0\] sub-period = 1 ms is not an integer multiple of the base tick"),
    # a float32 sub-period: 3.1 ms to six digits, yet not 31,000 ticks of 0.1 µs; the message says by how much
    ([[0.0, float(np.float32(3.1e-3)), 4]], 1e-7,
     r"sub-period = 3.1 ms is not an integer multiple of the base tick timing.base_tick = 0.0001 ms "
     r"\(31000.00089\d* ticks, 0.00089 from 31000; allowed 1e-06\)"),
    ([[0.0, 8e-3, 4], [0.016, 1e-3, 4]], None, r"timing.schedule\[1\] switch time 0.016 s is not a frame boundary of the previous"),
    ([[0.0, 1e-3, 4], [0.004, 8e-3, 4]], None, r"timing.schedule\[1\] switch time 0.004 s is not a frame boundary of the next"),
    ([[0.0, 1e-3, 4], [0.064, 2e-3, 4], [0.032, 1e-3, 4]], None, r"timing.schedule\[2\] start time 0.032 s is not after"),
    ([[0.0, 1e-3, 4], [0.0, 2e-3, 4]], None, r"timing.schedule\[1\].*strictly increase"),
    ([[0.008, 1e-3, 4]], None, r"timing.schedule\[0\] start time.*must start at 0"),
    ([[0.0, -1e-3, 4]], None, r"timing.schedule\[0\] sub-period = -0.001: must be > 0"),
    ([[0.0, 1e-3, 2.5]], None, r"timing.schedule\[0\] N = 2.5: must be an integer"),
    ([[0.0, 1e-3]], None, r"timing.schedule\[0\] = \[0.0, 0.001\]: must be \[start time s, sub-period s, N\]"),
    ("auto", None, r"timing.schedule = 'auto': must be a list"),
])
def test_schedule_bad_input(entries, base_tick, pattern):
    with pytest.raises(UserInputError, match=pattern) as e:
        Schedule.from_entries(entries, base_tick)
    assert "\n" not in str(e.value)


def test_lifted_pairs_bad_input(model):
    with pytest.raises(UserInputError, match=r"timing.schedule\[1\].*N = 2.*N = n/m = 4") as e:
        lifted_pairs(Schedule.from_entries([[0.0, 2e-3, 4], [0.032, 2e-3, 2]]), model.A, model.B)
    assert "\n" not in str(e.value)
    # cond(B_l) ≈ 1.5e7 at 1 ms: over max_cond = 1e7, named with the entry and the working range
    with pytest.raises(UserInputError, match=r"timing.schedule\[1\]: lifted input matrix B_l is ill-conditioned \(cond 1.5\de\+07 > 1e\+07\).*works") as e:
        lifted_pairs(Schedule.from_entries([[0.0, 2e-3, 4], [0.032, 1e-3, 4]]), model.A, model.B, max_cond=1e7)
    assert "\n" not in str(e.value)


# --- the automatic schedule --------------------------------------------------------------------------
def _propagate(ff, A, B, sub=8):
    """Exact nominal-plant link angles at T_b/sub under the released inputs, from x_r(0)."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n], M[:n, n:] = A, B
    E = scipy.linalg.expm(M * ff.base_tick / sub)
    ticks, U = ff.released_inputs()
    end = ff.schedule.ticks(ff.t_final)
    hold = np.searchsorted(ticks, np.arange(end), side="right") - 1
    x, Q = ff.reference_states([0])[0].copy(), []
    for k in range(end):
        for _ in range(sub):
            Q.append(x[2:4])
            x = E[:n, :n] @ x + E[:n, n:] @ U[hold[k]]
    t = np.arange(len(Q)) * ff.base_tick / sub
    return t, np.abs(np.array(Q) - ff.generator.trajectory.evaluate(t, 0)[0])


def test_fast_move_auto_schedule_beats_fixed_periods(model):
    """§9 acceptance: 1 rad / 0.5 rad in 0.3 s on the nominal linear plant, feedforward only, τ = 1e-6 rad
    between frames. A fixed 8 ms sub-period misses τ; the automatic schedule meets it (measured by an
    exact fine propagation, not by its own prediction) with fewer controller updates than the longest
    fixed period that meets it."""
    move, tf, tau = rest_to_rest([0.0, 0.0], [1.0, 0.5], 0.1, 0.3), 0.6, 1e-6
    design = automatic_schedule(model.A, model.B, move, tf, tolerance=tau, min_dwell=0.064)
    assert design.met.all()
    measured, updates = {}, {}
    for Ts in (1e-3, 2e-3, 4e-3, 8e-3):
        sched = Schedule.fixed(Ts, N, base_tick=1e-3)
        ff = ScheduledMultirateFeedforward(model.A, model.B, sched, move, tf)
        measured[Ts] = _propagate(ff, model.A, model.B)[1].max()
        updates[Ts] = controller_updates(sched, tf, observer=False, servo=False).total
    assert measured[8e-3] > tau                                    # the fixed 8 ms misses τ
    longest_ok = max(Ts for Ts, e in measured.items() if e <= tau)
    assert longest_ok == 4e-3
    ff = ScheduledMultirateFeedforward(model.A, model.B, design.schedule, move, tf)
    err = _propagate(ff, model.A, model.B)[1].max()
    auto = controller_updates(design.schedule, tf, observer=False, servo=False).total
    assert err <= tau
    assert auto < updates[longest_ok]
    # it runs faster while the arm moves and slower at rest
    periods = design.schedule.sub_periods
    assert periods[0] == 8e-3 and periods[-1] == 8e-3 and periods.min() < 8e-3


def test_ptc_prediction_equals_exact_propagation(model):
    """(a) from the lifted output map (Eq. 38) equals the exact propagation at the same instants."""
    move, tf = rest_to_rest([0.0, 0.0], [1.0, 0.5], 0.1, 0.3), 0.512
    design = automatic_schedule(model.A, model.B, move, tf, candidates=[[8e-3, 4]], tolerance=1e-6,
                                min_dwell=0.064, oversample=8)
    ff = ScheduledMultirateFeedforward(model.A, model.B, Schedule.fixed(8e-3, 4, base_tick=1e-3), move, tf)
    t, err = _propagate(ff, model.A, model.B, sub=1)          # at T_b = 1 ms = T_l/(N·8): the same instants
    assert design.window == pytest.approx(0.064)
    win = np.round(t / 1e-3).astype(int) // 64
    measured = np.array([err[win == w].max(axis=0) for w in range(len(design.window_starts))])
    np.testing.assert_allclose(design.components["ptc"][:, 0, :], measured, rtol=0, atol=1e-12)
    assert measured.max() > 1e-6                              # not vacuous: 5.4e-6 rad in the move


@pytest.fixture(scope="module")
def loop2(model):
    """Observer (Table 2 poles extended) + tuned LQR at 2 ms, motor encoders, link-side d̂ compensation."""
    obs = design_disturbance_observer(model, 2e-3)
    srv = design_lqr_servo(model, 2e-3, Q_TUNED, R_TUNED)
    res = encoder_resolution(ArmParameters(), 8192, 1382400)[:2]
    G_d = disturbance_compensation_matrix("link", 2)
    return obs, srv, G_d, res, lqr_observer_closed_loop(model, obs, srv, res, G_d)


def _step_loop(model, obs, srv, G_d, link, noise):
    """The observer and servo update equations step by step (disturbance_observer.py, lqr_servo.py
    timing), plant ZOH at T_s: the link angles q(k) for held link torques and measurement noise."""
    T = obs.period
    As, Bs = discretize(model.A, model.B, T)
    Es = discretize(model.A, model.E, T)[1]
    n = 8
    x, xa, v, u_prev = np.zeros(n), np.zeros(obs.A_a.shape[0]), np.zeros(2), np.zeros(2)
    out = []
    for k in range(len(link)):
        out.append(x[2:4].copy())
        y = x[:2] + noise[k]                                      # motor encoders
        xp = obs.A_a @ xa + obs.B_a @ u_prev
        v = v + T * srv.C_i @ xa[:n]                             # v(k) = v(k−1) + T_s C_i x̂(k−1)
        xa = xp + obs.L @ (y - obs.C_a @ xp)
        u = -srv.K_x @ xa[:n] - srv.K_v @ v - G_d @ xa[n:]
        x = As @ x + Bs @ u + Es @ link[k]
        u_prev = u
    return np.array(out)


def test_closed_loop_against_the_update_equations(model, loop2, rng):
    obs, srv, G_d, res, loop = loop2
    K = 600
    link = rng.normal(size=(K, 2)) * [5.0, 2.0]
    q = _step_loop(model, obs, srv, G_d, link, np.zeros((K, 2)))
    e = torque_response(loop, link)
    np.testing.assert_allclose(e, q, rtol=0, atol=1e-10 * np.abs(q).max())
    # disturbance step: the peak equals the stepped loop's; integral action removes it at the end
    d = np.array([5.0, 2.5])
    qd = np.abs(_step_loop(model, obs, srv, G_d, np.tile(d, (1500, 1)), np.zeros((1500, 2))))
    peak = disturbance_step_peak(loop, d, horizon=3.0)
    np.testing.assert_allclose(peak, qd.max(axis=0), rtol=1e-9)
    assert np.all(qd[-1] < 1e-3 * peak)


def test_quantization_floor_against_impulse_responses(model, loop2):
    """σ² = Σ_k Σ_c (Δ_c²/12) h_k,c² with h the stepped loop's response to a unit noise impulse on
    channel c (independent of the Lyapunov solve); spectral radius 0.986 → 3000 steps suffice."""
    obs, srv, G_d, res, loop = loop2
    K = 3000
    var = np.zeros(2)
    for c in range(2):
        noise = np.zeros((K, 2))
        noise[0, c] = 1.0
        h = _step_loop(model, obs, srv, G_d, np.zeros((K, 2)), noise)
        var += res[c] ** 2 / 12 * (h ** 2).sum(axis=0)
    np.testing.assert_allclose(quantization_floor(loop), np.sqrt(var), rtol=1e-6)


def test_model_error_torques_formula():
    P = ArmParameters()
    move = flagship_move()
    t = np.array([0.05, 0.35, 0.6, 1.3])
    link, motor = model_error_torques(P, move, t, model_error=0.2, friction_error=0.5)
    Y = move.evaluate(t, 2)
    for i in range(len(t)):
        c = np.tanh(Y[1, i] / P.coulomb_velocity)
        np.testing.assert_allclose(link[i], 0.2 * mass_matrix_table1(P, Y[0, i, 1]) @ Y[2, i]
                                   + 0.5 * np.array(P.DrC) * c, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(motor[i], 0.5 * np.array(P.DmC) * c, rtol=1e-12, atol=1e-12)
    assert not np.any(link[[0, 3]]) and not np.any(motor[[0, 3]])      # at rest: nothing


def test_flagship_closed_loop_schedule(model):
    """With the closed loop: each window takes the cheapest candidate whose predicted error (a + 3σ +
    model error + disturbance) is within τ, segments are ≥ the minimum dwell and switch on the
    candidates' common frame grid; it runs slower at rest than while the arm moves."""
    P = ArmParameters()
    res = encoder_resolution(P, 8192, 1382400)[:2]
    factory = lqr_observer_loop_factory(model, res, Q_TUNED, R_TUNED)
    tol = 4e-3
    d = automatic_schedule(model.A, model.B, flagship_move(), 2.0, tolerance=tol, min_dwell=0.05,
                           closed_loop=factory, params=P, model_error=0.1, friction_error=1.0,
                           disturbance=[5.0, 2.5])
    assert d.window_ticks == 64                               # lcm of 4, 8, 16, 32 ms frames ≥ 50 ms
    cost = [1 / (Ts * Nk) + 3 / Ts for Ts, Nk in d.candidates]
    for w in range(len(d.window_starts)):
        ok = [c for c in np.argsort(cost) if d.predicted[w, c] <= tol]
        assert d.chosen[w] == (ok[0] if ok else np.argmin(d.predicted[w]))
        assert d.met[w] == bool(ok)
    np.testing.assert_allclose(d.predicted, sum(d.components.values()).max(axis=2), rtol=1e-15)
    starts = d.schedule.start_times
    assert np.all(np.diff(np.append(starts, 2.048)) >= 0.05)
    for s in d.schedule.segments:
        assert s.start % 32 == 0
    periods = dict(zip(d.window_starts, np.array(d.candidates)[d.chosen, 0]))
    assert periods[0.0] == 8e-3 and periods[max(periods)] == 8e-3          # at rest before / after
    assert min(periods[t] for t in periods if 0.1 <= t < 1.1) < 8e-3       # faster during the move


@pytest.mark.parametrize("change, pattern", [
    (dict(candidates=[[1e-3, 4], [1.5e-3, 4]]), r"timing.candidates\[1\] sub-period = 1.5 ms is not an integer multiple"),
    (dict(candidates=[[2e-3, 4], [2e-3, 4]]), r"listed twice"),
    (dict(candidates=[[2e-3, 3]]), r"timing.candidates\[0\].*N = n/m = 4"),
    (dict(candidates=[[1e-3, 4], [2e-3, 4]], max_cond=1e7), r"timing.candidates\[0\].*ill-conditioned"),
    (dict(candidates=[]), r"timing.candidates = \[\]: must be a non-empty list"),
    (dict(tolerance=0.0), r"timing.tolerance = 0.0: must be a finite number > 0"),
    (dict(min_dwell=-1.0), r"timing.min_dwell = -1.0"),
    (dict(model_error=-0.1), r"timing.model_error = -0.1"),
])
def test_automatic_schedule_bad_input(model, change, pattern):
    args = dict(A_c=model.A, B_c=model.B, trajectory=flagship_move(), t_final=2.0)
    args.update(change)
    with pytest.raises(UserInputError, match=pattern) as e:
        automatic_schedule(**args)
    assert "\n" not in str(e.value)


def test_candidate_without_observer_design(model):
    """A candidate period the observer cannot be designed for is named with its entry."""
    res = encoder_resolution(ArmParameters(), 8192, 1382400)[:2]
    factory = lqr_observer_loop_factory(model, res, Q_TUNED, R_TUNED, observer_poles=[0.7] * 10)
    with pytest.raises(UserInputError, match=r"timing.candidates\[0\] \(T_s = 2 ms\): observer.poles") as e:
        automatic_schedule(model.A, model.B, flagship_move(), 2.0, candidates=[[2e-3, 4]],
                           closed_loop=factory, params=ArmParameters())
    assert "\n" not in str(e.value)


def test_disturbance_at_a_known_time(model):
    """disturbance_time: zero before the step's window, then the step response's windowed max
    (its peak over the run equals disturbance_step_peak of the same loop)."""
    res = encoder_resolution(ArmParameters(), 8192, 1382400)[:2]
    factory = lqr_observer_loop_factory(model, res, Q_TUNED, R_TUNED)
    d = automatic_schedule(model.A, model.B, flagship_move(), 2.0, candidates=[[2e-3, 4]], tolerance=1e-2,
                           min_dwell=0.064, closed_loop=factory, disturbance=[5.0, 2.5], disturbance_time=0.5,
                           model_error=0.0, friction_error=0.0)
    dist = d.components["disturbance"][:, 0, :]
    first = int(0.5 // 0.064)                                     # the window holding t = 0.5 s
    assert not np.any(dist[:first]) and np.all(dist[first] > 0)
    np.testing.assert_allclose(dist.max(axis=0), disturbance_step_peak(factory(2e-3), [5.0, 2.5], 1.5), rtol=1e-9)


def test_the_quantisation_floor_does_not_grow_as_the_period_shrinks(model):
    """The original formulation (§9 of the steering note) says the quantisation floor "grows as T_s
    shrinks with poles fixed in z". With the project's loop (Table 2 poles fixed in z, the tuned
    LQR weights, one design per T_s) it does not: at 1 ms it is the smallest of the candidates on
    joint 1 (measured σ 8.3e-7 / 1.1e-6 / 1.2e-6 / 1.1e-6 rad at 1/2/4/8 ms). DESIGN.md §11 records
    the correction; the schedule predictor therefore evaluates the floor per candidate."""
    res = encoder_resolution(ArmParameters(), 8192, 1382400)[:2]
    factory = lqr_observer_loop_factory(model, res, Q_TUNED, R_TUNED)
    sigma = {Ts: quantization_floor(factory(Ts)) for Ts in (1e-3, 2e-3, 4e-3, 8e-3)}
    assert sigma[1e-3][0] < sigma[2e-3][0] < sigma[4e-3][0]          # joint 1: smaller at the shorter period
    assert not all(sigma[a][0] > sigma[b][0] for a, b in ((1e-3, 2e-3), (2e-3, 4e-3), (4e-3, 8e-3)))
