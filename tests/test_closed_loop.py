"""Closed-loop acceptance (DESIGN §6–§8), short runs, against stated bounds.

Bounds are set from the measured figures with margin; the figures are in README/report.md.
"""

import numpy as np
import pytest

from multirate_arm.diagrams.config import load_config
from multirate_arm.diagrams.wiring.simulation import controller_system
from multirate_arm.diagrams.outputs.runner import simulate_config

COUNT = 2 * np.pi / 1_382_400  # one link-encoder count [rad]
#: the earlier default design (one observer + LQR for the whole run, the tuned weights)
EARLIER = ('feedback.weights="tuned"', 'feedback.at_rest="same"', 'observer.gain="poles"')


def run(scenario, *sets):
    return simulate_config(load_config(scenario, None, list(sets)))


@pytest.fixture(scope="module")
def flagship():
    return run("mr_ff_observer")


def joints(metrics, key):
    return np.array([metrics["joints"][j][key] for j in ("joint1", "joint2")])


def test_multirate_feedforward_beats_feedback_alone(flagship):
    _, _, with_ff = flagship
    _, _, fb_only = run("fb_observer")
    # Measured: RMS 1.2e-4 / 1.9e-4 rad with the feedforward, 1.1e-3 / 2.1e-3 without (9x, 11x).
    assert np.all(joints(fb_only, "rms_error_rad") > 5 * joints(with_ff, "rms_error_rad"))


def test_link_encoder_feedback_at_least_as_good(flagship):
    _, _, motor = flagship
    _, _, link = run("mr_ff_link_encoder")
    assert np.all(joints(link, "rms_error_rad") <= joints(motor, "rms_error_rad"))
    assert np.all(joints(link, "max_error_rad") <= joints(motor, "max_error_rad"))
    # Measured from the link encoders the estimate is within ~2 counts of the truth.
    assert np.all(joints(link, "max_estimation_error_rad") < 5 * COUNT)


def test_flagship_figures(flagship):
    _, result, metrics = flagship
    # Measured 8.6e-4 / 1.0e-3 rad max (target 3e-4: not reached with motor encoders, see README).
    assert np.all(joints(metrics, "max_error_rad") < 1.5e-3)
    assert np.all(joints(metrics, "peak_torque_Nm") < [200.0, 60.0])
    for name in ("q1_hat", "q2_hat", "d1_hat", "d2_hat", "ufb1", "ufb2", "uff1", "uff2", "q1_ref"):
        assert name in result.columns
    # The applied torque is the sum of feedforward and feedback (no saturation configured).
    np.testing.assert_allclose(result.columns["tau1"], result.columns["uff1"] + result.columns["ufb1"], atol=1e-9)


def test_flagship_with_friction_at_rest_in_the_observer():
    """observer.friction_at_rest on the earlier default design: the peak (at the disturbance step)
    stays, but the loop settles after the move: measured recovery 0.21 / 0.41 s (none without),
    estimate within 1.2e-4 / 2.2e-4 rad (2.3e-3 / 3.5e-3 without), feedback torque at rest ~9 N m
    (~86 without)."""
    _, plain, m_plain = run("mr_ff_observer", *EARLIER)
    _, rest, m_rest = run("mr_ff_observer", *EARLIER, "observer.friction_at_rest=true")
    assert np.all(joints(m_rest, "max_error_rad") < 1.5e-3)
    rec = joints(m_rest, "recovery_time_s")
    assert np.all(rec != None) and np.all(rec.astype(float) < 0.6)  # noqa: E711
    assert np.all(joints(m_rest, "max_estimation_error_rad") < 5e-4)
    assert np.all(joints(m_rest, "max_estimation_error_rad") < 0.2 * joints(m_plain, "max_estimation_error_rad"))
    tail = rest.columns["t"] > 1.3
    assert np.max(np.abs(rest.columns["ufb1"][tail])) < 20 < np.max(np.abs(plain.columns["ufb1"][tail]))


def test_flagship_without_friction_and_disturbance():
    _, _, m = run("mr_ff_observer", "plant.friction=false", "disturbance.torque=[0.0, 0.0]")
    # Target 2e-5 rad; measured 5.8e-6 / 1.0e-5 (quantization of the motor encoders).
    assert np.all(joints(m, "max_error_rad") < 2e-5)


def test_disturbance_step_is_rejected_without_friction():
    _, _, m = run("disturbance_rejection", "plant.friction=false", "sim.t_final=1.5")
    # Integral action + observer compensation: measured recovery 0.21 / 0.43 s after the step.
    rec = joints(m, "recovery_time_s")
    assert np.all(rec != None) and np.all(rec.astype(float) < 0.6)  # noqa: E711
    assert np.all(rec.astype(float) > 0)   # the step did push the error past 10 counts
    assert np.all(joints(m, "max_error_rad") > 10 * COUNT)
    assert np.all(np.abs(joints(m, "final_error_rad")) < 3 * COUNT)


def test_disturbance_step_with_friction_at_rest():
    """At rest with Coulomb friction, the earlier default design (EARLIER).
    With the §3 observer model the motor-encoder loop ends in
    a ~15 Hz limit cycle of about ±17 counts with ±85 N m of feedback torque (friction at rest
    acts like a damping DC/ε the model lacks); the integral action still removes the offset
    (the unrejected step would deflect joint 1 by d/k ≈ 110 counts). With the default
    ``observer.friction_at_rest`` the observer predicts with that damping while the reference
    is at rest: the chatter goes (feedback torque below 20 N m) at the price of a slower return."""
    _, plain, m_plain = run("disturbance_rejection", "sim.t_final=2.0", *EARLIER)
    _, rest, m_rest = run("disturbance_rejection", "sim.t_final=2.0", *EARLIER, "observer.friction_at_rest=true")
    t = plain.columns["t"]
    tail = t > 1.5
    for i in (1, 2):
        e = plain.columns[f"q{i}_ref"][tail] - plain.columns[f"q{i}"][tail]
        assert abs(np.mean(e)) < 8 * COUNT       # measured 4 counts
        assert np.max(np.abs(e)) < 30 * COUNT    # measured ~17-20 counts
    assert np.max(np.abs(plain.columns["ufb1"][tail])) > 60      # measured ~87 N m of chatter
    assert np.max(np.abs(rest.columns["ufb1"][tail])) < 20       # measured ~10 N m
    assert np.all(joints(m_plain, "max_error_rad") < 3e-4)
    assert np.all(joints(m_rest, "max_error_rad") < 5e-4)        # measured 2.7e-4 / 4.4e-4
    for i in (1, 2):   # the error decreases: last 0.3 s below the first 0.3 s after the step
        e = np.abs(rest.columns[f"q{i}_ref"] - rest.columns[f"q{i}"])
        assert e[t > 1.7].max() < e[(t > 0.2) & (t < 0.5)].max()


def test_passivity_feedback_tracks():
    _, _, m = run("passivity_observer", "plant.friction=false", "disturbance.torque=[0.0, 0.0]")
    # Without friction and disturbance, beside the multirate feedforward: measured 5.9e-6 / 7.1e-6 rad.
    assert np.all(joints(m, "max_error_rad") < 1e-4)


#: passivity_observer at the at-rest criterion of the closed-loop issue: the cases and their
#: measured figures (max |e| from 1.4 s in counts; recovery_time_s), with numpy's OpenBLAS kernel
#: SkylakeX (the figures move with the kernel: tests/test_blas_kernels.py)
PASSIVITY_CASES = {
    "2ms": (),                      # 2.2 / 1.1 counts, recovery 0.202 / 0.210 s
    "1ms": ("timing.Ts=0.001",),    # 2.2 / 0.3 counts, 0.202 / 0.208 s
    "4ms": ("timing.Ts=0.004", "sim.t_final=3.0"),   # 4.2 / 6.4 counts, 0.196 / 0.208 s (Haswell kernel on an AVX2 CPU: 4.0 / 12.9 counts, 0.196 / 1.424 s)
    "gravity": ("plant.gravity=true",),   # 2.6 / 1.4 counts, 0.202 / 0.210 s
}
#: (max |e| at rest from 1.4 s [link counts], recovery_time_s) bounds per case. At 4 ms the held
#: arm's slowest mode is a 0.8 s one (radius 0.99511) and the end-of-move transient it carries
#: past 1.4 s is decided by rounding: 60 rest-gain sets near the shipped ones × 3 OpenBLAS kernels
#: of one CPU rested above 10 counts in 21 of 180 runs (median 5.3, 90th percentile 10.9, 99th
#: 19.4 counts; the shipped gains 12.1 / 12.9 / 1.7 counts on joint 2, DESIGN §7.4), so the 4 ms
#: case is held to 20 counts and run to 3 s for its recovery to be seen (1.39–1.42 s there).
PASSIVITY_LIMITS = {"4ms": (20, 2.0)}


@pytest.mark.parametrize("case", sorted(PASSIVITY_CASES))
def test_passivity_flagship_settles(case):
    """passivity_observer with the default passivity design (DESIGN §7.2: motor rates, disturbance
    compensation, the searched gains; §7.3 the certified rest design): certified free and held, no
    certificate warning, the move before the step within 5e-5 rad, back within 10 link counts after the step
    and at rest from 1.4 s within 10 counts with std(u_fb) <= 2 N m from 1.5 s, at 1, 2 and 4 ms and
    under gravity. The bound on recovery is 1.0 s: 0.2 s here, but with other BLAS kernels the
    transient where the motor sticks at the end of the move crosses 10 counts in one case of four
    and the recovery is 0.63–0.67 s (tests/test_blas_kernels.py). At 4 ms the bounds are 20 counts
    and 2.0 s (PASSIVITY_LIMITS: the 10-count criterion is not met robustly there). The paper's law (link rates, its gains) is run too: it never settles (3.1e-3 rad on
    joint 2 at rest, 680 counts)."""
    import warnings

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", RuntimeWarning)
        _, result, metrics = run("passivity_observer", *PASSIVITY_CASES[case])
    assert not [w for w in caught if "not certified" in str(w.message)]
    assert metrics["closed_loop_spectral_radius_free"] < 1 and metrics["closed_loop_spectral_radius_stuck"] < 1
    rest_counts, recovery_s = PASSIVITY_LIMITS.get(case, (10, 1.0))
    rec = joints(metrics, "recovery_time_s")
    assert np.all(rec != None) and np.all(rec.astype(float) <= recovery_s), rec  # noqa: E711
    assert metrics.get("fault_flag_time_s") is None
    col, t = result.columns, result.columns["t"]
    for i in (1, 2):
        e = col[f"q{i}_ref"] - col[f"q{i}"]
        assert np.max(np.abs(e[(t >= 0.1) & (t < 0.5)])) <= 5e-5, i
        assert np.max(np.abs(e[t >= 1.4])) <= rest_counts * COUNT, i
        assert np.std(col[f"ufb{i}"][t >= 1.5]) <= 2.0, i
    if case == "2ms":
        from test_loop_certificates import PAPER_PASSIVITY

        _, paper, paper_metrics = run("passivity_observer", *PAPER_PASSIVITY)
        assert paper_metrics["closed_loop_spectral_radius_free"] > 1
        e = paper.columns["q2_ref"] - paper.columns["q2"]
        assert np.max(np.abs(e[paper.columns["t"] >= 1.4])) > 100 * COUNT


# --- the default design settles (issue: the flagship closed loop must settle) ---------------------

def test_default_flagship_settles_at_rest(flagship):
    """Acceptance: at rest after the move (t >= 1.4 s) max |e| <= 10 link counts on both joints
    (measured 2.8e-6 / 1.4e-6 rad = 0.6 / 0.3 counts) and std(u_fb) <= 2 N m over t >= 1.5 s
    (measured 0.66 / 0.62 N m; the earlier design: 60 / 15 N m of stick-slip chatter)."""
    _, result, metrics = flagship
    col, t = result.columns, result.columns["t"]
    for i in (1, 2):
        e = col[f"q{i}_ref"] - col[f"q{i}"]
        assert np.max(np.abs(e[t >= 1.4])) <= 10 * COUNT
        assert np.std(col[f"ufb{i}"][t >= 1.5]) <= 2.0
    assert metrics["closed_loop_spectral_radius_free"] < 1     # measured 0.978
    assert metrics["closed_loop_spectral_radius_stuck"] < 1    # measured 0.9973
    assert "controller_spectral_radius" in metrics             # measured 1.61 (not reached: < 1)


def test_default_flagship_rejects_the_step(flagship):
    """Acceptance: peak |e| after the [5, 2.5] N m step <= 1.75 |d_i|/k_i (measured 8.59e-4 /
    9.69e-4 rad = 1.72 / 1.16 |d|/k; the aim 1.3 is met on joint 2 only; every robust design
    tried gave 1.71-1.73 on joint 1, DESIGN §7.3) and back within 10 counts for good within
    0.3 s (measured 0.208 / 0.276 s)."""
    _, result, metrics = flagship
    col, t = result.columns, result.columns["t"]
    bound = 1.75 * np.array([5.0, 2.5]) / np.array([10000.0, 3000.0])
    for i in (1, 2):
        e = col[f"q{i}_ref"] - col[f"q{i}"]
        assert np.max(np.abs(e[t >= 0.5])) <= bound[i - 1]
    rec = joints(metrics, "recovery_time_s")
    assert np.all(rec != None) and np.all(rec.astype(float) <= 0.3)  # noqa: E711


def test_default_flagship_move_before_the_step(flagship):
    """Acceptance: max |e| <= 5e-5 rad during the move before the disturbance step (0.1-0.5 s;
    measured 1.4e-5 / 1.5e-5 rad). The rest design runs while the reference creeps below ε at the
    start of the move (feedback.rest_speed = 1); with it only where the reference is exactly at
    rest (rest_speed = 0), the moving design met the motors still held by friction and the error
    was 1.07e-4 / 7.9e-5 rad (test_rest_design_while_the_reference_creeps)."""
    _, result, _ = flagship
    col, t = result.columns, result.columns["t"]
    during = (t >= 0.1) & (t < 0.5)
    for i in (1, 2):
        assert np.max(np.abs((col[f"q{i}_ref"] - col[f"q{i}"])[during])) <= 5e-5


def test_rest_design_while_the_reference_creeps():
    """feedback.rest_speed: the rest design's samples are those where every joint's reference
    speed is <= rest_speed x ε (checked against the septic profile's own derivative), and using
    it only where the reference is exactly at rest leaves the moving design facing motors held by
    friction at the start of the move (measured 1.07e-4 / 7.9e-5 rad over 0.1-0.5 s, against
    1.4e-5 / 1.9e-5 with the default)."""
    from multirate_arm.diagrams.wiring import controllers as ctl

    config = load_config("mr_ff_observer", None, [])
    model = ctl.controller_model(config)
    trajectory = ctl.make_trajectory(config)
    at_rest = ctl.reference_at_rest(config, model, trajectory)
    Ts, eps = config.timing.Ts, model.params.coulomb_velocity
    t = np.arange(at_rest.size) * Ts
    # septic rest-to-rest profile: q'(t) = A/T * 140 s^3 (1 - s)^3, s = (t - t0)/T
    A, t0, T = np.array(config.trajectory.amplitude), 0.1, 1.0
    s_ = np.clip((t - t0) / T, 0, 1)[:, None]
    speed = np.abs(A / T * 140 * s_ ** 3 * (1 - s_) ** 3)
    np.testing.assert_array_equal(at_rest, np.all(speed <= eps, axis=1))
    assert 5 < np.sum(at_rest & (t > t0) & (t < 0.5)) < 100   # the creeping start of the move
    _, exact, _ = run("mr_ff_observer", "feedback.rest_speed=0")
    col, t = exact.columns, exact.columns["t"]
    during = (t >= 0.1) & (t < 0.5)
    worst = max(np.max(np.abs((col[f"q{i}_ref"] - col[f"q{i}"])[during])) for i in (1, 2))
    assert worst > 5e-5


def test_partly_held_designs_where_some_joints_rest_and_only_where_that_lasts():
    """Per joint (§7.3): a pattern of held and moving joints the reference keeps for at least
    PARTLY_HELD_MIN_DWELL gets its own design, certified on its arms (held joints at REST_SLOPES,
    the others free), where the moving design is not (joint 2 held: radius > 1); the flagship's
    12 ms creeping windows keep the moving design (its figures are unchanged)."""
    from multirate_arm.diagrams.wiring import controllers as ctl
    from multirate_arm.systems.models import loop_certificates as lc

    def design(*sets):
        config = load_config("mr_ff_observer", None, list(sets))
        model = ctl.controller_model(config)
        trajectory = ctl.make_trajectory(config)
        return config, model, ctl.rest_design(config, model, trajectory), ctl.joints_at_rest(config, model, trajectory)

    _, _, rest, held = design()
    assert rest.partly_held == [] and set(rest.schedule) == {0, 1}
    windows = held.any(axis=1) & ~held.all(axis=1)
    assert 0 < np.sum(windows) * 0.002 < ctl.PARTLY_HELD_MIN_DWELL        # the creeping ends are there, and short
    config, model, rest, held = design("trajectory.amplitude=[1.0, 0.0]")
    assert [d.held for d in rest.partly_held] == [(False, True)]
    moving = ~held[:, 0]
    np.testing.assert_array_equal(rest.schedule, np.where(moving, 2, 1))   # joint 1 moving, joint 2 held
    d = rest.partly_held[0]
    assert d.radius < 1
    np.testing.assert_array_equal(d.slope, [0.0, ctl.CERTIFIED_REST["slope"]])
    # the moving joint's weights are the moving design's, the held joint's the rest design's
    moving_Q, rest_Q = np.array(ctl.SETTLING_WEIGHTS[0]), np.array(ctl.CERTIFIED_REST["weights"][0])
    joint1, joint2 = [0, 2, 4, 6, 8], [1, 3, 5, 7, 9]   # [φ, q, φ', q', ∫q] of each joint
    np.testing.assert_array_equal(np.diag(d.servo.Q)[joint1], moving_Q[joint1])
    np.testing.assert_array_equal(np.diag(d.servo.Q)[joint2], rest_Q[joint2])
    assert np.count_nonzero(d.servo.Q - np.diag(np.diag(d.servo.Q))) == 0
    observer = ctl.make_observer(config, model, np.zeros(8))
    servo = ctl.make_lqr(config, model, "link")
    c = lc.lqr_compensator(observer.A_a, observer.B_a, observer.C_a, observer.L, servo.K_x, servo.K_v, servo.C_i,
                           0.002, servo.G_d)
    held_arm = lc.plant_pair(ctl.friction_slope_model(config, model, [0.0, 1.0]), 0.002)
    assert lc.spectral_radius(lc.closed_loop_matrix(*held_arm, c)) > 1.05   # the moving design there: 1.0986


@pytest.mark.parametrize("scenario, amplitude", [("mr_ff_observer", "[1.0, 0.0]"), ("mr_ff_observer", "[0.0, 0.5]"),
                                                 ("passivity_observer", "[1.0, 0.0]")])
def test_a_single_joint_move_settles(scenario, amplitude):
    """One joint moves, the other holds still (no disturbance): with the moving design running
    wherever any joint moved, the held joint hunted (measured 1.7e-3 / 3.1e-3 rad for
    [1.0, 0.0], 5.75e-3 rad on joint 1 for [0.0, 0.5], passivity's joint 2 1,262 counts off);
    with the partly held design every joint stays within 1e-4 rad (measured at most 4.2e-5),
    settles within 10 link counts with std(u_fb) <= 2 N m (the at-rest criterion), and the
    partly held loop is certified."""
    _, result, metrics = run(scenario, f"trajectory.amplitude={amplitude}", "disturbance.torque=[0.0, 0.0]")
    assert np.all(joints(metrics, "max_error_rad") < 1e-4), joints(metrics, "max_error_rad")
    assert np.all(joints(metrics, "rest_max_error_rad") <= 10 * COUNT)
    assert np.all(joints(metrics, "rest_feedback_torque_std_Nm") <= 2.0)
    assert metrics["closed_loop_spectral_radius_partly_held"] < 1


def test_a_single_joint_move_recovers_from_the_step():
    """Joint 1 moves alone through the flagship's [5, 2.5] N m step at 0.5 s: the moving joint runs
    the moving design's numbers in the partly held design and recovers within the flagship's 0.3 s
    (measured 0.238 s; with the rest design's numbers on both joints 0.532 s); the held joint is
    twice as slow as the rest design (measured 1.04 s; disturbance_rejection: 0.544 s on joint 2)."""
    _, result, metrics = run("mr_ff_observer", "trajectory.amplitude=[1.0, 0.0]")
    recovery = joints(metrics, "recovery_time_s")
    assert recovery[0] <= 0.3 and recovery[1] is not None and recovery[1] < 1.5, recovery


def test_a_pattern_no_partly_held_design_certifies_is_judged_and_warned(monkeypatch):
    """Where no candidate certifies for a pattern (forced here: every partly held candidate judged
    1.5), the moving design runs there; the run warns that it does, and its certificate is that
    of the moving design on the pattern's arms (joint 2 held: 1.0986 at the full slope), so
    closed_loop_spectral_radius_partly_held is over 1 and warned about, not left out."""
    from multirate_arm.diagrams.wiring import controllers as ctl
    from multirate_arm.systems.models import loop_certificates as lc

    radius = ctl.rest_loop_radius
    monkeypatch.setattr(ctl, "rest_loop_radius", lambda config, model, obs, servo, slopes=ctl.REST_SLOPES:
                        1.5 if np.ndim(slopes[0]) else radius(config, model, obs, servo, slopes))
    config = load_config("mr_ff_observer", None, ["trajectory.amplitude=[1.0, 0.0]"])
    model = ctl.controller_model(config)
    with pytest.warns(RuntimeWarning, match=r"no partly held design certifies where joints 2 held: 1.5000"):
        rest = ctl.rest_design(config, model, ctl.make_trajectory(config))
    assert rest.partly_held == [] and rest.uncovered == [(False, True)] and set(rest.schedule) == {0, 1}
    observer = ctl.make_observer(config, model, np.zeros(8), rest=rest)
    servo = ctl.make_lqr(config, model, "link", rest=rest)
    figures = ctl.loop_certificates(config, model, observer, servo, "lqr", rest)
    moving, _ = ctl.loop_compensators(config, model, observer, servo, "lqr")
    expected = max(lc.spectral_radius(lc.closed_loop_matrix(*lc.plant_pair(
        ctl.friction_slope_model(config, model, [0.0, s]), 0.002), moving)) for s in ctl.REST_SLOPES)
    assert figures["closed_loop_spectral_radius_partly_held"] == expected > 1.05
    assert "controller_spectral_radius_partly_held" not in figures
    with pytest.warns(RuntimeWarning, match="not certified stable where some joints rest while others move"):
        ctl.check_certificates(figures, config)


def test_the_known_increments_of_a_partly_held_mode_are_its_models():
    """The observer's known increments w(k) (§4.2) in a partly held mode are those of its own
    model (the held joints' slope in the damping): the rows of the scheduled table equal the
    one-model table of that design's model at its slopes, the others the moving design's."""
    from multirate_arm.diagrams.wiring import controllers as ctl

    config = load_config("mr_ff_observer", None, ["trajectory.duration=[1.0, 0.6]"])   # joint 2 held 0.7-1.1 s
    model = ctl.controller_model(config)
    trajectory = ctl.make_trajectory(config)
    rest = ctl.rest_design(config, model, trajectory)
    compensation = ctl.make_feedforward(config, model, trajectory).compensation
    table = ctl.rest_known_table(config, model, compensation, rest)
    K, p = len(table), model.params
    eps = p.coulomb_velocity
    schedule = rest.schedule[:K]      # the table's rows past the schedule (after the run) hold no model's
    table = table[:len(schedule)]
    for mode, (lin, slope) in enumerate([(ctl.design_model(config, model), 0.0), (rest.model, rest.slope),
                                         (rest.partly_held[0].model, rest.partly_held[0].slope)]):
        rows = schedule == mode
        assert rows.any()
        alone = compensation.scheduled_interval_response([lin], np.zeros(K, int), [slope * p.vector("DmC") / eps],
                                                         [slope * p.vector("DrC") / eps])
        np.testing.assert_array_equal(table[rows], alone[:len(schedule)][rows])
    assert not np.array_equal(rest.partly_held[0].model.A, ctl.design_model(config, model).A)


def test_passivity_partly_held_designs_are_judged_on_the_passivity_loop():
    """At T_s = 5 ms with joint 2 held, passivity's partly held design is chosen on its own loop
    (the observer with each joint's own gains and rates): the one chosen, the moving joint's own
    numbers softened by 0.5, certifies there (0.99648, within the decay rule) while its LQR loop
    does not (1.02323), so judged on the LQR loop it would have been passed over for the rest
    design's numbers on both joints (it had been: the moving design then ran, joint 2 1.5e-3 rad
    off); joint 1 alone stays within 1e-4 rad (measured 2.2e-5)."""
    from multirate_arm.diagrams.wiring import controllers as ctl

    sets = ["timing.Ts=0.005", "trajectory.amplitude=[1.0, 0.0]", "disturbance.torque=[0.0, 0.0]"]
    config = load_config("passivity_observer", None, sets)
    model = ctl.controller_model(config)
    design = ctl.rest_design(config, model, ctl.make_trajectory(config)).partly_held[0]
    held = np.array(design.held)
    arms = [np.where(held, s, 0.0) for s in ctl.REST_SLOPES]
    assert design.radius == ctl._passivity_partly_held_radius(config, model, design.observer, held, arms) < 1
    assert ctl.rest_loop_radius(config, model, design.observer, design.servo, arms) > 1
    np.testing.assert_array_equal(np.diag(design.servo.Q)[[0, 2, 4, 6, 8]],
                                  np.array(ctl.SETTLING_WEIGHTS[0])[[0, 2, 4, 6, 8]])   # joint 1's own numbers
    _, result, metrics = run("passivity_observer", *sets)
    assert metrics["closed_loop_spectral_radius_partly_held"] == design.radius
    assert np.all(joints(metrics, "max_error_rad") < 1e-4), joints(metrics, "max_error_rad")


def test_default_settles_at_4_ms():
    """The at-rest criterion at T_s = 4 ms (measured 3.1e-6 / 1.2e-5 rad, std(u_fb) 0.39 / 0.21 N m)."""
    _, result, _ = run("mr_ff_observer", "timing.Ts=0.004")
    col, t = result.columns, result.columns["t"]
    for i in (1, 2):
        e = col[f"q{i}_ref"] - col[f"q{i}"]
        assert np.max(np.abs(e[t >= 1.4])) <= 10 * COUNT
        assert np.std(col[f"ufb{i}"][t >= 1.5]) <= 2.0


def test_default_flagship_under_gravity():
    """plant.gravity = true (vertical plane): the arm starts at its gravity equilibrium (springs
    wound, K(φ0 − q0) = G(q0)), the first command is the holding torque G(q0), no fault flag, and
    the acceptance figures hold: move before the step within 5e-5 rad (measured 1.5e-5 / 2.3e-5),
    peak after the step <= 1.75 |d|/k (8.6e-4 / 9.6e-4), recovery <= 0.3 s (0.21 / 0.28), at rest
    within 10 counts (3.6e-6 / 1.1e-5 rad) with std(u_fb) <= 2 N m (0.71 / 0.56)."""
    _, result, metrics = run("mr_ff_observer", "plant.gravity=true")
    col, t = result.columns, result.columns["t"]
    g = 9.81
    G0 = np.array([g * (5.0 * 0.2 + 2.5 * 0.4 + 2.5 * 0.2), g * 2.5 * 0.2])   # G(0) of the arm, link 2 at 0.2 m
    np.testing.assert_allclose([col["phi1"][0] - col["q1"][0], col["phi2"][0] - col["q2"][0]],
                               G0 / np.array([10000.0, 3000.0]), rtol=1e-9)
    np.testing.assert_allclose([col["uff1"][0], col["uff2"][0]], G0, rtol=1e-9)
    assert metrics["fault_flag_time_s"] is None
    bound = 1.75 * np.array([5.0, 2.5]) / np.array([10000.0, 3000.0])
    for i in (1, 2):
        e = col[f"q{i}_ref"] - col[f"q{i}"]
        assert np.max(np.abs(e[(t >= 0.1) & (t < 0.5)])) <= 5e-5
        assert np.max(np.abs(e[t >= 0.5])) <= bound[i - 1]
        assert np.max(np.abs(e[t >= 1.4])) <= 10 * COUNT
        assert np.std(col[f"ufb{i}"][t >= 1.5]) <= 2.0
    rec = joints(metrics, "recovery_time_s")
    assert np.all(rec != None) and np.all(rec.astype(float) <= 0.3)  # noqa: E711


@pytest.fixture(scope="module")
def rejection():
    return run("disturbance_rejection")


def test_default_rest_design_recovers_from_the_step_at_rest(rejection):
    """disturbance_rejection with the default LQR (the certified rest design is used the whole
    run, the reference never moves): back within 10 link counts for good. Bound 0.6 s:
    measured 0.508 / 0.544 s (the previous certified rest design: 1.10 s / never); the step does
    push both joints past 10 counts (measured peaks 2.9e-4 / 3.8e-4 rad, the unrejected deflection
    d/k is 5e-4 / 8.3e-4), and the rest design stays certified (< 1) on every held arm."""
    _, result, metrics = rejection
    rec = joints(metrics, "recovery_time_s")
    assert np.all(rec != None) and np.all(rec.astype(float) <= 0.6)  # noqa: E711
    assert np.all(joints(metrics, "max_error_rad") > 10 * COUNT)
    assert metrics["closed_loop_spectral_radius_stuck"] < 1
    col, t = result.columns, result.columns["t"]
    for i in (1, 2):   # and it stays there: the last 0.5 s within 10 counts, no chatter
        e = col[f"q{i}_ref"] - col[f"q{i}"]
        assert np.max(np.abs(e[t >= 1.0])) <= 10 * COUNT
        assert np.std(col[f"ufb{i}"][t >= 1.0]) <= 2.0


def test_rest_design_at_4_ms_prefers_the_faster_decaying_softened_variant():
    """At T_s = 4 ms the unsoftened certified rest design certifies (stuck radius 0.9979, a slow
    mode of 1.9 s) but under disturbance_rejection joint 2 drifted through ±30 counts for seconds;
    the design softened by 0.5 decays within REST_DECAY_TIME (|z| < exp(−T_s / 1.5 s)) and is taken.
    Measured: recovery 0.67 / 1.25 s, the last second within 0.9 / 0.7 counts, std(u_fb)
    0.15 / 0.28 N m (with the 0.5 ms integration step of DESIGN §10; with 1 ms steps the run had
    given 0.66 / 0.57 s); bounds: 10 counts over the last second, 2 N m, the radius below the margin.
    At 2 ms the unsoftened design (0.9973, 0.74 s) is kept."""
    from multirate_arm.diagrams.wiring import controllers as ctl

    built, result, metrics = run("disturbance_rejection", "timing.Ts=0.004", "sim.t_final=4.0")
    margin = np.exp(-0.004 / ctl.REST_DECAY_TIME)
    assert metrics["closed_loop_spectral_radius_stuck"] < margin < 0.9979
    col, t = result.columns, result.columns["t"]
    for i in (1, 2):
        e = col[f"q{i}_ref"] - col[f"q{i}"]
        assert np.max(np.abs(e[t >= 3.0])) <= 10 * COUNT, i
        assert np.std(col[f"ufb{i}"][t >= 3.0]) <= 2.0, i
    _, _, at_2ms = run("disturbance_rejection", "sim.t_final=1.2")
    radius = at_2ms["closed_loop_spectral_radius_stuck"]
    assert radius < np.exp(-0.002 / ctl.REST_DECAY_TIME) and abs(radius - 0.9973) < 1e-4   # the unsoftened one


@pytest.mark.xfail(strict=True, reason="acceptance recovery <= 0.4 s not met by the default: measured 0.508 / 0.544 s "
                   "with the certified rest design, whose linear observer keeps the stuck arm's damping when the feedback "
                   "breaks the motor free; feedback.at_rest=\"friction\" (DESIGN §7.5) meets it on the nominal model "
                   "(0.124 / 0.194 s) but not with the model ±10 % off (montecarlo, 16 draws: one diverged, 9 of the "
                   "others hunt above 2 N m; the certified design: none), "
                   "so it is not the default")
def test_default_rest_design_recovery_target(rejection):
    _, _, metrics = rejection
    rec = joints(metrics, "recovery_time_s")
    assert np.all(rec != None) and np.all(rec.astype(float) <= 0.4)  # noqa: E711


#: disturbance_rejection with feedback.at_rest = "friction" (DESIGN §7.5).
#: Measured in 2.5 s runs with the SkylakeX OpenBLAS kernel (recovery s; peak, max |e| over t >= 1 s
#: in link counts; std u_fb over t >= 1 s N m): 2 ms 0.124 / 0.194, 27.8 / 34.6, 0.81 / 1.84,
#: 1.24 / 1.49; 1 ms 0.126 / 0.181, 27.9 / 34.0, 0.77 / 1.46, 1.26 / 1.35; 4 ms 0.120 / 0.256,
#: 29.1 / 41.4, 1.03 / 8.74, 1.35 / 2.64; plant.gravity = true (2 ms) 0.140 / 0.188, 27.5 / 31.5,
#: 0.47 / 1.44, 1.23 / 1.44 (another kernel: joint 2 back in 0.192, 0.183, 0.196, 0.180 s, DESIGN §7.5).
FRICTION = 'feedback.at_rest="friction"'
FRICTION_REST_CASES = {
    "2ms": ((FRICTION,), 2.0),
    "1ms": ((FRICTION, "timing.Ts=0.001", "sim.t_final=1.2"), 2.0),
    "4ms": ((FRICTION, "timing.Ts=0.004", "sim.t_final=1.2"), 3.0),      # joint 2: 2.3–2.6 N m at 4 ms
    "gravity": ((FRICTION, "plant.gravity=true", "sim.t_final=1.2"), 2.0),
}


@pytest.mark.parametrize("case", sorted(FRICTION_REST_CASES))
def test_friction_rest_design_recovers_within_the_target(case):
    """The acceptance of issue 11 for disturbance_rejection with the LQR servo: recovery_time_s
    <= 0.4 s on both joints (the certified design: 0.508 / 0.544 s), the step does push the links
    past 10 counts (so the recovery is real), they stay within 10 counts from t = 1 s with no
    chatter (std u_fb bound per case above, from the figures measured), the peak below 1.3 |d|/k
    (the aim of the issue; measured about 0.25 / 0.19 |d|/k), no fault flag, and the design's
    certificates: the moving loop on the free arm and every frozen-slope rest loop < 1. On the
    nominal model only: with the model ±10 % off it hunts (DESIGN §7.5), so it is not the default.
    At 4 ms joint 2 depends on the BLAS kernel (DESIGN §7.4): it recovers in 0.18–0.26 s with
    three of the four kernels measured, and with Sandybridge it is not back within 10 counts in a
    2 s run; at 4 ms only joint 1 is judged."""
    sets, std_bound = FRICTION_REST_CASES[case]
    _, result, metrics = run("disturbance_rejection", *sets)
    rec = joints(metrics, "recovery_time_s")
    judged = (1,) if case == "4ms" else (1, 2)   # joint 2 at 4 ms depends on the BLAS kernel: below
    assert all(rec[i - 1] is not None and rec[i - 1] <= 0.4 for i in judged), rec
    assert metrics["closed_loop_spectral_radius_free"] < 1
    assert metrics["closed_loop_spectral_radius_stuck"] < 1
    assert metrics.get("fault_flag_time_s") is None
    col, t = result.columns, result.columns["t"]
    from multirate_arm.diagrams.config import arm_parameters

    config = load_config("disturbance_rejection", None, list(sets))
    d_over_k = np.abs(np.asarray(config.disturbance.torque)) / arm_parameters(config, "plant").vector("k")
    for i in judged:
        e = col[f"q{i}_ref"] - col[f"q{i}"]
        assert 10 * COUNT < np.max(np.abs(e)) <= 1.3 * d_over_k[i - 1], i
        assert np.max(np.abs(e[t >= 1.0])) <= 10 * COUNT, i
        assert np.std(col[f"ufb{i}"][t >= 1.0]) <= std_bound, i


def test_motor_encoders_see_the_step_at_rest_late(rejection):
    """What a linear rest observer has to work with (DESIGN §7.3): at rest both the motor and the
    link sit on the steep part of the friction law, so the [5, 2.5] N m step at 0.2 s reaches the
    motor encoders, while the motors stay held, only through their creep. Measured: motor 1's reading first changes 26 ms after
    the step, motor 2's 38 ms after it, when the links are already 14 / 22 link counts off; 50 ms
    after the step the motors have moved 2.7 / 1.0 of their counts. Bounds: first change after
    at least 15 ms, links then at least 8 counts off, motors at most 4 counts 50 ms after."""
    from multirate_arm.diagrams.config import arm_parameters
    from multirate_arm.systems.plant.encoders import encoder_resolution

    _, result, _ = rejection
    config = load_config("disturbance_rejection", None, [])
    motor_counts = encoder_resolution(arm_parameters(config, "plant"), config.sensors.motor_ppr,
                                      config.sensors.link_ppr)[:2]   # link-side units
    col, t = result.columns, result.columns["t"]
    t_on = config.disturbance.t_on
    step = np.searchsorted(t, t_on)
    for i in (1, 2):
        reading = col[f"enc_motor{i}"]
        motor_count = motor_counts[i - 1]
        assert np.all(reading[:step + 1] == reading[step])            # still before the step
        first = step + 1 + np.flatnonzero(reading[step + 1:] != reading[step])[0]
        assert t[first] - t_on >= 0.015, (i, t[first] - t_on)
        assert abs(col[f"q{i}_ref"][first] - col[f"q{i}"][first]) >= 8 * COUNT, i
        later = np.searchsorted(t, t_on + 0.05)
        assert abs(col[f"phi{i}"][later] - col[f"phi{i}"][step]) <= 4 * motor_count, i


def test_passivity_rest_gains_recover_from_the_step_at_rest():
    """disturbance_rejection with feedback.kind = "passivity" (the rest gains PASSIVITY_REST on the
    certified rest observer, the whole run at rest, the observer's d̂ subtracted), 2.5 s: the error
    returns within 10 link counts and stays (bound 2.0 s: measured 1.09 / 1.13 s; with the earlier
    rest gains 1.36 / 1.30 s, and without the disturbance compensation 0.918 / 1.406 s), without chatter. The earlier design (one observer and one
    set of gains) never came back: its error grew to 1.75e-3 / 1.83e-3 rad with 12 N m of chatter.
    The target 0.4 s is not met."""
    _, result, metrics = run("disturbance_rejection", 'feedback.kind="passivity"', "sim.t_final=2.5")
    rec = joints(metrics, "recovery_time_s")
    assert np.all(rec != None) and np.all(rec.astype(float) <= 2.0)  # noqa: E711
    assert metrics["closed_loop_spectral_radius_stuck"] < 1
    col, t = result.columns, result.columns["t"]
    for i in (1, 2):
        assert np.std(col[f"ufb{i}"][t >= 2.0]) <= 2.0


def test_a_step_beyond_the_coulomb_level_at_rest_settles():
    """A [40, 30] N m step at rest (above the motors' Coulomb levels, 9.53 / 8.48 N m): the motors
    break loose (up to 7 ε / 6 ε), into the region the rest design's certificate does not cover
    (friction slope < 0.02 of DC/ε; on the free arm its loop has spectral radius 1.0054 at 2 ms,
    checked here). The Coulomb friction still settles it: for t >= 3 s max |e| <= 10 counts and
    std(u_fb) <= 2 N m (measured 3.0e-6 / 8.4e-6 rad, 0.68 / 0.68 N m), back within 10 counts in
    1.01 / 1.56 s (bound 2.0 s)."""
    from multirate_arm.diagrams.wiring import controllers as ctl

    config = load_config("disturbance_rejection", None, ["disturbance.torque=[40.0, 30.0]", "sim.t_final=4.0"])
    model = ctl.controller_model(config)
    rest = ctl.rest_design(config, model, ctl.make_trajectory(config))
    assert ctl.rest_loop_radius(config, model, rest.observer, rest.servo, slopes=(0.0,)) > 1   # the free arm
    _, result, metrics = simulate_config(config)
    col, t = result.columns, result.columns["t"]
    eps = model.params.coulomb_velocity
    for i in (1, 2):
        assert np.max(np.abs(col[f"dphi{i}"])) > 3 * eps, i      # broke loose: slope < 0.02
        assert np.max(np.abs(col[f"q{i}_ref"] - col[f"q{i}"])[t >= 3.0]) <= 10 * COUNT, i
        assert np.std(col[f"ufb{i}"][t >= 3.0]) <= 2.0, i
    rec = joints(metrics, "recovery_time_s")
    assert np.all(rec != None) and np.all(rec.astype(float) <= 2.0)  # noqa: E711


def test_default_settles_at_1_ms():
    """The at-rest criterion at T_s = 1 ms (N = 4): max |e| <= 10 counts for t >= 1.4 s (measured
    6.3e-6 / 3.6e-6 rad) and std(u_fb) <= 2 N m for t >= 1.5 s (0.62 / 1.66 N m), with the default
    Kalman observer designed at 1 ms. With the paper's observer (observer.gain = "poles") and
    Table 2's poles fixed in z the moving compensator's radius is 2.56 and the arm does not settle
    (measured 7.4e-4 / 6.6e-4 rad at rest, std(u_fb) 2.65 / 2.27 N m, no recovery): checked too."""
    _, result, metrics = run("mr_ff_observer", "timing.Ts=0.001")
    _, fixed, _ = run("mr_ff_observer", "timing.Ts=0.001", 'observer.gain="poles"',
                      "observer.poles=[0.66, 0.67, 0.68, 0.69, 0.70, 0.71, 0.72, 0.73, 0.74, 0.75]")
    for res, settles in ((result, True), (fixed, False)):
        col, t = res.columns, res.columns["t"]
        ok = all(np.max(np.abs((col[f"q{i}_ref"] - col[f"q{i}"])[t >= 1.4])) <= 10 * COUNT and
                 np.std(col[f"ufb{i}"][t >= 1.5]) <= 2.0 for i in (1, 2))
        assert ok == settles
    rec = joints(metrics, "recovery_time_s")   # and the step acceptance holds at 1 ms too (0.206 / 0.274 s)
    assert np.all(rec != None) and np.all(rec.astype(float) <= 0.3)  # noqa: E711
    assert metrics["controller_spectral_radius"] < 1.5                # measured 1.32 (fixed in z: 2.56)


def test_the_rest_design_is_used_only_where_it_is_certified(recwarn):
    """At T_s = 8 ms the certified rest design's loop on the held arm is unstable (ρ ≈ 1.24): it is
    not switched in (one-line warning) and the run keeps the moving design; on the linear plant
    (no Coulomb friction, nothing sticks) there is no rest design and no stuck certificate."""
    import warnings

    from multirate_arm.diagrams.wiring.scenario_builders import build_scenario

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        scenario = build_scenario(load_config("sr_ff_observer", None, ["timing.Ts=0.008"]))
    assert any("not used at timing.Ts = 0.008 s" in str(w.message) for w in caught)
    assert controller_system(scenario.diagram, "disturbance_observer")._models is None
    linear = build_scenario(load_config("mr_ff_observer", None, ['sim.plant="linear"', "disturbance.torque=[0.0, 0.0]"]))
    assert controller_system(linear.diagram, "disturbance_observer")._models is None
    assert "closed_loop_spectral_radius_stuck" not in linear.facts and linear.facts["closed_loop_spectral_radius_free"] < 1
