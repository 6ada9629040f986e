"""Encoders are quantized to their resolution and sampled at T_s (DESIGN §2)."""

import numpy as np
from pydrake.systems.analysis import Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput, TrajectorySource
from pydrake.trajectories import PiecewisePolynomial

from multirate_arm.systems.plant.encoders import QuantizedEncoders, encoder_resolution
from multirate_arm.systems.plant.parameters import ArmParameters


def test_resolutions_match_design():
    res = encoder_resolution(ArmParameters(), 8192, 1382400)
    np.testing.assert_allclose(res[:2], 2 * np.pi / (8192 * np.array([161, 121])), rtol=1e-15)
    np.testing.assert_allclose(res[2:], 2 * np.pi / 1382400, rtol=1e-15)
    assert abs(res[0] - 4.76e-6) < 0.01e-6 and abs(res[2] - 4.545e-6) < 0.001e-6


def test_readings_are_quantized_samples_held_between_samples():
    params, Ts = ArmParameters(), 0.002
    # A smooth ramp-and-wiggle input for all 8 link-side states.
    times = np.linspace(0, 0.1, 201)
    values = np.vstack([0.3 * np.sin(7 * times + k) + 0.1 * times for k in range(8)])
    builder = DiagramBuilder()
    source = builder.AddSystem(TrajectorySource(PiecewisePolynomial.CubicShapePreserving(times, values)))
    enc = builder.AddSystem(QuantizedEncoders(params, 8192, 1382400, Ts))
    builder.Connect(source.get_output_port(), enc.GetInputPort("link_side_state"))
    fine = 0.0005
    log_m = LogVectorOutput(enc.GetOutputPort("held_motor_angles"), builder, fine)
    log_l = LogVectorOutput(enc.GetOutputPort("held_link_angles"), builder, fine)
    diagram = builder.Build()
    sim = Simulator(diagram)
    sim.AdvanceTo(0.1)
    t = log_m.FindLog(sim.get_context()).sample_times()
    held = np.vstack([log_m.FindLog(sim.get_context()).data(), log_l.FindLog(sim.get_context()).data()])
    res = enc.resolution
    ticks = held / res[:, None]
    # Exact multiples of the resolution (to rounding of the division, 1e-6 tick).
    np.testing.assert_allclose(ticks, np.round(ticks), atol=1e-6)
    traj = PiecewisePolynomial.CubicShapePreserving(times, values)
    assert np.all(held[:, 0] == 0)  # before the first sample at t = 0: the hold's initial value
    for k, tk in enumerate(t[1:], start=1):
        # Drake's logger sees the value held before the events at tk: the last sample strictly before tk.
        last = np.floor(tk / Ts - 1e-9) * Ts
        true = traj.value(max(last, 0.0)).ravel()[:4]
        expected = np.floor(true / res) * res
        np.testing.assert_allclose(held[:, k], expected, atol=1e-15, err_msg=f"t={tk}")


def test_too_many_ticks_per_revolution_is_a_one_line_error():
    """13,338,408 pulses/rev × n = 161 exceeds RotaryEncoders' 32-bit tick count (found by the
    property test): a one-line error naming the key, not a pybind TypeError."""
    import pytest

    from multirate_arm.systems.errors import UserInputError
    from multirate_arm.systems.plant.encoders import MAX_TICKS, encoder_ticks
    from multirate_arm.systems.plant.parameters import ArmParameters

    with pytest.raises(UserInputError, match=r"sensors.motor_ppr · plant.n\[0\] = 2147483688 ticks") as err:
        encoder_ticks(ArmParameters(), 13338408, 1382400)
    assert "\n" not in str(err.value)
    with pytest.raises(UserInputError, match="sensors.link_ppr"):
        encoder_ticks(ArmParameters(), 8192, MAX_TICKS + 1)
    assert encoder_ticks(ArmParameters(), 8192, MAX_TICKS)[-1] == MAX_TICKS


def test_readings_logged_without_a_sampler_are_the_held_readings():
    """With the logger at T_s the arm diagram has no sample-and-hold: the log's enc_* columns are
    the readings recorded at kT_s (arm_diagram.log_encoder_readings). They must equal, bit for
    bit, what a sampler holds from kT_s: a ZeroOrderHold at T_s added to the flagship's diagram
    on the same readings, logged as held, against the enc_* columns of the same run."""
    import warnings

    from pydrake.systems.primitives import VectorLogSink, ZeroOrderHold

    from multirate_arm.diagrams.config import load_config
    from multirate_arm.diagrams.wiring.scenario_builders import BUILDERS, validate_run_settings
    from multirate_arm.diagrams.wiring.simulation import run

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        config = load_config("mr_ff_observer", None, ["sim.t_final=1.2"])
        validate_run_settings(config)
        scenario = BUILDERS[config.scenario.kind](config)
        hold = scenario.builder.AddSystem(ZeroOrderHold(config.timing.Ts, 4))
        scenario.builder.Connect(scenario.arm.encoders.GetOutputPort("readings"), hold.get_input_port())
        scenario.log(hold.get_output_port(), ["m1", "m2", "l1", "l2"], held=True)
        scenario.build()
        systems = scenario.diagram.GetSystems()
        assert [s for s in systems if isinstance(s, ZeroOrderHold)] == [hold]   # the arm has none of its own
        assert len([s for s in systems if isinstance(s, VectorLogSink)]) == 1
        log = run(scenario).columns
    for ours, held in (("enc_motor1", "m1"), ("enc_motor2", "m2"), ("enc_link1", "l1"), ("enc_link2", "l2")):
        assert len(np.unique(log[ours])) > 100                   # the readings move with the arm
        np.testing.assert_array_equal(log[ours], log[held], err_msg=ours)


def test_the_flagship_diagram_is_flat():
    """DESIGN §7.4: Drake updates every system's context at every integrator step (about 0.3 µs
    a system, 0.5 µs more for a sub-diagram), so the scenario adds the arm's systems flat: no
    sub-diagram, one logger, no demultiplexer or sample-and-hold that only the log would read."""
    import warnings

    from pydrake.systems.framework import Diagram
    from pydrake.systems.primitives import Demultiplexer, VectorLogSink, ZeroOrderHold

    from multirate_arm.diagrams.config import load_config
    from multirate_arm.diagrams.wiring.scenario_builders import build_scenario

    for scenario in ("mr_ff_observer", "open_loop"):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            systems = build_scenario(load_config(scenario, None, ["sim.t_final=1.2"])).diagram.GetSystems()
        names = [s.get_name() for s in systems]
        assert not [s for s in systems if isinstance(s, Diagram)], names
        assert len([s for s in systems if isinstance(s, VectorLogSink)]) == 1, names
        assert not [s for s in systems if isinstance(s, ZeroOrderHold)], names
        # the flagship's fused controller takes the readings whole and picks its channels itself;
        # open_loop reads none: no split anywhere
        assert not [s for s in systems if isinstance(s, Demultiplexer)], names
    # the per-block controllers' observer reads the motor channels: one split
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        systems = build_scenario(load_config("mr_ff_observer", None, ["sim.t_final=1.2", 'sim.controller="systems"'])
                                 ).diagram.GetSystems()
    assert len([s for s in systems if isinstance(s, Demultiplexer)]) == 1


def test_encoder_ports_of_a_built_diagram_are_named_or_refused_clearly():
    """The halves of the readings exist only where something read them (DESIGN §7.4); asking a
    built diagram for one that was not made, or for a port that never exists, names what is there."""
    import warnings

    import pytest

    import multirate_arm as mra

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        open_loop = mra.build("open_loop").scenario.arm.encoders
        flagship = mra.build("mr_ff_observer", **{"sim.controller": "systems"}).scenario.arm.encoders
    assert open_loop.GetOutputPort("readings").size() == 4
    assert flagship.GetOutputPort("motor_angles").size() == 2        # the per-block observer reads it
    with pytest.raises(KeyError, match="nothing read it, so the readings were not split; use 'readings'"):
        open_loop.GetOutputPort("motor_angles")
    with pytest.raises(KeyError, match="no output port 'held_motor_angles'; they have: readings, held_readings"):
        flagship.GetOutputPort("held_motor_angles")
