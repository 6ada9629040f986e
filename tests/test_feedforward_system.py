"""The common outputs of every feedforward (systems/feedforward/feedforward_system.py, DESIGN §4, §8)."""

import numpy as np
import pytest

from multirate_arm.systems.feedforward.feedforward_system import FeedforwardSystem
from multirate_arm.systems.feedforward.multirate_feedforward import MultirateFeedforward
from multirate_arm.systems.feedforward.sampled_inverse_feedforward import SampledInverseFeedforward
from multirate_arm.systems.feedforward.zpetc_feedforward import ZpetcFeedforward

TS, TF = 2e-3, 1.3


def _multirate(model, traj):
    return MultirateFeedforward(model.A, model.B, TS, 4, traj, TF)


def _sampled_inverse(model, traj):
    return SampledInverseFeedforward(model.A, model.B, TS, traj, TF)


def _zpetc(model, traj):
    return ZpetcFeedforward(model.A, model.B, TS, traj, TF)


@pytest.mark.parametrize("make", [_multirate, _sampled_inverse, _zpetc])
def test_outputs_are_the_held_discrete_states(model, traj, make):
    """Each output port is a state output port of its held discrete state (no Python callback):
    it shows exactly that state, whatever the time; the ports are the same for every kind."""
    ff = make(model, traj)
    assert isinstance(ff, FeedforwardSystem)
    n, m = model.B.shape
    assert [(ff.get_output_port(i).get_name(), ff.get_output_port(i).size()) for i in range(3)] == \
        [("feedforward_torque", m), ("reference_state", n), ("known_response", n)]
    ctx = ff.CreateDefaultContext()
    for port, group in (("feedforward_torque", ff._g_held), ("reference_state", ff._g_ref),
                        ("known_response", ff._g_known)):
        value = np.arange(1.0, ff.GetOutputPort(port).size() + 1.0)
        ctx.get_mutable_discrete_state(group).SetFromVector(value)
        ctx.SetTime(1e-3)
        np.testing.assert_array_equal(ff.GetOutputPort(port).Eval(ctx), value)


@pytest.mark.parametrize("make", [_sampled_inverse, _zpetc])
def test_baselines_release_no_known_response(model, traj, make):
    """Without model compensation the known response stays zero through the events."""
    from pydrake.systems.analysis import Simulator

    ff = make(model, traj)
    simulator = Simulator(ff)
    for t in (0.0, 0.2, 0.6):
        simulator.AdvanceTo(t)
        ctx = simulator.get_context()
        np.testing.assert_array_equal(ff.GetOutputPort("known_response").Eval(ctx), np.zeros(model.B.shape[0]))
        assert np.any(ff.GetOutputPort("reference_state").Eval(ctx) != 0) or t == 0.0
