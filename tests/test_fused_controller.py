"""FusedController (DESIGN §7.4): one update per T_s equal to the per-block systems' updates.

Equality is exact (bit for bit), not to a tolerance: the fused update performs the per-block
systems' own floating-point operations in their order, and the closed loop amplifies any
rounding difference through the encoder quantization (a difference of 1e-16 at t = 0.1 s
reaches 1e-5 rad by the end of the move), so only bit-identical updates keep the runs equal.
"""


import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from multirate_arm.diagrams.config import load_config
from multirate_arm.diagrams.wiring.scenario_builders import build_scenario
from multirate_arm.diagrams.wiring.simulation import SimulationDiverged, controller_system, run
from multirate_arm.systems.feedback.fused_controller import measured_port_value


def _run(name, *sets):
    scenario = build_scenario(load_config(name, None, ["sim.t_final=1.2", *sets]))
    try:
        return scenario, run(scenario)
    except SimulationDiverged as err:
        return scenario, err.result


@pytest.mark.parametrize("name, sets", [
    ("mr_ff_observer", []),                                                  # moving + rest design, known table
    ("mr_ff_observer", ["trajectory.amplitude=[1.0, 0.5]", "trajectory.duration=[1.0, 0.6]"]),  # + a partly held design
    ("zpetc_observer", ['feedback.at_rest="same"']),                         # a tabulated baseline, one design
    ("mr_ff_link_encoder", []),
    ("fb_observer", []),                                                     # no feedforward: u_cmd = u_fb
    ("mr_ff_observer", ["faults.stuck_t=0.3", 'faults.reaction="feedforward_only"',
                            "plant.torque_limit=[200.0, 50.0]"]),            # the flag cuts u_fb; saturation
    ("mr_ff_observer", ['feedback.measurement="both"', 'observer.disturbance="both"',
                        'feedback.at_rest="same"', "feedforward.compensation=\"friction\""]),  # known port
])
def test_fused_run_is_bit_identical_to_the_per_block_run(name, sets):
    fused_scenario, fused = _run(name, 'sim.controller="fused"', *sets)
    blocks_scenario, blocks = _run(name, 'sim.controller="systems"', *sets)
    assert fused_scenario.diagram.HasSubsystemNamed("fused_controller")
    assert not blocks_scenario.diagram.HasSubsystemNamed("fused_controller")
    assert list(fused.columns) == list(blocks.columns)
    for column, values in blocks.columns.items():   # bit for bit, the sign of a zero included
        assert fused.columns[column].tobytes() == values.tobytes(), column
    if "trajectory.duration=[1.0, 0.6]" in sets:   # the moving, the rest and a partly held design
        assert len(fused_scenario.diagram.GetSubsystemByName("fused_controller").loop.models) == 3
    if "faults.stuck_t=0.3" in sets:   # the cut did happen in both
        assert fused.columns["fault_flag"][-1] == 1 and np.all(fused.columns["ufb1"][-10:] == 0)


def test_the_passivity_controller_keeps_its_own_system():
    scenario = build_scenario(load_config("passivity_observer", None, ["sim.t_final=1.2"]))
    assert not scenario.diagram.HasSubsystemNamed("fused_controller")
    assert scenario.diagram.HasSubsystemNamed("passivity_controller")


def _update(system, context):
    """The system's periodic update handler on ``context`` (Drake's buffer starts as a copy)."""
    state = system.AllocateDiscreteVariables()
    state.SetFrom(context.get_discrete_state())
    system._update(context, state)
    return state


def test_one_update_equals_the_per_block_updates(rng):
    """From random states and inputs at samples before, at and after a design switch, at k = 0
    (the pure correction) and beyond the tables: the fused update's x̂a, v, r, u_ff, u_fb and
    command equal DisturbanceObserver's and LqrServo's updates and LqrServo's torque on them."""
    # random readings give residuals far over the fault threshold: the latch is opened here (its
    # own equation is test_the_flag_rises_on_this_updates_residual)
    scenario = build_scenario(load_config("mr_ff_observer", None, ["sim.t_final=1.2", 'sim.controller="fused"',
                                                                   "faults.residual_threshold_counts=1e15"]))
    fused = scenario.diagram.GetSubsystemByName("fused_controller")
    loop, s = fused.loop, fused.slices
    observer = controller_system(scenario.diagram, "disturbance_observer")
    servo = controller_system(scenario.diagram, "lqr_servo")
    n, m, Ts = loop.num_states, loop.sizes["u_ff"], loop.period
    switches = np.flatnonzero(loop.switch)
    assert len(switches) == 2   # onto the moving design at the start of the move, back at its end
    for k in [0, 1, 7, *switches, *(switches - 1), *(switches + 1), 300, loop.num_samples + 50]:
        xa, v, r = rng.normal(size=s["xa"].stop), rng.normal(size=2), rng.normal(size=2) * 1e-5
        u, y = rng.normal(size=m) * 10, rng.normal(size=2)
        kc = min(k, loop.num_samples - 1)
        # the per-block systems
        oc = observer.CreateDefaultContext()
        oc.SetTime(k * Ts)
        oc.get_mutable_discrete_state(0).SetFromVector(xa)
        observer.GetInputPort("torque").FixValue(oc, u)
        observer.GetInputPort("measured_angles").FixValue(oc, y)
        o = _update(observer, oc)
        xa_new, r_new = o.get_vector(0).CopyToVector(), o.get_vector(1).CopyToVector()
        sc = servo.CreateDefaultContext()
        sc.SetTime(k * Ts)
        sc.get_mutable_discrete_state(0).SetFromVector(v)
        sc.get_mutable_discrete_state(1).SetFromVector([float(loop.mode[max(kc - 1, 0)])])
        servo.GetInputPort("reference_state").FixValue(sc, loop.X[max(kc - 1, 0)])
        servo.GetInputPort("estimated_state").FixValue(sc, xa[:n])
        servo.GetInputPort("estimated_disturbance").FixValue(sc, xa[n:])
        q = _update(servo, sc)
        v_new = q.get_vector(0).CopyToVector()
        after = servo.CreateDefaultContext()
        after.SetTime(k * Ts)
        after.get_mutable_discrete_state(0).SetFromVector(v_new)
        after.get_mutable_discrete_state(1).SetFromVector(q.get_vector(1).CopyToVector())
        servo.GetInputPort("reference_state").FixValue(after, loop.X[kc])
        servo.GetInputPort("estimated_state").FixValue(after, xa_new[:n])
        servo.GetInputPort("estimated_disturbance").FixValue(after, xa_new[n:])
        u_fb = servo.GetOutputPort("torque").Eval(after)
        # the fused system
        fc = fused.CreateDefaultContext()
        fc.SetTime(k * Ts)
        z = fc.get_discrete_state(0).CopyToVector()
        z[s["xa"]], z[s["v"]], z[s["r"]] = xa, v, r
        fc.get_mutable_discrete_state(0).SetFromVector(z)
        fused.GetInputPort("torque").FixValue(fc, u)
        fused.GetInputPort("measured_angles").FixValue(fc, measured_port_value(fused, y, others=np.nan))
        f = _update(fused, fc)
        z_new, command = f.get_vector(0).CopyToVector(), f.get_vector(1).CopyToVector()
        assert np.array_equal(z_new[s["xa"]], xa_new) and np.array_equal(z_new[s["r"]], r_new), k
        assert np.array_equal(z_new[s["v"]], v_new) and np.array_equal(z_new[s["u_fb"]], u_fb), k
        assert np.array_equal(z_new[s["u_ff"]], loop.U[kc]) and np.array_equal(command, 0.0 + loop.U[kc] + u_fb), k
        assert z_new[s["flag"]][0] == 0.0   # |r| below the threshold


def test_the_flag_rises_on_this_updates_residual():
    """f(k) = f(k−1) or |r(k)| > r̄ with r(k) the residual this update computes (FaultLatch): the
    residual held from the previous update does not count; one just over the threshold cuts this
    sample's feedback (u_cmd = u_ff); a raised flag stays raised."""
    scenario = build_scenario(load_config("mr_ff_observer", None, ["sim.t_final=1.2", 'sim.controller="fused"',
                                                                   'faults.reaction="feedforward_only"']))
    fused = scenario.diagram.GetSubsystemByName("fused_controller")
    s, thresholds = fused.slices, fused.loop.thresholds

    def update(y, r_held=(0.0, 0.0), flag=0.0):
        fc = fused.CreateDefaultContext()
        fc.SetTime(0.3)
        fused.GetInputPort("torque").FixValue(fc, np.zeros(2))
        fused.GetInputPort("measured_angles").FixValue(fc, measured_port_value(fused, y, others=np.nan))
        z = fc.get_discrete_state(0).CopyToVector()
        z[s["r"]], z[s["flag"]] = r_held, flag
        fc.get_mutable_discrete_state(0).SetFromVector(z)
        f = _update(fused, fc)
        return f.get_vector(0).CopyToVector(), f.get_vector(1).CopyToVector()

    z0, _ = update([0.0, 0.0])
    predicted = -z0[s["r"]]                       # C_a x̂a⁻ of this state: r = y − C_a x̂a⁻
    z, command = update(predicted, r_held=10 * thresholds)
    assert z[s["flag"]][0] == 0.0 and np.any(z[s["u_fb"]] != 0)   # only the previous residual was large
    z, command = update(predicted + 1.01 * thresholds * np.array([0.0, 1.0]))
    assert abs(z[s["r"]][1]) > thresholds[1] and abs(z[s["r"]][0]) <= thresholds[0]
    assert z[s["flag"]][0] == 1.0 and np.all(z[s["u_fb"]] == 0)
    assert np.array_equal(command, z[s["u_ff"]])   # the feedforward alone, from this sample on
    z, command = update(predicted, flag=1.0)
    assert z[s["flag"]][0] == 1.0 and np.all(z[s["u_fb"]] == 0)   # latched


@pytest.mark.parametrize("name", ["mr_ff_observer", "sr_ff_observer"])
def test_held_tables_are_what_the_feedforward_releases(name):
    """held_tables(K) equals the feedforward's held outputs at every sample of a simulation of it
    alone (logged after each event), including past the end of its tables."""
    config = load_config(name, None, ["sim.t_final=1.2", 'sim.controller="systems"'])
    scenario = build_scenario(config)
    ff = scenario.controllers["multirate_feedforward" if name.startswith("mr") else "sampled_inverse_feedforward"]
    K = ff._last + 12
    U, X, W = ff.held_tables(K)
    simulator = Simulator(ff)
    context = simulator.get_mutable_context()
    simulator.Initialize()
    Ts = ff.T_s
    for k in list(range(0, 40)) + list(range(K - 30, K)):
        simulator.AdvanceTo((k + 0.5) * Ts)   # the events at k T_s have run
        assert np.array_equal(ff.GetOutputPort("feedforward_torque").Eval(context), U[k]), k
        assert np.array_equal(ff.GetOutputPort("reference_state").Eval(context), X[k]), k
        assert np.array_equal(ff.GetOutputPort("known_response").Eval(context), W[k]), k
