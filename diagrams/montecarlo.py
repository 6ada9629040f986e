"""``multirate-arm montecarlo``: model-mismatch robustness (issue 8).

Each run draws relative errors of the *controllers' model* (``model.*``; the simulated arm
keeps ``plant.*``), independently and uniformly in ±spread, seeded: gear stiffness k, the
inertias (Mr1, Mr2, R, Im) and the Coulomb friction (DmC, DrC), per joint where the
parameter is a vector. The runs go through the sweep's worker pool; ``montecarlo.csv`` has one
row per draw (its factors, status, ``stable`` and every metric), written as results arrive.
A run is *stable* when it finished without diverging and its link error stayed below
``STABLE_ERROR_RAD`` on both joints.
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from multirate_arm.systems.errors import UserInputError

from . import config as cfg
from .sweep import _CsvSink, _run_parallel, run_one

DRAWN = ("k", "Mr1", "Mr2", "R", "Im", "DmC", "DrC")
STABLE_ERROR_RAD = 0.05


class _Plan:
    def __init__(self, configs):
        self.configs = configs


def draw_model_errors(config: dict, runs: int, spread: float, seed: int):
    """Per draw: (the relative factors {name: [..]}, the --set lines for the model)."""
    if isinstance(runs, bool) or not isinstance(runs, int) or runs < 1:
        raise UserInputError(f"--runs {runs!r}: must be a whole number >= 1")
    if not (0 < spread < 0.9):
        raise UserInputError(f"--spread {spread!r}: must be a fraction in (0, 0.9), e.g. 0.1 for ±10 %")
    rng = np.random.default_rng(seed)
    draws = []
    for _ in range(runs):
        factors, sets = {}, []
        for name in DRAWN:
            # around the model's own value when the user set one, else the plant's
            nominal = config["model"].get(name, config["plant"][name])
            f = 1 + rng.uniform(-spread, spread, size=np.shape(nominal))
            value = (np.asarray(nominal, float) * f).tolist()
            factors[name] = np.atleast_1d(f).tolist()
            sets.append(f"model.{name}={cfg._toml_value(value)}")
        draws.append((factors, sets))
    return draws


def run_montecarlo(scenario: str, runs: int, spread: float, seed: int, jobs: int, out: Path,
                   config_file=None, sets=(), progress=None) -> dict:
    """Run the draws into ``out``; returns the summary (also written as ``summary.json``)."""
    if isinstance(jobs, bool) or not isinstance(jobs, int) or jobs < 1:
        raise UserInputError(f"--jobs {jobs!r}: must be a whole number >= 1")
    base = cfg.load_config(scenario, config_file, list(sets))
    if base["scenario"]["kind"] != "tracking":
        raise UserInputError(f"montecarlo: scenario {scenario!r} has no controller model to perturb; "
                             "use a tracking scenario (e.g. mr_ff_observer)")
    draws = draw_model_errors(base, runs, spread, seed)
    configs = []
    for factors, extra in draws:
        try:
            configs.append(cfg.load_config(scenario, config_file, list(sets) + extra))
        except UserInputError as err:
            raise UserInputError(f"{err} (in a drawn model; lower --spread)") from None
    from .output import prepare_output_dir
    from .scenario_builders import build_scenario

    build_scenario(configs[0])
    out = prepare_output_dir(out)
    lead = [f"{name}_factor{j + 1}" for name in DRAWN for j in range(len(draws[0][0][name]))]
    sink = _CsvSink(out / "montecarlo.csv", lead + ["stable"])
    start = time.perf_counter()

    def record(row):
        factors = draws[row["run"]][0]
        lead_values = {f"{n}_factor{j + 1}": v for n in DRAWN for j, v in enumerate(factors[n])}
        errs = [row.get(f"joint{j}.max_error_rad") for j in (1, 2)]
        stable = row["status"] == "ok" and all(e is not None and e < STABLE_ERROR_RAD for e in errs)
        sink.add({"run": row["run"], **lead_values, "stable": stable, **row})
        if progress:
            progress(f"montecarlo: {len(sink.rows)}/{runs} runs, elapsed {time.perf_counter() - start:.0f} s")

    try:
        if jobs == 1 or runs == 1:
            for i, c in enumerate(configs):
                record(run_one(i, c))
        else:
            _run_parallel(_Plan(configs), min(jobs, runs), record)
    finally:
        sink.finalize()
    summary = summarize(sink.rows, scenario, spread, seed)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    return summary


def summarize(rows, scenario: str, spread: float, seed: int) -> dict:
    worst = [max(r.get("joint1.max_error_rad") or np.inf, r.get("joint2.max_error_rad") or np.inf)
             if r["status"] == "ok" else np.inf for r in rows]
    finite = [w for w in worst if np.isfinite(w)]
    return {"scenario": scenario, "spread": spread, "seed": seed, "runs": len(rows),
            "stable_runs": int(sum(bool(r["stable"]) for r in rows)),
            "median_max_error_rad": float(np.median(finite)) if finite else None,
            "worst_max_error_rad": float(max(worst)) if finite and len(finite) == len(worst) else None}


def add_arguments(p) -> None:
    p.add_argument("scenario", help="a shipped scenario name or a scenario .toml file")
    p.add_argument("--runs", type=int, default=16, help="number of draws (default 16)")
    p.add_argument("--spread", type=float, default=0.1, help="relative error bound, e.g. 0.2 for ±20 % (default 0.1)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--jobs", type=int, default=None, help="worker processes (default: the number of CPUs)")
    p.add_argument("--out", metavar="DIR", help="output folder (default: results/montecarlo_SCENARIO)")
    p.add_argument("--config", metavar="FILE", help="your own TOML file, applied over the scenario")
    p.add_argument("--set", metavar="KEY=VALUE", action="append", default=[], dest="sets")


def command(args) -> int:
    import os

    out = Path(args.out or Path("results") / f"montecarlo_{Path(args.scenario).stem}")
    jobs = args.jobs if args.jobs is not None else (os.cpu_count() or 1)
    summary = run_montecarlo(args.scenario, args.runs, args.spread, args.seed, jobs, out, args.config, args.sets,
                             progress=lambda line: print(line, file=sys.stderr))
    print(json.dumps(summary))
    return 0
