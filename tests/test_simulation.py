"""sim.* keys reach Drake's integrator through SimulatorConfig / ApplySimulatorConfig."""

import math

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
