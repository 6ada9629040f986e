"""Performance benchmark of the flagship closed loop (``multirate-arm bench``).

What one ``bench`` run measures, on this machine, in this order (``--quick`` shrinks every
part to a few seconds in total; see ``benchmarks/README.md`` for the fields of the JSON):

1. ``flagship``: the ``mr_ff_observer`` scenario simulated for ``t_final`` seconds with Drake
   (median wall time of several runs after a warm-up, real-time factor, integrator steps and
   derivative evaluations, as reported in ``RunResult``).
2. ``baseline``: the same closed loop written as a plain numpy loop (``NumpyBaseline``):
   the *designed* tables and matrices are taken from the systems of ``build_scenario`` (the
   feedforward table, x_r and the known response; the observer's A_a, B_a, C_a, L; the LQR's
   K_x, K_v, C_i, G_d; the encoder resolutions), the plant (§1 equations in link-side
   coordinates, tanh Coulomb friction, the disturbance step) and the loop are re-implemented,
   the plant integrated by fixed-step RK4 with ``substeps`` steps per T_s. The number of
   substeps is the smallest one whose link-angle error against a fine reference is no larger
   than Drake's; the Drake/baseline wall-time ratio and the link-angle difference are reported.
3. ``per_event``: µs per discrete update (and per output evaluation) of each Python
   ``LeafSystem`` of the diagram beside a Drake C++ primitive doing the same arithmetic.
4. ``build``: load_config + build_scenario of the flagship (design included).
5. ``growth``: wall time against simulated duration and logging period, peak memory of a
   long run (in a subprocess), sweep throughput with 1 and 2 processes.

Also a cProfile of one flagship run (``profile``: the top Python hot spots).
"""

from __future__ import annotations

import argparse
import cProfile
import concurrent.futures
import io
import json
import math
import multiprocessing
import os
import platform
import re
import pstats
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from .runs import FLAGSHIP, _median, drake_run, flagship_config

SCHEMA_VERSION = 2

#: the per-block controller systems instead of their fused update (DESIGN §7.4)
SYSTEMS = ['sim.controller="systems"']

# Sizes of the two modes: durations in simulated seconds (the trajectory ends at 1.1 s).
FULL = dict(t_final=10.0, repetitions=5, build_repetitions=5, baseline_repetitions=3,
            durations=[1.2, 10.0, 60.0], log_periods=[0.002, 0.01, 0.05], log_period_t_final=10.0,
            memory_t_finals=[10.0, 60.0], memory_log_periods=[0.0, 0.05],
            sweep_runs=8, sweep_t_final=2.0, sweep_workers=[1, 2],
            substep_candidates=[1, 2, 3, 4, 6, 8], reference_substeps=32, event_calls=20000,
            accuracy_t_final=2.0, sweep_command_runs=32, sweep_command_jobs=[1, 2], sweep_command_repetitions=3,
            seven_joint_t_final=2.0)
QUICK = dict(t_final=1.2, repetitions=1, build_repetitions=1, baseline_repetitions=1,
             durations=[1.2, 2.4], log_periods=[0.002, 0.01], log_period_t_final=1.2,
             memory_t_finals=[], memory_log_periods=[], sweep_runs=0, sweep_t_final=1.2,
             sweep_workers=[], substep_candidates=[1, 2, 4], reference_substeps=8, event_calls=2000,
             accuracy_t_final=1.2, sweep_command_runs=0, sweep_command_jobs=[], sweep_command_repetitions=1,
             seven_joint_t_final=0.0)


# --- configuration and Drake runs --------------------------------------------------------------
#: integrator options timed and certified by ``measure_integration_accuracy`` (sim.* settings)
INTEGRATOR_OPTIONS = {
    "RK3, fixed T_s/4 (default)": [],
    "RK2, fixed T_s/4 (its default)": ['sim.integrator="runge_kutta2"'],
    "RK2, fixed T_s/5": ['sim.integrator="runge_kutta2"', "sim.max_step=0.0004"],
    "RK2, fixed T_s/8": ['sim.integrator="runge_kutta2"', "sim.max_step=0.00025"],
    "RK3, fixed T_s/3": ["sim.max_step=0.000666666666666667"],
    "RK3, fixed T_s/2": ["sim.max_step=0.001"],
    "RK3, error control 1e-6": ["sim.fixed_step=false", "sim.accuracy=1e-6"],
}
#: the numpy loop's reference rows: the same single design on the fast options (neither the default), keyed
#: as in the JSON's ``baseline``
BASELINE_REFERENCE_VARIANTS = {
    "drake_single_design_rk2": INTEGRATOR_OPTIONS["RK2, fixed T_s/4 (its default)"],
    "drake_single_design_symbolic": ['sim.plant="symbolic"'],
}
BASELINE_REFERENCE_ROWS = {
    "drake_single_design_rk2": "the same on RK2 at its default T_s/4 (not the default integrator) against the numpy loop",
    "drake_single_design_symbolic": "the same on the symbolic plant, default integrator (not the default plant) "
                                    "against the numpy loop",
}
#: the reference: RK5 with error control at 1e-12 (its own error is far below 0.01 count)
REFERENCE_INTEGRATOR = ['sim.integrator="runge_kutta5"', "sim.fixed_step=false", "sim.accuracy=1e-12",
                        "sim.max_step=0.0005"]
#: half a link-encoder count (2π / 1,382,400 / 2 = 2.3e-6 rad): the accuracy a default must certify
HALF_COUNT_RAD = math.pi / 1382400


def measure_integration_accuracy(t_final: float) -> dict:
    """Each integrator option's link-angle error on the flagship against the fine reference, with
    500×/800× finer encoders (``numpy_baseline.FINE_ENCODERS``: a count flip of the real encoders
    would otherwise dominate), its wall time, and the fastest option within half a count."""
    from .numpy_baseline import FINE_ENCODERS

    import warnings

    from multirate_arm.systems.models.integration_step import IntegrationStepWarning

    def link_angles(sets):
        # RK3 at T_s/3 and T_s/2 are beyond the safe step on purpose: measured
        # here, the warning kept as a flag
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", IntegrationStepWarning)
            _, result, _ = drake_run(flagship_config(t_final, FINE_ENCODERS + sets))
        beyond = any(issubclass(w.category, IntegrationStepWarning) for w in caught)
        for w in caught:   # every other warning is given as usual
            if not issubclass(w.category, IntegrationStepWarning):
                warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)
        return np.column_stack([result.columns["q1"], result.columns["q2"]]), result.wall_time_s, beyond

    reference, reference_wall, _ = link_angles(REFERENCE_INTEGRATOR)
    options = {}
    for name, sets in INTEGRATOR_OPTIONS.items():
        q, wall, beyond = link_angles(sets)
        n = min(len(q), len(reference))
        error = float(np.abs(q[:n] - reference[:n]).max())
        options[name] = {"sets": sets, "max_link_angle_error_rad": error, "error_counts": error / (2 * HALF_COUNT_RAD),
                         "wall_time_s": wall, "within_half_count": error <= HALF_COUNT_RAD,
                         "beyond_safe_step": beyond}
    # a step beyond the stuck mode's safe step (``integration_step.check_fixed_step``) is not
    # recommended even where this move happens to stay within half a count
    certified = [k for k, v in options.items() if v["within_half_count"] and not v["beyond_safe_step"]]
    fastest = min(certified, key=lambda k: options[k]["wall_time_s"]) if certified else None
    return {"t_final_s": t_final, "reference": REFERENCE_INTEGRATOR, "reference_wall_time_s": reference_wall,
            "fine_encoders": FINE_ENCODERS, "options": options, "fastest_within_half_count": fastest,
            "default_within_half_count": options["RK3, fixed T_s/4 (default)"]["within_half_count"]}


def measure_flagship(t_final: float, repetitions: int, sets=()) -> dict:
    """Median wall time of ``repetitions`` runs after one warm-up run (build excluded)."""
    config = flagship_config(t_final, sets)
    drake_run(config)                               # warm-up
    walls, cpus, last = [], [], None
    for _ in range(max(1, repetitions)):
        scenario, result, _ = drake_run(config)
        walls.append(result.wall_time_s)
        cpus.append(result.cpu_time_s)
        last = result
    wall = _median(walls)
    return {"scenario": FLAGSHIP, "t_final_s": t_final, "repetitions": len(walls),
            "wall_time_s": wall, "wall_times_s": walls, "realtime_factor": t_final / wall,
            "cpu_time_s": _median(cpus), "cpu_times_s": cpus,
            "integrator": config.sim.integrator, "fixed_step": config.sim.fixed_step,
            "accuracy": config.sim.accuracy, "max_step_s": _integrator_step(config),
            "integrator_steps": last.integrator_steps,
            "derivative_evaluations": last.derivative_evaluations,
            "steps_per_Ts": last.integrator_steps / (t_final / config.timing.Ts),
            "us_per_derivative_evaluation_all_in": wall / last.derivative_evaluations * 1e6}, result_columns(last)


#: the README's 7-joint arm ("Your own arm"), from a source checkout (None where it is absent)
REPO = Path(__file__).resolve().parents[1]
SEVEN_JOINT_URDF = REPO / "tests" / "data" / "seven_joint_arm.urdf"


#: the faster option for the 7-joint arm's smooth moves (DESIGN §10): Radau3 at fixed steps (of T_s/4)
SEVEN_JOINT_IMPLICIT = ['sim.integrator="radau3"', "sim.fixed_step=true"]


def measure_seven_joint(t_final: float, repo: Path = REPO) -> dict | None:
    """The README's my_arm.toml (7 joints from a rigid URDF, gravity, friction, a disturbance
    step) under the flagship scenario, default design: one run after its build, as the flagship's
    fields, plus the build time (issue 14's real-time target is >= 5×); then the same run with
    SEVEN_JOINT_IMPLICIT at T_s/4 (``radau3_fixed``: wall time, real-time factor, steps per T_s).
    ``repo``: the folder with README.md and tests/data (None when they are not there, e.g. from an
    installed package)."""
    import tempfile

    from multirate_arm.diagrams.config import load_config

    readme, urdf = repo / "README.md", repo / SEVEN_JOINT_URDF.relative_to(REPO)
    if not (urdf.exists() and readme.exists()):
        return None
    text = readme.read_text(encoding="utf-8").split("## Your own arm", 1)[1].split("```toml\n", 1)[1].split("```", 1)[0]
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "my_arm.toml"
        path.write_text(text.replace('"tests/data/seven_joint_arm.urdf"', json.dumps(str(urdf))))
        config = load_config(FLAGSHIP, str(path), [f"sim.t_final={float(t_final)!r}"])
        radau_sets = [*SEVEN_JOINT_IMPLICIT, f"sim.max_step={config.timing.Ts / 4!r}"]
        radau = load_config(FLAGSHIP, str(path), [f"sim.t_final={float(t_final)!r}", *radau_sets])
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")      # B_l's conditioning on this arm
        scenario, result, build = drake_run(config)
        implicit_run = drake_run(radau)[1]
    # the plant's own cost: one MultibodyPlant derivative evaluation after a state change; at the
    # default step T_s/4 with RK3 (12 evaluations per T_s), even an arm without a stiff mode and
    # with nothing else in the diagram could run at most Ts / (12 × that cost) × real time
    derivative_us = _derivative_cost(scenario.arm.plant, 2000)
    samples = t_final / config.timing.Ts
    return {"scenario": FLAGSHIP, "config": "README my_arm.toml", "joints": config.num_joints, "t_final_s": t_final,
            "plant_derivative_us": derivative_us,
            "realtime_bound_rk3_Ts_over_4": config.timing.Ts / (12 * derivative_us * 1e-6) if derivative_us else None,
            "wall_time_s": result.wall_time_s, "realtime_factor": t_final / result.wall_time_s,
            "cpu_time_s": result.cpu_time_s, "build_s": build, "integrator_steps": result.integrator_steps,
            "derivative_evaluations": result.derivative_evaluations,
            "steps_per_Ts": result.integrator_steps / samples,
            "us_per_derivative_evaluation_all_in": result.wall_time_s / result.derivative_evaluations * 1e6,
            "radau3_fixed": {
                "sets": radau_sets,
                "wall_time_s": implicit_run.wall_time_s,
                "realtime_factor": t_final / implicit_run.wall_time_s,
                "steps_per_Ts": implicit_run.integrator_steps / samples}}


def measure_plant_floor(t_final: float, repetitions: int, sets=()) -> dict:
    """Lower bounds on the flagship's wall time, on its plant and integrator for ``t_final`` s:
    ``plant``, the plant system alone with constant inputs (the MultibodyPlant without the friction
    system; the symbolic plant with the friction law in its equations), and ``arm``, the arm
    diagram (plant, friction, disturbance step, saturation, encoders) with a constant zero torque.
    Neither has a controller, logger or guard: their real-time factors bound every flagship run on
    that plant and integrator from above, since the derivative evaluations are the part no
    controller implementation removes."""
    from pydrake.systems.framework import DiagramBuilder
    from pydrake.systems.primitives import ConstantVectorSource

    from multirate_arm.diagrams import config as cfg
    from multirate_arm.diagrams.wiring.arm_diagram import add_simulated_arm
    from multirate_arm.diagrams.wiring.simulation import make_simulator
    from multirate_arm.systems.plant.arm_plant import add_arm_plant
    from multirate_arm.systems.plant.friction_disturbance import friction_expressions
    from multirate_arm.systems.plant.symbolic_plant import add_symbolic_arm_plant

    config = flagship_config(t_final, sets)
    params = cfg.arm_parameters(config, "plant")
    nj = params.num_joints

    def plant_alone(builder):
        if config.sim.plant == "symbolic":
            plant, indices = add_symbolic_arm_plant(builder, params, friction=friction_expressions)
        else:
            plant, indices = add_arm_plant(builder, params)
        for port, size in ((plant.get_actuation_input_port(), nj),
                           (plant.get_applied_generalized_force_input_port(), indices.num_velocities)):
            builder.Connect(builder.AddSystem(ConstantVectorSource(np.zeros(size))).get_output_port(), port)
        return plant, indices, np.concatenate([list(config.sim.q0), list(config.sim.q0), np.zeros(2 * nj)])

    def arm(builder):
        handles = add_simulated_arm(builder, config)
        builder.Connect(builder.AddSystem(ConstantVectorSource(np.zeros(nj))).get_output_port(), handles.torque_input)
        return handles.plant, handles.indices, handles.x0

    out = {"sets": list(sets), "t_final_s": t_final}
    for name, wire in (("plant", plant_alone), ("arm", arm)):
        walls = []
        for _ in range(repetitions):
            builder = DiagramBuilder()
            plant, indices, x0 = wire(builder)
            simulator = make_simulator(builder.Build(), config)
            plant.SetPositionsAndVelocities(plant.GetMyMutableContextFromRoot(simulator.get_mutable_context()),
                                            indices.drake_state(x0))
            simulator.Initialize()
            start = time.perf_counter()
            simulator.AdvanceTo(t_final)
            walls.append(time.perf_counter() - start)
        wall, evaluations = _median(walls), simulator.get_integrator().get_num_derivative_evaluations()
        out[name] = {"wall_time_s": wall, "realtime_factor": t_final / wall, "derivative_evaluations": evaluations,
                     "us_per_derivative_evaluation": wall / evaluations * 1e6}
    return out


def result_columns(result) -> dict:
    return {k: np.asarray(v) for k, v in result.columns.items()}


def measure_build(repetitions: int) -> dict:
    """load_config + build_scenario of the flagship; the first call in the process apart."""
    from multirate_arm.diagrams.config import load_config
    from multirate_arm.diagrams.wiring.scenario_builders import build_scenario

    times = []
    for _ in range(max(1, repetitions) + 1):
        start = time.perf_counter()
        build_scenario(load_config(FLAGSHIP, None, ["sim.t_final=10.0"]))
        times.append(time.perf_counter() - start)
    return {"first_s": times[0], "median_s": _median(times[1:]), "times_s": times}


# --- per-event costs -------------------------------------------------------------------------
def _time_calls(fn, calls: int) -> float:
    """µs per call of ``fn`` (best of 3 batches)."""
    best = math.inf
    for _ in range(3):
        start = time.perf_counter()
        for _ in range(calls):
            fn()
        best = min(best, time.perf_counter() - start)
    return best / calls * 1e6


def _fixed_context(system, values: dict | None = None, time_s: float = 0.0):
    from pydrake.systems.framework import PortDataType

    context = system.CreateDefaultContext()
    context.SetTime(time_s)
    rng = np.random.default_rng(3)
    for i in range(system.num_input_ports()):
        port = system.get_input_port(i)
        if port.get_data_type() != PortDataType.kVectorValued:
            continue
        value = (values or {}).get(port.get_name())
        port.FixValue(context, rng.normal(size=port.size()) * 1e-3 if value is None else value)
    return context


def _derivative_cost(plant, calls: int) -> float:
    """µs of one ``CalcTimeDerivatives`` of ``plant`` (inputs fixed by ``_fixed_context``) after a
    state change, minus the change itself (a change invalidates the plant's cached dynamics)."""
    context = _fixed_context(plant)
    derivatives = plant.AllocateTimeDerivatives()
    bump = {"v": 0.0}

    def touch():
        bump["v"] += 1e-9
        context.get_mutable_continuous_state_vector().SetAtIndex(0, bump["v"])   # get_mutable invalidates

    def touch_and_calc():
        touch()
        plant.CalcTimeDerivatives(context, derivatives)

    return max(0.0, _time_calls(touch_and_calc, calls) - _time_calls(touch, calls))


def _periodic_update_cost(system, context, calls: int) -> float:
    """µs per unique periodic discrete update, Drake's dispatch included.

    EvalUniquePeriodicDiscreteUpdate caches its result; advancing the context time between
    calls (``SetTime``, a few hundred ns, the same for every system) invalidates it.
    """
    state = {"t": context.get_time()}

    def call():
        state["t"] += 1e-9
        context.SetTime(state["t"])
        system.EvalUniquePeriodicDiscreteUpdate(context)

    return _time_calls(call, calls)


def _set_time_cost(context, calls: int) -> float:
    state = {"t": 0.0}

    def call():
        state["t"] += 1e-9
        context.SetTime(state["t"])

    return _time_calls(call, calls)


def _output_cost(system, context, calls: int) -> float:
    """µs per evaluation of every output port (System.CalcOutput: never cached)."""
    output = system.AllocateOutput()
    return _time_calls(lambda: system.CalcOutput(context, output), calls)


def _handler_cost(handler, system, context, calls: int) -> float:
    discrete_state = system.AllocateDiscreteVariables()
    return _time_calls(lambda: handler(context, discrete_state), calls)


def measure_per_event(scenario, calls: int) -> dict:
    """µs per update / output of each Python LeafSystem beside a C++ primitive of the same size."""
    from pydrake.symbolic import Variable, tanh
    from pydrake.systems.analysis import Simulator
    from pydrake.systems.primitives import LinearSystem, MatrixGain, SymbolicVectorSystem, ZeroOrderHold

    diagram, arm = scenario.diagram, scenario.arm
    Ts = scenario.config.timing.Ts
    out: dict = {"calls_per_measurement": calls}
    probe = LinearSystem(np.eye(1), np.eye(1), np.eye(1), np.eye(1), Ts).CreateDefaultContext()
    out["context_SetTime_us"] = _set_time_cost(probe, calls)

    # Observer: x̂a ← A_a x̂a + B_a u + w + L (y − C_a(...)) ≡ x̂a ← F x̂a + G [u; y; w].
    obs = diagram.GetSubsystemByName("disturbance_observer")
    na = obs.A_a.shape[0]
    n = scenario.arm.params.num_joints * 4
    nw = n if obs.HasInputPort("known_response") else 0
    ctx = _fixed_context(obs)
    py = _periodic_update_cost(obs, ctx, calls)
    P = np.eye(na) - obs.L @ obs.C_a
    E = np.vstack([np.eye(n), np.zeros((na - n, n))])[:, :nw]
    G = np.hstack([P @ obs.B_a, obs.L, P @ E])
    cpp_sys = LinearSystem(P @ obs.A_a, G, np.eye(na), np.zeros((na, G.shape[1])), Ts)
    cpp = _periodic_update_cost(cpp_sys, _fixed_context(cpp_sys), calls)
    out["disturbance_observer"] = {
        "update_us": py, "cpp_primitive": f"LinearSystem discrete {na} states, {G.shape[1]} inputs",
        "cpp_update_us": cpp, "ratio": py / cpp,
        "output_us": _output_cost(obs, ctx, calls),
        "cpp_output_us": _output_cost(cpp_sys, _fixed_context(cpp_sys), calls)}

    # LQR servo: v ← v + T_s C_i (x̂ − x_r); u = −K_x (x̂ − x_r) − K_v v − G_d d̂.
    lqr = diagram.GetSubsystemByName("lqr_servo")
    ctx = _fixed_context(lqr)
    nv = lqr.K_v.shape[1]
    Gd = lqr.G_d if lqr.G_d is not None else np.zeros((lqr.K_x.shape[0], 0))
    TC = lqr.period * lqr.C_i
    B = np.hstack([-TC, TC, np.zeros((nv, Gd.shape[1]))])        # inputs [x_r; x̂; d̂]
    D = np.hstack([lqr.K_x, -lqr.K_x, -Gd])
    cpp_lqr = LinearSystem(np.eye(nv), B, -lqr.K_v, D, Ts)
    cctx = _fixed_context(cpp_lqr)
    out["lqr_servo"] = {
        "update_us": _periodic_update_cost(lqr, ctx, calls),
        "cpp_primitive": f"LinearSystem discrete {nv} states, {B.shape[1]} inputs, {D.shape[0]} outputs",
        "cpp_update_us": _periodic_update_cost(cpp_lqr, cctx, calls),
        "output_us": _output_cost(lqr, ctx, calls), "cpp_output_us": _output_cost(cpp_lqr, cctx, calls)}
    out["lqr_servo"]["ratio"] = out["lqr_servo"]["update_us"] / out["lqr_servo"]["cpp_update_us"]
    out["lqr_servo"]["output_ratio"] = out["lqr_servo"]["output_us"] / out["lqr_servo"]["cpp_output_us"]

    # Multirate feedforward: two periodic events (T_l, T_s), so no unique update to dispatch:
    # per sub-sample cost from a Simulator of the system alone, beside a ZeroOrderHold at T_s
    # of the same output size (the C++ primitive releasing a held sample), and the handlers.
    ff = diagram.GetSubsystemByName("multirate_feedforward")
    steps = max(50, min(calls, int(scenario.config.sim.t_final / Ts) - 2))

    def per_step(system):
        sim = Simulator(system)
        c = sim.get_mutable_context()
        for i in range(system.num_input_ports()):
            system.get_input_port(i).FixValue(c, np.zeros(system.get_input_port(i).size()))
        sim.Initialize()
        start = time.perf_counter()
        sim.AdvanceTo(steps * Ts)
        return (time.perf_counter() - start) / steps * 1e6

    size = sum(ff.get_output_port(i).size() for i in range(ff.num_output_ports()))
    zoh = ZeroOrderHold(Ts, size)
    ffc = ff.CreateDefaultContext()
    ffc.SetTime(3 * Ts)
    out["multirate_feedforward"] = {
        "simulator_step_us": per_step(ff), "cpp_primitive": f"ZeroOrderHold({Ts}, {size})",
        "cpp_simulator_step_us": per_step(zoh),
        "subsample_handler_us": _handler_cost(ff._on_subsample, ff, ffc, calls),
        "frame_handler_us": _handler_cost(ff._on_frame, ff, ffc, calls),
        "output_us": _output_cost(ff, ffc, calls)}
    out["multirate_feedforward"]["ratio"] = (out["multirate_feedforward"]["simulator_step_us"]
                                             / out["multirate_feedforward"]["cpp_simulator_step_us"])

    # Friction and disturbance: one output evaluation per derivative evaluation of the plant.
    # (The project's system is itself a C++ SymbolicVectorSystem + a cached discrete step + an
    # Adder; the bare SymbolicVectorSystem below is the floor.)
    from multirate_arm.systems.plant.friction_disturbance import FrictionAndDisturbance, _linear

    d = scenario.config.disturbance   # the arm diagram's friction systems, as one Diagram of their own
    fr = FrictionAndDisturbance(arm.params, arm.indices, list(d.torque), t_on=float(d.t_on), side=d.side)
    fctx = _fixed_context(fr)
    params = arm.params
    nq, nvel = arm.indices.num_positions, arm.indices.num_velocities
    xs = [Variable(f"x{i}") for i in range(nq + nvel)]
    T = arm.indices.link_side_map()
    vel = _linear(T[2 * params.num_joints:], xs)
    coulomb = np.concatenate([params.vector("DmC"), params.vector("DrC")]) * (1.0 if params.friction else 0.0)
    viscous = np.concatenate([np.zeros(params.num_joints), params.vector("Dr")])
    f = [-coulomb[i] * tanh(vel[i] / params.coulomb_velocity) - viscous[i] * vel[i] for i in range(len(vel))]
    Gmap = arm.indices.link_force_map()
    expr = [sum(Gmap[r, c] * f[c] for c in range(len(f)) if Gmap[r, c]) for r in range(nvel)]
    z = Variable("z")   # a dummy continuous state (dz/dt = 0): Drake asks every SymbolicVectorSystem
    sym = SymbolicVectorSystem(state=[z], dynamics=[0.0 * z], input=xs, output=expr)  # for derivatives
    mg = MatrixGain(Gmap @ T[2 * params.num_joints:])              # the linear part alone, 4×8
    py_f = _output_cost(fr, fctx, calls)
    sym_f = _output_cost(sym, _fixed_context(sym), calls)
    out["friction_and_disturbance"] = {
        "output_us": py_f, "system": "FrictionAndDisturbance diagram (SymbolicVectorSystem + DisturbanceStep + Adder)",
        "cpp_primitive": "bare SymbolicVectorSystem (same tanh expressions)",
        "cpp_output_us": sym_f, "ratio": py_f / sym_f,
        "matrix_gain_4x8_output_us": _output_cost(mg, _fixed_context(mg), calls)}

    # The plant itself: one derivative evaluation of the MultibodyPlant (C++), for scale.
    out["multibody_plant"] = {"derivatives_us": _derivative_cost(arm.plant, calls),
                              "note": "CalcTimeDerivatives after a state change, minus the change"}
    return out


# --- growth -----------------------------------------------------------------------------------
def measure_durations(durations, repetitions: int) -> list[dict]:
    rows = []
    for t in durations:
        config = flagship_config(t)
        walls = []
        for _ in range(max(1, repetitions)):
            _, result, _ = drake_run(config)
            walls.append(result.wall_time_s)
        wall = _median(walls)
        rows.append({"t_final_s": t, "wall_time_s": wall, "realtime_factor": t / wall,
                     "wall_time_per_simulated_s": wall / t, "integrator_steps": result.integrator_steps,
                     "steps_per_simulated_s": result.integrator_steps / t,
                     "us_per_integrator_step": wall / result.integrator_steps * 1e6})
    return rows


def measure_log_periods(periods, t_final: float, repetitions: int) -> list[dict]:
    rows = []
    for p in periods:
        config = flagship_config(t_final, [f"sim.log_period={float(p)!r}"])
        walls = []
        for _ in range(max(1, repetitions)):
            scenario, result, _ = drake_run(config)
            walls.append(result.wall_time_s)
        from multirate_arm.diagrams.wiring.simulation import internal_log_period

        rows.append({"log_period_s": p, "internal_log_period_s": internal_log_period(config),
                     "t_final_s": t_final, "wall_time_s": _median(walls), "log_rows": len(result.columns["t"])})
    return rows


_MEMORY_SCRIPT = """
import json, resource, sys, tracemalloc
from multirate_arm.benchmarks.runs import flagship_config
from multirate_arm.diagrams.wiring.scenario_builders import build_scenario
from multirate_arm.diagrams.wiring.simulation import run

def status_kb(key):
    for line in open("/proc/self/status"):
        if line.startswith(key):
            return int(line.split()[1])
    return None

config = flagship_config(float(sys.argv[1]), [f"sim.log_period={float(sys.argv[2])!r}"])
scenario = build_scenario(config)
before = status_kb("VmRSS:")
peak_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss   # the reset below clears it too
try:                     # Linux: reset the peak (VmHWM) to the current RSS, so it measures this run
    with open("/proc/self/clear_refs", "w") as f:
        f.write("5")
    reset = before is not None
except OSError:
    reset = False
tracemalloc.start()
result = run(scenario)
_, traced_peak = tracemalloc.get_traced_memory()
print(json.dumps({"rss_before_run_kb": before, "rss_after_run_kb": status_kb("VmRSS:"),
                  "run_peak_rss_kb": status_kb("VmHWM:") if reset else None,
                  "peak_rss_kb": max(peak_before, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss),
                  "python_traced_peak_mb": traced_peak / 2**20, "wall_time_s": result.wall_time_s,
                  "log_rows": len(result.columns["t"])}))
"""


def measure_memory(t_finals, log_periods) -> list[dict]:
    """Memory of one run in a fresh subprocess: the RSS before it, the peak RSS during it (Linux:
    VmHWM reset just before the run; the logs Drake holds and the columns made of them), the
    process peak (ru_maxrss, dominated by import and build) and tracemalloc's peak of the Python
    allocations during the run (the log arrays). glibc's mmap threshold is fixed at 128 KiB in the
    subprocess: by default it grows once large blocks have been freed (the build frees many), and
    the run's log then reuses pages already resident, which no RSS figure shows."""
    rows = []
    env = dict(os.environ, MALLOC_MMAP_THRESHOLD_="131072")
    for t in t_finals:
        for p in log_periods:
            done = subprocess.run([sys.executable, "-c", _MEMORY_SCRIPT, str(t), str(p)], capture_output=True,
                                  text=True, check=True, env=env)
            data = json.loads(done.stdout.strip().splitlines()[-1])
            peak, before, after = data.get("run_peak_rss_kb"), data["rss_before_run_kb"], data["rss_after_run_kb"]
            data.update(t_final_s=t, log_period_s=p,
                        run_growth_mb=None if before is None or after is None else (after - before) / 1024,
                        run_peak_growth_mb=None if peak is None else (peak - before) / 1024,
                        peak_rss_mb=data["peak_rss_kb"] / 1024)
            rows.append(data)
    return rows


def _sweep_task(config) -> float:
    from multirate_arm.diagrams.outputs.runner import simulate_config

    _, result, _ = simulate_config(config)
    return result.wall_time_s


def _warm(_):
    import multirate_arm.diagrams.outputs.runner  # noqa: F401  (imports pydrake in the worker)
    return os.getpid()


def measure_sweep(runs: int, t_final: float, workers_list) -> list[dict]:
    """Runs per second of ``runs`` flagship simulations on a spawn ProcessPoolExecutor."""
    rows = []
    configs = [flagship_config(t_final, [f"disturbance.t_on={0.3 + 0.05 * (i % 8)!r}"]) for i in range(runs)]
    spawn = multiprocessing.get_context("spawn")
    for workers in workers_list:
        start = time.perf_counter()
        with concurrent.futures.ProcessPoolExecutor(max_workers=workers, mp_context=spawn) as pool:
            list(pool.map(_warm, range(workers)))
            ready = time.perf_counter()
            walls = list(pool.map(_sweep_task, configs))
            done = time.perf_counter()
        rows.append({"processes": workers, "runs": runs, "t_final_s": t_final,
                     "pool_start_s": ready - start, "batch_s": done - ready,
                     "runs_per_s": runs / (done - ready), "runs_per_s_including_start": runs / (done - start),
                     "median_run_wall_s": _median(walls)})
    return rows


_SWEEP_COMMAND = "import sys; from multirate_arm.diagrams.cli import main; sys.exit(main(sys.argv[1:]))"


def measure_sweep_command(runs: int, t_final: float, jobs: int, executor: str) -> dict:
    """Runs per second of ``multirate-arm sweep`` end to end (a fresh process: imports, worker
    start, builds, runs, CSV and plots): ``runs`` flagship runs of ``t_final`` s varying the
    disturbance step time (the designs are the same for every run)."""
    import tempfile

    values = ",".join(f"{0.3 + 0.5 * i / runs:.4f}" for i in range(runs))
    with tempfile.TemporaryDirectory() as out:
        command = [sys.executable, "-c", _SWEEP_COMMAND, "sweep", FLAGSHIP, "--vary", f"disturbance.t_on={values}",
                   "--set", f"sim.t_final={t_final!r}", "--jobs", str(jobs), "--out", out, "--quiet"]
        if executor == "dask":
            command += ["--executor", "dask"]
        start = time.perf_counter()
        done = subprocess.run(command, capture_output=True, text=True)
        wall = time.perf_counter() - start
    return {"executor": executor, "jobs": jobs, "runs": runs, "t_final_s": t_final, "wall_time_s": wall,
            "runs_per_s": runs / wall, "exit_status": done.returncode,
            "stderr_tail": done.stderr.strip().splitlines()[-3:] if done.returncode else []}


def fastest_of(rows: list[dict]) -> dict:
    """One ``measure_sweep_command`` row from repetitions of the same command: the timing of the
    one with the least wall time among those that exited 0, the exit status of the first that did
    not (0 when none failed: a command that failed once does not pass), and every repetition's
    wall time and exit status (``wall_times_s``, ``exit_statuses``)."""
    ok = [row for row in rows if row["exit_status"] == 0]
    failed = [row for row in rows if row["exit_status"] != 0]
    best = dict(min(ok, key=lambda row: row["wall_time_s"]) if ok else rows[0])
    best.update(repetitions=len(rows), wall_times_s=[row["wall_time_s"] for row in rows],
                exit_statuses=[row["exit_status"] for row in rows],
                exit_status=failed[0]["exit_status"] if failed else 0)
    return best


def paired_shares(local: list[dict], dask: list[dict]) -> list[float]:
    """Dask's runs per second over local's, round by round (the same machine state)."""
    return [d["runs_per_s"] / l["runs_per_s"] for l, d in zip(local, dask)]


def round_order(commands: list, index: int) -> list:
    """The commands of round ``index``: as given, reversed every other round (no command always last)."""
    return list(commands) if index % 2 == 0 else list(reversed(commands))


def _rounds(row: dict) -> str:
    n = row.get("repetitions", 1)
    if n == 1:
        return ""
    return f", median of {n} rounds' shares" if row.get("share_of_local_per_round") else f", fastest of {n} rounds"


def shown_value(row: dict) -> str:
    """An acceptance row's value as printed: 3 significant digits, more where 3 would contradict
    a verdict that is the value against its bound (19.997× is a MISS of ">= 20", not "20 x"); a
    verdict that also depends on something else (a sweep's exit status) keeps 3."""
    if row["value"] is None:
        return "–"
    text = f"{row['value']:.3g}"
    found = re.match(r"\s*([<>]=)\s*([0-9.eE+-]+)", row["goal"])
    if found is not None and row["result"] is not None:
        bound, at_least = float(found.group(2)), found.group(1) == ">="

        def meets(v: float) -> bool:
            return v >= bound if at_least else v <= bound

        verdict = row["result"] == "PASS"
        if meets(row["value"]) == verdict:
            for digits in range(4, 18):
                if meets(float(text)) == verdict:
                    break
                text = f"{row['value']:.{digits}g}"
    return f"{text} {row['unit']}".strip()


def acceptance(r: dict) -> list[dict]:
    """The issue's acceptance figures, each with its goal and PASS / MISS (None: not measured)."""
    rows = []

    def row(name, value, goal, ok, unit=""):
        rows.append({"measure": name, "value": value, "goal": goal, "unit": unit,
                     "result": None if ok is None else ("PASS" if ok else "MISS")})

    integ = r.get("integration", {})
    options = integ.get("options", {})
    default = options.get(next(iter(INTEGRATOR_OPTIONS)), {})
    f, fs = r["flagship"], r["flagship_symbolic"]
    row("integration error of the default integrator", default.get("error_counts"), "<= 0.5 count",
        default.get("within_half_count"), "counts")
    row(f"flagship {f['t_final_s']:g} s, MultibodyPlant, default integrator", f["realtime_factor"], ">= 20",
        f["realtime_factor"] >= 20, "x real time")
    row(f"flagship {fs['t_final_s']:g} s, symbolic plant, default integrator", fs["realtime_factor"], ">= 40",
        fs["realtime_factor"] >= 40, "x real time")
    for name, goal in (("MultibodyPlant", 20), ("symbolic", 40), ("MultibodyPlant, RK2", 20), ("symbolic, RK2", 40)):
        floor = r.get("plant_floor", {}).get(name)
        if floor:
            plant, _, scheme = name.partition(", ")
            scheme = "RK2 at T_s/4" if scheme else "default integrator"
            for part, what in (("plant", "plant system alone"), ("arm", "arm diagram (plant, friction, sensors)")):
                row(f"upper bound: the {plant} {what}, {scheme}, no controller",
                    floor[part]["realtime_factor"], f">= {goal} possible?", floor[part]["realtime_factor"] >= goal,
                    "x real time")
    for key, goal, what in (("flagship_fastest_certified", 20, "MultibodyPlant"),
                            ("flagship_symbolic_fastest_certified", 40, "symbolic plant")):
        if key in r:
            x = r[key]
            option = x.get("integrator_option")
            error = options.get(option, {}).get("error_counts")
            row(f"flagship, {what}, {option} ({error:.3f} count)" if error is not None else f"flagship, {what}",
                x["realtime_factor"], f">= {goal}", x["realtime_factor"] >= goal, "x real time")
    seven = r.get("seven_joint")
    if seven:
        row(f"7-joint flagship (README my_arm.toml), {seven['t_final_s']:g} s", seven["realtime_factor"], ">= 5",
            seven["realtime_factor"] >= 5, "x real time")
        bound = seven.get("realtime_bound_rk3_Ts_over_4")
        if bound:
            row("upper bound: its MultibodyPlant's derivatives alone at 12 per T_s (RK3 at T_s/4, no stiff mode)",
                bound, ">= 5 possible?", bound >= 5, "x real time")
    if "flagship_systems" in r:
        row("flagship, per-block systems (sim.controller = \"systems\")", r["flagship_systems"]["realtime_factor"],
            "(reference)", None, "x real time")
    b = r.get("baseline")
    if b:
        speedup = 1.0 / b["drake_over_baseline_wall_time"]
        row("Drake flagship against the numpy loop", speedup, ">= 2 (faster)", speedup >= 2, "x")
        for key, what in BASELINE_REFERENCE_ROWS.items():
            fast = b.get(key)
            if fast:
                row(what, fast["baseline_over_drake_wall_time"], "(reference)", None, "x")
        scalar = b.get("scalar_python")
        if scalar:
            row("Drake flagship against the scalar-Python loop of the same equations",
                1.0 / scalar["drake_over_scalar_wall_time"], "(reference)", None, "x")
    sweep = r.get("sweep_command", [])
    local = {s["jobs"]: s for s in sweep if s["executor"] == "local" and s["exit_status"] == 0}
    for s in sweep:
        if s["executor"] == "local":
            goal = ">= 8" if s["jobs"] == 2 else "(for reference)"
            row(f"sweep --jobs {s['jobs']}, {s['runs']} flagship runs of {s['t_final_s']:g} s, end to end"
                f"{_rounds(s)}",
                s["runs_per_s"], goal, (s["runs_per_s"] >= 8 and s["exit_status"] == 0) if s["jobs"] == 2 else None,
                "runs/s")
        else:
            ref = local.get(s["jobs"])
            paired = s.get("share_of_local_per_round")
            share = _median(paired) if paired else (s["runs_per_s"] / ref["runs_per_s"] if ref else None)
            row(f"sweep --executor dask (LocalCluster, {s['jobs']} workers) against local{_rounds(s)}", share, ">= 0.8",
                None if share is None else (share >= 0.8 and s["exit_status"] == 0), "of local")
    return rows


# --- profile ---------------------------------------------------------------------------------
def profile_flagship(t_final: float, top: int = 12) -> dict:
    from multirate_arm.diagrams.wiring.scenario_builders import build_scenario
    from multirate_arm.diagrams.wiring.simulation import run

    scenario = build_scenario(flagship_config(t_final))
    profiler = cProfile.Profile()
    profiler.enable()
    run(scenario)
    profiler.disable()
    stats = pstats.Stats(profiler)
    total = stats.total_tt
    rows = []
    for (filename, line, name), (cc, nc, tt, ct, _) in sorted(stats.stats.items(), key=lambda kv: -kv[1][2])[:top]:
        where = name if filename == "~" else f"{Path(filename).name}:{line}({name})"
        rows.append({"function": where, "calls": nc, "tottime_s": tt, "cumtime_s": ct,
                     "share_of_total": tt / total if total else 0.0})
    text = io.StringIO()
    pstats.Stats(profiler, stream=text).sort_stats("tottime").print_stats(top)
    return {"t_final_s": t_final, "total_s": total, "top": rows, "text": text.getvalue()}


# --- the whole benchmark ------------------------------------------------------------------------
def machine() -> dict:
    from importlib.metadata import PackageNotFoundError, version

    try:
        drake_version = version("drake")
    except PackageNotFoundError:
        drake_version = "unknown"
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    return {"load_average_1min": load, "python": platform.python_version(), "platform": platform.platform(),
            "processor": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
            "drake": drake_version, "numpy": np.__version__}


def run_benchmark(quick: bool = False, quiet: bool = True) -> dict:
    """Every measurement of the module docstring; returns the JSON-ready dictionary.

    One progress line per finished part on stderr (elapsed time, estimate of the rest) unless
    ``quiet``.
    """
    from multirate_arm.diagrams.progress import Progress
    from multirate_arm.diagrams.wiring.scenario_builders import build_scenario

    from .numpy_baseline import SINGLE_DESIGN, measure_baseline

    size = QUICK if quick else FULL
    started = time.perf_counter()
    result = {"schema_version": SCHEMA_VERSION, "mode": "quick" if quick else "full", "machine": machine(),
              "sizes": size}
    growth: dict = {}
    columns: dict = {}
    repeats = 1 if quick else 3

    def flagship():
        result["flagship"], flagship_columns = measure_flagship(size["t_final"], size["repetitions"])
        columns.update(flagship_columns)

    def baseline():
        # the numpy loop has one design throughout: compared with Drake's flagship run the same way
        # (that design is not certified at rest, on purpose: its warning would say so every build)
        import warnings

        with warnings.catch_warnings():
            warnings.filterwarnings("ignore", message="the feedback design is not certified stable at rest")
            single, single_columns = measure_flagship(size["t_final"], size["repetitions"], SINGLE_DESIGN)
            result["baseline"] = measure_baseline(size["t_final"], single_columns, single["wall_time_s"],
                                                  size["substep_candidates"], size["reference_substeps"],
                                                  size["baseline_repetitions"], single["cpu_time_s"])
        result["baseline"]["drake_single_design"] = {"sets": SINGLE_DESIGN, "wall_time_s": single["wall_time_s"],
                                                     "cpu_time_s": single["cpu_time_s"]}
        result["drake_over_baseline_wall_time"] = result["baseline"]["drake_over_baseline_wall_time"]
        # the same single design on RK2 at its default step (the fast option, not the default), and on
        # the symbolic plant (the fast plant, not the default), beside the loop
        for key, sets in BASELINE_REFERENCE_VARIANTS.items():
            with warnings.catch_warnings():
                warnings.filterwarnings("ignore", message="the feedback design is not certified stable at rest")
                fast, _ = measure_flagship(size["t_final"], size["repetitions"], [*SINGLE_DESIGN, *sets])
            result["baseline"][key] = {
                "sets": [*SINGLE_DESIGN, *sets], "wall_time_s": fast["wall_time_s"],
                "baseline_over_drake_wall_time": result["baseline"]["wall_time_s"] / fast["wall_time_s"]}

    def per_event():
        # the per-block systems (sim.controller = "systems"), and the fused update that replaces them
        result["per_event"] = measure_per_event(build_scenario(flagship_config(size["t_final"], SYSTEMS)),
                                                size["event_calls"])
        fused = build_scenario(flagship_config(size["t_final"])).diagram.GetSubsystemByName("fused_controller")
        result["per_event"]["fused_controller"] = {
            "update_us": _periodic_update_cost(fused, _fixed_context(fused), size["event_calls"]),
            "replaces": "observer update, LQR update and torque output, feedforward events, fault latch",
            "system": type(fused).__name__}
        fused_reference = build_scenario(flagship_config(size["t_final"], ['sim.controller="fused"'])).diagram \
            .GetSubsystemByName("fused_controller")
        result["per_event"]["fused_controller"]["fused_update_us"] = _periodic_update_cost(
            fused_reference, _fixed_context(fused_reference), size["event_calls"])

    def systems_path():
        result["flagship_systems"], _ = measure_flagship(size["t_final"], size["repetitions"], SYSTEMS)

    def certified():
        # the flagship with the fastest integrator certified within half a count, both plants
        fastest = result["integration"]["fastest_within_half_count"]
        sets = INTEGRATOR_OPTIONS.get(fastest, []) if fastest else []
        result["flagship_fastest_certified"], _ = measure_flagship(size["t_final"], size["repetitions"], sets)
        result["flagship_symbolic_fastest_certified"], _ = measure_flagship(
            size["t_final"], size["repetitions"], [*sets, 'sim.plant="symbolic"'])
        for key in ("flagship_fastest_certified", "flagship_symbolic_fastest_certified"):
            result[key]["integrator_option"] = fastest

    def sweeps():
        # every command once per round, rounds repeated: the executors compared under the same
        # conditions (a single pair of runs moved the Dask / local ratio between 0.73 and 0.93)
        commands = [(jobs, "local") for jobs in size["sweep_command_jobs"]]
        try:
            import distributed  # noqa: F401
            commands.append((max(size["sweep_command_jobs"]), "dask"))
        except ImportError:
            pass
        runs = {command: [] for command in commands}
        for index in range(size["sweep_command_repetitions"]):
            for jobs, executor in round_order(commands, index):
                runs[(jobs, executor)].append(measure_sweep_command(size["sweep_command_runs"], size["sweep_t_final"],
                                                                    jobs, executor))
        rows = {command: fastest_of(done) for command, done in runs.items()}
        for (jobs, executor), row in rows.items():
            if executor == "dask" and (jobs, "local") in runs:
                row["share_of_local_per_round"] = paired_shares(runs[(jobs, "local")], runs[(jobs, "dask")])
        result["sweep_command"] = list(rows.values())

    def durations():
        growth["durations"] = measure_durations(size["durations"], repeats)
        growth["log_periods"] = measure_log_periods(size["log_periods"], size["log_period_t_final"], repeats)

    def symbolic():
        result["flagship_symbolic"], _ = measure_flagship(size["t_final"], size["repetitions"],
                                                          ['sim.plant="symbolic"'])

    def floors():
        rk2 = INTEGRATOR_OPTIONS["RK2, fixed T_s/4 (its default)"]
        result["plant_floor"] = {name: measure_plant_floor(size["t_final"], size["repetitions"], sets)
                                 for name, sets in (("MultibodyPlant", []), ("symbolic", ['sim.plant="symbolic"']),
                                                    ("MultibodyPlant, RK2", rk2),
                                                    ("symbolic, RK2", [*rk2, 'sim.plant="symbolic"']))}

    steps = [("build time", lambda: result.__setitem__("build", measure_build(size["build_repetitions"]))),
             (f"flagship {size['t_final']} s x {size['repetitions']}", flagship),
             ("flagship, symbolic plant", symbolic), ("plant alone (floor)", floors),
             ("flagship, per-block systems", systems_path),
             ("numpy baseline", baseline), ("per-event costs", per_event), ("growth with duration", durations)]
    if size["memory_t_finals"]:
        steps.append(("memory", lambda: growth.__setitem__(
            "memory", measure_memory(size["memory_t_finals"], size["memory_log_periods"]))))
    if size["sweep_runs"] and size["sweep_workers"]:
        steps.append(("sweep", lambda: growth.__setitem__(
            "sweep", measure_sweep(size["sweep_runs"], size["sweep_t_final"], size["sweep_workers"]))))
    if size["seven_joint_t_final"]:
        steps.append(("seven-joint arm", lambda: result.__setitem__(
            "seven_joint", measure_seven_joint(size["seven_joint_t_final"]))))
    steps.append(("integration accuracy", lambda: result.__setitem__(
        "integration", measure_integration_accuracy(size["accuracy_t_final"]))))
    steps.append(("flagship, fastest certified integrator", certified))
    if size["sweep_command_runs"]:
        steps.append(("sweep command", sweeps))
    steps.append(("profile", lambda: result.__setitem__("profile", profile_flagship(size["t_final"]))))
    progress = Progress(len(steps), "bench", quiet=quiet)
    for name, measure in steps:
        measure()
        progress.step(name)
    d = growth["durations"]
    if len(d) >= 2:
        slope = np.polyfit([r["t_final_s"] for r in d], [r["wall_time_s"] for r in d], 1)
        growth["linear_fit"] = {"seconds_per_simulated_second": float(slope[0]), "intercept_s": float(slope[1])}
    result["growth"] = {k: growth[k] for k in ("durations", "log_periods", "memory", "sweep", "linear_fit")
                        if k in growth}
    result["targets"] = targets(result)
    result["acceptance"] = acceptance(result)
    result["benchmark_wall_time_s"] = time.perf_counter() - started
    progress.done()
    return result


def _mb(value) -> str:
    return "?" if value is None else f"{value:.1f} MB"


def targets(r: dict) -> dict:
    """The issue's targets against the measured figures (True/False, None: not measured)."""
    pe = r["per_event"]
    ratios = [pe["disturbance_observer"]["ratio"], pe["lqr_servo"]["ratio"], pe["multirate_feedforward"]["ratio"]]
    mem = r["growth"].get("memory")
    memory_bounded = None
    if mem:
        longest = max(m["t_final_s"] for m in mem)
        rows = sorted((m for m in mem if m["t_final_s"] == longest), key=lambda m: m["log_period_s"])
        # the coarsest logging must need much less memory during the run than logging at T_s (the
        # peak RSS during it where Linux can reset the peak; the RSS after it misses what the run freed)
        key = "run_peak_growth_mb" if all(m.get("run_peak_growth_mb") is not None for m in rows) else "run_growth_mb"
        if len(rows) >= 2 and all(m.get(key) is not None for m in rows):
            memory_bounded = bool(rows[-1][key] < 0.5 * max(rows[0][key], 1e-9))
    lf = r["growth"].get("linear_fit")
    return {"realtime_factor_ge_20": r["flagship"]["realtime_factor"] >= 20,
            "symbolic_realtime_factor_ge_40": r["flagship_symbolic"]["realtime_factor"] >= 40,
            # the symbolic goal is at integration error <= 0.5 count, not on the default
            # integrator: the fastest option certified within half a count (its prototype: RK2 at T_s/4)
            "symbolic_certified_realtime_factor_ge_40": None if "flagship_symbolic_fastest_certified" not in r
            else bool(r["flagship_symbolic_fastest_certified"]["realtime_factor"] >= 40),
            "drake_2x_faster_than_baseline": r["drake_over_baseline_wall_time"] <= 0.5,
            "leaf_systems_le_2x_cpp": all(x <= 2 for x in ratios),
            "build_lt_1s": r["build"]["median_s"] < 1.0,
            "default_integration_within_half_count": r["integration"]["default_within_half_count"],
            # linear: the cost per simulated second (and per integrator step) does not grow with t_final
            "linear_in_duration": None if not lf else bool(
                max(d["wall_time_per_simulated_s"] for d in r["growth"]["durations"])
                <= 1.25 * min(d["wall_time_per_simulated_s"] for d in r["growth"]["durations"])),
            "cost_per_step_constant": None if not lf else bool(
                max(d["us_per_integrator_step"] for d in r["growth"]["durations"])
                <= 1.25 * min(d["us_per_integrator_step"] for d in r["growth"]["durations"])),
            "memory_bounded_by_log_period": memory_bounded,
            "seven_joint_realtime_factor_ge_5": None if not r.get("seven_joint") else
            bool(r["seven_joint"]["realtime_factor"] >= 5)}


def markdown(r: dict) -> str:
    f, b, pe, g = r["flagship"], r["baseline"], r["per_event"], r["growth"]
    lines = [f"# multirate-arm benchmark ({r['mode']} mode)", "",
             f"{r['machine']['platform']}, Python {r['machine']['python']}, Drake {r['machine']['drake']}, "
             f"{r['machine']['cpus']} CPUs", "",
             "| measure | value |", "|---|---|",
             f"| flagship `{FLAGSHIP}` {f['t_final_s']:g} s: wall time (median of {f['repetitions']}) | {f['wall_time_s']:.3f} s |",
             f"| real-time factor | {f['realtime_factor']:.1f}× |",
             f"| the same with `sim.plant = \"symbolic\"`: wall time, real-time factor | "
             f"{r['flagship_symbolic']['wall_time_s']:.3f} s, {r['flagship_symbolic']['realtime_factor']:.1f}× |",
             f"| integrator steps / derivative evaluations | {f['integrator_steps']} / {f['derivative_evaluations']} "
             f"({f['integrator']}, " + (f"fixed step {f['max_step_s']:g} s" if f.get('fixed_step') else
                                         f"accuracy {f['accuracy']:g}") + ") |",
             f"| numpy baseline (RK4, {b['substeps_per_Ts']} substeps/T_s): wall time | {b['wall_time_s']:.3f} s |",
             f"| Drake / baseline wall time (CPU time) | {b['drake_over_baseline_wall_time']:.2f} "
             f"({b['drake_over_baseline_cpu_time']:.2f}) |",
             *([] if "scalar_python" not in b else [
                 f"| scalar-Python loop (same loop, the plant's RK4 in Python floats): wall time; Drake / scalar, "
                 f"numpy / scalar | {b['scalar_python']['wall_time_s']:.3f} s; "
                 f"{b['scalar_python']['drake_over_scalar_wall_time']:.2f}, "
                 f"{b['scalar_python']['numpy_over_scalar_wall_time']:.2f} (trajectories equal to "
                 f"{b['scalar_python']['max_link_angle_difference_vs_numpy_rad']:.1e} rad) |"]),
             f"| link-angle error vs reference: Drake / baseline | {b['drake_link_angle_error_vs_reference_rad']:.2e} / "
             f"{b['link_angle_error_vs_reference_rad'][str(b['substeps_per_Ts'])]:.2e} rad |",
             f"| max link-angle difference Drake vs baseline | {b['max_link_angle_difference_drake_vs_baseline_rad']:.2e} rad |",
             f"| build (load_config + build_scenario), median / first | {r['build']['median_s']:.3f} / {r['build']['first_s']:.3f} s |",
             *([] if not r.get("seven_joint") else [
                 f"| 7-joint arm (README my_arm.toml) {r['seven_joint']['t_final_s']:g} s: wall time, real-time factor, "
                 f"steps/T_s, build | {r['seven_joint']['wall_time_s']:.2f} s, {r['seven_joint']['realtime_factor']:.2f}×, "
                 f"{r['seven_joint']['steps_per_Ts']:.0f}, {r['seven_joint']['build_s']:.1f} s |",
                 *([] if not r["seven_joint"].get("radau3_fixed") else [
                     f"| the same with Radau3 at fixed T_s/4 (accurate on this smooth move only, DESIGN §10) | "
                     f"{r['seven_joint']['radau3_fixed']['wall_time_s']:.2f} s, "
                     f"{r['seven_joint']['radau3_fixed']['realtime_factor']:.2f}× |"]),
                 f"| 7-joint MultibodyPlant: one derivative evaluation; the real-time bound at 12 evaluations per T_s "
                 f"(RK3 at T_s/4, no stiff mode, nothing else in the diagram) | {r['seven_joint']['plant_derivative_us']:.1f} µs; "
                 f"{r['seven_joint']['realtime_bound_rk3_Ts_over_4']:.2f}× |"]),
             "", "| per event [µs] | project system | C++ primitive | ratio |", "|---|---|---|---|"]
    o, q, m, fr = pe["disturbance_observer"], pe["lqr_servo"], pe["multirate_feedforward"], pe["friction_and_disturbance"]
    lines += [f"| observer update | {o['update_us']:.1f} | {o['cpp_update_us']:.1f} ({o['cpp_primitive']}) | {o['ratio']:.1f} |",
              f"| LQR update | {q['update_us']:.1f} | {q['cpp_update_us']:.1f} ({q['cpp_primitive']}) | {q['ratio']:.1f} |",
              f"| LQR torque output | {q['output_us']:.1f} | {q['cpp_output_us']:.1f} | {q['output_ratio']:.1f} |",
              f"| feedforward, Simulator step | {m['simulator_step_us']:.1f} | {m['cpp_simulator_step_us']:.1f} ({m['cpp_primitive']}) | {m['ratio']:.1f} |",
              f"| friction output (per derivative evaluation) | {fr['output_us']:.1f} | {fr['cpp_output_us']:.1f} ({fr['cpp_primitive']}) | {fr['ratio']:.1f} |",
              f"| MultibodyPlant derivatives (C++) | – | {pe['multibody_plant']['derivatives_us']:.1f} | – |",
              "", f"| integrator ({r['integration']['t_final_s']:g} s, fine encoders, against RK5 at 1e-12) | "
              "max link-angle error | [counts] | wall time |", "|---|---|---|---|"]
    for name, o in r["integration"]["options"].items():
        lines.append(f"| {name} | {o['max_link_angle_error_rad']:.2e} rad | {o['error_counts']:.3f} | "
                     f"{o['wall_time_s']:.3f} s |")
    lines += [f"| fastest within half a count | {r['integration']['fastest_within_half_count']} | | |",
              "", "| growth | wall time |", "|---|---|"]
    for row in g["durations"]:
        lines.append(f"| t_final {row['t_final_s']:g} s | {row['wall_time_s']:.3f} s ({row['realtime_factor']:.1f}× real time, "
                     f"{row['steps_per_simulated_s']:.0f} steps/s, {row['us_per_integrator_step']:.0f} µs/step) |")
    for row in g["log_periods"]:
        lines.append(f"| log_period {row['log_period_s']:g} s ({row['t_final_s']:g} s run, internal "
                     f"{row['internal_log_period_s']:g} s) | {row['wall_time_s']:.3f} s |")
    for row in g.get("memory", []):
        lines.append(f"| peak RSS, {row['t_final_s']:g} s run, log_period {row['log_period_s']:g} | "
                     f"{row['peak_rss_mb']:.0f} MB (RSS at most +{_mb(row.get('run_peak_growth_mb'))} during the run, "
                     f"+{_mb(row['run_growth_mb'])} after it, "
                     f"Python peak {row['python_traced_peak_mb']:.1f} MB) |")
    for row in g.get("sweep", []):
        lines.append(f"| sweep, {row['processes']} process(es), {row['runs']} runs of {row['t_final_s']:g} s | "
                     f"{row['runs_per_s']:.2f} runs/s ({row['runs_per_s_including_start']:.2f} with pool start) |")
    lines += ["", "| acceptance (issue) | measured | goal | |", "|---|---|---|---|"]
    for a in r.get("acceptance", []):
        lines.append(f"| {a['measure']} | {shown_value(a)} | {a['goal']} | {a['result'] or ''} |")
    pf = pe.get("fused_controller")
    if pf:
        lines += ["", f"Controller update ({pf.get('system', 'FusedController')}, one per T_s, replacing {pf['replaces']}): "
                      f"{pf['update_us']:.1f} µs" + (f"; FusedController (bit-identical to the blocks) "
                                                     f"{pf['fused_update_us']:.1f} µs." if 'fused_update_us' in pf else ".")]
    lines += ["", "| target | met |", "|---|---|"]
    lines += [f"| {k} | {v} |" for k, v in r["targets"].items()]
    lines += ["", "Top Python hot spots (cProfile, tottime):", "",
              "| function | calls | tottime [s] | share |", "|---|---|---|---|"]
    for row in r["profile"]["top"][:8]:
        lines.append(f"| `{row['function']}` | {row['calls']} | {row['tottime_s']:.3f} | {row['share_of_total']:.0%} |")
    return "\n".join(lines) + "\n"


def _integrator_step(config):
    from multirate_arm.diagrams.wiring.simulation import integrator_step

    return integrator_step(config)


# --- command line ---------------------------------------------------------------------------
def add_arguments(parser: argparse.ArgumentParser) -> None:
    from multirate_arm.diagrams.config import Once

    parser.add_argument("--out", metavar="FILE.json", default="benchmark.json", action=Once,
                        help="where to write the results (JSON; the Markdown table goes beside it as .md; "
                             "default benchmark.json)")
    parser.add_argument("--quick", action="store_true",
                        help="short durations, one repetition, no 60 s run or sweep (seconds in total)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")


def _check_out(out: Path) -> None:
    """Refuse an unusable --out before spending minutes on the benchmark."""
    import os

    from multirate_arm.systems.errors import UserInputError

    if out.is_dir():
        raise UserInputError(f"--out {str(out)!r} is a folder; give a file name like bench.json")
    if out.suffix.lower() != ".json":
        raise UserInputError(f"--out {str(out)!r}: the benchmark writes JSON; give a file name ending in .json "
                             "(its Markdown table goes beside it, .md)")
    if not out.parent.is_dir():
        raise UserInputError(f"--out {str(out)!r}: folder {str(out.parent)!r} does not exist")
    if not os.access(out.parent, os.W_OK) or (out.exists() and not os.access(out, os.W_OK)):
        raise UserInputError(f"--out {str(out)!r}: cannot write there")


def command(args) -> int:
    from multirate_arm.systems.errors import UserInputError

    out = Path(args.out)
    _check_out(out)
    result = run_benchmark(quick=args.quick, quiet=getattr(args, "quiet", False))
    table = markdown(result)
    try:
        from multirate_arm.diagrams.outputs.output import json_text

        out.write_text(json_text(result))
        out.with_suffix(".md").write_text(table)
    except OSError as err:
        raise UserInputError(f"cannot write {str(out)!r}: {err.strerror or err}") from None
    print(table, end="")
    print(out)
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="multirate-arm bench", description=__doc__.splitlines()[0])
    add_arguments(parser)
    return command(parser.parse_args(argv))


if __name__ == "__main__":
    sys.exit(main())
