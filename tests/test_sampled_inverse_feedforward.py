"""Tests of systems/feedforward/sampled_inverse_feedforward.py: the sampled-and-held inverse input (DESIGN §5, §8)."""

import math

import numpy as np
import pytest
from pydrake.systems.analysis import Simulator

from multirate_arm.systems.errors import UserInputError
from multirate_arm.systems.feedforward.reference import ReferenceGenerator
from multirate_arm.systems.feedforward.sampled_inverse_feedforward import SampledInverseFeedforward
from multirate_arm.systems.feedforward.trajectory import flagship_move

TS, TF = 2e-3, 1.3


@pytest.mark.parametrize("advance", [0.0, 0.5])
def test_events_equal_sampled_inverse_input(model, traj, advance):
    """Event by event: on [k T_s, (k+1) T_s) the torque is u_r((k + a) T_s), the reference x_r(k T_s)."""
    ff = SampledInverseFeedforward(model.A, model.B, TS, traj, TF, advance=advance)
    rg = ReferenceGenerator(model, traj, "exact")
    K = len(ff.u_table)                                 # 1.306 s: rest, the whole move, rest again
    u_ref = rg.inputs((np.arange(K) + advance) * TS)
    x_ref = rg.states(np.arange(K) * TS)
    scale = np.abs(u_ref).max()
    sim = Simulator(ff)
    sim.Initialize()
    ctx = sim.get_context()
    torque, reference, known = (ff.GetOutputPort(p) for p in ("feedforward_torque", "reference_state",
                                                              "known_response"))
    for k in range(K):
        sim.AdvanceTo((k + 0.5) * TS)                   # inside [k T_s, (k+1) T_s)
        # same formula, sample instants k T_s + a T_s vs (k + a) T_s: rounding only
        np.testing.assert_allclose(torque.Eval(ctx), u_ref[k], rtol=0, atol=1e-13 * scale)
        np.testing.assert_array_equal(reference.Eval(ctx), x_ref[k])
    np.testing.assert_array_equal(known.Eval(ctx), np.zeros(8))
    assert scale > 100                                  # peak |u_r| ≈ 115 N m: a real move


def test_beyond_table_holds_last(model, traj):
    ff = SampledInverseFeedforward(model.A, model.B, TS, traj, TF)
    sim = Simulator(ff)
    sim.AdvanceTo(TF + 0.1)
    np.testing.assert_array_equal(ff.GetOutputPort("feedforward_torque").Eval(sim.get_context()), ff.u_table[-1])
    assert np.abs(ff.u_table[-1]).max() < 1e-9                  # at rest after the move


def test_initial_state_and_attributes(model, traj):
    ff = SampledInverseFeedforward(model.A, model.B, TS, traj, TF, advance=0.5)
    ctx = ff.CreateDefaultContext()                             # correct at t = 0 without any event
    np.testing.assert_array_equal(ff.GetOutputPort("feedforward_torque").Eval(ctx), ff.u_table[0])
    np.testing.assert_array_equal(ff.GetOutputPort("reference_state").Eval(ctx), ff.x_r[0])
    assert (ff.T_s, ff.N, ff.T_l, ff.compensation, ff.advance) == (TS, 1, TS, None, 0.5)
    assert math.isnan(ff.cond_Bl)
    assert ff.x_r.shape == (len(ff.times), 8) and ff.u_table.shape == (len(ff.times), 2)
    assert ff.times[-1] >= TF and ff.feedforward_table().shape == (len(ff.times), 1, 2)
    # start mid-run: the initialization event sets sample floor(t0 / T_s)
    sim = Simulator(ff)
    sim.get_mutable_context().SetTime(0.5)
    sim.Initialize()
    np.testing.assert_array_equal(ff.GetOutputPort("feedforward_torque").Eval(sim.get_context()), ff.u_table[250])


def test_validation(model, traj):
    cases = [(dict(T_s=0.0), "T_s"), (dict(advance=1.0), "advance"), (dict(advance=-0.5), "advance"),
             (dict(advance=True), "advance"), (dict(t_final=1.0), "t_final >= 1.1"),
             (dict(reference="approx"), "reference"),
             (dict(trajectory=flagship_move("quintic")), "C\\^3"),       # exact u_r needs y_d ∈ C³
             (dict(reference="seed"), "C\\^4")]                           # seed u_r needs C⁴ (septic is C³)
    for change, pattern in cases:
        args = dict(A_c=model.A, B_c=model.B, T_s=TS, trajectory=traj, t_final=TF)
        args.update(change)
        with pytest.raises(UserInputError, match=pattern) as e:
            SampledInverseFeedforward(**args)
        assert "\n" not in str(e.value)
    ff = SampledInverseFeedforward(model.A, model.B, TS, flagship_move("nonic"), TF, reference="seed")
    assert ff.generator.mode == "seed"
