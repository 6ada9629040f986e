"""One run from configuration to files: build, simulate, compute metrics, plot, write."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from . import metrics as mx
from .output import ResultWriter, prepare_output_dir
from .scenario_builders import build_scenario
from . import config as cfg
from .simulation import SimulationDiverged, run


def link_resolution(config: dict) -> float:
    return 2 * np.pi / config["sensors"]["link_ppr"]


def simulate_config(config: dict, scenario=None):
    """Build (unless given) and run; returns (scenario, result, metrics).

    A diverged run raises ``SimulationDiverged`` whose ``result`` and ``metrics`` hold what
    was logged up to the stop.
    """
    scenario = scenario or build_scenario(config)
    try:
        result = run(scenario)
    except SimulationDiverged as err:
        err.metrics = {"scenario": config["scenario"]["name"], "kind": config["scenario"]["kind"],
                       "incomplete": True, "error": str(err),
                       **scenario.facts, **mx.run_metrics(err.result)}
        if scenario.reference is not None:
            add_reference_columns(err.result.columns, scenario.reference)
        raise
    metrics = {"scenario": config["scenario"]["name"], "kind": config["scenario"]["kind"],
               **scenario.facts, **mx.run_metrics(result)}
    if scenario.reference is None:
        metrics["joints"] = mx.open_loop_metrics(result.columns)
    else:
        add_reference_columns(result.columns, scenario.reference)
        d = config["disturbance"]
        t_on = float(d["t_on"]) if any(d["torque"]) and d["t_on"] < result.t_final else None
        tr = scenario.reference
        metrics["joints"] = mx.tracking_metrics(result.columns, scenario.facts["frame_period_s"],
                                                link_resolution(config), t_on, (tr.t_start, tr.t_end))
        if "residual1" in result.columns:
            metrics.update(fault_detection(config, result.columns))
    return scenario, result, metrics


def fault_detection(config: dict, columns: dict) -> dict:
    """Figures of the in-loop fault flag (``fault_monitor``): when it rose, the largest residual
    in counts of the measured encoders, and the detection time after the earliest configured
    fault (DESIGN §6, issue 8)."""
    from .arm_diagram import measured_resolution

    measured = measured_resolution(config, cfg.arm_parameters(config, "plant"))
    names = [n for n in columns if n.startswith("residual")]
    r = np.column_stack([columns[n] for n in names])
    flag = columns["fault_flag"] > 0.5
    t = columns["t"]
    first = np.flatnonzero(flag)
    out = {"fault_flag_time_s": float(t[first[0]]) if first.size else None,
           "max_abs_residual_counts": float(np.max(np.abs(r) / measured))}
    starts = [config["faults"][k] for k in ("stuck_t", "glitch_t", "noise_t", "torque_limit_t")
              if config["faults"][k] >= 0]
    if starts:
        t0 = min(starts)
        after = np.flatnonzero(flag & (t >= t0))
        out["fault_start_s"] = t0
        out["fault_detection_time_s"] = float(t[after[0]] - t0) if after.size else None
    return out


def add_reference_columns(columns: dict, trajectory) -> None:
    """q_i_ref = y_d(t) at the log instants, from the trajectory itself (exact)."""
    yd = trajectory.evaluate(columns["t"], 0)[0]
    ordered = {}
    for name, values in columns.items():
        ordered[name] = values
        if name == f"enc_link{trajectory.num_joints}":
            for i in range(trajectory.num_joints):
                ordered[f"q{i + 1}_ref"] = yd[:, i]
    columns.clear()
    columns.update(ordered)


def write_figures(writer, config: dict, columns: dict, name: str, formats=("png",)) -> None:
    from . import plotting  # matplotlib only where figures are drawn (not in sweep workers)

    title = f"{name}: {config['scenario']['description']}"
    if "q1_ref" not in columns:
        plotting.save(plotting.plot_open_loop(columns, title), writer.path("response"), formats)
        return
    plotting.save(plotting.plot_angles(columns, title), writer.path("angles"), formats)
    plotting.save(plotting.plot_control(columns, title), writer.path("control"), formats)
    plotting.save(plotting.plot_error(columns, title, link_resolution(config)), writer.path("error"), formats)


def simulate_and_write(config: dict, out: Path, name: str):
    """Validate and build, then create ``out``, run, and write all files (or none)."""
    scenario = build_scenario(config)
    out = prepare_output_dir(out)
    try:
        scenario, result, metrics = simulate_config(config, scenario)
    except SimulationDiverged as err:
        # Keep the log up to the stop, marked incomplete, then report the divergence.
        writer = ResultWriter(out)
        writer.write_log(err.result.columns)
        writer.write_metrics(err.metrics)
        writer.write_config(config)
        writer.commit()
        raise
    writer = ResultWriter(out)
    try:
        writer.write_log(result.columns)
        writer.write_metrics(metrics)
        writer.write_config(config)
        write_figures(writer, config, result.columns, name, formats=("png", "svg"))
        return writer.commit(), metrics
    except BaseException:
        writer.discard()
        raise
