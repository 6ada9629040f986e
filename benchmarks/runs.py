"""The flagship runs the benchmark's parts share (``bench`` and ``numpy_baseline``)."""

from __future__ import annotations

import statistics
import time

from multirate_arm.diagrams.schema import ScenarioConfig

FLAGSHIP = "mr_ff_observer"


def flagship_config(t_final: float, sets=()) -> ScenarioConfig:
    """The flagship's configuration run for ``t_final`` seconds with ``sets`` (--set syntax)."""
    from multirate_arm.diagrams.config import load_config

    return load_config(FLAGSHIP, None, [f"sim.t_final={float(t_final)!r}", *sets])


def _median(values):
    return float(statistics.median(values))


def drake_run(config: ScenarioConfig):
    """(scenario, RunResult, build seconds) of one Drake run of ``config``."""
    from multirate_arm.diagrams.wiring.scenario_builders import build_scenario
    from multirate_arm.diagrams.wiring.simulation import run

    start = time.perf_counter()
    scenario = build_scenario(config)
    build = time.perf_counter() - start
    cpu = time.process_time()
    result = run(scenario)
    result.cpu_time_s = time.process_time() - cpu   # includes collecting the log (a few ms)
    return scenario, result, build
