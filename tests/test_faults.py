"""Sensor and actuator faults (issue 8): each does exactly what it says, and is detected."""

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from multirate_arm.diagrams.config import load_config
from multirate_arm.diagrams.outputs.runner import simulate_config
from multirate_arm.systems.errors import UserInputError
from multirate_arm.systems.plant.sensor_faults import SensorFaults
from multirate_arm.systems.plant.torque_limit_schedule import ScheduledSaturation

TS = 0.002
RES = np.array([1e-5, 2e-5, 3e-5, 4e-5])
NAMES = ["motor1", "motor2", "link1", "link2"]


def output_at(system, t, u, advance=True):
    ctx = system.CreateDefaultContext()
    system.get_input_port().FixValue(ctx, u)
    sim = Simulator(system, ctx)
    sim.AdvanceTo(t)
    return system.get_output_port().Eval(ctx).copy(), ctx, sim


def test_stuck_channel_keeps_its_reading_from_stuck_t():
    f = SensorFaults(TS, RES, NAMES, 1.0, stuck=(0.1, "link1"))
    ctx = f.CreateDefaultContext()
    f.get_input_port().FixValue(ctx, [1.0, 2.0, 3.0, 4.0])
    sim = Simulator(f, ctx)
    sim.AdvanceTo(0.1000001)
    f.get_input_port().FixValue(ctx, [5.0, 6.0, 7.0, 8.0])
    np.testing.assert_array_equal(f.get_output_port().Eval(ctx), [5.0, 6.0, 3.0, 8.0])


def _motor2_at(faults: SensorFaults, times) -> list[float]:
    """The motor2 channel of ``faults``' output at each time, the input readings all zero."""
    ctx = faults.CreateDefaultContext()
    faults.get_input_port().FixValue(ctx, np.zeros(4))
    out = []
    for t in times:
        ctx.SetTime(t)
        out.append(float(faults.get_output_port().Eval(ctx)[1]))
    return out


def test_glitch_is_one_sample_of_the_given_counts():
    f = SensorFaults(TS, RES, NAMES, 1.0, glitch=(0.05, "motor2", 200.0))
    np.testing.assert_allclose(_motor2_at(f, [24 * TS, 25 * TS, 26 * TS]), [0.0, 200 * 2e-5, 0.0], rtol=1e-15)


def test_a_glitch_between_samples_falls_on_the_next_sample_not_the_nearest():
    """glitch_t = 0.0505 (nearer to sample 25 at 0.05 than to 26): the reading off is sample 26's,
    the first taken at or after the fault's start; with a schedule's instants (``sample_instant``,
    here every 8 ms while the base tick is 2 ms) the first of those instants at or after it."""
    f = SensorFaults(TS, RES, NAMES, 1.0, glitch=(0.0505, "motor2", 200.0))
    np.testing.assert_allclose(_motor2_at(f, [25 * TS, 26 * TS, 27 * TS]), [0.0, 200 * 2e-5, 0.0], rtol=1e-15)
    every_8_ms = lambda t: float(np.ceil(t / 0.008 - 1e-9)) * 0.008  # noqa: E731
    f = SensorFaults(TS, RES, NAMES, 1.0, glitch=(0.0505, "motor2", 200.0), sample_instant=every_8_ms)
    np.testing.assert_allclose(_motor2_at(f, [0.048, 0.052, 0.056, 0.064]), [0.0, 0.0, 200 * 2e-5, 0.0], rtol=1e-15)


def test_a_glitch_on_a_sampling_schedule_is_read_and_flagged():
    """scheduled_observer samples every 8 ms from 0.192 s (0.496, 0.504, ...): a glitch at 0.5 s
    was never read (it was applied around the nearest 2 ms tick); it is now the reading at 0.504 s,
    flagged in that sample."""
    config = load_config("scheduled_observer", None, ["sim.t_final=1.2", "faults.glitch_t=0.5",
                                                       "faults.glitch_counts=300.0"])
    _, result, metrics = simulate_config(config)
    assert metrics["fault_flag_time_s"] == pytest.approx(0.504, abs=1e-9)
    assert metrics["fault_detection_time_s"] == pytest.approx(0.004, abs=1e-9)


def test_noise_is_seeded_and_starts_at_noise_t():
    a = SensorFaults(TS, RES, NAMES, 1.0, noise=(0.01, 2.0, 42))
    b = SensorFaults(TS, RES, NAMES, 1.0, noise=(0.01, 2.0, 42))
    c = SensorFaults(TS, RES, NAMES, 1.0, noise=(0.01, 2.0, 43))
    samples = {}
    for name, f in (("a", a), ("b", b), ("c", c)):
        ctx = f.CreateDefaultContext()
        f.get_input_port().FixValue(ctx, np.zeros(4))
        rows = []
        for k in range(400):
            ctx.SetTime(k * TS)
            rows.append(f.get_output_port().Eval(ctx).copy())
        samples[name] = np.array(rows)
    np.testing.assert_array_equal(samples["a"], samples["b"])
    assert not np.array_equal(samples["a"], samples["c"])
    assert np.all(samples["a"][:5] == 0) and np.all(samples["a"][5:] != 0)
    # Standard deviation 2 counts per channel, within 15 % over 395 samples.
    np.testing.assert_allclose(np.std(samples["a"][5:] / RES, axis=0), 2.0, rtol=0.15)


def test_unknown_channel_rejected():
    with pytest.raises(UserInputError, match="faults.stuck_channel = 'motor9'; allowed: motor1"):
        SensorFaults(TS, RES, NAMES, 1.0, stuck=(0.1, "motor9"))


def test_torque_limit_drops_at_its_time():
    sat = ScheduledSaturation([100.0, 50.0], [10.0, 5.0], 0.2)
    ctx = sat.CreateDefaultContext()
    sat.get_input_port().FixValue(ctx, [30.0, -30.0])
    sim = Simulator(sat, ctx)
    sim.AdvanceTo(0.1)
    np.testing.assert_array_equal(sat.get_output_port().Eval(ctx), [30.0, -30.0])
    sim.AdvanceTo(0.2000001)
    np.testing.assert_array_equal(sat.get_output_port().Eval(ctx), [10.0, -5.0])


def short(*sets):
    config = load_config("mr_ff_observer", None, ["sim.t_final=1.2", *sets])
    return simulate_config(config)


def test_glitch_is_flagged_by_the_observer_residual():
    _, result, metrics = short("faults.glitch_t=0.6", "faults.glitch_counts=300.0", 'faults.reaction="none"')
    assert metrics["fault_start_s"] == 0.6
    # The innovation sees the 300-count jump in the very sample it happens, and the flag rises
    # in that sample (it checks the residual of the same update; latched from then on).
    assert metrics["fault_detection_time_s"] == pytest.approx(0.0, abs=1e-9)
    flag = result.columns["fault_flag"]
    t = result.columns["t"]
    assert np.all(flag[t < 0.6 - 1e-9] == 0) and np.all(flag[t >= 0.6 - 1e-9] == 1)
    assert "residual1" in result.columns and "residual2" in result.columns
    # reaction "none": the feedback keeps acting after the flag.
    assert np.any(result.columns["ufb1"][t > 0.65] != 0)


def test_stuck_encoder_with_feedback_cut_keeps_the_run_going():
    """A stuck motor encoder drives the LQR loop unstable (reaction "none" diverges, exit 3);
    with reaction "feedforward_only" the flag cuts the feedback and the arm goes on feedforward."""
    _, result, metrics = short("faults.stuck_t=0.6", 'faults.reaction="feedforward_only"')
    # the reading freezes at 0.6 s; at 0.602 s the residual is far over the threshold (≈ 900
    # motor counts against 50) and that sample's feedback torque is already cut
    assert metrics["fault_detection_time_s"] == pytest.approx(0.002, abs=1e-9)
    t = result.columns["t"]
    cut = t >= 0.6 + metrics["fault_detection_time_s"] - 1e-9
    assert np.all(result.columns["ufb1"][cut] == 0) and np.all(result.columns["ufb2"][cut] == 0)
    # the last feedback torque applied is the healthy loop's (a few N m); with one sample of
    # detection latency it was 4,254 N m and the arm ended 0.256 rad off
    assert max(np.max(np.abs(result.columns[f"ufb{i}"])) for i in (1, 2)) < 50.0
    assert t[-1] == pytest.approx(1.2)
    # Feedforward alone under the disturbance step (5 / 2.5 N m, no feedback): bounded, far below
    # the divergence guard (measured 0.035 / 0.059 rad over 2 s)
    assert max(metrics["joints"][j]["max_error_rad"] for j in ("joint1", "joint2")) < 0.1


def test_a_motor_encoder_stuck_at_rest_is_seen_late():
    """Stuck at 1.3 s, after the move: the reading should not change, so the residual sees nothing
    until the rest compensator (not stable on its own with its measurement held, ρ ≈ 1.12) has wound
    its torque up against the frozen reading; the flag then cuts the feedback with joint 1 far off
    (measured: flag at 1.582 s, 0.165 rad, 461 N m). The limit README and DESIGN §6.1 state."""
    _, result, metrics = short("sim.t_final=2.0", "faults.stuck_t=1.3", 'faults.reaction="feedforward_only"')
    assert metrics["controller_spectral_radius_rest"] > 1
    assert 0.1 < metrics["fault_detection_time_s"] < 0.5            # late, where a moving arm's is one sample
    j1 = metrics["joints"]["joint1"]
    assert j1["max_error_rad"] > 0.05 and j1["peak_torque_Nm"] > 200
    t = result.columns["t"]
    cut = t >= metrics["fault_flag_time_s"] - 1e-9
    assert np.all(result.columns["ufb1"][cut] == 0)                  # and from the flag on, feedforward alone


def test_a_flag_before_the_fault_is_a_false_alarm_not_a_detection(recwarn):
    """A threshold within the healthy residual latches the flag at 0.1 s; the stuck encoder at 0.6 s
    then has no detection time (it had read 0.0 s: 'caught at once'), the false alarm's time is
    given, and one warning says so."""
    _, _, metrics = short("faults.stuck_t=0.6", "faults.residual_threshold_counts=1.5",
                          'faults.reaction="feedforward_only"')
    assert metrics["fault_flag_time_s"] < 0.6 and metrics["fault_detection_time_s"] is None
    assert metrics["fault_false_alarm_s"] == metrics["fault_flag_time_s"]
    said = [str(w.message) for w in recwarn if "false alarm" in str(w.message)]
    assert len(said) == 1 and said[0].startswith("the fault flag rose at t = 0.1 s, before the first configured fault")


def test_a_diverged_runs_metrics_keep_the_fault_figures(tmp_path):
    """Reaction "none" on a stuck encoder diverges: metrics.json still says when the flag rose."""
    from multirate_arm.diagrams.wiring.simulation import SimulationDiverged

    with pytest.raises(SimulationDiverged) as err:
        short("faults.stuck_t=0.6")
    m = err.value.metrics
    assert m["incomplete"] and m["fault_start_s"] == 0.6 and m["fault_detection_time_s"] == pytest.approx(0.002)


def test_a_run_stopped_before_its_fault_gives_no_detection_time():
    """A run that diverges (here: a bound it leaves at once) before the configured fault has
    nothing to detect: no fault_detection_time_s (it had read null, as if never detected)."""
    from multirate_arm.diagrams.wiring.simulation import SimulationDiverged

    with pytest.raises(SimulationDiverged) as err:
        short("faults.stuck_t=0.6", "sim.max_abs_velocity=1e-6")
    m = err.value.metrics
    assert m["fault_start_s"] == 0.6 and "fault_detection_time_s" not in m and m["fault_flag_time_s"] is None


def test_no_fault_raises_no_flag():
    _, result, metrics = short()
    assert metrics["fault_flag_time_s"] is None
    assert metrics["max_abs_residual_counts"] < 30.0  # below the default threshold


def test_stuck_encoder_without_reaction_diverges_and_says_so(tmp_path, capsys):
    from multirate_arm.diagrams.cli import main

    code = main(["simulate", "mr_ff_observer", "--out", str(tmp_path / "s"), "--set", "sim.t_final=1.2",
                 "--set", "faults.stuck_t=0.6"])
    assert code == 3 and "simulation diverged at t = 0.6" in capsys.readouterr().err


@pytest.mark.parametrize("cut", [False, True], ids=["flag-only", "cut-feedback"])
def test_fault_monitor_latch_and_gate_equations(cut):
    """f(k) = f(k−1) or any |r_i(kT_s)| > r̄_i, latched; u_gated = (1 − f) u_fb with the cut, u_fb without."""
    from multirate_arm.systems.estimation.fault_monitor import FaultMonitor

    thresholds = np.array([1e-3, 2e-3])
    monitor = FaultMonitor(TS, thresholds, 2, cut_feedback=cut)
    assert [monitor.get_input_port(i).get_name() for i in range(2)] == ["residual", "feedback_torque"]
    assert [(monitor.get_output_port(i).get_name(), monitor.get_output_port(i).size()) for i in range(2)] == \
        [("fault_flag", 1), ("gated_torque", 2)]
    ctx = monitor.CreateDefaultContext()
    residual, torque = monitor.GetInputPort("residual"), monitor.GetInputPort("feedback_torque")
    flag, gated = monitor.GetOutputPort("fault_flag"), monitor.GetOutputPort("gated_torque")
    u = np.array([3.0, -4.0])
    torque.FixValue(ctx, u)
    # r_k is the residual of the observer's update at kT_s, held over [kT_s, (k+1)T_s): at the
    # limit (not above), then joint 2 just above it at k = 3, then below again: the flag is 1
    # from k = 3 on (in that interval already, and latched by the update at 4 T_s).
    sequence = [[1e-3, -2e-3], [-1e-3, 2e-3], [0.0, 0.0], [0.0, -2.0001e-3], [0.0, 0.0], [5e-4, 0.0]]
    expected_flag = [0, 0, 0, 1, 1, 1]
    sim = Simulator(monitor, ctx)
    residual.FixValue(ctx, sequence[0])
    sim.Initialize()
    for k, r in enumerate(sequence):
        if k:
            sim.AdvanceTo(k * TS + 1e-9)   # just after the update at k T_s (it latches r_{k-1})
            residual.FixValue(ctx, r)      # the observer's residual of the update at k T_s
        assert flag.Eval(ctx)[0] == expected_flag[k], k
        np.testing.assert_array_equal(gated.Eval(ctx), np.zeros(2) if cut and expected_flag[k] else u)
    latched = ctx.get_discrete_state(0).GetAtIndex(0)
    assert latched == 1.0   # the update at 4 T_s latched the flag raised at 3 T_s (it holds since)


def test_a_glitch_whose_reading_falls_after_the_end_is_warned_about():
    """glitch_t = 1.9985 s in a run to 1.999 s: the reading it falls on (2.0 s) is never taken."""
    import warnings

    from multirate_arm.diagrams.wiring.scenario_builders import _warn_events_after_the_end

    late = load_config("mr_ff_observer", None, ["faults.glitch_t=1.9985", "sim.t_final=1.999"])
    with pytest.warns(UserWarning, match=r"faults.glitch_t = 1.9985 s \(its reading at 2 s\)"):
        _warn_events_after_the_end(late)
    read = load_config("mr_ff_observer", None, ["faults.glitch_t=1.9995"])   # read at t_final = 2 s
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        _warn_events_after_the_end(read)


@pytest.mark.parametrize("scenario, sets, named", [
    ("ff_only", ["faults.stuck_t=0.5"], ['faults.stuck_t = 0.5 s on motor1', 'feedback.kind = "none"']),
    ("open_loop", ["faults.noise_t=0.1", 'faults.reaction="feedforward_only"'],
     ['faults.noise_t = 0.1 s', 'faults.reaction = "feedforward_only"', 'scenario.kind = "open_loop"']),
    # the observer reads other channels: the run is bit for bit the run without the fault
    ("mr_ff_link_encoder", ["faults.stuck_t=0.5"],
     ["faults.stuck_t = 0.5 s on motor1", 'reads the link encoders only (feedback.measurement = "link")']),
    ("mr_ff_observer", ["faults.glitch_t=0.5", 'faults.glitch_channel="link2"'],
     ["faults.glitch_t = 0.5 s on link2", 'reads the motor encoders only (feedback.measurement = "motor")']),
])
def test_sensor_faults_nothing_reads_are_named_in_one_warning(scenario, sets, named):
    """A sensor fault on encoders no observer reads (no feedback, or a channel outside
    feedback.measurement) ran without a word: it only shows in the logged readings and no flag can
    rise. One warning names it; a fault on a read channel, a torque-limit drop (which acts on any
    run) and a glitch read after the end (named by the "never reached" warning alone) get none."""
    import warnings

    from multirate_arm.diagrams.wiring.scenario_builders import validate_run_settings

    with pytest.warns(UserWarning, match="so the fault shows in the logged readings only") as record:
        validate_run_settings(load_config(scenario, None, sets))
    message = next(str(w.message) for w in record if "logged readings only" in str(w.message))
    assert all(n in message for n in named) and "\n" not in message, message
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)
        validate_run_settings(load_config("mr_ff_observer", None, ["faults.stuck_t=0.5"]))
        validate_run_settings(load_config("mr_ff_link_encoder", None, ["faults.stuck_t=0.5",
                                                                       'faults.stuck_channel="link1"']))
        validate_run_settings(load_config("ff_only", None, ["faults.torque_limit_t=0.5"]))
    with warnings.catch_warnings(record=True) as late:
        warnings.simplefilter("always")
        validate_run_settings(load_config("open_loop", None, ["sim.t_final=0.999", "faults.glitch_t=0.9985"]))
    assert [str(w.message) for w in late if "fault" in str(w.message)] == [
        "faults.glitch_t = 0.9985 s (its reading at 1 s) after sim.t_final = 0.999 s: never reached in this run"]


def test_a_stuck_encoder_the_observer_does_not_read_changes_nothing_but_its_column():
    """What the warning above says, measured: with link-encoder feedback a stuck motor encoder
    leaves the arm's motion bit for bit as without it, and no flag rises."""
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _, clean, _ = simulate_config(load_config("mr_ff_link_encoder", None, ["sim.t_final=1.2"]))
        _, stuck, _ = simulate_config(load_config("mr_ff_link_encoder", None, ["sim.t_final=1.2", "faults.stuck_t=0.5"]))
    for column in ("q1", "q2", "phi1", "phi2", "tau1", "tau2"):
        np.testing.assert_array_equal(stuck.columns[column], clean.columns[column])
    assert not np.array_equal(stuck.columns["enc_motor1"], clean.columns["enc_motor1"])
    assert not np.any(stuck.columns["fault_flag"])


def test_a_flag_with_no_fault_configured_is_said_on_the_terminal():
    """A new user's saturated 7-joint run: the flag rose at 0.226 s with no fault configured, and
    only the figures showed it. Now a one-line warning gives its time, the residual and the
    threshold; with no flag, no warning."""
    import warnings

    from multirate_arm.diagrams.outputs.runner import fault_detection

    config = load_config("mr_ff_observer")
    t = np.arange(0, 1.0, 0.002)
    res = 2 * np.pi / (8192 * 161)                     # motor 1's count, link side
    columns = {"t": t, "residual1": np.where(t >= 0.3, 60 * res, 0.0), "residual2": np.zeros_like(t),
               "fault_flag": (t >= 0.3).astype(float)}
    with pytest.warns(RuntimeWarning) as record:
        out = fault_detection(config, columns)
    assert out["fault_flag_time_s"] == pytest.approx(0.3)
    (text,) = [str(w.message) for w in record]
    assert text == ("the fault flag rose at t = 0.3 s with no fault configured: the observer's residual reached "
                    "60 counts (faults.residual_threshold_counts = 50), the arm left what the controllers' model "
                    "predicts")
    columns["fault_flag"] = np.zeros_like(t)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        fault_detection(config, columns)
