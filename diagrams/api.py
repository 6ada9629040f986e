"""The Python API: ``multirate_arm.simulate``, ``multirate_arm.build`` and the ``Run`` they return.

Overrides are the command line's ``--set`` keys with Python values::

    mra.simulate("mr_ff_observer", **{"timing.Ts": 0.001, "disturbance.torque": [0.0, 0.0]})
    mra.simulate("ff_only", plant__friction=False)          # TABLE__NAME is TABLE.NAME

Each value is written in TOML (bool, int, float, str, lists/tuples/numpy arrays of them) and
goes through the same loader as ``--set``: an unknown key or a wrong type raises the same
one-line ``UserInputError`` as the CLI.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import NamedTuple

import numpy as np

from multirate_arm.systems.errors import UserInputError

from . import config as cfg
from .schema import ScenarioConfig


def _toml_text(key: str, value) -> str:
    if isinstance(value, os.PathLike):          # plant.urdf = Path(...)
        value = os.fspath(value)
    if isinstance(value, np.ndarray):
        value = value.tolist()
    elif isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        return repr(value) if math.isfinite(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, str):   # a TOML basic string: JSON's escapes (\\n, \\t, \\", \\\\, \\uXXXX) are TOML's
        return json.dumps(value, ensure_ascii=False)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_text(key, v) for v in value) + "]"
    if isinstance(value, dict) and all(isinstance(k, str) for k in value):   # a TOML inline table
        # (plant.locked_positions = {"joint_1": 0.2}, as --set takes it)
        return "{" + ", ".join(f"{json.dumps(k)} = {_toml_text(key, v)}" for k, v in value.items()) + "}"
    raise UserInputError(f"override {key} = {value!r}: a {type(value).__name__} is not a configuration value "
                         "(allowed: bool, int, float, str, lists of them)")


#: keyword arguments a user may mean instead of a configuration key
_ARGUMENT_NAMES = {"config": "config_file", "config_path": "config_file", "toml": "config_file",
                   "out_dir": "out", "outdir": "out", "output": "out", "folder": "out", "output_dir": "out"}


def _keyword_hint(key: str) -> str:
    """"; did you mean ..." for a bare key: the tables that have it, or the function's argument."""
    if key in _ARGUMENT_NAMES:
        return f"; did you mean the argument {_ARGUMENT_NAMES[key]}=...?"
    tables = [table for table, keys in cfg.defaults().items() if isinstance(keys, dict) and key in keys]
    if tables:
        return "; did you mean " + " or ".join(f"{table}__{key}" for table in tables) + "?"
    return ""


def override_sets(overrides: dict) -> list[str]:
    """``--set`` strings from keyword overrides (``"timing.Ts"`` or ``timing__Ts``)."""
    sets, given = [], {}
    for key, value in overrides.items():
        dotted = key.replace("__", ".")
        if dotted.count(".") != 1:
            raise UserInputError(f"override {key!r}: a key is TABLE.NAME, e.g. \"timing.Ts\" (or timing__Ts=...)"
                                 + _keyword_hint(key))
        if dotted in given:
            raise UserInputError(f"override {dotted} is given twice ({given[dotted]!r} and {key!r}); give it once")
        given[dotted] = key
        sets.append(f"{dotted}={_toml_text(dotted, value)}")
    return sets


def _path_argument(name: str, value, optional: bool = True) -> str | None:
    """A str or os.PathLike argument as text; anything else a one-line error naming ``name``."""
    if value is None and optional:
        return None
    if isinstance(value, (str, os.PathLike)):
        if not os.fspath(value).strip():   # an unset variable: refused before anything runs
            raise UserInputError(f"{name} = {os.fspath(value)!r}: empty; give {_path_kind(name, optional)}")
        return os.fspath(value)
    hint = ("; overrides are keyword arguments, e.g. simulate(\"mr_ff_observer\", **{\"timing.Ts\": 0.001})"
            if isinstance(value, dict) else "")
    raise UserInputError(f"{name} = {value!r}: must be {_path_kind(name, optional)} (str or pathlib.Path){hint}")


def _path_kind(name: str, optional: bool) -> str:
    return "a scenario name or a scenario .toml file" if name == "scenario" else \
        ("a .toml file" if name == "config_file" else "a folder") + (" or None" if optional else "")


def configure(scenario: str, config_file: str | None = None, **overrides) -> ScenarioConfig:
    """The effective configuration (a ``ScenarioConfig``; ``multirate-arm config`` prints it as
    TOML): the scenario (a shipped name or a .toml file, str or pathlib.Path), then
    ``config_file``, then the overrides."""
    return cfg.load_config(_path_argument("scenario", scenario, optional=False),
                           _path_argument("config_file", config_file), override_sets(overrides))


def analyze(scenario: str, config_file: str | None = None, **overrides) -> dict:
    """The loop analysis of ``multirate-arm analyze`` (the content of analysis.json), not written."""
    from .studies.analysis import analyze_config

    if "out" in overrides:   # it was read as a configuration key ("a key is TABLE.NAME")
        raise UserInputError("analyze(out=...): analyze returns the analysis and writes nothing; "
                             "`multirate-arm analyze SCENARIO --out DIR` writes analysis.json and its figures")

    return analyze_config(configure(scenario, config_file, **overrides))[0]


class _MissingColumn(UserInputError, KeyError):
    """``run[name]`` for a name that is not a column: a UserInputError (one line, as every user
    mistake) and a KeyError (what a mapping raises)."""

    def __str__(self) -> str:        # KeyError's str() would quote the message
        return str(self.args[0])


class Run:
    """One simulated run: the log.csv columns as numpy arrays, metrics.json, the configuration.

    ``run["q1"]`` a column, ``run.columns`` their names (log.csv's order), ``run.t`` the time,
    ``run.metrics`` the dict of metrics.json, ``run.config`` the effective configuration,
    ``run.plot()`` the standard figures, ``run.save(DIR)`` the files ``simulate`` writes.
    """

    def __init__(self, config: ScenarioConfig, columns: dict, metrics: dict, scenario=None):
        self.config = config
        self.data = {name: np.asarray(v, dtype=float) for name, v in columns.items()}
        # the metrics exactly as metrics.json holds them (plain JSON types)
        from .outputs.output import json_text

        self.metrics = json.loads(json_text(metrics))
        self.scenario = scenario

    @property
    def name(self) -> str:
        return self.config.scenario.name

    @property
    def columns(self) -> list[str]:
        return list(self.data)

    @property
    def t(self) -> np.ndarray:
        return self.data["t"]

    def __getitem__(self, name: str) -> np.ndarray:
        if not isinstance(name, str):   # a slice or a list raised "unhashable type"
            raise UserInputError(f"run[{name!r}]: give one column name (a string), e.g. run['q1']; "
                                 f"columns: {', '.join(self.data)}")
        try:
            return self.data[name]
        except KeyError:   # a KeyError too, as a mapping's; with the columns named
            raise _MissingColumn(f"no column {name!r}; columns: {', '.join(self.data)}") from None

    def __contains__(self, name) -> bool:
        return name in self.data

    def __iter__(self):
        """The column names, as a dict's keys (``for name in run``, ``dict(zip(run, …))``)."""
        return iter(self.data)

    def __len__(self) -> int:
        """The number of columns."""
        return len(self.data)

    def keys(self):
        """The column names (``run.columns`` as a view; with ``run[name]``, ``dict(run)`` works)."""
        return self.data.keys()

    def __repr__(self) -> str:
        span = f"t = {self.t[0]:g}…{self.t[-1]:g} s" if len(self.t) else "empty"
        return f"<Run {self.name!r}: {len(self.t)} rows, {len(self.data)} columns, {span}>"

    def plot(self) -> list:
        """The standard figures of ``simulate`` (response, or angles, control, error) as
        matplotlib figures, open (not saved): the same figures, marks and titles (a diverged
        run's marked as diverged)."""
        from .outputs.runner import figure_marks, run_figures

        diverged = (self.metrics.get("error") or "diverged") if self.metrics.get("incomplete") else None
        marks = figure_marks(self.config, self.data, diverged, self.metrics)
        return list(run_figures(self.config, self.data, self.name, marks).values())

    def save(self, out, figures: bool = True) -> list[Path]:
        """Write log.csv, metrics.json, config.toml and (``figures``) the PNG/SVG figures into
        ``out``, as ``simulate`` does (a diverged run's figures marked as diverged, up to the stop)."""
        from .outputs.output import ResultWriter, check_run_folder, prepare_output_dir
        from .outputs.runner import write_diverged_figures, write_figures

        out = _path_argument("out", out, optional=False)
        if not isinstance(figures, (bool, np.bool_)):
            raise UserInputError(f"figures = {figures!r}: must be True or False")
        check_run_folder(out, self.config)
        writer = ResultWriter(prepare_output_dir(out))
        try:
            writer.write_log(self.data)
            writer.write_metrics(self.metrics)
            writer.write_config(self.config)
            if figures and not self.metrics.get("incomplete"):
                write_figures(writer, self.config, self.data, self.name, formats=("png", "svg"), metrics=self.metrics)
            elif figures:   # as the command line: marked, and a plotting failure only warns
                write_diverged_figures(writer, self.config, self.data, self.name,
                                       self.metrics.get("error") or "diverged", self.metrics)
            return writer.commit()
        except BaseException:
            writer.discard()
            raise


def simulate(scenario: str, config_file: str | None = None, out=None, **overrides) -> Run:
    """Run a shipped scenario (name) or a scenario .toml file with ``--set``-style overrides.

    ``out``: also write the run's files there. A diverging run raises ``SimulationDiverged``
    (``multirate_arm.diagrams.wiring.simulation``) whose ``run`` attribute is the ``Run`` up to the stop.
    """
    from .outputs.runner import simulate_config
    from .wiring.simulation import SimulationDiverged

    config = configure(scenario, config_file, **overrides)
    out = _path_argument("out", out)
    if out is not None:   # refused before the run, not after it
        from .outputs.output import check_run_folder

        check_run_folder(out, config)
    try:
        built, result, metrics = simulate_config(config)
    except SimulationDiverged as err:
        err.run = Run(config, err.result.columns, err.metrics)
        if out is not None:
            err.run.save(out)
        raise
    run = Run(config, result.columns, metrics, built)
    if out is not None:
        run.save(out)
    return run


class Built(NamedTuple):
    """A wired scenario: its Drake ``diagram``, a ``context`` holding the initial state, the
    ``scenario`` (systems, loggers, reference) and the effective ``config``."""

    diagram: object
    context: object
    scenario: object
    config: ScenarioConfig

    def simulator(self):
        """A Drake ``Simulator`` on ``context`` with the scenario's integrator (sim.* keys)."""
        from .wiring.simulation import make_simulator

        sim = make_simulator(self.diagram, self.config)
        sim.reset_context(self.context)
        return sim

    def log(self, t_final: float | None = None) -> dict:
        """The log.csv columns recorded in ``context`` so far (up to ``t_final``, default its
        time; held signals are known one logger period after their row, see log.csv)."""
        from .outputs.runner import add_reference_columns
        from .wiring.simulation import collect_log

        if t_final is not None and (isinstance(t_final, bool) or not isinstance(t_final, (int, float, np.number))
                                    or not (math.isfinite(t_final) and t_final >= 0)):   # nan, -1: empty columns
            raise UserInputError(f"log(t_final = {t_final!r}): must be a finite time >= 0 [s] or None (the "
                                 "context's time)")
        t = self.context.get_time() if t_final is None else float(t_final)
        columns = collect_log(self.scenario, self.context, t)
        if self.scenario.reference is not None:
            add_reference_columns(columns, self.scenario.reference)
        return columns


def build(scenario: str, config_file: str | None = None, **overrides) -> Built:
    """The wired diagram of a scenario and a context set to its initial state, to drive Drake's
    ``Simulator`` yourself (``Built.simulator()`` gives one with the scenario's integrator)."""
    from .wiring.scenario_builders import build_scenario

    config = configure(scenario, config_file, **overrides)
    wired = build_scenario(config)
    context = wired.diagram.CreateDefaultContext()
    if wired.initial_state is not None:
        wired.initial_state(wired.diagram, context)
    return Built(wired.diagram, context, wired, config)
