"""The single-rate baselines on a sampling schedule (DESIGN §9, §8.1): T_s per segment, N = 1. A
one-segment schedule is the fixed run; across 2 ms → 4 ms → 2 ms switches the closed loop runs
through the CLI and each released torque is the per-period design's, on its own grid (for ZPETC:
its difference equation with the past inputs of that grid, no filter state from the other period)."""

import json
import warnings

import numpy as np
import pytest

import multirate_arm as mra
from multirate_arm.diagrams.cli import main
from multirate_arm.diagrams.config import load_config
from multirate_arm.diagrams.wiring import controllers as ctl
from multirate_arm.systems.scheduling.sampling_schedule import SampleClock, Schedule, single_rate
from multirate_arm.systems.scheduling.scheduled_baselines import ScheduledZpetcFeedforward

SCENARIOS = {"sampled_inverse": "sr_ff_observer", "zpetc": "zpetc_observer"}
#: 2 ms → 4 ms at 0.4 s (during the move, before the disturbance at 0.5 s) → 2 ms at 0.8 s; both
#: switches on the frame grids of N = 4 (8 and 16 ms)
ENTRIES = [[0.0, 0.002, 4], [0.4, 0.004, 4], [0.8, 0.002, 4]]
SWITCHES = [(0.4, 0.004), (0.8, 0.002)]


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@pytest.mark.parametrize("kind", list(SCENARIOS))
def test_one_segment_schedule_equals_the_fixed_run(kind):
    """[[0, 2 ms, 4]] on the base tick 2 ms: the baseline's tables are the fixed ones (same floats,
    t_k = k·T_s), the observer and servo the fixed designs, so the closed loop on the full plant
    (friction, disturbance step) logs the same numbers bit for bit (against the fixed run's fused
    update, bit-identical to the per-block systems a schedule runs; the default affine update
    equals them to rounding only)."""
    fixed = mra.simulate(SCENARIOS[kind], **{"sim.controller": "fused"})
    sched = mra.simulate(SCENARIOS[kind], **{"timing.schedule": [[0.0, 2e-3, 4]]})
    assert fixed.columns == sched.columns
    for c in fixed.columns:
        assert np.array_equal(np.asarray(sched[c]), np.asarray(fixed[c])), c
    assert np.max(np.abs(fixed["ufb1"])) > 1.0 and np.max(np.abs(fixed["uff1"])) > 1.0   # both act
    assert sched.metrics["controller_updates"] == fixed.metrics["controller_updates"]
    assert sched.metrics["N"] == fixed.metrics["N"] == 1


def _log(path):
    data = np.genfromtxt(path, delimiter=",", names=True)
    return {name: data[name] for name in data.dtype.names}


def _rows(t, times):
    rows = np.array([int(np.argmin(np.abs(t - s))) for s in times])
    assert np.max(np.abs(t[rows] - times)) < 1e-9
    return rows


def _refuse_constant(name):
    raise ValueError(f"{name} is not JSON")


@pytest.mark.filterwarnings("ignore::RuntimeWarning")
@pytest.mark.parametrize("kind", list(SCENARIOS))
def test_switching_schedule_through_the_cli(tmp_path, kind):
    """2 ms → 4 ms → 2 ms, closed loop on the full plant, through ``multirate-arm simulate``: at the
    first samples after each switch (and at the base ticks between them, where it is held) the
    logged u_ff is the fixed baseline's table at the new T_s read at t_k / T_s (the per-period
    design), to the log's 17 digits; the sampled inverse with the half-sample advance, so its
    u_r(t_k + Δ_k/2) uses the new Δ_k; the update counts are N = 1 per sample."""
    out = tmp_path / "run"
    sets = [f"timing.schedule={ENTRIES!r}"] + (["feedforward.advance=0.5"] if kind == "sampled_inverse" else [])
    args = ["simulate", SCENARIOS[kind], "--out", str(out)]
    for item in sets:
        args += ["--set", item]
    assert main(args) == 0
    log = _log(out / "log.csv")
    # strict JSON: a single-rate baseline has no lifted model, and its cond_Bl is null, not NaN
    # (Python's NaN token, which JavaScript's and other strict parsers refuse)
    metrics = json.loads((out / "metrics.json").read_text(), parse_constant=_refuse_constant)
    assert metrics["schedule"] == ENTRIES and metrics["N"] == 1 and "incomplete" not in metrics
    assert metrics["cond_Bl"] is None
    config = load_config(SCENARIOS[kind], sets=sets[1:])
    samples = SampleClock(Schedule.from_entries(ENTRIES)).count(config.sim.t_final)
    assert metrics["controller_updates"] == 4 * samples      # ff "frame" + release, observer, servo
    model = ctl.controller_model(config)
    trajectory = ctl.make_trajectory(config)
    t = log["t"]
    for ts, Ts in SWITCHES:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            per_period = ctl.make_baseline_feedforward(config.replace("timing", Ts=Ts), model, trajectory)
        k = np.round(ts / Ts).astype(int) + np.arange(4)          # the switch and the next 3 samples
        expected = per_period.u_table[k]
        assert np.abs(expected).max() > 1.0                        # the move is on: not a zero check
        for offset in (0.0, 0.002) if Ts == 0.004 else (0.0,):     # held between the 4 ms samples
            rows = _rows(t, k * Ts + offset)
            got = np.column_stack([log["uff1"][rows], log["uff2"][rows]])
            np.testing.assert_allclose(got, expected, rtol=1e-15, atol=1e-12)
        # the last sample before the switch is the old period's design
        old = 0.002 if Ts == 0.004 else 0.004
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            before = ctl.make_baseline_feedforward(config.replace("timing", Ts=old), model, trajectory)
        row = _rows(t, [ts - old])
        np.testing.assert_allclose([log["uff1"][row][0], log["uff2"][row][0]],
                                   before.u_table[int(round(ts / old)) - 1], rtol=1e-15, atol=1e-12)
    assert np.max(np.abs(log["ufb1"])) > 1.0                       # the feedback acts
    # max_error_frames_rad at the rows' own frame instants (N = 4: every 8 / 16 ms), as a multirate run
    sch = Schedule.from_entries(ENTRIES)
    frames = sch.frame_instants(config.sim.t_final + 1e-9) * sch.base_tick
    rows = _rows(t, frames)
    assert len(rows) < len(SampleClock(sch).ticks(np.arange(samples)))
    for j in (1, 2):
        e = np.abs(log[f"q{j}_ref"] - log[f"q{j}"])
        assert metrics["joints"][f"joint{j}"]["max_error_frames_rad"] == pytest.approx(np.max(e[rows]), rel=1e-12)


def test_zpetc_update_after_a_switch_is_its_difference_equation(model, traj):
    """After 2 ms → 4 ms, u(k) of the scheduled ZPETC satisfies the 4 ms design's equation
    B^a(q⁻¹) u(j) = A'(q⁻¹) B^u*(q⁻¹)/B^u(1)² (1 − q⁻¹)^r y_d(j + d + s) on the 4 ms grid j = t_k/T_s,
    with the 4 ms design's past inputs (not the 2 ms samples just released): no filter state crosses
    the switch. Residual relative to the size of the B^a terms: rounding only (measured 3e-13;
    bound 1e-9); with the 2 ms samples as the past inputs it would be about 4e-4 (checked: the test
    tells the two apart)."""
    schedule = Schedule.from_entries([[0.0, 0.002, 4], [0.4, 0.004, 4]])
    ff = ScheduledZpetcFeedforward(model.A, model.B, schedule, traj, 1.5)
    p = int(round(0.004 / schedule.base_tick))
    k_switch = int(np.flatnonzero(ff.ticks == int(round(0.4 / schedule.base_tick)))[0])
    assert ff.periods[k_switch] == p and ff.periods[k_switch - 1] == p // 2
    for k in k_switch + np.arange(3):
        j = int(ff.ticks[k] // p)
        for i, dz in enumerate(ff.designs[p]):
            table = ff.tables[p][:, i]
            assert table[j] == ff.u_table[k, i]
            y = traj.evaluate(np.arange(j + dz.preview - len(dz.num) - dz.integrators, j + dz.preview + 1) * 0.004,
                              0)[0][:, i]
            dy = np.diff(y, n=dz.integrators)[::-1]                  # (1 − q⁻¹)^r y_d(j + p − i), i = 0, 1, …
            lhs = sum(dz.den[a] * table[j - a] for a in range(len(dz.den)))
            rhs = sum(dz.num[a] * dy[a] for a in range(len(dz.num)))
            scale = max(np.abs(dz.den).max() * np.abs(table[j - len(dz.den) + 1:j + 1]).max(), abs(rhs))
            assert scale > 0 and abs(lhs - rhs) <= 1e-9 * scale
            if k == k_switch:          # the released samples before the switch are 2 ms ones
                mixed = sum(dz.den[a] * ff.u_table[k - a, i] for a in range(len(dz.den)))
                assert abs(mixed - rhs) > 1e-5 * scale


def test_single_rate_keeps_the_sample_instants():
    schedule = Schedule.from_entries(ENTRIES)
    a, b = SampleClock(schedule), SampleClock(single_rate(schedule))
    k = np.arange(a.count(1.2))
    np.testing.assert_array_equal(a.ticks(k), b.ticks(k))
    assert [s.N for s in single_rate(schedule).segments] == [1, 1, 1]


def test_release_only_at_sample_instants_and_start_at_any_time(model, traj):
    """The periodic event at the base tick (2 ms) acts at the t_k only (every 4 ms after 0.4 s); an
    initialization at t0 between samples holds the sample at or before t0."""
    from multirate_arm.systems.scheduling.scheduled_baselines import ScheduledSampledInverseFeedforward

    ff = ScheduledSampledInverseFeedforward(model.A, model.B, Schedule.from_entries(ENTRIES), traj, 1.5, advance=0.5)
    k = int(np.flatnonzero(ff.ticks == 202)[0])             # t_k = 0.404 s, in the 4 ms segment
    for t, acts in ((0.404, True), (0.406, False)):
        ctx = ff.CreateDefaultContext()
        ctx.SetTime(t)
        new = ff.EvalUniquePeriodicDiscreteUpdate(ctx)           # from the default state (sample 0)
        expected = ff.u_table[k] if acts else ff.u_table[0]
        np.testing.assert_array_equal(new.get_vector(0).value(), expected)
    assert np.abs(ff.u_table[k] - ff.u_table[0]).max() > 1.0    # the two cases differ
    from pydrake.systems.analysis import Simulator

    sim = Simulator(ff)
    sim.get_mutable_context().SetTime(0.406)
    sim.Initialize()
    np.testing.assert_array_equal(ff.GetOutputPort("feedforward_torque").Eval(sim.get_context()), ff.u_table[k])
    np.testing.assert_array_equal(ff.GetOutputPort("reference_state").Eval(sim.get_context()), ff.x_r[k])
