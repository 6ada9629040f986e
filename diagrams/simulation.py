"""Building a scenario's diagram, running it with Drake's Simulator, and reading its logs."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np
from pydrake.systems.analysis import ResetIntegratorFromFlags, Simulator
from pydrake.systems.framework import DiagramBuilder
from pydrake.systems.primitives import LogVectorOutput

from multirate_arm.systems.errors import UserInputError

from . import config as cfg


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

    config: dict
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
        sink.set_name("log_" + columns[0].rstrip("0123456789"))
        self.log_groups.append(LogGroup(sink, columns, held))

    def build(self):
        self.diagram = self.builder.Build()
        self.diagram.set_name(self.config["scenario"]["kind"] or "scenario")
        return self.diagram


def internal_log_period(config: dict) -> float:
    """The loggers' period: sim.log_period if it divides T_s, else T_s (decimated later)."""
    Ts, _ = cfg.timing(config)
    p = config["sim"]["log_period"]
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


def log_decimation(config: dict) -> int:
    Ts, _ = cfg.timing(config)
    p = config["sim"]["log_period"]
    return 1 if p == 0 or p <= Ts else int(round(p / Ts))


def make_simulator(diagram, config: dict):
    """A Simulator with the configured integrator (settings validated in build_scenario)."""
    simulator = Simulator(diagram)
    integrator = ResetIntegratorFromFlags(simulator, config["sim"]["integrator"], config["sim"]["max_step"])
    integrator.set_target_accuracy(config["sim"]["accuracy"])  # ignored by fixed-step schemes
    return simulator


@dataclass
class RunResult:
    columns: dict[str, np.ndarray]
    wall_time_s: float
    t_final: float
    integrator_steps: int
    derivative_evaluations: int


def run(scenario: Scenario) -> RunResult:
    """Simulate ``scenario`` to sim.t_final and return its log (as documented for log.csv)."""
    config = scenario.config
    t_final = cfg.positive(config, "sim.t_final")
    diagram = scenario.diagram or scenario.build()
    simulator = make_simulator(diagram, config)
    context = simulator.get_mutable_context()
    if scenario.initial_state is not None:
        scenario.initial_state(diagram, context)
    start = time.perf_counter()
    simulator.Initialize()
    # One extra logger period so that held signals at t_final are known (see LogGroup).
    simulator.AdvanceTo(t_final + internal_log_period(config))
    wall = time.perf_counter() - start
    integrator = simulator.get_integrator()
    columns = collect_log(scenario, context, t_final)
    return RunResult(columns, wall, t_final, integrator.get_num_steps_taken(),
                     integrator.get_num_derivative_evaluations())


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
    keep = t <= t_final + 1e-12
    step = log_decimation(scenario.config)
    index = np.flatnonzero(keep)[::step]
    out = {"t": t[index]}
    for name, row in columns.items():
        out[name] = row[index]
    return out
