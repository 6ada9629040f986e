"""AffineFusedController (DESIGN §7.4): the fused update as one affine map per sample.

The map W_j(k) [x̂a; v; u(k−1); y(k)] + c(k) is the fused update's equations with every product
expanded, so the two agree to rounding (relative 1e-13 here: a dozen products of matrices of
norm ≤ 1e3), not bit for bit. Whole runs then differ by what the encoders' quantization makes of
a rounding difference: a few counts (the fused tests' note), which is what the run test bounds.
"""

import numpy as np
import pytest

from multirate_arm.diagrams.config import load_config
from multirate_arm.diagrams.wiring.scenario_builders import build_scenario
from multirate_arm.diagrams.wiring.simulation import run
from multirate_arm.systems.feedback.fused_controller import AffineFusedController, FusedController, measured_port_value

LINK_COUNT = 2 * np.pi / 1382400


def _pair(name, *sets):
    systems = []
    for kind in ("fused", "affine"):
        config = load_config(name, None, ["sim.t_final=1.2", f'sim.controller="{kind}"', *sets])
        systems.append(build_scenario(config).diagram.GetSubsystemByName("fused_controller"))
    return systems


def _update(system, z, u, y, t):
    context = system.CreateDefaultContext()
    context.SetTime(t)
    context.get_mutable_discrete_state(0).SetFromVector(z)
    system.GetInputPort("torque").FixValue(context, u)
    system.GetInputPort("measured_angles").FixValue(context, measured_port_value(system, y, others=np.nan))
    state = system.AllocateDiscreteVariables()
    state.SetFrom(context.get_discrete_state())
    system._update(context, state)
    return state.get_vector(0).CopyToVector(), state.get_vector(1).CopyToVector()


@pytest.mark.parametrize("name, sets", [
    ("mr_ff_observer", []),                                                  # moving + rest designs, switches
    ("mr_ff_observer", ["trajectory.amplitude=[1.0, 0.5]", "trajectory.duration=[1.0, 0.6]"]),  # + partly held
    ("fb_observer", []),                                                     # no feedforward
    ("zpetc_observer", ['feedback.at_rest="same"']),
    ("mr_ff_observer", ['feedback.measurement="both"', 'observer.disturbance="both"',
                        'feedback.at_rest="same"', 'feedforward.compensation="friction"']),  # known increments
])
def test_affine_update_equals_the_fused_update(name, sets, rng):
    """From random states and inputs at k = 0 (pure correction), inside the move, at, before and
    after each design switch and beyond the tables: every part of the new state and the command."""
    fused, affine = _pair(name, *sets)
    assert type(fused) is FusedController and type(affine) is AffineFusedController
    loop, s = fused.loop, fused.slices
    switches = np.flatnonzero(loop.switch)
    for k in [0, 1, 7, 300, loop.num_samples + 50, *switches, *(switches - 1), *(switches + 1)]:
        z = np.zeros(s["u_cmd"].start)
        z[s["xa"]] = rng.normal(size=s["xa"].stop)
        z[s["v"]] = rng.normal(size=s["v"].stop - s["v"].start)
        u, y = rng.normal(size=loop.sizes["u_ff"]) * 10, rng.normal(size=loop.sizes["r"])
        zf, cf = _update(fused, z, u, y, k * loop.period)
        za, ca = _update(affine, z, u, y, k * loop.period)
        scale = max(1.0, np.abs(zf).max(), np.abs(cf).max())
        assert np.abs(za - zf).max() <= 1e-13 * scale, k
        assert np.abs(ca - cf).max() <= 1e-13 * scale, k


def test_affine_latch_and_cut_equal_the_fused_ones():
    """f(k) = 1 once this update's residual |r(k)| exceeds the threshold; with the cut u_fb = 0 and
    u_cmd = u_ff, as in the fused update."""
    fused, affine = _pair("mr_ff_observer", 'faults.reaction="feedforward_only"')
    s, thresholds = fused.slices, fused.loop.thresholds
    z = fused.CreateDefaultContext().get_discrete_state(0).CopyToVector()
    predicted = -_update(fused, z, np.zeros(2), np.zeros(2), 0.3)[0][s["r"]]   # C_a x̂a⁻
    y = predicted + 1.01 * thresholds * np.array([0.0, 1.0])
    zf, cf = _update(fused, z, np.zeros(2), y, 0.3)
    za, ca = _update(affine, z, np.zeros(2), y, 0.3)
    assert za[s["flag"]][0] == zf[s["flag"]][0] == 1.0
    assert np.all(za[s["u_fb"]] == 0) and np.array_equal(ca, za[s["u_ff"]])
    assert np.allclose(za, zf, rtol=0, atol=1e-12) and np.allclose(ca, cf, rtol=0, atol=1e-12)
    z[s["r"]] = 10 * thresholds                    # a large residual held from the previous update
    assert _update(affine, z, np.zeros(2), predicted, 0.3)[0][s["flag"]][0] == 0.0


def test_affine_run_tracks_the_fused_run():
    """The flagship, 1.2 s: the true link angles of the two runs stay within 10 link-encoder
    counts of each other (rounding differences are amplified only up to count flips of the
    quantized encoders; the at-rest criterion's band)."""
    runs = {}
    for kind in ("fused", "affine"):
        runs[kind] = run(build_scenario(load_config("mr_ff_observer", None,
                                                    ["sim.t_final=1.2", f'sim.controller="{kind}"']))).columns
    for q in ("q1", "q2"):
        assert np.abs(runs["affine"][q] - runs["fused"][q]).max() <= 10 * LINK_COUNT, q
