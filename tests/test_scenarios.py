"""Scenario-level acceptance: perfect tracking (§4) and the configuration's bad inputs."""

import numpy as np
import pytest

from multirate_arm.diagrams.cli import main
from multirate_arm.diagrams.config import load_config
from multirate_arm.diagrams.outputs.runner import simulate_config


def run(scenario, *sets):
    config = load_config(scenario, None, list(sets))
    return simulate_config(config)


@pytest.fixture(scope="module")
def ptc_exact():
    return run("ptc_linear")


def test_ptc_linear_perfect_tracking(ptc_exact):
    _, result, metrics = ptc_exact
    # The log is at T_s/4, so the maximum covers the error between frames.
    assert np.allclose(np.diff(result.columns["t"]), 0.0005)
    for joint in metrics["joints"].values():
        # At frame instants the state equals x_r up to the integrator's error (RK3 at 1e-6
        # accuracy on a linear plant): far below 1e-9 rad.
        assert joint["max_error_frames_rad"] < 1e-9
        # Between frames the piecewise-constant sub-inputs leave a tiny ripple: < 1e-6 rad.
        assert joint["max_error_rad"] < 1e-6
    assert metrics["N"] == 4 and metrics["frame_period_s"] == 0.008
    assert 1.7e6 < metrics["cond_Bl"] < 1.9e6


def test_seed_reference_is_much_worse(ptc_exact):
    _, _, exact = ptc_exact
    _, _, seed = run("ptc_linear", 'feedforward.reference="seed"')
    for j in ("joint1", "joint2"):
        # DESIGN §5: the seed's approximation leaves millimetre-scale errors (here 2.7e-3 and
        # 5.5e-3 rad), at least 1e6 times the exact reference's.
        assert seed["joints"][j]["max_error_rad"] > 1e-3
        assert seed["joints"][j]["max_error_rad"] > 1e6 * exact["joints"][j]["max_error_rad"]


def test_method_1_and_2_track_alike(ptc_exact):
    _, _, m1 = run("ptc_linear", "feedforward.method=1")
    for j in ("joint1", "joint2"):
        assert m1["joints"][j]["max_error_frames_rad"] < 1e-9


def test_log_has_reference_and_feedforward_columns(ptc_exact):
    _, result, _ = ptc_exact
    for name in ("q1_ref", "q2_ref", "uff1", "uff2"):
        assert name in result.columns
    # q_ref is the trajectory itself, and the applied torque is the feedforward on this plant.
    np.testing.assert_array_equal(result.columns["tau1"], result.columns["uff1"])


def test_feedforward_only_on_full_plant_with_model_compensation():
    """ff_only without the disturbance: the compensated feedforward alone tracks the nonlinear
    plant with friction to ~1e-7 rad; without compensation friction costs tenths of a rad."""
    _, _, full = run("ff_only", "disturbance.torque=[0.0, 0.0]", "sim.t_final=1.2")
    _, _, none = run("ff_only", "disturbance.torque=[0.0, 0.0]", "sim.t_final=1.2",
                     'feedforward.compensation="none"')
    for j in ("joint1", "joint2"):
        assert full["joints"][j]["max_error_rad"] < 1e-6
        assert none["joints"][j]["max_error_rad"] > 0.1


def assert_rejected(scenario, sets, needle, capsys, tmp_path):
    """simulate with these --set lines: exit 2, one line naming the problem, nothing written."""
    args = ["simulate", scenario, "--out", str(tmp_path / "o")]
    for s in sets:
        args += ["--set", s]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err, err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("sets,needle", [
    (["timing.N=3"], "timing.N = 3: the multirate design needs N = n/m = 4"),
    (["timing.Ts=1e-5"], "T_s"),
    (['trajectory.profile="quintic"', 'feedforward.reference="seed"'], "needs a C^3 trajectory"),
    (["sim.t_final=1.0"], "the trajectory ends at 1.1 s, after sim.t_final = 1 s"),
    (["trajectory.t_start=[-0.1, 0.1]"], "must start at t >= 0"),
    (["trajectory.duration=[0.0, 1.0]"], "trajectory.duration"),
    (['feedforward.kind="multi"'], "feedforward.kind = 'multi'; allowed: multirate, sampled_inverse, zpetc, none"),
    (['feedforward.compensation="most"'], "feedforward.compensation = 'most'; allowed"),
    (["feedforward.method=3"], "feedforward.method = 3; allowed: 1, 2"),
])
def test_feedforward_bad_input(sets, needle, capsys, tmp_path):
    assert_rejected("ff_only", sets, needle, capsys, tmp_path)


@pytest.mark.parametrize("sets,needle", [
    (['observer.gain="poles"', "observer.poles=[0.5, 0.5, 0.5, 0.6, 0.6, 0.7, 0.7, 0.8, 0.8, 0.9]"], "repeat"),
    (['observer.gain="poles"', "observer.poles=[1.2, 0.5, 0.55, 0.6, 0.65, 0.7, 0.75, 0.8, 0.85, 0.9]"], "every discrete pole needs |p| < 1"),
    (['observer.gain="poles"', "observer.poles=[0.5, 0.6]"], "10"),
    (["observer.poles=[0.5, 0.55, 0.6, 0.65, 0.7, 0.75, 0.8, 0.85, 0.9, 0.95]"], 'set observer.gain = "poles"'),
    (["feedback.Q=[1.0, 2.0]"], "Q"),
    (["feedback.Q=[-1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0]"], "Q"),
    (["feedback.R=[0.0, 1.0]"], "R"),
    (['feedback.kind="pid"'], "feedback.kind = 'pid'; allowed: lqr, passivity, none"),
    (['feedback.measurement="eyes"'], "feedback.measurement = 'eyes'; allowed: motor, link, both"),
    (['feedback.kind="passivity"', "feedback.KD=[-1.0, 1.0]"], "feedback.KD = [-1.0, 1.0]: every value must be > 0"),
    (['feedback.kind="passivity"', "feedback.Lambda=[1.0, 2.0, 3.0]"], "feedback.Lambda has 3 values; it needs 2"),
    (['feedback.kind="passivity"', 'feedback.passivity_rates="joint"'],
     "feedback.passivity_rates = 'joint'; allowed: motor, link"),
])
def test_feedback_bad_input(sets, needle, capsys, tmp_path):
    assert_rejected("mr_ff_observer", sets, needle, capsys, tmp_path)


@pytest.mark.parametrize("sets,needle", [
    (["faults.seed=-1", "faults.noise_t=0.1"], "faults.seed = -1: must be an integer >= 0"),   # was numpy's traceback
    (["faults.seed=0.5"], "faults.seed = 0.5: must be a whole number"),
])
def test_faults_bad_input(sets, needle, capsys, tmp_path):
    assert_rejected("mr_ff_observer", sets, needle, capsys, tmp_path)


@pytest.mark.parametrize("sets,needle", [
    (["plant.l1=1.3407807929942597e+154"], "not finite numbers (a value far out of range)"),  # l1² overflows
    (["plant.Mr1=0.5"], "plant: Mr1 = 0.5 is below m2·l1² + m1·lc1²"),
])
def test_table1_geometry_bad_input(sets, needle, capsys, tmp_path):
    """Table 1's inertial parameters that imply no physical arm: one line, exit 2 (the first case a
    property test found as an OverflowError traceback)."""
    assert_rejected("mr_ff_observer", sets, needle, capsys, tmp_path)
