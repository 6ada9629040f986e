"""The run figures: what each axes shows, read back from the matplotlib Figure objects."""

import matplotlib.colors as mcolors
import numpy as np
import pytest
from matplotlib.ticker import FixedLocator

from multirate_arm.diagrams.outputs import plotting
from multirate_arm.diagrams.config import load_config
from multirate_arm.diagrams.outputs.plotting import Marks
from multirate_arm.diagrams.outputs.runner import figure_marks, run_caption, run_figures

RES = 2 * np.pi / 1382400   # link-encoder resolution [rad per count]


def columns(t_final=0.2, dt=0.002, estimate=True):
    """Synthetic tracking log: known q, q_d and q̂ (so that every plotted curve is known)."""
    t = np.arange(0, t_final + 1e-9, dt)
    c = {"t": t, "q1": np.sin(3 * t), "q2": 0.5 * t ** 2, "tau1": 10 * t, "tau2": -5 * t, "uff1": 9 * t,
         "uff2": -4 * t}
    c["q1_ref"], c["q2_ref"] = c["q1"] + 1e-4 * np.cos(40 * t), c["q2"] - 3e-5 * t
    if estimate:
        c["q1_hat"], c["q2_hat"] = c["q1"] + 2e-5 * np.sin(90 * t), c["q2"] - 7e-6 * np.cos(50 * t)
        c["ufb1"], c["ufb2"] = t, -t
    return c


def _main_axes(fig):
    return [ax for ax in fig.axes if ax.get_subplotspec() is not None]


def _vertical_lines(ax):
    return {float(line.get_xdata()[0]) for line in ax.get_lines()
            if len(line.get_xdata()) == 2 and line.get_xdata()[0] == line.get_xdata()[1]}


def test_angles_has_an_estimation_error_row_in_rad_and_link_encoder_counts():
    c = columns()
    fig = plotting.plot_angles(c, "run: caption", RES)
    axes = _main_axes(fig)
    assert len(axes) == 4   # 2 joints × (angles, estimation error)
    for i, ax in zip((1, 2), axes[2:]):
        est = [line for line in ax.get_lines() if len(line.get_xdata()) == len(c["t"])]
        assert len(est) == 1
        np.testing.assert_array_equal(est[0].get_ydata(), c[f"q{i}_hat"] - c[f"q{i}"])
        assert ax.get_ylabel() == rf"estimation error $\hat q_{i} - q_{i}$ [rad]"
        (counts,) = ax.child_axes
        assert counts.get_ylabel() == rf"$\hat q_{i} - q_{i}$ [link-encoder counts]"
        fig.canvas.draw()
        # the right axis is the left one divided by the encoder resolution
        np.testing.assert_allclose(counts.get_ylim(), np.asarray(ax.get_ylim()) / RES, rtol=1e-12)
    plotting.plt.close(fig)


def test_angles_without_an_observer_has_one_row():
    fig = plotting.plot_angles(columns(estimate=False), "run", RES)
    assert len(_main_axes(fig)) == 2
    plotting.plt.close(fig)


def test_seven_joints_wrap_into_two_rows_of_panels():
    """A 7-joint arm's figures: joints 1-4 side by side, 5-7 below them (one row of 7 panels was
    4991 px wide and unreadable); the angle and estimation-error panels of a joint stay stacked,
    and the lowest panel of each column carries the time axis."""
    t = np.arange(0, 0.2 + 1e-9, 0.002)
    c = {"t": t}
    for i in range(1, 8):
        c[f"q{i}"], c[f"q{i}_ref"], c[f"q{i}_hat"] = np.sin(t * i), np.sin(t * i) + 1e-5, np.sin(t * i) - 1e-6
    fig = plotting.plot_angles(c, "seven", RES)
    axes = _main_axes(fig)
    assert len(axes) == 14 and fig.get_size_inches()[0] == pytest.approx(4 * 5.5)
    place = {ax.get_title(): (ax.get_subplotspec().rowspan.start, ax.get_subplotspec().colspan.start)
             for ax in axes if ":" not in ax.get_title()}          # the angle panels, "joint i"
    assert place["joint 1"] == (0, 0) and place["joint 4"] == (0, 3)
    assert place["joint 5"] == (2, 0) and place["joint 7"] == (2, 2)      # below joints 1-3
    labelled = sorted(ax.get_title().split(":")[0] for ax in axes if ax.get_xlabel() == "time [s]")
    assert labelled == ["joint 4", "joint 5", "joint 6", "joint 7"]        # joint 4: nothing below it
    plotting.plt.close(fig)


def test_error_axes_name_the_quantity_on_the_counts_axis():
    c = columns()
    fig = plotting.plot_error(c, "run", RES)
    for i, ax in enumerate(_main_axes(fig), start=1):
        (counts,) = ax.child_axes
        assert counts.get_ylabel() == f"$q_{{d,{i}}} - q_{i}$ [link-encoder counts]"
    plotting.plt.close(fig)


def test_every_time_plot_marks_the_disturbance_step_and_the_end_of_the_move():
    c, marks = columns(), Marks(disturbance_on=0.05, move_end=0.15, frame_period=0.008)
    for fig in (plotting.plot_angles(c, "r", RES, marks), plotting.plot_control(c, "r", marks),
                plotting.plot_error(c, "r", RES, marks)):
        for ax in _main_axes(fig):
            assert _vertical_lines(ax) == {0.05, 0.15}
        labels = [t.get_text() for t in fig.legends[0].get_texts()]
        assert "disturbance step (t = 0.05 s)" in labels and "end of the move (t = 0.15 s)" in labels
        plotting.plt.close(fig)


def test_error_plot_marks_the_frame_instants():
    c = columns(t_final=0.2)
    T = 0.008
    fig = plotting.plot_error(c, "r", RES, Marks(frame_period=T))
    frames = np.abs(c["t"] / T - np.round(c["t"] / T)) < 1e-6
    for i, ax in enumerate(_main_axes(fig), start=1):
        dots = [line for line in ax.get_lines() if line.get_marker() == "."]
        assert len(dots) == 1
        np.testing.assert_array_equal(dots[0].get_xdata(), c["t"][frames])
        np.testing.assert_array_equal(dots[0].get_ydata(), (c[f"q{i}_ref"] - c[f"q{i}"])[frames])
        # 26 frames on the axis: legible, so minor ticks at every i T_l
        locator = ax.xaxis.get_minor_locator()
        assert isinstance(locator, FixedLocator)
        np.testing.assert_allclose(locator.tick_values(0, 1), np.arange(26) * T, atol=1e-12)
    plotting.plt.close(fig)
    # 2 s at T_l = 8 ms (251 frames) would merge into a bar: dots only, no frame ticks.
    fig = plotting.plot_error(columns(t_final=2.0), "r", RES, Marks(frame_period=T))
    assert all(not isinstance(ax.xaxis.get_minor_locator(), FixedLocator) for ax in _main_axes(fig))
    plotting.plt.close(fig)


def test_a_diverged_run_is_titled_in_red():
    marks = Marks(diverged="diverged at t = 0.12 s: q1 = 21 exceeds 20", diverged_at=0.12)
    fig = plotting.plot_error(columns(), "mr_ff_observer: caption", RES, marks)
    title = fig._suptitle
    assert title.get_text().splitlines()[-1] == "diverged at t = 0.12 s: q1 = 21 exceeds 20"
    assert mcolors.same_color(title.get_color(), plotting.DIVERGED_COLOR)
    assert all(0.12 in _vertical_lines(ax) for ax in _main_axes(fig))
    plotting.plt.close(fig)


def test_comparison_ticks_markers_offsets_and_legend():
    periods = (0.004, 0.008, 0.016, 0.032)
    same = [(T, 1e-3 * (1 + T), 1e-3, "ok") for T in periods]
    series = {("full", "multirate"): [(T, 1e-4, 1e-4, "ok") for T in periods],
              ("full", "sampled_inverse"): same, ("full", "zpetc"): list(same),   # equal values
              ("linear", "multirate"): [(T, 1e-9, 1e-10, "ok") for T in periods]}
    fig = plotting.plot_comparison(series, ["linear", "full"], periods)
    axes = _main_axes(fig)
    fig.canvas.draw()
    for ax in axes:
        assert list(ax.get_xticks()) == [4, 8, 16, 32]
        assert [t.get_text() for t in ax.get_xticklabels()] == ["4", "8", "16", "32"]
        assert len(ax.xaxis.get_minorticklocs()) == 0
        # the legend is below the axes, off the data
        assert not fig.legends[0].get_window_extent().overlaps(ax.get_window_extent())
    lines = axes[1].get_lines()
    assert len({line.get_marker() for line in lines}) == len(lines) == 3
    a, b = [line for line in lines if line.get_label() in ("sampled_inverse", "zpetc")]
    np.testing.assert_array_equal(a.get_ydata(), b.get_ydata())
    assert np.all(a.get_xdata() != b.get_xdata())       # equal values, drawn side by side
    for line in lines:                                   # ... close to the frame period run
        np.testing.assert_allclose(line.get_xdata(), [4, 8, 16, 32], rtol=0.05)
    plotting.plt.close(fig)


def test_error_overlay_draws_abs_error_of_each_run_on_a_log_axis():
    runs = {"a": columns(), "b": columns(estimate=False)}
    fig = plotting.plot_error_overlay(runs, "overlay", RES)
    for i, ax in enumerate(_main_axes(fig), start=1):
        assert ax.get_yscale() == "log"
        by_label = {line.get_label(): line for line in ax.get_lines()}
        for name, c in runs.items():
            np.testing.assert_array_equal(by_label[name].get_ydata(),
                                          np.maximum(np.abs(c[f"q{i}_ref"] - c[f"q{i}"]), 1e-12))
        assert by_label["10 link-encoder counts"].get_ydata()[0] == pytest.approx(10 * RES)
    plotting.plt.close(fig)


# --- what the runner marks and how it titles a run -----------------------------------------------
def test_figure_marks_from_the_configuration():
    c = columns(t_final=2.0)
    flagship = load_config("mr_ff_observer")
    marks = figure_marks(flagship, c)
    tr = flagship.trajectory
    assert marks.disturbance_on == flagship.disturbance.t_on == 0.5
    assert marks.move_end == pytest.approx(max(s + d for s, d in zip(tr.t_start, tr.duration)))
    assert marks.frame_period == pytest.approx(flagship.timing.Ts * flagship.timing.N)
    # a step after the end of the log, or no step at all, is not marked
    assert figure_marks(load_config("mr_ff_observer", sets=["disturbance.t_on=3.0"]), c).disturbance_on is None
    assert figure_marks(load_config("ptc_linear"), c).disturbance_on is None
    # at rest (no move), no end of the move
    rest = columns(t_final=2.0)
    rest["q1_ref"], rest["q2_ref"] = np.zeros_like(rest["t"]), np.zeros_like(rest["t"])
    assert figure_marks(load_config("disturbance_rejection"), rest).move_end is None
    diverged = figure_marks(flagship, c, "simulation diverged at t = 0.3735 s: phi1 = 0.1 exceeds 0.1 (bounds …)")
    assert diverged.diverged == "diverged at t = 0.3735 s: phi1 = 0.1 exceeds 0.1 (bounds …)"
    assert diverged.diverged_at == 0.3735


def test_a_scheduled_run_marks_its_own_frames():
    """A new user's trial: a scheduled run's error plot put its frame dots every T_s N = 8 ms of the
    configuration and labelled them so, where the run's frames are 16 and 32 ms. The marks now
    come from the run's schedule (metrics ``schedule``, ``base_tick_s``): the frame starts of each
    segment; without the run's metrics no frames are marked rather than the wrong ones."""
    config = load_config("scheduled_observer")
    c = columns(t_final=2.0)
    metrics = {"schedule": [[0.0, 0.004, 4], [0.192, 0.008, 4], [1.024, 0.004, 4]], "base_tick_s": 0.004}
    marks = figure_marks(config, c, metrics=metrics)
    expected = np.concatenate([np.arange(0.0, 0.192 - 1e-9, 0.016), np.arange(0.192, 1.024 - 1e-9, 0.032),
                               np.arange(1.024, 2.0 - 1e-9, 0.016)])   # frame starts before the end
    assert marks.frame_period is None
    np.testing.assert_allclose(marks.frame_times, expected, atol=1e-12)
    unknown = figure_marks(config, c)
    assert unknown.frame_period is None and unknown.frame_times is None
    fig = plotting.plot_error(c, "t", RES, marks)
    dots = [line for ax in fig.axes for line in ax.get_lines() if line.get_label() == "at the schedule's frame instants"]
    assert dots and all(np.isin(np.round(line.get_xdata(), 9), np.round(expected, 9)).all() for line in dots)
    plotting.plt.close(fig)


def test_titles_say_what_the_run_is():
    from multirate_arm.diagrams.studies.reproduce import EXPERIMENTS, experiment_config

    by_name = {e.name: e for e in EXPERIMENTS}
    seed = experiment_config(by_name["ptc_linear_seed"])
    fig = run_figures(seed, columns(estimate=False), "ptc_linear_seed")["angles"]
    headline, *run_lines = fig._suptitle.get_text().split("\n")
    assert headline == plotting.HEADLINES["angles_unobserved"]
    title = " ".join(run_lines)
    assert title == f"ptc_linear_seed: {by_name['ptc_linear_seed'].caption}"
    assert "Perfect tracking" not in title
    plotting.plt.close("all")
    # every experiment is titled by its own caption, so the variants differ from the flagship
    captions = {e.name: run_caption(experiment_config(e)) for e in EXPERIMENTS}
    assert captions == {e.name: e.caption for e in EXPERIMENTS}
    assert captions["mr_ff_observer_friction_at_rest"] != captions["mr_ff_observer"]
    assert captions["mr_ff_observer_single_design"] != captions["mr_ff_observer"]
    # a shipped scenario run with --set names what was changed
    cli_variant = load_config("mr_ff_observer", sets=["observer.friction_at_rest=true"])
    shipped = load_config("mr_ff_observer").scenario.description
    assert run_caption(cli_variant) == f"observer.friction_at_rest=true, changed from the shipped scenario ({shipped})"
    # the change comes first, so the shipped description's "+ LQR" is not read as this run's feedback
    passivity = run_caption(load_config("mr_ff_observer", sets=['feedback.kind="passivity"']))
    assert passivity.startswith('feedback.kind="passivity", changed from the shipped scenario (')
    assert run_caption(load_config("mr_ff_observer")) == load_config("mr_ff_observer").scenario.description


def test_a_diverged_run_writes_its_figures_marked_as_diverged(tmp_path):
    """One short run: the divergence guard stops the flagship early (|φ1| > 0.02 rad)."""
    from multirate_arm.diagrams.outputs.runner import simulate_and_write
    from multirate_arm.diagrams.wiring.simulation import SimulationDiverged

    config = load_config("mr_ff_observer", sets=["sim.max_abs_angle=0.02", "sim.t_final=1.2"])
    with pytest.raises(SimulationDiverged) as err:
        simulate_and_write(config, tmp_path / "d", "mr_ff_observer")
    written = sorted(p.name for p in (tmp_path / "d").iterdir())
    assert written == ["angles.png", "angles.svg", "config.toml", "control.png", "control.svg", "error.png",
                       "error.svg", "log.csv", "metrics.json"]
    cols = err.value.result.columns
    at = float(str(err.value).split("at t = ")[1].split(" s")[0])
    assert cols["t"][-1] <= at < 0.5
    figures = run_figures(config, cols, "mr_ff_observer", figure_marks(config, cols, str(err.value)))
    for fig in figures.values():
        last = fig._suptitle.get_text().splitlines()[-1]
        assert last.startswith(f"diverged at t = {at:g} s: phi1 = ")
        assert mcolors.same_color(fig._suptitle.get_color(), plotting.DIVERGED_COLOR)
    plotting.plt.close("all")


def test_each_figure_says_first_what_it_shows_then_which_run():
    """control.png is not titled as the paper's Fig. 6 (the flagship's set-up): each figure's first
    title line names what it plots, the run's name and caption follow."""
    config = load_config("mr_ff_observer")
    figures = run_figures(config, columns(), "mr_ff_observer")
    for stem, fig in figures.items():
        lines = fig._suptitle.get_text().split("\n")
        assert lines[0] == plotting.HEADLINES[stem], stem
        assert " ".join(lines[1:]).startswith("mr_ff_observer: The paper's Fig. 6 set-up"), stem
    assert "Fig. 9" in figures["control"]._suptitle.get_text().split("\n")[0]
    assert "Fig. 10" in figures["error"]._suptitle.get_text().split("\n")[0]
    plotting.plt.close("all")


def test_the_error_figure_of_a_disturbance_run_shows_the_recovery_band_and_time():
    """The ±10-count band and, per joint, the recovery time metrics.json reports (the same
    function on the same log): joint 1 leaves the band after the step at 0.1 s and is back in it
    from 0.15 s on; joint 2 is still outside at the end."""
    from multirate_arm.diagrams.outputs.metrics import tracking_metrics

    t = np.arange(0, 0.3 + 1e-9, 0.002)
    c = columns(t_final=0.3)
    c["q1_ref"] = c["q1"] + np.where((t >= 0.1) & (t < 0.15), 30 * RES, 0.0)
    c["q2_ref"] = c["q2"] + np.where(t >= 0.1, 20 * RES, 0.0)
    marks = Marks(disturbance_on=0.1)
    fig = plotting.plot_error(c, "run", RES, marks)
    metrics = tracking_metrics(c, 0.008, RES, disturbance_t_on=0.1)
    assert metrics["joint1"]["recovery_time_s"] == pytest.approx(0.05, abs=1e-12)
    assert metrics["joint2"]["recovery_time_s"] is None
    ax1, ax2 = _main_axes(fig)
    assert ax1.get_title().endswith(f"; back within 10 counts {metrics['joint1']['recovery_time_s']:.3g} s after the step")
    assert ax2.get_title().endswith("; not back within 10 counts by the end")
    for ax in (ax1, ax2):
        levels = sorted(float(line.get_ydata()[0]) for line in ax.get_lines()
                        if len(line.get_ydata()) == 2 and line.get_ydata()[0] == line.get_ydata()[1])
        assert levels == pytest.approx([-10 * RES, 10 * RES], rel=1e-12)
    plotting.plt.close(fig)
    # without a step: no band, no note
    fig = plotting.plot_error(c, "run", RES)
    assert all("counts" not in ax.get_title() for ax in _main_axes(fig))
    plotting.plt.close(fig)


def test_a_log_that_ends_in_nan_has_not_recovered():
    """A diverged log ends in NaN: the recovery time is None (not back), in metrics and figure
    alike; NaN compared with the threshold is neither above nor below it, and was taken as within."""
    from multirate_arm.diagrams.outputs.metrics import recovery_time

    t = np.arange(0, 0.3 + 1e-9, 0.002)
    e = np.where(t >= 0.1, 30 * RES, 0.0)
    e[t >= 0.2] = np.nan
    assert recovery_time(t, e, 0.1, 10 * RES) is None
    e[t >= 0.2] = 0.0
    assert recovery_time(t, e, 0.1, 10 * RES) == pytest.approx(0.1, abs=1e-12)


def test_a_fault_run_marks_each_fault_start_and_the_fault_flag():
    """A control engineer's trial: a stuck-encoder run's figures marked the disturbance step but
    nothing of the fault. Each configured fault starting within the log and the time the flag rose
    (metrics' fault_flag_time_s) are now vertical lines on every panel, named in the legend; a
    fault after the end of the log is not marked."""
    from multirate_arm.diagrams.outputs.runner import fault_detection

    c = columns(t_final=2.0)
    c["residual1"], c["fault_flag"] = np.zeros_like(c["t"]), (c["t"] >= 0.604).astype(float)
    config = load_config("mr_ff_observer", sets=["faults.stuck_t=0.6", "faults.torque_limit_t=0.9",
                                                 "faults.noise_t=5.0"])
    marks = figure_marks(config, c)
    assert marks.faults == ((0.6, "motor1 encoder stuck"), (0.9, "torque limit drops to [60, 20] N m"))
    assert marks.fault_flag == fault_detection(config, c)["fault_flag_time_s"] == 0.604
    fig = plotting.plot_control(c, "r", marks)
    for ax in _main_axes(fig):
        assert {0.6, 0.9, 0.604} <= _vertical_lines(ax)
    legend = [text.get_text() for text in fig.legends[0].get_texts()]
    assert {"fault: motor1 encoder stuck (t = 0.6 s)", "fault: torque limit drops to [60, 20] N m (t = 0.9 s)",
            "fault flag raised (t = 0.604 s)"} <= set(legend)
    plotting.plt.close(fig)
    # no fault configured, no flag raised: nothing marked
    c["fault_flag"][:] = 0
    marks = figure_marks(load_config("mr_ff_observer"), c)
    assert marks.faults == () and marks.fault_flag is None


def test_each_joint_panel_marks_its_own_end_of_the_move():
    """A control engineer's trial: with trajectory.duration = [0.6, 0.8] joint 1's panels marked the
    end of the move at 0.9 s (joint 2's end) though joint 1 stopped at 0.7 s. Each joint's panels
    now mark its own end, named per joint; joints that end together keep the one shared mark."""
    c = columns(t_final=2.0)
    marks = figure_marks(load_config("mr_ff_observer", sets=["trajectory.duration=[0.6,0.8]"]), c)
    assert marks.move_end == pytest.approx(0.9) and marks.joint_move_ends == pytest.approx((0.7, 0.9))
    fig = plotting.plot_angles(c, "r", RES, marks)
    axes = _main_axes(fig)   # the angles of joints 1 and 2, then their estimation errors
    assert len(axes) == 4
    for ax, own, other in zip(axes, (0.7, 0.9, 0.7, 0.9), (0.9, 0.7, 0.9, 0.7)):
        lines = _vertical_lines(ax)
        assert any(np.isclose(x, own) for x in lines) and not any(np.isclose(x, other) for x in lines)
    legend = {text.get_text() for text in fig.legends[0].get_texts()}
    assert {"end of joint 1's move (t = 0.7 s)", "end of joint 2's move (t = 0.9 s)"} <= legend
    plotting.plt.close(fig)
    shared = figure_marks(load_config("mr_ff_observer"), c)
    fig = plotting.plot_error(c, "r", RES, shared)
    legend = [text.get_text() for text in fig.legends[0].get_texts()]
    assert legend.count("end of the move (t = 1.1 s)") == 1 and not any("joint" in label for label in legend)
    assert all(1.1 in _vertical_lines(ax) for ax in _main_axes(fig))
    # drawn in a style of its own, apart from the ±10-count band's dotted lines (a trial took one for the other)
    handles = {text.get_text(): line for text, line in zip(fig.legends[0].get_texts(), fig.legends[0].legend_handles)}
    assert handles["end of the move (t = 1.1 s)"].get_linestyle() != handles[
        "±10 link-encoder counts (recovery)"].get_linestyle()
    plotting.plt.close(fig)
