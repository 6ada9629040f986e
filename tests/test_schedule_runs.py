"""Runs on a sampling schedule through the configuration key timing.schedule (DESIGN §9): perfect
tracking across switches, the automatic schedule against fixed periods, a one-segment schedule
against the fixed-rate run, and the bad entries (one line, exit status 2, nothing written)."""

import json

import numpy as np
import pytest

import multirate_arm as mra
from multirate_arm.diagrams.cli import main

#: 5 switches among 1, 2, 4, 8 ms sub-periods (N = 4), each on both neighbours' frame grids,
#: across the flagship move (0.1 … 1.1 s)
ENTRIES = [[0.0, 8e-3, 4], [0.096, 1e-3, 4], [0.192, 4e-3, 4], [0.32, 2e-3, 4], [0.48, 8e-3, 4],
           [0.64, 1e-3, 4]]


def _toml(rows) -> str:
    return "[" + ", ".join("[" + ", ".join(repr(v) for v in r) + "]" for r in rows) + "]"


def _error(run):
    return {j: np.abs(run[f"q{j}_ref"] - run[f"q{j}"]) for j in (1, 2)}


@pytest.mark.filterwarnings("ignore:lifted input matrix")
def test_perfect_tracking_across_switches_in_a_run():
    """§9 acceptance (a), the full diagram through the key: on the nominal linear plant the error
    at every frame instant, including the frames on both sides of each switch, is ≤ 1e-9 rad
    (PTC is exact there up to rounding and the integrator's error control, sim.accuracy)."""
    run = mra.simulate("ptc_linear", **{"timing.schedule": ENTRIES, "sim.t_final": 1.2})
    t, e = run.t, _error(run)
    frames = []
    for k, (t0, Ts, N) in enumerate(ENTRIES):
        end = ENTRIES[k + 1][0] if k + 1 < len(ENTRIES) else 1.2
        frames.extend(np.arange(t0, end - 1e-12, Ts * N))
    frames = np.array(frames)
    rows = np.array([int(np.argmin(np.abs(t - f))) for f in frames])
    assert np.max(np.abs(t[rows] - frames)) < 1e-9
    for j in (1, 2):
        assert np.max(e[j][rows]) <= 1e-9
    # both sides of each switch are among them: the last frame before and the first two after
    for k in range(1, len(ENTRIES)):
        ts, Tl_old, Tl_new = ENTRIES[k][0], ENTRIES[k - 1][1] * 4, ENTRIES[k][1] * 4
        for f in (ts - Tl_old, ts, ts + Tl_new):
            assert np.min(np.abs(frames - f)) < 1e-9
    assert run.metrics["joints"]["joint1"]["max_error_frames_rad"] <= 1e-9
    # between frames the error is not zero (the check is not vacuous): 32 ms frames leave ~1e-7 rad
    assert np.max(e[1]) > 1e-8
    assert run.metrics["schedule"] == ENTRIES


@pytest.mark.filterwarnings("ignore:lifted input matrix")
def test_fast_move_automatic_schedule_in_a_run():
    """§9 acceptance (b) through the key: 1 rad / 0.5 rad in 0.3 s on the nominal linear plant,
    feedforward only, τ = 1e-6 rad. The fixed 8 ms sub-period misses τ, 4 ms meets it; the
    automatic schedule meets it with fewer controller updates than fixed 4 ms (errors from the log
    at T_b/8 = 0.125 ms, between frames too)."""
    common = {"trajectory.duration": [0.3, 0.3], "sim.t_final": 0.6, "sim.log_period": 1.25e-4}
    err, updates = {}, {}
    for name, extra in (("8ms", {"timing.Ts": 8e-3}), ("4ms", {"timing.Ts": 4e-3}),
                        ("auto", {"timing.schedule": "auto", "timing.tolerance": 1e-6, "timing.min_dwell": 0.064})):
        run = mra.simulate("ptc_linear", **common, **extra)
        err[name] = max(np.max(e) for e in _error(run).values())
        updates[name] = run.metrics["controller_updates"]
    assert err["8ms"] > 1e-6 and err["4ms"] <= 1e-6
    assert err["auto"] <= 1e-6
    assert updates["auto"] < updates["4ms"]


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_one_segment_schedule_equals_the_fixed_run_closed_loop():
    """A schedule of one segment at (2 ms, 4) is the fixed run: the flagship closed loop (observer,
    LQR servo, model compensation) on the linear plant. The schedule computes w and x_r's offset on
    its own grid, so the two differ by rounding, until a rounding difference flips an encoder
    reading (first at 0.17 s): before 0.15 s they agree to 1e-10 rad and 1e-6 N m; over the whole
    run with encoders 1000x finer (Δ = 4.8e-9 rad, a flip moves the loop by about that) the link
    angles to 5e-8 rad."""
    sets = {"sim.plant": "linear", "disturbance.torque": [0.0, 0.0]}
    for fine in (False, True):
        extra = {"sensors.motor_ppr": 8192000} if fine else {}
        fixed = mra.simulate("mr_ff_observer", **sets, **extra)
        sched = mra.simulate("mr_ff_observer", **sets, **extra, **{"timing.schedule": [[0.0, 2e-3, 4]]})
        assert fixed.columns == sched.columns
        rows = slice(None) if fine else fixed.t < 0.15
        for c in ("q1", "q2") if fine else ("q1", "q2", "q1_hat", "q2_hat"):
            np.testing.assert_allclose(sched[c][rows], fixed[c][rows], rtol=0, atol=5e-8 if fine else 1e-10)
        if not fine:
            for c in ("ufb1", "ufb2", "tau1", "d1_hat"):
                np.testing.assert_allclose(sched[c][rows], fixed[c][rows], rtol=0, atol=1e-6)
            assert np.max(np.abs(fixed["ufb1"][rows])) > 1.0          # the feedback does act
        assert sched.metrics["controller_updates"] == fixed.metrics["controller_updates"]


#: the certificate keys a fixed-period closed loop with a rest design and partly held designs reports
CERTIFICATE_KEYS = {"closed_loop_spectral_radius_free", "closed_loop_spectral_radius_stuck",
                    "closed_loop_spectral_radius_crossed", "closed_loop_spectral_radius_partly_held",
                    "controller_spectral_radius", "controller_spectral_radius_moving",
                    "controller_spectral_radius_rest", "controller_spectral_radius_partly_held"}


@pytest.mark.parametrize("scenario", ["mr_ff_observer", "passivity_observer"])
def test_one_segment_schedule_has_the_fixed_runs_certificates(scenario):
    """§7.3 on a schedule (§9): a schedule of one segment at (2 ms, 4) runs the fixed run's designs,
    so each certificate is the fixed run's, the LQR servo's and the passivity controller's (which
    had none on a schedule: a passivity loop on any schedule reported no figure and warned of
    none). Joint 1 moves alone, so a rest design and a partly held one run too. Both are built
    from the same design matrices in the same order, so they agree to rounding (1e-12)."""
    sets = {"trajectory.amplitude": [1.0, 0.0], "disturbance.torque": [0.0, 0.0]}
    fixed = mra.build(scenario, **sets).scenario.facts
    sched = mra.build(scenario, **sets, **{"timing.schedule": [[0.0, 2e-3, 4]]}).scenario.facts
    assert CERTIFICATE_KEYS <= set(fixed)
    assert {k for k in sched if "spectral_radius" in k} == {k for k in fixed if "spectral_radius" in k}
    for key in CERTIFICATE_KEYS:
        assert sched[key] == pytest.approx(fixed[key], rel=0, abs=1e-12), key
    assert fixed["closed_loop_spectral_radius_stuck"] < 1 and fixed["closed_loop_spectral_radius_partly_held"] < 1


def test_a_passivity_schedule_without_a_rest_design_warns_and_is_judged():
    """Passivity on a schedule whose only period, 8 ms, has no certified rest design: the moving
    gains run at rest and their loop on the stuck arm is judged and warned about (1.1203 measured),
    as the LQR servo's is; before, a passivity loop on a schedule reported no certificate."""
    with pytest.warns(RuntimeWarning, match="not certified stable at rest: closed_loop_spectral_radius_stuck = 1"):
        facts = mra.build("passivity_observer", **{"timing.schedule": [[0.0, 8e-3, 4]]}).scenario.facts
    assert facts["closed_loop_spectral_radius_stuck"] > 1 > facts["closed_loop_spectral_radius_free"]


@pytest.mark.parametrize("sets, needle", [
    (["timing.schedule=[[0.0, 0.002, 4], [0.096, 0.003, 4]]", "timing.base_tick=0.002"],
     "timing.schedule[1] sub-period = 3 ms is not an integer multiple of the base tick"),
    (["timing.schedule=[[0.0, 0.002, 4], [0.1, 0.001, 4]]"],
     "timing.schedule[1] switch time 0.1 s is not a frame boundary of the previous segment"),
    (["timing.schedule=[[0.0, 0.002, 4], [0.096, 0.001, 4], [0.08, 0.002, 4]]"],
     "timing.schedule[2] start time 0.08 s is not after timing.schedule[1]'s 0.096 s"),
    (["timing.schedule=[[]]"], "timing.schedule[0] = []: must be [start time s, sub-period s, N]"),
    (["timing.schedule=[[0.0, 0.002]]"], "timing.schedule[0] = [0.0, 0.002]: must be [start time s"),
    (["timing.schedule=\"fast\""], "timing.schedule = 'fast': must be \"auto\""),
    (["timing.schedule=[[0.0, 0.001, 4]]", "feedforward.max_condition=1e7"], "timing.schedule[0]: "),
    (["timing.schedule=\"auto\"", "feedforward.max_condition=1e7"], "timing.candidates[0]"),
    (["timing.schedule=[[0.0, 0.002, 4], [0.096, 0.004, 4]]", "observer.poles=[0.9, 0.9, 0.9, 0.9, 0.9, 0.9, 0.9, 0.9, 0.9, 0.9]"],
     "timing.schedule[0] (T_s = 2 ms): "),
    # the baselines take a schedule (tests/test_scheduled_baselines.py), checked on the rows' N (the
    # multirate run's frame grid, so that the two compare on the same schedule)
    (["timing.schedule=[[0.0, 0.002, 4], [0.1, 0.004, 4]]", "feedforward.kind=\"zpetc\""],
     "timing.schedule[1] switch time 0.1 s is not a frame boundary of the previous segment"),
])
def test_bad_schedules_are_one_line_errors(tmp_path, capsys, sets, needle):
    out = tmp_path / "run"
    args = ["simulate", "mr_ff_observer", "--out", str(out)]
    for s in sets:
        args += ["--set", s]
    assert main(args) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("multirate-arm: error: ") and "\n" not in err, err
    assert needle in err, err
    assert not out.exists()


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
def test_scheduled_observer_scenario(tmp_path):
    """The shipped scenario: the flagship with the automatic schedule. At rest (before 0.1 s, after
    1.1 s) it never takes 8 ms, where the rest design is not certified; it switches at least once;
    it costs fewer controller updates than fixed 2 ms (1625/s; measured 643.5/s: 4 ms at rest, 8 ms
    while moving) and its max error stays within 10 % of the fixed 2 ms run's (1.04e-3 rad, README;
    measured 1.03e-3)."""
    out = tmp_path / "s"
    assert main(["simulate", "scheduled_observer", "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    rows = m["schedule"]
    starts = np.array([r[0] for r in rows])

    def period_at(t):
        return rows[int(np.searchsorted(starts, t, side="right")) - 1][1]

    assert period_at(0.05) <= 4e-3 and period_at(1.5) <= 4e-3
    assert len(rows) >= 2 and min(r[1] for r in rows) < max(r[1] for r in rows)
    assert m["controller_updates_per_s"] < 1625
    assert max(j["max_error_rad"] for j in m["joints"].values()) < 1.1 * 1.04e-3
    # a rest design runs at rest: each compensator's own radius, the worse of them the headline figure
    assert m["controller_spectral_radius"] == max(m["controller_spectral_radius_moving"],
                                                  m["controller_spectral_radius_rest"])


def test_a_single_joint_move_on_a_schedule_settles(tmp_path):
    """Joint 1 moves alone on the automatic schedule (§7.3, §9): the partly held design runs where
    joint 2 rests (before it, the moving design: 1.0e-3 / 3.1e-3 rad, hunting); the schedule keeps
    off 8 ms while joint 2 is held there, whose partly held design is not certified (with 8 ms the
    moving design held it: 4.8e-4 / 3.4e-3 rad); every joint within 1e-4 rad (measured 2.7e-5 /
    5.7e-6) and the partly held loop certified."""
    out = tmp_path / "s"
    assert main(["simulate", "mr_ff_observer", "--set", 'timing.schedule="auto"', "--set",
                 "trajectory.amplitude=[1.0, 0.0]", "--set", "disturbance.torque=[0.0, 0.0]", "--out", str(out)]) == 0
    m = json.loads((out / "metrics.json").read_text())
    assert max(r[1] for r in m["schedule"]) < 8e-3
    assert max(j["max_error_rad"] for j in m["joints"].values()) < 1e-4
    assert m["closed_loop_spectral_radius_partly_held"] < 1
    assert m["controller_spectral_radius"] >= m["controller_spectral_radius_partly_held"]


@pytest.mark.parametrize("rows, warned", [
    ("[[0.0, 0.008, 4]]", "at timing.schedule[0] (T_s = 8 ms) no partly held design certifies with joints 2 held"),
    ("[[0.0, 0.002, 4], [0.256, 0.008, 4], [1.024, 0.002, 4]]",
     "at timing.schedule[1] (T_s = 8 ms) no partly held design certifies with joints 2 held"),
])
def test_a_given_schedule_without_a_partly_held_design_warns_and_is_judged(rows, warned, capsys, tmp_path):
    """A user's schedule with a period that has no partly held design (8 ms: no certified rest
    design there) where joint 2 rests: the moving design runs there, the run warns so (the first
    row had raised a traceback, the second was silent), and closed_loop_spectral_radius_partly_held
    is that loop's (over 1) instead of leaving it out."""
    out = tmp_path / "s"
    assert main(["simulate", "mr_ff_observer", "--set", "trajectory.amplitude=[1.0, 0.0]", "--set",
                 "disturbance.torque=[0.0, 0.0]", "--set", f"timing.schedule={rows}", "--out", str(out)]) == 0
    err = capsys.readouterr().err
    assert warned in err and "where some joints rest while others move: " in err
    m = json.loads((out / "metrics.json").read_text())
    assert m["closed_loop_spectral_radius_partly_held"] > 1


def test_pareto_front_and_its_log_log_interpolation():
    from multirate_arm.diagrams.studies.schedule_pareto import front_at, pareto_front

    # (updates/s, error): the 1 ms point is dominated by 2 ms (more updates, larger error)
    points = [(3250, 1.08e-3), (1625, 1.04e-3), (812, 1.44e-3), (406, 2.84e-3)]
    assert pareto_front(points) == [(406, 2.84e-3), (812, 1.44e-3), (1625, 1.04e-3)]
    front = pareto_front(points)
    mid = np.sqrt(812 * 1625)                         # halfway on a log axis: the geometric mean
    assert front_at(front, mid) == pytest.approx(np.sqrt(1.44e-3 * 1.04e-3), rel=1e-12)
    assert front_at(front, 5000) == pytest.approx(1.04e-3)  # held flat past the end
    for u, e in front:   # at its own points exactly (a schedule equal to a fixed period is on the front)
        assert front_at(front, u) == e


@pytest.mark.filterwarnings("ignore:lifted input matrix")
def test_automatic_schedule_respects_the_allowed_mask(model):
    """``allowed`` excludes a candidate from windows: with 8 ms forbidden in the first window it
    takes the cheapest allowed candidate within the tolerance there."""
    from multirate_arm.systems.feedforward.trajectory import rest_to_rest
    from multirate_arm.systems.scheduling.schedule_design import automatic_schedule

    move = rest_to_rest([0.0, 0.0], [1.0, 0.5], 0.2, 0.3)
    free = automatic_schedule(model.A, model.B, move, 0.7, tolerance=1e-6, min_dwell=0.064)
    assert free.schedule.sub_periods[0] == 8e-3

    def allowed(starts, window):
        out = np.ones((len(starts), 4), dtype=bool)
        out[0, 3] = False                            # no 8 ms in the first window (at rest)
        return out

    masked = automatic_schedule(model.A, model.B, move, 0.7, tolerance=1e-6, min_dwell=0.064, allowed=allowed)
    assert masked.schedule.sub_periods[0] == 4e-3 and masked.met.all()
    assert masked.schedule.entries()[1][0] == pytest.approx(masked.window)
