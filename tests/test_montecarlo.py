"""Model-mismatch Monte Carlo (issue 8): seeded draws, one row per draw, clean bad input."""

import csv
import json

import numpy as np
import pytest

from multirate_arm.diagrams.cli import main
from multirate_arm.diagrams.config import load_config
from multirate_arm.diagrams.studies import montecarlo as mc
from multirate_arm.diagrams.studies.montecarlo import DRAWN, draw_model_errors

SHORT = ["sim.t_final=0.4", "trajectory.duration=[0.2, 0.2]", "trajectory.t_start=[0.05, 0.05]"]


def test_draws_are_seeded_and_within_the_spread():
    config = load_config("mr_ff_observer")
    a = draw_model_errors(config, 5, 0.2, seed=3)
    b = draw_model_errors(config, 5, 0.2, seed=3)
    c = draw_model_errors(config, 5, 0.2, seed=4)
    assert a == b and a != c
    for factors, sets in a:
        assert set(factors) == set(DRAWN)
        f = np.concatenate([factors[n] for n in DRAWN])
        assert np.all((f >= 0.8) & (f <= 1.2))
        assert all(s.startswith("model.") for s in sets)
    # Each set line makes a valid configuration whose model differs from the plant.
    cfgd = load_config("mr_ff_observer", None, a[0][1])
    assert cfgd.model.k != cfgd.plant.k


def test_feedforward_alone_is_counted_within_the_bound_not_stable(tmp_path, capsys):
    """ff_only has no feedback loop: its draws are counted "within the bound", not "stable" (the CSV
    column keeps its name), and the median is said to be over the finished draws."""
    out = tmp_path / "mc_ff"
    args = ["montecarlo", "ff_only", "--runs", "2", "--jobs", "1", "--out", str(out), "--quiet"]
    for s in SHORT:
        args += ["--set", s]
    assert main(args) == 0
    line = capsys.readouterr().out.splitlines()[3]
    assert line.startswith("2/2 within the bound (finished, link error below 0.05 rad on every joint; no feedback, no "
                           "loop to be stable); max error over the 2 finished draws (both joints): median ")
    assert json.loads((out / "summary.json").read_text())["closed_loop"] is False


def test_montecarlo_command_writes_one_row_per_draw(tmp_path, capsys):
    out = tmp_path / "mc"
    args = ["montecarlo", "mr_ff_observer", "--runs", "3", "--spread", "0.1", "--jobs", "1", "--out", str(out)]
    for s in SHORT:
        args += ["--set", s]
    assert main(args) == 0
    stdout, stderr = capsys.readouterr()
    rows = list(csv.DictReader(open(out / "montecarlo.csv")))
    assert len(rows) == 3 and all(r["status"] == "ok" for r in rows)
    assert {"k_factor1", "DrC_factor2", "stable", "joint1.max_error_rad"} <= set(rows[0])
    # it says where it wrote: every file, then a one-line summary
    listed = stdout.splitlines()
    assert listed[:3] == [str(out / n) for n in ("montecarlo.csv", "summary.json", "montecarlo.png")]
    assert sorted(listed[:3]) == sorted(str(p) for p in out.iterdir())
    summary = json.loads((out / "summary.json").read_text())
    assert listed[3] == mc.summary_line(summary)
    assert listed[3].startswith("3/3 stable (finished, link error below 0.05 rad on every joint)")
    assert listed[3].endswith(f"max error over the 3 finished draws (both joints): median "
                              f"{summary['median_max_error_rad']:.3g} rad, worst {summary['worst_max_error_rad']:.3g} rad")
    assert (out / "montecarlo.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # one progress line per draw on stderr, then the closing line
    lines = stderr.splitlines()
    assert [line.split(" draw_")[0] for line in lines[:3]] == ["montecarlo 1/3", "montecarlo 2/3", "montecarlo 3/3"]
    assert lines[3].startswith("montecarlo: 3/3 done in") and len(lines) == 4
    # the distribution drawn is that of the CSV: per joint, the max error of every draw
    csv_rows = [{**r, "run": int(r["run"])} for r in rows]
    errors = mc.max_errors(csv_rows)
    for j in ("joint1", "joint2"):
        assert errors[j].tolist() == [float(r[f"{j}.max_error_rad"]) for r in rows]
    fig = mc.distribution_figure(csv_rows, summary)
    ax = fig.axes[0]
    points = [line for line in ax.get_lines() if line.get_marker() == "o"]
    assert [sorted(line.get_ydata()) for line in points] == [sorted(errors["joint1"]), sorted(errors["joint2"])]
    assert [t.get_text() for t in ax.get_xticklabels()] == ["joint 1", "joint 2"] and ax.get_yscale() == "log"
    import matplotlib.pyplot as plt
    plt.close(fig)


def test_montecarlo_quiet(tmp_path, capsys):
    args = ["montecarlo", "mr_ff_observer", "--runs", "1", "--jobs", "1", "--quiet", "--out", str(tmp_path / "q")]
    for s in SHORT:
        args += ["--set", s]
    assert main(args) == 0
    stdout, stderr = capsys.readouterr()
    assert stderr == "" and len(stdout.splitlines()) == 4


@pytest.mark.parametrize("args,needle", [
    (["--runs", "0"], "--runs 0: must be a whole number >= 1"),
    (["--spread", "1.5"], "--spread 1.5: must be a fraction in (0, 0.9)"),
    (["--jobs", "0"], "--jobs 0: must be a whole number >= 1"),
    (["--seed", "-1"], "--seed -1: must be a whole number >= 0"),   # was numpy's ValueError traceback
])
def test_bad_input(args, needle, tmp_path, capsys):
    assert main(["montecarlo", "mr_ff_observer", "--out", str(tmp_path / "o"), *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err, err
    assert not (tmp_path / "o").exists()


def test_every_draw_failing_is_exit_status_3_as_in_sweep(tmp_path, capsys):
    """All draws stopped (a 0.01 rad bound the 1 rad move crosses): the files are written, the
    summary counts the failures, and the status is 3 with one line saying so (it was 0)."""
    out = tmp_path / "mc"
    assert main(["montecarlo", "mr_ff_observer", "--runs", "2", "--out", str(out), "--quiet",
                 "--set", "sim.max_abs_angle=0.01"]) == 3
    err = capsys.readouterr().err
    assert f"montecarlo: every draw failed (2 of 2); their errors are in {out / 'montecarlo.csv'}" in err
    assert json.loads((out / "summary.json").read_text())["failed_runs"] == 2


def test_default_design_is_robust_to_the_drawn_model_errors():
    """The loop designed on each of 32 models drawn within ±10 % (the draws of `montecarlo`),
    closed around the true arm (Table 1): the moving design on the free arm and the rest design
    on the held arms (REST_SLOPES) contract for every draw. Measured: moving at most 0.9981;
    without the Kalman filter's unmodelled-torque term (observer.torque_noise = 0) 7 of 32 were
    unstable (up to 1.021), which the montecarlo run showed as a diverged draw. The rest design
    certifies on every drawn model after REST_SOFTENING (3 of 32 needed it)."""
    from multirate_arm.diagrams.wiring import controllers as ctl
    from multirate_arm.systems.feedback.lqr_design import design_lqr_servo, disturbance_compensation_matrix
    from multirate_arm.systems.models import loop_certificates as lc

    base = load_config("mr_ff_observer", None, [])
    truth = ctl.controller_model(base)
    Ts = base.timing.Ts
    trajectory = ctl.make_trajectory(base)
    free = lc.plant_pair(truth.linear, Ts)
    held = [lc.plant_pair(ctl.friction_slope_model(base, truth, s), Ts) for s in ctl.REST_SLOPES]
    G_d = disturbance_compensation_matrix("link", 2)
    moving, rest = [], []
    for _, sets in draw_model_errors(base, 32, 0.1, 0):
        config = load_config("mr_ff_observer", None, sets)
        model = ctl.controller_model(config)
        obs = ctl.observer_design(config, model)
        servo = design_lqr_servo(ctl.design_model(config, model), Ts, *ctl.lqr_weights(config, model.params))
        c = lc.lqr_compensator(obs.A_a, obs.B_a, obs.C_a, obs.L, servo.K_x, servo.K_v, servo.C_i, Ts, G_d)
        moving.append(lc.spectral_radius(lc.closed_loop_matrix(*free, c)))
        r = ctl.rest_design(config, model, trajectory)
        assert r is not None
        cr = lc.lqr_compensator(r.observer.A_a, r.observer.B_a, r.observer.C_a, r.observer.L, r.servo.K_x,
                                r.servo.K_v, r.servo.C_i, Ts, G_d)
        rest.append(max(lc.spectral_radius(lc.closed_loop_matrix(*p, cr)) for p in held))
    assert max(moving) < 1
    assert max(rest) < 1.002    # the rest loop of a drawn model on the true held arms (measured <= 1.0013)


def test_rest_error_floor_of_a_wrong_model_stiffness():
    """With motor encoders the observer reads the link as φ − τ_s/k_model, so at rest under the
    [5, 2.5] N m disturbance the error tends to δ (1 − k/k_model) (δ = φ − q), whatever the
    feedback: with joint 2's model stiffness 10 % high (3300 for 3000) that is
    -2.5/3000 × (1 − 1/1.1) = -7.6e-5 rad = 17 link counts, beyond the 10-count criterion. Checked
    on a 3 s run: the metric's floor is the formula (1e-9) and the error ends within 2 counts of it."""
    from multirate_arm.diagrams.outputs.runner import link_resolution, simulate_config

    config = load_config("mr_ff_observer", None, ["model.k=[10000.0, 3300.0]", "sim.t_final=3.0"])
    _, result, metrics = simulate_config(config)
    col, t = result.columns, result.columns["t"]
    window = t >= 1.4
    delta = np.mean((col["phi2"] - col["q2"])[window])
    floor = metrics["joints"]["joint2"]["rest_stiffness_error_floor_rad"]
    assert floor == pytest.approx(delta * (1 - 3000 / 3300), abs=1e-9)
    assert floor == pytest.approx(-2.5 / 3000 * (1 - 1 / 1.1), rel=0.02)
    e = col["q2_ref"] - col["q2"]
    assert abs(np.mean(e[t >= 2.7]) - floor) <= 2 * link_resolution(config)


@pytest.mark.slow
def test_passivity_design_is_robust_to_the_drawn_model_errors(tmp_path):
    """passivity_observer (DESIGN §7.2) over the 16 draws of `montecarlo --spread 0.1` (seed 0) on
    the full arm: every run stable, none hunting at rest (std(u_fb) <= 2 N m from 1.5 s on both
    joints; measured at most 1.07 N m), every design certified on its own model (free and held).
    The paper's law with its gains hunted in 4 of the 16 (std(u_fb) up to 5.4 N m)."""
    mc.run_montecarlo("passivity_observer", 16, 0.1, 0, 2, tmp_path / "mc", quiet=True)
    rows = list(csv.DictReader(open(tmp_path / "mc" / "montecarlo.csv")))
    assert len(rows) == 16 and all(r["stable"] == "true" and r["status"] == "ok" for r in rows)
    for r in rows:
        for j in (1, 2):
            assert float(r[f"joint{j}.rest_feedback_torque_std_Nm"]) <= 2.0, (r["run"], j)
        assert float(r["closed_loop_spectral_radius_free"]) < 1 and float(r["closed_loop_spectral_radius_stuck"]) < 1


def test_the_distribution_figure_shows_each_draws_rest_error_against_the_criterion():
    """With rest metrics in the rows, the second panel is each finished draw's max |e| at rest in
    link counts (the figure the at-rest criterion judges), the 10-count line, and a cross on the
    draws whose feedback torque spreads over 2 N m; a failed draw is left out of both panels."""
    count = 4.545e-6
    rows = [{"run": 0, "status": "ok", "stable": True, "joint1.max_error_rad": 1e-3, "joint2.max_error_rad": 2e-3,
             "joint1.rest_max_error_rad": 5 * count, "joint2.rest_max_error_rad": 30 * count,
             "joint1.rest_feedback_torque_std_Nm": 0.5, "joint2.rest_feedback_torque_std_Nm": 3.0},
            {"run": 1, "status": "ok", "stable": True, "joint1.max_error_rad": 1.5e-3, "joint2.max_error_rad": 1e-3,
             "joint1.rest_max_error_rad": 8 * count, "joint2.rest_max_error_rad": 2 * count,
             "joint1.rest_feedback_torque_std_Nm": 0.4, "joint2.rest_feedback_torque_std_Nm": 0.3},
            {"run": 2, "status": "failed", "stable": False}]
    summary = mc.summarize(rows, "mr_ff_observer", 0.1, 0, count)
    assert (summary["settled_runs"], summary["runs"]) == (1, 3)
    fig = mc.distribution_figure(rows, summary, count)
    over_run, at_rest = fig.axes
    points = [line for line in at_rest.get_lines() if line.get_marker() == "o"]
    np.testing.assert_allclose([sorted(line.get_ydata()) for line in points], [[5, 8], [2, 30]], rtol=1e-12)
    (crosses,) = [line for line in at_rest.get_lines() if line.get_marker() == "x"]
    np.testing.assert_allclose(crosses.get_ydata(), [30], rtol=1e-12)            # joint 2 of draw 0 hunts
    assert 10.0 in [line.get_ydata()[0] for line in at_rest.get_lines() if len(line.get_ydata()) == 2]
    assert at_rest.get_title().startswith("at rest, from 0.3 s after the move: 1 of 3 within 10 counts")
    assert over_run.get_title() == "over the run: 2 of 3 stable, 1 failed (not shown)"
    import matplotlib.pyplot as plt
    plt.close(fig)
    # without a count (or rest metrics) one panel, as before
    fig = mc.distribution_figure(rows, summary)
    assert len(fig.axes) == 1
    plt.close(fig)


def test_settling_time_after_the_move_from_zero_and_from_the_floor():
    """rest_settling_time_s: the time after the move from which |e| stays within 10 counts (the
    recovery time of §8.2 from move_end); _from_floor_s the same for |e − floor|. A joint 30
    counts off at the end of the move, decaying to a 15-count floor (k/k_model = 0.5, δ = 30
    counts): within 10 counts of the floor 0.2 s after the move, never within 10 of 0. The
    summary's median takes each draw's slowest joint, a joint never settled counting as late."""
    from multirate_arm.diagrams.outputs.metrics import rest_metrics

    res = 4.545e-6
    t = np.arange(0.0, 2.0 + 1e-9, 0.002)
    move_end = 1.0
    e = np.where(t < move_end, 0.0, 15 * res + 15 * res * np.exp(-(t - move_end) / (0.2 / np.log(1.5))))
    c = {"t": t, "q1_ref": e, "q1": np.zeros_like(t), "phi1": np.full_like(t, 30 * res), "ufb1": np.zeros_like(t)}
    m = rest_metrics(c, move_end, [0.5], res)["joint1"]
    assert m["rest_stiffness_error_floor_rad"] == pytest.approx(15 * res, rel=1e-12)
    assert m["rest_settling_time_from_floor_s"] == pytest.approx(0.2, abs=0.0021)   # 15 · e^{-t/τ} ≤ 10 at 0.2 s
    assert m["rest_settling_time_s"] is None                                        # 15 counts off at the end
    rows = [{"run": k, "status": "ok", "stable": True, "joint1.max_error_rad": 1e-3,
             "joint1.rest_settling_time_from_floor_s": v, "joint2.rest_settling_time_from_floor_s": w}
            for k, (v, w) in enumerate([(0.2, 0.5), (0.1, None), (0.3, 0.1)])]
    assert [mc.settling_time(r) for r in rows] == [0.5, None, 0.3]
    summary = mc.summarize(rows, "mr_ff_observer", 0.1, 0)
    assert summary["median_settling_time_from_floor_s"] == 0.5 and summary["unsettled_at_end_runs"] == 1
    assert mc.settling_text(summary) == ("the median draw has every joint within 10 counts of its floor from 0.5 s "
                                         "after the move; 1 of the 3 finished draws is not there by the end")
    # every draw there: said so, not as "0 of the … do not" (a trial read that double negative as a contradiction)
    settled = mc.summarize([rows[0], rows[2]], "mr_ff_observer", 0.1, 0)
    assert mc.settling_text(settled).endswith("after the move; all 2 finished draws are there by the end")
    # half of the draws never settled: no median time, and the text says how many (not "most")
    half = mc.summarize(rows[:2], "mr_ff_observer", 0.1, 0)
    assert half["median_settling_time_from_floor_s"] is None
    assert mc.settling_text(half) == ("no median time: 1 of the 2 finished draws does not have every joint within "
                                      "10 counts of its floor by the end")
    # a reference that does not move (disturbance_rejection) has no settling time after a move
    still = {**c, "q1_ref": np.zeros_like(t)}
    assert "rest_settling_time_s" not in rest_metrics(still, move_end, [0.5], res)["joint1"]


def test_draws_take_a_per_joint_key_given_as_one_scalar():
    """The README: a per-joint key takes one scalar for every joint. With plant.k = 10000 every
    draw was refused ("model.k = [...]: must be a number ... lower --spread"): the drawn vector
    met the scalar the plant key had been given. Each drawn configuration now loads, its model
    the plant's 10000 N m/rad times the draw's factors."""
    config = load_config("mr_ff_observer", None, ["plant.k=10000", "plant.Im=1e-4"])
    for factors, sets in draw_model_errors(config, 3, 0.1, seed=0):
        drawn = load_config("mr_ff_observer", None, ["plant.k=10000", "plant.Im=1e-4", *sets])
        np.testing.assert_allclose(drawn.model.k, 10000 * np.asarray(factors["k"]), rtol=1e-12)
        assert drawn.plant.k == (10000.0, 10000.0)
    # and a vector over a scalar given by an earlier layer, for the same key
    assert load_config("mr_ff_observer", None, ["plant.k=10000", "plant.k=[1e4, 2e4]"]).plant.k == (1e4, 2e4)


def test_draws_on_an_arm_from_its_urdf_perturb_its_link_scales_not_table1_keys(tmp_path):
    """On an arm from its rigid URDF the draws perturbed model.Mr1, Mr2, R, which such an arm
    refuses (its masses come from the URDF): every Monte Carlo there failed. They perturb each
    controlled link's model.mass_scale and model.inertia_scale instead (and k, Im, DmC, DrC per
    joint), and each drawn configuration loads."""
    from test_urdf_config import write_toml

    path = write_toml(tmp_path, extra="[disturbance]\ntorque = [5.0, 5.0, 2.0, 2.0, 1.0, 0.5, 0.5]")
    config = load_config("mr_ff_observer", path)
    draws = draw_model_errors(config, 2, 0.1, seed=1)
    for factors, sets in draws:
        assert set(factors) == set(mc.DRAWN_URDF) and all(len(factors[n]) == 7 for n in factors)
        drawn = load_config("mr_ff_observer", path, sets)
        np.testing.assert_allclose(drawn.model.mass_scale, factors["mass_scale"], rtol=1e-12)
        np.testing.assert_allclose(drawn.model.k, np.asarray(config.plant.k) * factors["k"], rtol=1e-12)
    assert mc.drawn_keys(load_config("mr_ff_observer")) == DRAWN


def test_a_draw_is_judged_on_every_joint_of_the_arm():
    """A 7-joint draw's stability and worst error were taken from joints 1 and 2 only (and the
    summary said "both joints"): a wrist that left the bound counted as stable."""
    row = {"run": 0, "status": "ok", "stable": False,
           **{f"joint{j}.max_error_rad": 1e-4 for j in range(1, 8)}, "joint5.max_error_rad": 0.2}
    assert mc.joint_max_errors(row) == [1e-4, 1e-4, 1e-4, 1e-4, 0.2, 1e-4, 1e-4]
    summary = mc.summarize([row], "mr_ff_observer", 0.1, 0)
    assert summary["worst_max_error_rad"] == 0.2 and summary["joints"] == 7


def test_draws_with_a_model_urdf_over_the_generated_arm_perturb_its_link_scales():
    """model.urdf gives the controllers' model its masses from a URDF while the plant stays the
    generated arm: the draws still perturbed model.Mr1, which that model refuses (a reviewer
    found every draw failing). The draws follow the model's arm, not the plant's."""
    from pathlib import Path

    urdf = Path(__file__).parent / "data" / "table1_arm.urdf"
    sets = [f'model.urdf="{urdf}"']
    config = load_config("mr_ff_observer", None, sets)
    assert mc.drawn_keys(config) == mc.DRAWN_URDF
    for factors, extra in draw_model_errors(config, 2, 0.1, seed=0):
        drawn = load_config("mr_ff_observer", None, sets + extra)
        np.testing.assert_allclose(drawn.model.inertia_scale, factors["inertia_scale"], rtol=1e-12)


def test_the_summary_says_what_stable_means_and_counts_the_stable_draws_that_hunt():
    """A control engineer's trial (montecarlo mr_ff_observer --runs 4 --spread 0.2 --seed 1): a draw
    that hunts at rest (std(u_fb) 2.8 N m) was counted "stable" with no other word, and with a failed
    draw the worst error read "– (a draw failed)". The line now says what stable means, counts the
    stable draws that do not settle or hunt at rest, gives the worst over the finished draws and
    names the failed ones (summary.json: stable_hunting_runs, stable_unsettled_runs,
    worst_finished_max_error_rad; worst_max_error_rad stays None)."""
    res = 4.5e-6

    def draw(run, error, std, rest_error):
        return {"run": run, "status": "ok", "stable": True, **{f"joint{j}.max_error_rad": error for j in (1, 2)},
                **{f"joint{j}.rest_max_error_rad": rest_error for j in (1, 2)},
                **{f"joint{j}.rest_max_error_from_floor_rad": rest_error for j in (1, 2)},
                **{f"joint{j}.rest_feedback_torque_std_Nm": std for j in (1, 2)}}

    rows = [draw(0, 1e-3, 0.5, 2 * res), draw(1, 0.022, 2.8, 300 * res), draw(2, 2e-3, 0.3, 40 * res),
            {"run": 3, "status": "error", "stable": False}]
    summary = mc.summarize(rows, "mr_ff_observer", 0.2, 1, res)
    assert (summary["stable_hunting_runs"], summary["stable_unsettled_runs"]) == (1, 2)
    assert summary["worst_max_error_rad"] is None and summary["worst_finished_max_error_rad"] == 0.022
    assert mc.summary_line(summary) == (
        "3/4 stable (finished, link error below 0.05 rad on every joint), of which 2 do not settle at rest "
        "(within 10 counts of the floor from 0.3 s after the move on, with std(u_fb) <= 2 N m from 0.4 s on), "
        "1 of them hunting (std(u_fb) > 2 N m); max error over "
        "the 3 finished draws (both joints): median 0.002 rad, worst 0.022 rad; 1 draw failed")
