"""The benchmark's scalar-Python loop: the numpy loop's equations in Python floats."""

import warnings

import numpy as np
import pytest

from multirate_arm.benchmarks.numpy_baseline import SINGLE_DESIGN, NumpyBaseline, ScalarBaseline
from multirate_arm.benchmarks.runs import flagship_config
from multirate_arm.diagrams.wiring.scenario_builders import build_scenario


@pytest.fixture(scope="module")
def loops():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        scenario = build_scenario(flagship_config(1.2, SINGLE_DESIGN + ["plant.gravity=true"]))
    return NumpyBaseline(scenario), ScalarBaseline(scenario)


def test_scalar_derivatives_equal_the_numpy_ones(loops, rng):
    """Per component the same floating-point operations in the same order (math.tanh for np.tanh
    on the same argument), with gravity: equal to the last bit but for tanh's own rounding."""
    numpy_loop, scalar_loop = loops
    for _ in range(50):
        x = np.concatenate([rng.uniform(-1, 1, 4), rng.uniform(-0.05, 0.05, 4)])
        tau, d_motor, d_link = rng.normal(size=2) * 50, rng.normal(size=2), rng.normal(size=2)
        reference = numpy_loop.derivatives(x, tau, d_motor, d_link)
        value = np.array(scalar_loop.scalar_derivatives(tuple(x), tuple(tau), tuple(d_motor), tuple(d_link)))
        assert np.abs(value - reference).max() <= 1e-15 * np.abs(reference).max()


def test_scalar_loop_runs_the_numpy_loops_trajectory(loops):
    """The closed loop with quantized encoders over the move: the same link angles to 1e-12 rad
    (a difference at rounding level could flip a count; it does not here)."""
    numpy_loop, scalar_loop = loops
    a, b = numpy_loop.simulate(3, 1.2), scalar_loop.simulate(3, 1.2)
    assert np.abs(a["x"] - b["x"]).max() <= 1e-12
    assert np.abs(a["x"][-1, 2:4] - a["x"][0, 2:4]).max() > 0.4    # the arm did move
