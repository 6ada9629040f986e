"""One run from configuration to files: build, simulate, compute metrics, plot, write."""

from __future__ import annotations

from pathlib import Path

from . import metrics as mx
from . import plotting
from .output import ResultWriter, prepare_output_dir
from .scenario_builders import build_scenario
from .simulation import run


def simulate_config(config: dict, scenario=None):
    """Build (unless given) and run; returns (scenario, result, metrics)."""
    scenario = scenario or build_scenario(config)
    result = run(scenario)
    metrics = {"scenario": config["scenario"]["kind"], **scenario.facts, **mx.run_metrics(result)}
    metrics["joints"] = mx.open_loop_metrics(result.columns)
    return scenario, result, metrics


def simulate_and_write(config: dict, out: Path, name: str):
    """Validate and build, then create ``out``, run, and write all files (or none)."""
    scenario = build_scenario(config)
    out = prepare_output_dir(out)
    scenario, result, metrics = simulate_config(config, scenario)
    writer = ResultWriter(out)
    try:
        writer.write_log(result.columns)
        writer.write_metrics(metrics)
        writer.write_config(config)
        fig = plotting.plot_open_loop(result.columns, f"{name}: {config['scenario']['description']}")
        plotting.save(fig, writer.path("response"), formats=("png",))
        return writer.commit(), metrics
    except BaseException:
        writer.discard()
        raise
