"""Building a scenario's diagram, running it with Drake's Simulator, and reading its logs."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.analysis import ApplySimulatorConfig, Simulator, SimulatorConfig
from pydrake.systems.framework import DiagramBuilder, EventStatus
from pydrake.systems.primitives import LogVectorOutput

from multirate_arm.systems.errors import UserInputError
from .schema import ScenarioConfig



@dataclass
class LogGroup:
    """A VectorLogSink and the log.csv column names of its signal.

    ``held`` marks a piecewise-constant signal of the discrete controllers: Drake's logger
    records at t the value held *before* the events at t, the log shows the value held on
    [t, t + T_s) (what the plant receives from t on), see ``collect_log``.
    """

    sink: object
    columns: list[str]
    held: bool


@dataclass
class Scenario:
    """A wired diagram ready to simulate, with its loggers and design facts."""

    config: ScenarioConfig
    builder: DiagramBuilder
    arm: object = None
    log_groups: list[LogGroup] = field(default_factory=list)
    facts: dict = field(default_factory=dict)   # design figures for metrics.json (N, cond_Bl, ...)
    initial_state: callable = None              # f(diagram, context) setting the initial state
    reference: object = None                    # trajectory y_d(t) for metrics, or None
    diagram: object = None

    def log(self, port, columns: list[str], held: bool) -> None:
        period = internal_log_period(self.config)
        sink = LogVectorOutput(port, self.builder, period)
        stem = columns[0].rstrip("0123456789")
        sink.set_name("log_" + {"phi": "state", "phi1_hat": "estimated_state", "d1_hat": "estimated_disturbance"}.get(stem, stem.rstrip("_")))
        self.log_groups.append(LogGroup(sink, columns, held))

    def build(self):
        self.diagram = self.builder.Build()
        self.diagram.set_name(self.config.scenario.name or self.config.scenario.kind or "scenario")
        return self.diagram


def internal_log_period(config: ScenarioConfig) -> float:
    """The loggers' period: sim.log_period if it divides T_s, else T_s (decimated later)."""
    Ts = config.timing.Ts
    p = config.sim.log_period
    if p == 0:
        return Ts
    if not (isinstance(p, (int, float)) and p > 0 and math.isfinite(p)):
        raise UserInputError(f"sim.log_period = {p!r}: must be 0 (meaning T_s) or a positive number")
    ratio = Ts / p
    if ratio >= 1 and abs(ratio - round(ratio)) < 1e-9:
        return Ts / round(ratio)
    if ratio < 1 and abs(1 / ratio - round(1 / ratio)) < 1e-9:
        return Ts
    raise UserInputError(f"sim.log_period = {p}: must be T_s/L or L·T_s for a whole number L (T_s = {Ts})")


def log_decimation(config: ScenarioConfig) -> int:
    Ts = config.timing.Ts
    p = config.sim.log_period
    return 1 if p == 0 or p <= Ts else int(round(p / Ts))


def integrator_step(config: ScenarioConfig) -> float:
    """sim.max_step, or T_s/4 when it is 0."""
    step = config.sim.max_step
    if step == 0:
        Ts = config.timing.Ts
        return Ts / 4
    if not (isinstance(step, (int, float)) and step > 0 and math.isfinite(step)):
        raise UserInputError(f"sim.max_step = {step!r}: must be 0 (meaning T_s/4) or a positive number [s]")
    return float(step)


def simulator_config(config: ScenarioConfig) -> SimulatorConfig:
    """The sim.* integrator keys as Drake's ``SimulatorConfig`` (applied by ``ApplySimulatorConfig``).

    sim.integrator → integration_scheme, sim.max_step (0: T_s/4) → max_step_size, sim.accuracy →
    accuracy, sim.fixed_step → not use_error_control (schemes without an error estimate, e.g.
    runge_kutta2, always take fixed steps of max_step_size).
    """
    return SimulatorConfig(integration_scheme=config.sim.integrator, max_step_size=integrator_step(config),
                           accuracy=float(config.sim.accuracy),
                           use_error_control=not config.sim.fixed_step)


def make_simulator(diagram, config: ScenarioConfig):
    """A Simulator with the configured integrator (settings validated in build_scenario)."""
    simulator = Simulator(diagram)
    ApplySimulatorConfig(simulator_config(config), simulator)
    return simulator


@dataclass
class RunResult:
    columns: dict[str, np.ndarray]
    wall_time_s: float
    t_final: float
    integrator_steps: int
    derivative_evaluations: int
    diverged: str | None = None   # the one-line reason when the run was stopped early


class SimulationDiverged(RuntimeError):
    """The plant state became non-finite or left the configured bounds (exit status 3)."""

    def __init__(self, message: str, result: "RunResult"):
        super().__init__(message)
        self.result = result


def _divergence_monitor(scenario: Scenario, context, names, stop: list):
    """A Simulator monitor: stop at once when the arm's state is non-finite or out of bounds."""
    arm = scenario.arm
    sub = arm.link_side_state if hasattr(arm, "system") else arm.plant
    sub_context = sub.GetMyContextFromRoot(context)
    max_angle = scenario.config.sim.max_abs_angle
    max_rate = scenario.config.sim.max_abs_velocity
    n = len(names)
    bounds = np.concatenate([np.full(n // 2, max_angle), np.full(n - n // 2, max_rate)])
    to_link = None if hasattr(arm, "system") else arm.indices.link_side_map()

    calls = [0]

    def monitor(root_context):
        calls[0] += 1
        if calls[0] % 4:  # every 4th integrator step is often enough (a step is at most T_s/4)
            return EventStatus.Succeeded()
        s = sub_context.get_continuous_state_vector().CopyToVector()
        x = s if to_link is None else to_link @ s
        bad = ~(np.abs(x) <= bounds)   # also true for NaN
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            what = "is not finite" if not np.isfinite(x[k]) else f"= {x[k]:.3g} exceeds {bounds[k]:g}"
            stop.append(f"simulation diverged at t = {root_context.get_time():.6g} s: {names[k]} {what} "
                        f"(bounds sim.max_abs_angle, sim.max_abs_velocity)")
            return EventStatus.ReachedTermination(None, stop[-1])
        return EventStatus.Succeeded()

    return monitor


def run(scenario: Scenario) -> RunResult:
    """Simulate ``scenario`` to sim.t_final and return its log (as documented for log.csv).

    Raises ``SimulationDiverged`` (carrying the log up to the stop) when the state diverges.
    """
    config = scenario.config
    t_final = config.sim.t_final
    diagram = scenario.diagram or scenario.build()
    simulator = make_simulator(diagram, config)
    context = simulator.get_mutable_context()
    if scenario.initial_state is not None:
        scenario.initial_state(diagram, context)
    stop: list[str] = []
    from multirate_arm.systems.linear_model import state_names

    simulator.set_monitor(_divergence_monitor(scenario, context, state_names(scenario.arm.params.num_joints), stop))
    start = time.perf_counter()
    try:
        simulator.Initialize()
        # One extra logger period so that held signals at t_final are known (see LogGroup);
        # 1.5 periods because Drake's event times k·period can round just past t_final + period.
        simulator.AdvanceTo(t_final + 1.5 * internal_log_period(config))
    except RuntimeError as err:  # Drake's own NaN checks, integrator failures
        stop.append(f"simulation failed at t = {context.get_time():.6g} s: {str(err).splitlines()[0]}")
    wall = time.perf_counter() - start
    integrator = simulator.get_integrator()
    t_end = min(t_final, context.get_time()) if stop else t_final
    columns = collect_log(scenario, context, t_end)
    result = RunResult(columns, wall, t_end, integrator.get_num_steps_taken(),
                       integrator.get_num_derivative_evaluations(), stop[0] if stop else None)
    if stop:
        raise SimulationDiverged(stop[0], result)
    return result


def collect_log(scenario: Scenario, context, t_final: float) -> dict[str, np.ndarray]:
    columns: dict[str, np.ndarray] = {}
    t = None
    for group in scenario.log_groups:
        log = group.sink.FindLog(context)
        times, data = log.sample_times(), log.data()
        if group.held:
            data = data[:, 1:]        # value held on [t_k, t_k+1) is the pre-event value at t_k+1
            times = times[:-1]
        if t is None:
            t = times
        n = min(len(t), len(times))
        t = t[:n]
        for name, row in zip(group.columns, data):
            columns[name] = row
    keep = t <= t_final + 1e-9
    step = log_decimation(scenario.config)
    index = np.flatnonzero(keep)[::step]
    out = {"t": t[index]}
    for name, row in columns.items():
        out[name] = row[index]
    return out
