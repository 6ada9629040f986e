"""sim.* keys reach Drake's integrator through SimulatorConfig / ApplySimulatorConfig."""

import math

import numpy as np

import pytest
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import Integrator

from pydrake.systems.analysis import ExtractSimulatorConfig

from multirate_arm.diagrams.config import load_config
from multirate_arm.diagrams.wiring.simulation import make_simulator, simulator_config


def _diagram():
    builder = DiagramBuilder()
    builder.AddSystem(Integrator(1))
    return builder.Build()


@pytest.mark.parametrize("sets, scheme, fixed, step, accuracy", [
    ([], "runge_kutta3", True, 0.002 / 4, None),                       # defaults: RK3, T_s/4
    (["sim.fixed_step=false", "sim.accuracy=1e-8"], "runge_kutta3", False, 0.0005, 1e-8),
    (['sim.integrator="runge_kutta2"', "sim.max_step=0.0001"], "runge_kutta2", True, 1e-4, None),
    (['sim.integrator="runge_kutta5"', "sim.fixed_step=false", "timing.Ts=0.001"],
     "runge_kutta5", False, 0.00025, 1e-6),
])
def test_sim_keys_configure_the_integrator(sets, scheme, fixed, step, accuracy):
    config = load_config("mr_ff_observer", None, sets)
    sc = simulator_config(config)
    assert sc.max_step_size == pytest.approx(step, rel=1e-15) and sc.use_error_control is not fixed
    simulator = make_simulator(_diagram(), config)
    integrator = simulator.get_integrator()
    # pydrake binds RK2/RK3 as their classes, RK5 as IntegratorBase; ExtractSimulatorConfig reads
    # the scheme back but refuses a fixed-step RK3 (its accuracy is NaN then).
    name = type(integrator).__name__
    if name == "IntegratorBase":
        name = ExtractSimulatorConfig(simulator).integration_scheme
    assert name in (scheme, {"runge_kutta2": "RungeKutta2Integrator", "runge_kutta3": "RungeKutta3Integrator"}.get(scheme))
    assert integrator.get_fixed_step_mode() is fixed
    assert integrator.get_maximum_step_size() == pytest.approx(step, rel=1e-15)
    if accuracy is None:
        assert math.isnan(integrator.get_target_accuracy())
    else:
        assert integrator.get_target_accuracy() == accuracy


# --- logging at sim.log_period = L·T_s: drained in chunks, memory bounded by the log period ---------
from multirate_arm.diagrams.wiring import simulation as _simulation  # noqa: E402
from multirate_arm.diagrams.wiring.scenario_builders import build_scenario  # noqa: E402


def _log(sets, t_final=1.2):
    scenario = build_scenario(load_config("mr_ff_observer", None, [f"sim.t_final={t_final!r}", *sets]))
    try:
        return _simulation.run(scenario).columns
    except _simulation.SimulationDiverged as err:
        return err.result.columns


@pytest.mark.parametrize("extra", [[], ["sim.fixed_step=false", "sim.accuracy=1e-6"]])
def test_a_log_at_a_multiple_of_ts_is_the_full_log_at_that_period_bit_for_bit(monkeypatch, extra):
    # The run advances in chunks and clears Drake's log after each; chunks of 7 samples cross many
    # boundaries, with held rows (taken one sample after their row) split from theirs. Exact
    # equality: the chunk ends are logger event times, where the integrator stops anyway.
    full = _log(["sim.log_period=0.0", *extra])
    held_at_once = []
    drain = _simulation.DecimatedLog.drain

    def counting_drain(self, clear=True):
        held_at_once.append(max(g.sink.FindLog(self._context).num_samples() for g in self._groups))
        drain(self, clear)

    monkeypatch.setattr(_simulation, "LOG_CHUNK_SAMPLES", 7)
    monkeypatch.setattr(_simulation.DecimatedLog, "drain", counting_drain)
    coarse = _log(["sim.log_period=0.01", *extra])          # L = 5 at T_s = 2 ms
    rows = np.arange(0, len(full["t"]), 5)
    assert set(coarse) == set(full) and len(coarse["t"]) == len(rows) == 121
    for name, values in coarse.items():
        np.testing.assert_array_equal(values, full[name][rows], err_msg=name)
    # Drake's log never held more than a chunk (and the first one the sample at t = 0 besides)
    assert len(held_at_once) > 30 and max(held_at_once) <= 7 + 1


def test_a_diverging_run_logged_at_a_multiple_of_ts_keeps_its_rows_up_to_the_stop(monkeypatch):
    monkeypatch.setattr(_simulation, "LOG_CHUNK_SAMPLES", 7)
    bound = ["sim.max_abs_angle=0.3"]              # joint 1's move leaves it at about 0.5 s
    full, coarse = _log(["sim.log_period=0.0", *bound]), _log(["sim.log_period=0.01", *bound])
    rows = np.arange(0, len(full["t"]), 5)
    assert 0.45 < coarse["t"][-1] < 0.55 and len(coarse["t"]) == len(rows)
    for name, values in coarse.items():
        np.testing.assert_array_equal(values, full[name][rows], err_msg=name)


def test_metrics_taken_at_thinned_rows_are_said_so():
    """With sim.log_period = L·T_s (L > 1) the figures come from the logged rows: one warning says a
    maximum between rows is not seen, and metrics.json names the rows' period; at T_s or finer, no
    warning. The figures do differ: the flagship's max |q̂ − q| at 10 ms rows is below the full log's."""
    import warnings

    from multirate_arm.diagrams.outputs.runner import simulate_config

    def run(log_period):
        config = load_config("mr_ff_observer", None, ["sim.t_final=1.2", f"sim.log_period={log_period!r}"])
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            _, _, metrics = simulate_config(config)
        return metrics, [str(w.message) for w in caught if "logged rows" in str(w.message)]

    full, full_warnings = run(0.0)
    fine, fine_warnings = run(0.001)
    thinned, thinned_warnings = run(0.01)
    assert (full["metrics_sample_period_s"], fine["metrics_sample_period_s"]) == (0.002, 0.001)
    assert full_warnings == fine_warnings == []
    assert thinned["metrics_sample_period_s"] == pytest.approx(0.01) and len(thinned_warnings) == 1
    assert "sim.log_period = 0.01 s is 5 samples of T_s = 2 ms" in thinned_warnings[0]
    estimate = [m["joints"]["joint1"]["max_estimation_error_rad"] for m in (full, thinned)]
    assert estimate[1] < estimate[0]


def test_on_a_schedule_the_rows_period_is_the_base_ticks():
    """On a sampling schedule the log runs on the base tick T_b: a 1 ms segment thinned by 2 ms rows
    is said so, the rows' period is T_b's multiple, and rows every T_b give no warning."""
    import warnings

    from multirate_arm.diagrams.outputs.runner import simulate_config

    schedule = "timing.schedule=[[0.0, 0.001, 4], [0.4, 0.002, 4]]"

    def run(log_period):
        config = load_config("mr_ff_observer", None, ["sim.t_final=1.2", schedule, f"sim.log_period={log_period!r}"])
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            _, result, metrics = simulate_config(config)
        said = [str(w.message) for w in caught if "logged rows" in str(w.message)]
        return metrics["metrics_sample_period_s"], float(np.diff(result.columns["t"][:2])[0]), said

    period, rows, said = run(0.0)
    assert period == pytest.approx(0.001) and rows == pytest.approx(0.001) and said == []
    period, rows, said = run(0.002)
    assert period == pytest.approx(0.002) and rows == pytest.approx(0.002)
    assert len(said) == 1 and "is 2 samples of the base tick T_b = 1 ms" in said[0]


def test_a_diverged_run_names_its_rows_period_too():
    from multirate_arm.diagrams.outputs.runner import simulate_config

    config = load_config("mr_ff_observer", None, ["sim.t_final=1.2", "sim.max_abs_angle=0.3", "sim.log_period=0.004"])
    with pytest.warns(RuntimeWarning, match="logged rows"), pytest.raises(_simulation.SimulationDiverged) as err:
        simulate_config(config)
    assert err.value.metrics["incomplete"] and err.value.metrics["metrics_sample_period_s"] == pytest.approx(0.004)


def test_a_run_in_python_builds_and_runs_on_one_blas_thread_and_gives_the_count_back(monkeypatch):
    """simulate_config (the API's and the notebooks' path) runs the build and the run with one thread
    in numpy's and in scipy's OpenBLAS — the designs' calls (mostly scipy's) otherwise leave worker
    threads spinning on the run's core — and restores the caller's counts after the last open
    block; where the user set OPENBLAS_NUM_THREADS it leaves the counts alone, as the command does."""
    import ctypes

    from multirate_arm.diagrams import blas
    from multirate_arm.diagrams.outputs import runner

    packages = [p for p in ("numpy", "scipy") if blas.blas_threads(p) is not None]
    if not packages:
        pytest.skip("no bundled OpenBLAS to ask here")
    monkeypatch.delenv("OPENBLAS_NUM_THREADS", raising=False)
    original = {p: blas.blas_threads(p) for p in packages}

    def put(count):
        for p in packages:
            blas._function("set_threads", p)(ctypes.c_int(count))

    def counts():
        return tuple(blas.blas_threads(p) for p in packages)

    put(2)                                  # a caller's count of 2, whatever the machine's default
    seen = {}
    build, run = runner.build_scenario, runner.run
    monkeypatch.setattr(runner, "build_scenario", lambda c: (seen.setdefault("build", counts()), build(c))[1])
    monkeypatch.setattr(runner, "run", lambda s: (seen.setdefault("run", counts()), run(s))[1])
    try:
        runner.simulate_config(load_config("mr_ff_observer", None, ["sim.t_final=1.2"]))
        one, two = (1,) * len(packages), (2,) * len(packages)
        assert seen == {"build": one, "run": one} and counts() == two
        # a build alone (mra.build, analyze) designs on one thread too: its cached designs are then
        # the command's for a later simulate in the same process
        from multirate_arm.diagrams.wiring import scenario_builders

        tracking = scenario_builders.BUILDERS["tracking"]
        monkeypatch.setitem(scenario_builders.BUILDERS, "tracking",
                            lambda c: (seen.setdefault("alone", counts()), tracking(c))[1])
        build(load_config("mr_ff_observer", None, ["sim.t_final=1.2"]))
        assert seen["alone"] == one and counts() == two
        with blas.one_blas_thread():        # nested blocks: the counts come back when the outer one closes
            with blas.one_blas_thread():
                assert counts() == one
            assert counts() == one
        assert counts() == two
        monkeypatch.setenv("OPENBLAS_NUM_THREADS", "2")
        with blas.one_blas_thread():
            assert counts() == two          # the user's setting holds
    finally:
        for p, count in original.items():
            blas._function("set_threads", p)(ctypes.c_int(count))
